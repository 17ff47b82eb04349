"""How many episodes would tell two success rates apart: the sample size of a two-sided test of two
proportions (the normal approximation, Fleiss' formula without continuity correction).

It treats the two arms as independent samples. The runs pair their episodes (common random numbers),
and a paired test needs fewer episodes when the arms agree on most of them, so away from 0% and 100%
the figure is an upper bound for the paired McNemar test the reports use. Near them the normal
approximation asks for too few: 100% against 0% gives 2 episodes, where the exact test cannot reach
5% two-sided with fewer than 6 discordant pairs. So the figure is never below the episodes that
give an exact test's least number of discordant pairs, at the observed gap.
"""

from __future__ import annotations

import math

from scipy.stats import norm
from saps_mjx.core.errors import UserError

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
    fleiss = math.ceil(spread ** 2 / (p1 - p2) ** 2)
    return max(fleiss, math.ceil(least_discordant(alpha) / abs(p1 - p2)))


def least_discordant(alpha: float) -> int:
    """The fewest discordant pairs with which an exact two-sided McNemar test can reach level
    ``alpha``: all of them one way, ``2 * 0.5**d <= alpha``."""
    return math.ceil(math.log2(2 / alpha))
