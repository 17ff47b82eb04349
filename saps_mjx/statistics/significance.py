"""Significance tests and effect sizes on arrays: McNemar, Wilcoxon, Fisher, Mann-Whitney, Holm.

scipy does the tests; this module fixes their conventions (which side is "better", NaN instead
of a warning when a test is undefined) in one place.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np
from scipy import stats as sps

from saps_mjx.statistics.rows import NAN, finite_array, quiet
from saps_mjx.core.errors import UserError


def mcnemar_exact(b: int, c: int) -> tuple[float, float]:
    """Exact McNemar p-values from the discordant counts: a binomial test of b in b + c at 1/2.

    ``b`` = pairs where the method succeeded and the baseline failed, ``c`` the reverse.
    Returns ``(two_sided, one_sided)``; one-sided tests "method better" (b > c). Both are 1.0
    when there are no discordant pairs (no evidence either way).
    """
    if b + c == 0:
        return 1.0, 1.0
    two = sps.binomtest(b, b + c, 0.5).pvalue
    one = sps.binomtest(b, b + c, 0.5, alternative="greater").pvalue
    return float(two), float(one)


def fisher_exact(a_successes: int, a_n: int, b_successes: int, b_n: int) -> tuple[float, float]:
    """Fisher exact p-values of two independent proportions: ``(two_sided, one_sided)``, where the
    one-sided tests "a better"; NaN when a sample is empty."""
    if a_n == 0 or b_n == 0:
        return NAN, NAN
    table = [[a_successes, a_n - a_successes], [b_successes, b_n - b_successes]]
    return (float(sps.fisher_exact(table).pvalue), float(sps.fisher_exact(table, alternative="greater").pvalue))


# scipy's wilcoxon takes its p-value from all 2^n sign patterns when there are ties or zeros among at
# most this many differences, calling its statistic once per pattern in Python (a run report's
# test across 10 variants: 1,024 calls, 0.25 s measured); sign_flip_p enumerates the same patterns at once.
SIGN_FLIP_MAX_N = 13


def wilcoxon_p(diffs: np.ndarray, alternative: str = "two-sided", min_n: int = 1) -> tuple[float, str]:
    """Wilcoxon signed-rank p-value of the finite paired differences, or ``(nan, reason)`` when
    the test is undefined."""
    diffs = finite_array(diffs)
    if diffs.size < min_n:
        return NAN, f"n={diffs.size} < {min_n}"
    nonzero = diffs[diffs != 0]
    if not nonzero.size:
        return NAN, "all differences zero"
    ties_or_zeros = nonzero.size < diffs.size or np.unique(np.abs(nonzero)).size < nonzero.size
    if diffs.size <= SIGN_FLIP_MAX_N and ties_or_zeros:
        return sign_flip_p(nonzero, alternative), ""
    res = quiet(sps.wilcoxon, diffs, zero_method="wilcox", alternative=alternative)
    return float(res.pvalue), ""


def sign_flip_p(nonzero: np.ndarray, alternative: str) -> float:
    """Exact p-value of the signed-rank statistic (the rank sum of the positive differences, average
    ranks of ``|d|``) against its values under every sign pattern of the nonzero differences ``d``:
    scipy's permutation test, with its tolerance for float ties (100 eps of the observed value)."""
    if alternative not in ("two-sided", "less", "greater"):
        raise UserError(f"alternative: expected two-sided, less or greater, got {alternative!r}")
    ranks = sps.rankdata(np.abs(nonzero))
    patterns = (np.arange(2 ** nonzero.size)[:, None] >> np.arange(nonzero.size)) & 1
    null = patterns @ ranks
    observed = ranks[nonzero > 0].sum()
    tolerance = abs(observed) * np.finfo(float).eps * 100
    less, greater = np.mean(null <= observed + tolerance), np.mean(null >= observed - tolerance)
    p = {"less": less, "greater": greater, "two-sided": 2 * min(less, greater)}[alternative]
    return float(min(p, 1.0))


def mann_whitney_p(a: Iterable[float], b: Iterable[float]) -> float:
    """Two-sided Mann-Whitney U p-value of the finite values; NaN for an empty or constant pool."""
    x, y = finite_array(a), finite_array(b)
    if x.size == 0 or y.size == 0 or np.ptp(np.concatenate([x, y])) == 0:
        return NAN
    return float(quiet(sps.mannwhitneyu, x, y, alternative="two-sided").pvalue)


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in input order; NaNs stay NaN and are not counted.

    Written out (a dozen lines) because scipy has no Holm and statsmodels' multipletests would be
    a dependency for this one step.
    """
    p = np.asarray([float(v) for v in pvalues], dtype=float)
    finite = np.isfinite(p)
    if np.any((p[finite] < 0) | (p[finite] > 1)):
        raise UserError(f"holm: p-values must lie in [0, 1], got {p[finite & ((p < 0) | (p > 1))].tolist()}")
    out = np.full(p.shape, NAN)
    idx = np.flatnonzero(finite)
    m = idx.size
    running = 0.0
    # Step-down: the i-th smallest is scaled by (m - i) and never falls below an earlier one.
    for rank, i in enumerate(idx[np.argsort(p[idx], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return [float(v) for v in out]


def cohens_h(p1: float, p2: float) -> float:
    """Cohen's h = 2 asin(sqrt(p1)) - 2 asin(sqrt(p2)); NaN if either proportion is NaN."""
    p1, p2 = float(p1), float(p2)
    if math.isnan(p1) or math.isnan(p2):
        return NAN
    if not (0 <= p1 <= 1 and 0 <= p2 <= 1):
        raise UserError(f"cohens_h: proportions must lie in [0, 1], got {p1}, {p2}")
    return 2 * math.asin(math.sqrt(p1)) - 2 * math.asin(math.sqrt(p2))


def matched_pairs_rank_biserial(diffs: Iterable[float]) -> float:
    """Matched-pairs rank-biserial correlation of paired differences, in [-1, 1].

    (positive rank sum - negative rank sum) / total rank sum over the non-zero differences (the
    same zeros the Wilcoxon test drops); NaN when no difference is non-zero.
    """
    d = finite_array(diffs)
    d = d[d != 0]
    if d.size == 0:
        return NAN
    ranks = sps.rankdata(np.abs(d))
    return float((ranks[d > 0].sum() - ranks[d < 0].sum()) / ranks.sum())


def mann_whitney_rank_biserial(a: Iterable[float], b: Iterable[float]) -> float:
    """Rank-biserial correlation P(a > b) - P(a < b) of two independent samples; NaN if one is empty."""
    x, y = finite_array(a), finite_array(b)
    if x.size == 0 or y.size == 0:
        return NAN
    u = quiet(sps.mannwhitneyu, x, y, alternative="two-sided").statistic
    return float(2 * u / (x.size * y.size) - 1)


def median(values: Iterable[float]) -> float:
    """Median of the finite values; NaN if there are none."""
    x = finite_array(values)
    return float(np.median(x)) if x.size else NAN
