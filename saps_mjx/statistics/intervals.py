"""Confidence intervals: Wilson for success proportions, percentile bootstrap for means."""

from __future__ import annotations

from typing import Iterable

import numpy as np
from scipy import stats as sps

from saps_mjx.statistics.rows import NAN, finite_array
from saps_mjx.core.errors import UserError

# Resamples per batch are capped so the (batch, n) resample matrix stays near 16 MB for big cells.
BOOTSTRAP_BATCH_VALUES = 2_000_000


def check_confidence(confidence: float) -> None:
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise UserError(f"confidence: must be in (0, 1), got {confidence!r}")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; ``(nan, nan)`` when ``n == 0``.

    Chosen over the normal (Wald) interval because it stays inside [0, 1] and keeps sensible
    width at 0 % and 100 % success, which small simulated cells hit often. scipy pins the ends
    exactly at 0 and n successes.
    """
    if n < 0 or not 0 <= successes <= n:
        raise UserError(f"wilson_interval: need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return NAN, NAN
    ci = sps.binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


# Resamples of every bootstrap interval a report prints (a choice): one number everywhere, so the same
# episodes give the same interval in every table and file of a report.
BOOTSTRAP_RESAMPLES = 1000


def bootstrap_ci(values: Iterable[float], n_boot: int = BOOTSTRAP_RESAMPLES, seed: int = 0,
                 confidence: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of the finite ``values``; ``(nan, nan)`` if none.

    Seeded, so the same input gives the same interval. A constant sample (or a single value)
    gives a zero-width interval at that value.
    """
    check_confidence(confidence)
    if not (isinstance(n_boot, (int, np.integer)) and n_boot >= 1):
        raise UserError(f"n_boot: must be a positive integer, got {n_boot!r}")
    x = finite_array(values)
    if x.size == 0:
        return NAN, NAN
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    res = sps.bootstrap((x,), np.mean, n_resamples=n_boot, batch=max(1, BOOTSTRAP_BATCH_VALUES // x.size),
                        vectorized=True, confidence_level=confidence, method="percentile",
                        rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)
