"""How close a pre-screen's predictions come to a human study: intervals, error, rank and decision.

Every comparison counts both sides' sampling error: a predicted cell (k of n simulated episodes, or
a mean over them) is *not rejected* (``Cell.covered``) when the 95% interval of its difference from
the study's cell contains zero. Rates use Newcombe's hybrid score interval (method 10 of Newcombe
1998), which stays sensible at 0% and 100%; means (intervention, as a percentage of steps) use
Welch's interval from both sides' standard deviations. Not being rejected rewards noise (fewer
episodes, wider interval); the scores a wrong model fails (skill against null models, equivalence
within a margin) are in :mod:`saps_mjx.statistics.skill`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
from scipy import stats as sps

from saps_mjx.statistics.intervals import wilson_interval


def rate_difference_interval(k1: int, n1: int, k2: int, n2: int, confidence: float = 0.95) -> tuple[float, float]:
    """Newcombe's interval for p1 - p2 from two Wilson intervals (k1 of n1 against k2 of n2)."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_interval(k1, n1, confidence)
    l2, u2 = wilson_interval(k2, n2, confidence)
    d = p1 - p2
    return d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


def mean_difference_interval(m1: float, sd1: float, n1: int, m2: float, sd2: float, n2: int,
                             confidence: float = 0.95) -> tuple[float, float]:
    """Welch's interval for mean1 - mean2 from each side's mean, standard deviation and n."""
    v1, v2 = sd1 ** 2 / n1, sd2 ** 2 / n2
    se = math.sqrt(v1 + v2)
    if se == 0:
        return m1 - m2, m1 - m2
    dof = (v1 + v2) ** 2 / ((v1 ** 2 / (n1 - 1) if n1 > 1 else 0) + (v2 ** 2 / (n2 - 1) if n2 > 1 else 0) or 1e-300)
    t = sps.t.ppf(0.5 + confidence / 2, dof)
    return m1 - m2 - t * se, m1 - m2 + t * se


@dataclasses.dataclass(frozen=True)
class Cell:
    """One number of the study and what the simulation predicts for it (rates as fractions)."""
    task: str
    method: str
    metric: str           # success_rate or intervention_rate
    predicted: float
    n_predicted: int
    study: float
    n_study: int
    predicted_sd: float = math.nan   # intervention: the spread over episodes
    study_sd: float = math.nan

    def interval(self) -> tuple[float, float]:
        """The 95% interval of predicted - study, both sides' n counted."""
        if self.metric == "success_rate":
            return rate_difference_interval(round(self.predicted * self.n_predicted), self.n_predicted,
                                            round(self.study * self.n_study), self.n_study)
        return mean_difference_interval(self.predicted, self.predicted_sd, self.n_predicted, self.study,
                                        self.study_sd, self.n_study)

    @property
    def covered(self) -> bool:
        lo, hi = self.interval()
        return lo <= 0.0 <= hi


def coverage(cells: Sequence[Cell]) -> float:
    """The share of cells whose prediction is inside the study's interval (nan without cells)."""
    return float(np.mean([c.covered for c in cells])) if cells else math.nan


def mean_absolute_error(cells: Sequence[Cell]) -> float:
    return float(np.mean([abs(c.predicted - c.study) for c in cells])) if cells else math.nan


def rank_agreement(predicted: dict[str, float], study: dict[str, float]) -> float:
    """Kendall's tau-b between the methods' order by prediction and by the study (nan when either
    side ranks every method equal, or fewer than two methods)."""
    methods = sorted(set(predicted) & set(study))
    if len(methods) < 2:
        return math.nan
    a, b = [predicted[m] for m in methods], [study[m] for m in methods]
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(sps.kendalltau(a, b).statistic)


def best_within_budget(success: dict[str, float], intervention: dict[str, float], budget: float) -> str | None:
    """The method with the highest success among those whose intervention is within ``budget``."""
    within = [m for m in success if intervention.get(m, math.inf) <= budget]
    return max(within, key=lambda m: (success[m], -intervention[m])) if within else None


def decision_agreement(predicted_success: dict[str, float], predicted_intervention: dict[str, float],
                       study_success: dict[str, float], study_intervention: dict[str, float], n_study: int,
                       budget: float) -> dict:
    """Would the pre-screen recommend, under ``budget``, the method the study found best, or one the
    study cannot tell apart from it (the interval of their success difference at the study's n holds 0)?
    ``same_pick``: the very method; ``none_both``: neither side finds a method within the budget, which
    is reported apart and never counted as agreement (a rule that picks nothing would earn it)."""
    chosen = best_within_budget(predicted_success, predicted_intervention, budget)
    return pick_agreement(chosen, study_success, study_intervention, n_study, budget)


def pick_agreement(chosen: str | None, study_success: dict[str, float], study_intervention: dict[str, float],
                   n_study: int, budget: float) -> dict:
    """A pick (the pre-screen's, or a null rule's such as "always Takeover") against the study's best
    under ``budget``: :func:`decision_agreement`'s fields."""
    best = best_within_budget(study_success, study_intervention, budget)
    out = {"budget": budget, "recommended": chosen, "study_best": best, "same_pick": chosen is not None and chosen == best,
           "none_both": chosen is None and best is None}
    if chosen is None or best is None or chosen not in study_success:
        return out | {"agrees": out["same_pick"], "indistinguishable": False}
    k = lambda m: round(study_success[m] * n_study)
    lo, hi = rate_difference_interval(k(best), n_study, k(chosen), n_study)
    same = chosen == best or (lo <= 0.0 <= hi and study_intervention.get(chosen, math.inf) <= budget)
    return out | {"agrees": bool(same), "indistinguishable": bool(same and chosen != best)}
