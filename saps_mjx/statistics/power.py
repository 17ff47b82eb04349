"""How many episodes would tell two success rates apart: the sample size of a two-sided test of two
proportions (the normal approximation, Fleiss' formula without continuity correction).

It treats the two arms as independent samples. The runs pair their episodes (common random numbers),
and a paired test needs fewer episodes when the arms agree on most of them, so the figure is an upper
bound for the paired McNemar test the reports use.
"""

from __future__ import annotations

import math

from scipy.stats import norm
from saps_mjx.errors import UserError

POWER = 0.8  # a choice: the conventional 80% chance of detecting a real difference of the observed size


def episodes_to_separate(p1: float, p2: float, alpha: float = 0.05, power: float = POWER) -> int | None:
    """Episodes per arm for a two-sided level-``alpha`` test to detect ``p1`` != ``p2`` with
    probability ``power``, were the observed rates the true ones; None when they are equal (no
    number of episodes separates them)."""
    if not (0 < alpha < 1 and 0 < power < 1):
        raise UserError(f"alpha and power must be in (0, 1), got {alpha!r}, {power!r}")
    if p1 == p2:
        return None
    z_a, z_b = norm.ppf(1 - alpha / 2), norm.ppf(power)
    mean = (p1 + p2) / 2
    spread = z_a * math.sqrt(2 * mean * (1 - mean)) + z_b * math.sqrt(p1 * (1 - p1) + p2 * (1 - p2))
    return math.ceil(spread ** 2 / (p1 - p2) ** 2)
