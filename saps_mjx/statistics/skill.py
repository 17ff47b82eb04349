"""Scores a wrong model fails: proper scores, skill against null models, equivalence, a gate
corrected for multiplicity, and decisions under resampling (pure functions over numbers; wired to a
study's cells by :mod:`saps_mjx.analyses.claims_check`).

- **Proper scores.** A success prediction of k of n simulated episodes is the predictive
  Beta(k + 1, n - k + 1) (a uniform prior updated by them); the study's reported count is scored by
  its beta-binomial probability. An intervention prediction (a mean share of steps, its per-episode
  spread s over n episodes) predicts the study's mean as Normal(m, s^2 (1/n + 1/n_study)); the
  study's reported value is scored by the probability of the interval it rounds from, so both scores
  are probabilities of what the paper printed, at most 1, and their negative logs are losses >= 0.
- **Skill** = 1 - loss(model) / loss(best null), the best null being the one with the lowest loss
  over the same cells: > 0 only when the model beats every rule that needs no shared-autonomy run.
- **Equivalence** (two one-sided tests at alpha): the 1 - 2 alpha interval of (simulated - study)
  lies inside (-margin, +margin). Unlike "the 95% interval holds 0", more noise cannot pass it.
- **The gate**: an input fails only when its two-sided test is significant after Holm's correction
  (family-wise alpha over every input) *and* its difference exceeds the practical margin.
- **Decisions**: the method with the highest success within an intervention budget, its probability
  under a parametric bootstrap of both sides' cells.

Rates are fractions in [0, 1]; a reported count that no whole k of n gives (Table A3's even
percentages at n = 25) is scored over its nearest counts, and :func:`implied_n` names the n it can be.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import stats as sps

from saps_mjx.statistics.accuracy import mean_difference_interval
from saps_mjx.core.errors import UserError

FAMILY_ALPHA = 0.05          # the gate's family-wise error rate (the usual 5%, Holm-corrected)
TOST_ALPHA = 0.05            # each one-sided test of the equivalence (the usual 5%: a 90% interval)
# The widest per-episode spread a share in [0, 1] can have (variance at most 1/4): the spread given to
# a prediction that states none (a null constant, or a simulated cell whose episodes all agree).
WIDEST_SD = 0.5
# Bootstrap draws of a decision's probability: its Monte Carlo error is at most 0.5 / sqrt(2000), 1.1 points.
DECISION_DRAWS = 2000
# Draws of the gate's false-failure rate: the same 1.1-point Monte Carlo error.
GATE_DRAWS = 2000
# The pick prefers lower intervention among equal success; success differences are at least 1e-5
# (1 / n for n up to 100,000), so a tie-break weight of 1e-6 on intervention (at most 1) never outranks one.
TIE_WEIGHT = 1e-6
# The largest multiple of a stated n tried when its reported values cannot come from it.
MOST_N_MULTIPLE = 10


# ---- reported values and the counts behind them -------------------------------------------------
def reported_decimals(fraction: float) -> int:
    """Decimals of a rate as printed in percent (0.879 -> 1, 0.96 -> 0, 0.3001 -> 2)."""
    text = f"{round(100 * float(fraction), 6):.6f}".rstrip("0").rstrip(".")
    return len(text.partition(".")[2])


def table_decimals(fractions: Sequence[float]) -> int:
    """A table's printed precision: the most decimals any of its values shows (a value's own may hide a
    trailing zero, 6.0% reading as 6%)."""
    return max((reported_decimals(f) for f in fractions), default=0)


def _decimals(fraction: float, decimals: int | None) -> int:
    return reported_decimals(fraction) if decimals is None else decimals


def consistent_counts(fraction: float, n: int, decimals: int | None = None) -> tuple[int, ...]:
    """Every k of n that prints as ``fraction`` at ``decimals`` (None: its own, :func:`reported_decimals`);
    may be empty."""
    if n < 1:
        raise UserError(f"n: must be a positive integer, got {n!r}")
    half = 0.5 * 10.0 ** -_decimals(fraction, decimals) + 1e-9  # half the last printed digit, in points
    centre = float(fraction) * n
    ks = range(max(0, math.floor(centre) - 1), min(n, math.ceil(centre) + 1) + 1)
    return tuple(k for k in ks if abs(100 * k / n - 100 * float(fraction)) <= half)


def study_counts(fraction: float, n: int, decimals: int | None = None) -> tuple[int, ...]:
    """The counts a reported rate stands for: those consistent with it, else the two nearest."""
    ks = consistent_counts(fraction, n, decimals)
    if ks:
        return ks
    centre = float(fraction) * n
    return tuple(sorted({min(n, max(0, math.floor(centre))), min(n, max(0, math.ceil(centre)))}))


def implied_multiple(fractions: Sequence[float], ns: Sequence[int], decimals: int | None = None) -> int:
    """The smallest j at which every reported rate (each over its own n) is a whole count of j n: 1
    when they already are, or when no j up to :data:`MOST_N_MULTIPLE` works."""
    decimals = table_decimals(fractions) if decimals is None else decimals
    for multiple in range(1, MOST_N_MULTIPLE + 1):
        if all(consistent_counts(f, n * multiple, decimals) for f, n in zip(fractions, ns)):
            return multiple
    return 1


def implied_n(fractions: Sequence[float], n: int) -> int:
    """The smallest multiple of ``n`` at which every reported rate is a whole count (:func:`implied_multiple`)."""
    return n * implied_multiple(fractions, [n] * len(fractions))


# ---- intervals that take a rate, not only a whole count ----------------------------------------
def wilson_bounds(p, n, confidence: float = 0.95):
    """Wilson score interval of a rate ``p`` over ``n`` (arrays broadcast; a rate that is not a whole
    count is taken as it is, the formula being continuous in it)."""
    p, n = np.asarray(p, dtype=float), np.asarray(n, dtype=float)
    z = sps.norm.ppf(0.5 + confidence / 2)
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * np.sqrt(np.clip(p * (1 - p), 0, None) / n + z * z / (4 * n * n))
    # pinned at 0 and 1 for a rate there (the formula's rounding leaves 1 - 1e-16, which a rate of 1 misses)
    return np.where(p <= 0, 0.0, np.clip(centre - half, 0, 1)), np.where(p >= 1, 1.0, np.clip(centre + half, 0, 1))


def newcombe_interval(p1, n1, p2, n2, confidence: float = 0.95):
    """Newcombe's hybrid score interval of p1 - p2 (method 10 of Newcombe 1998), arrays broadcast."""
    p1, p2 = np.asarray(p1, dtype=float), np.asarray(p2, dtype=float)
    l1, u1 = wilson_bounds(p1, n1, confidence)
    l2, u2 = wilson_bounds(p2, n2, confidence)
    d = p1 - p2
    return d - np.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + np.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def welch_interval(m1: float, sd1: float, n1: int, m2: float, sd2: float, n2: int,
                   confidence: float = 0.95) -> tuple[float, float]:
    """Welch's interval of mean1 - mean2 (:func:`~saps_mjx.statistics.accuracy.mean_difference_interval`),
    a nan spread counted as 0."""
    return mean_difference_interval(m1, float(np.nan_to_num(sd1)), n1, m2, float(np.nan_to_num(sd2)), n2, confidence)


# ---- proper scores --------------------------------------------------------------------------------
def beta_binomial_log_pmf(k, n: int, a: float, b: float):
    """log P(k of n) under the beta-binomial with Beta(a, b) (a proper pmf over k = 0..n)."""
    if a <= 0 or b <= 0:
        raise UserError(f"a, b: must be positive, got {a!r}, {b!r}")
    return sps.betabinom.logpmf(k, n, a, b)


def rate_log_probability(study: float, n_study: int, predicted: float, n_predicted: float,
                         decimals: int | None = None) -> float:
    """log P(the study's reported rate | a prediction of ``predicted`` over ``n_predicted`` episodes),
    averaged over the counts the reported rate (printed at ``decimals``) can stand for (:func:`study_counts`)."""
    if not n_predicted > 0:
        raise UserError(f"n_predicted: must be positive, got {n_predicted!r}")
    a, b = predicted * n_predicted + 1, (1 - predicted) * n_predicted + 1
    logs = beta_binomial_log_pmf(np.array(study_counts(study, n_study, decimals)), n_study, a, b)
    return float(np.logaddexp.reduce(logs) - math.log(len(logs)))


def rate_log_probabilities(study: float, n_study: int, counts, n_predicted: int,
                           decimals: int | None = None) -> np.ndarray:
    """:func:`rate_log_probability` of a prediction of each of ``counts`` successes in ``n_predicted``
    episodes, at once."""
    a = np.asarray(counts, dtype=float) + 1
    ks = np.array(study_counts(study, n_study, decimals))[:, None]
    logs = sps.betabinom.logpmf(ks, n_study, a[None, :], n_predicted - a[None, :] + 2)
    return np.logaddexp.reduce(logs, axis=0) - math.log(len(ks))


def _log_mass(lo: float, hi: float) -> float:
    """log(Phi(hi) - Phi(lo)), accurate in either tail."""
    if lo > 0:  # the upper tail: by symmetry
        lo, hi = -hi, -lo
    top, bottom = sps.norm.logcdf(hi), sps.norm.logcdf(lo)
    return float(top + np.log1p(-np.exp(bottom - top))) if bottom < top else -math.inf


def mean_log_probability(study: float, n_study: int, predicted: float, sd: float, n_predicted: float,
                         decimals: int | None = None) -> float:
    """log P(the study's mean prints as ``study`` at ``decimals``) under Normal(predicted, sd^2
    (1/n_predicted + 1/n_study)): the predicted mean's own error and the study's sampling noise.
    ``n_predicted`` inf: an exact value (a null by definition); ``sd`` 0 or nan: :data:`WIDEST_SD`."""
    sd = WIDEST_SD if not sd > 0 else sd
    scale = sd * math.sqrt(1 / n_predicted + 1 / n_study)
    half = 0.5 * 10.0 ** -_decimals(study, decimals) / 100  # half the last printed digit, as a fraction
    return _log_mass((study - half - predicted) / scale, (study + half - predicted) / scale)


def skill(model_loss: float, null_losses: dict[str, float]) -> tuple[float, str | None]:
    """1 - model / best null (the null of lowest loss) and that null's name; nan without a finite
    null, -inf when the best null is exact and the model is not."""
    finite = {k: v for k, v in null_losses.items() if v is not None and math.isfinite(v)}
    if not finite or not math.isfinite(model_loss):
        return math.nan, None
    best = min(finite, key=finite.get)
    if finite[best] == 0:
        return (0.0 if model_loss == 0 else -math.inf), best
    return 1 - model_loss / finite[best], best


# ---- what a perfect simulator would score --------------------------------------------------------
def perfect_simulator(study: Sequence[float], n_study: int, n_predicted: Sequence[int], null_mae: float,
                      null_log_loss: float, model_mae: float = math.nan, decimals: int | None = None,
                      draws: int = DECISION_DRAWS, seed: int = 0) -> dict:
    """What a simulator that knows every cell's true success rate would score on these cells at the
    run's own episodes per cell, against the best null's scores on them (the ruler's own reach).

    The true rate of a cell is not known either: it is drawn from the study's Jeffreys posterior
    Beta(f n + 1/2, (1 - f) n + 1/2) for a reported rate f of n episodes, and the perfect simulator's
    count of ``n_predicted`` episodes from it, so its count is beta-binomial. Per cell the expected
    error and log-score loss are exact sums over that count; the chance that the mean over cells beats
    the null (skill > 0) is estimated from ``draws`` seeded draws. Where even a perfect simulator beats
    the null only about half the time, these cells cannot tell any model from the null.
    ``model_mae``: a model's own mean error, given the chance that a perfect simulator errs at least as
    much (``p_model_mae``; small: the model is distinguishably wrong)."""
    f = np.asarray(study, dtype=float)
    m = np.asarray(n_predicted, dtype=int)
    if f.size == 0 or f.size != m.size:
        raise UserError(f"study, n_predicted: need the same positive number of cells, got {f.size} and {m.size}")
    if (m < 1).any():
        raise UserError(f"n_predicted: must be positive, got {int(m.min())}")
    rng = np.random.default_rng(seed)
    errors, losses = [], []
    for fi, mi in zip(f, m):
        counts = np.arange(mi + 1)
        pmf = sps.betabinom.pmf(counts, mi, fi * n_study + 0.5, (1 - fi) * n_study + 0.5)
        err = np.abs(counts / mi - fi)
        loss = -rate_log_probabilities(fi, n_study, counts, mi, decimals)
        draw = rng.choice(counts, size=draws, p=pmf / pmf.sum())
        errors.append((float(pmf @ err), err[draw]))
        losses.append((float(pmf @ loss), loss[draw]))
    mae_draws = np.mean([d for _, d in errors], axis=0)
    loss_draws = np.mean([d for _, d in losses], axis=0)
    return {"mae": float(np.mean([e for e, _ in errors])),
            "mae_range": (float(np.quantile(mae_draws, 0.05)), float(np.quantile(mae_draws, 0.95))),
            "log_loss": float(np.mean([e for e, _ in losses])),
            "beats_null_mae": float(np.mean(mae_draws < null_mae)),
            "beats_null_log_score": float(np.mean(loss_draws < null_log_loss)),
            "p_model_mae": float(np.mean(mae_draws >= model_mae - 1e-12)) if math.isfinite(model_mae) else math.nan,
            "n_predicted": sorted({int(x) for x in m}), "n_study": int(n_study), "draws": int(draws)}


# ---- agreement that can fail ---------------------------------------------------------------------
def rate_equivalence(predicted: float, n_predicted: int, study: float, n_study: int, margin: float,
                     alpha: float = TOST_ALPHA) -> tuple[tuple[float, float], bool]:
    """TOST of two rates: the (1 - 2 alpha) Newcombe interval of the difference, and whether it lies
    inside (-margin, +margin)."""
    lo, hi = newcombe_interval(predicted, n_predicted, study, n_study, 1 - 2 * alpha)
    return (float(lo), float(hi)), bool(-margin < lo and hi < margin)


def mean_equivalence(predicted: float, sd: float, n_predicted: int, study: float, study_sd: float, n_study: int,
                     margin: float, alpha: float = TOST_ALPHA) -> tuple[tuple[float, float], bool]:
    """TOST of two means: Welch's (1 - 2 alpha) interval, inside (-margin, +margin)."""
    lo, hi = welch_interval(predicted, sd, n_predicted, study, study_sd, n_study, 1 - 2 * alpha)
    return (lo, hi), bool(-margin < lo and hi < margin)


def inside_rate_interval(predicted: float, study: float, n_study: int, confidence: float = 0.95) -> bool:
    """The simulated rate lies inside the study's own Wilson interval."""
    lo, hi = wilson_bounds(study, n_study, confidence)
    return bool(lo <= predicted <= hi)


def inside_mean_interval(predicted: float, study: float, study_sd: float, n_study: int,
                         confidence: float = 0.95) -> bool:
    """The simulated mean lies inside the study's own t interval (mean +- t sd / sqrt(n))."""
    half = float(sps.t.ppf(0.5 + confidence / 2, max(1, n_study - 1))) * np.nan_to_num(study_sd) / math.sqrt(n_study)
    return bool(study - half <= predicted <= study + half)


# ---- the input gate ------------------------------------------------------------------------------
def two_rates_p(p1, n1, p2, n2):
    """Two-sided p of the score (pooled) z-test of p1 = p2, arrays broadcast; 1 where both rates sit
    at the same end (no spread, no evidence)."""
    p1, p2, n1, n2 = (np.asarray(x, dtype=float) for x in (p1, p2, n1, n2))
    pooled = (p1 * n1 + p2 * n2) / (n1 + n2)
    se = np.sqrt(pooled * (1 - pooled) * (1 / n1 + 1 / n2))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(se > 0, np.abs(p1 - p2) / np.where(se > 0, se, 1), 0.0)
    return 2 * sps.norm.sf(z)


def two_means_p(m1: float, sd1: float, n1: int, m2: float, sd2: float, n2: int) -> float:
    """Two-sided p of Welch's t-test (1 when neither side has spread and the means agree)."""
    v1, v2 = np.nan_to_num(sd1) ** 2 / n1, np.nan_to_num(sd2) ** 2 / n2
    if v1 + v2 == 0:
        return 1.0 if m1 == m2 else 0.0
    parts = (v1 ** 2 / (n1 - 1) if n1 > 1 else 0.0) + (v2 ** 2 / (n2 - 1) if n2 > 1 else 0.0)
    dof = (v1 + v2) ** 2 / parts if parts > 0 else math.inf
    return float(2 * sps.t.sf(abs(m1 - m2) / math.sqrt(v1 + v2), dof))


def holm_reject(p, alpha: float = FAMILY_ALPHA):
    """Holm's step-down rejections along the last axis (a nan p counts as 1: never rejected, but in
    the family)."""
    p = np.nan_to_num(np.asarray(p, dtype=float), nan=1.0)
    m = p.shape[-1]
    order = np.argsort(p, axis=-1, kind="stable")
    ranked = np.take_along_axis(p, order, axis=-1)
    below = np.cumprod(ranked <= alpha / (m - np.arange(m)), axis=-1).astype(bool)
    out = np.empty_like(below)
    np.put_along_axis(out, order, below, axis=-1)
    return out


def gate_failures(difference, p, margin, alpha: float = FAMILY_ALPHA):
    """The inputs that fail: significant after Holm over the last axis and beyond the margin."""
    return holm_reject(p, alpha) & (np.abs(np.asarray(difference, dtype=float)) > np.asarray(margin, dtype=float))


def gate_false_failure_rate(rates: Sequence[float], n_simulated: Sequence[int], n_study: Sequence[int],
                            margin: float | Sequence[float], *, corrected: bool = True, draws: int = GATE_DRAWS,
                            seed: int = 0) -> float:
    """How often the gate fails a perfect simulator: both the run and the study drawn ``draws`` times
    from the same ``rates`` at their n (the situation the gate's tests assume when nothing is wrong).
    ``corrected`` False: the uncorrected gate (any 95% Newcombe interval of a difference without 0)."""
    if draws < 1:
        raise UserError(f"draws: must be a positive integer, got {draws!r}")
    rates, n_sim, n_stu = (np.asarray(x, dtype=float) for x in (rates, n_simulated, n_study))
    rng = np.random.default_rng(seed)
    sim = rng.binomial(n_sim.astype(int), np.clip(rates, 0, 1), (draws, rates.size)) / n_sim
    stu = rng.binomial(n_stu.astype(int), np.clip(rates, 0, 1), (draws, rates.size)) / n_stu
    if corrected:
        fails = gate_failures(sim - stu, two_rates_p(sim, n_sim, stu, n_stu), margin)
    else:
        lo, hi = newcombe_interval(sim, n_sim, stu, n_stu)
        fails = (lo > 0) | (hi < 0)
    return float(fails.any(axis=-1).mean())


# ---- decisions -----------------------------------------------------------------------------------
def picks(success, intervention, budget: float):
    """Index of the method (last axis) with the highest success among those within ``budget``
    (ties: the lower intervention), -1 where none is."""
    success, intervention = np.asarray(success, dtype=float), np.asarray(intervention, dtype=float)
    within = intervention <= budget
    key = np.where(within, success - TIE_WEIGHT * intervention, -np.inf)
    return np.where(within.any(axis=-1), np.argmax(key, axis=-1), -1)


def resample_rates(p, n, draws: int, rng: np.random.Generator):
    """``draws`` parametric bootstrap rates of cells with rate ``p`` over ``n`` episodes."""
    p, n = np.asarray(p, dtype=float), np.asarray(n)
    return rng.binomial(n.astype(int), np.clip(p, 0, 1), (draws,) + p.shape) / n


def resample_means(m, sd, n, draws: int, rng: np.random.Generator):
    """``draws`` parametric bootstrap means (normal, clipped to [0, 1]) of cells of mean ``m``,
    per-episode spread ``sd`` (nan: 0) over ``n`` episodes."""
    m = np.asarray(m, dtype=float)
    se = np.nan_to_num(np.asarray(sd, dtype=float)) / np.sqrt(np.asarray(n, dtype=float))
    return np.clip(m + se * rng.standard_normal((draws,) + m.shape), 0, 1)


def pick_distribution(picked, n_methods: int):
    """P(each method), then P(none), from resampled picks (first axis: draws)."""
    picked = np.asarray(picked)
    return np.stack([(picked == j).mean(axis=0) for j in list(range(n_methods)) + [-1]], axis=-1)


def picks_within_noise(success, intervention, low, high, budget: float) -> set[int]:
    """Every pick that moving the methods whose intervention interval [low, high] holds the budget to
    either side of it can give (one element: the pick does not rest on noise at the budget)."""
    success, intervention = np.asarray(success, dtype=float), np.asarray(intervention, dtype=float)
    near = [j for j in range(success.size) if low[j] <= budget <= high[j]]
    out = set()
    for mask in range(2 ** len(near)):
        moved = intervention.copy()
        for bit, j in enumerate(near):
            moved[j] = budget if mask >> bit & 1 else math.nextafter(budget, math.inf)
        out.add(int(picks(success, moved, budget)))
    return out
