"""The decision map of a study: its shared-autonomy methods run again at each value of a parameter no
input fixes (the stand-in's steerability, the operator's release), on the same seed, and the pick
under each budget at every value (:mod:`saps_mjx.statistics.decision_map`).

A study's axes are declared beside it (``saps_mjx.experiments.DECISION_MAPS``), each with the range it
covers and where that range comes from; ``saps-mjx run`` maps them after the study itself and writes
``decision_map.csv``, ``decision_map.png`` and a section of ``report.md``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

from saps_mjx.rollout import run  # called as run.run_study, so a test that replaces it replaces it here too
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.statistics import decision_map as dm
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

MAP_BUDGETS = (0.1, 0.3, 0.5)  # a choice: a strict, the default and a loose intervention budget
BASELINES = ("policy", "teleop")  # not shared autonomy: no pick among them


@dataclasses.dataclass(frozen=True)
class MapAxis:
    """One parameter the answer may rest on: ``policy.FIELD`` or ``operator.FIELD``, the values
    mapped, where their range comes from and what input would fix the value."""
    name: str
    values: tuple[float, ...]
    source: str
    fixed_by: str = ""

    def __post_init__(self):
        kind, _, field = self.name.partition(".")
        if kind not in ("policy", "operator") or not field:
            raise UserError(f"axis {self.name!r}: must be policy.FIELD or operator.FIELD")
        if len(self.values) < 2 or list(self.values) != sorted(set(self.values)):
            raise UserError(f"axis {self.name}: at least two increasing values, got {list(self.values)}")


def at(study: Study, axis: MapAxis, value: float) -> Study:
    """``study`` with the axis's parameter set to ``value`` (its shared-autonomy methods only)."""
    kind, _, field = axis.name.partition(".")
    methods = tuple(m for m in study.methods if m.name not in BASELINES)
    if kind == "policy":
        return study.replace(methods=methods, policy_params={**study.policy_params, field: value})
    return study.replace(methods=methods, operator_params={**study.operator_params, field: value})


def current_value(study: Study, axis: MapAxis) -> float:
    """The value ``study`` itself uses for the axis's parameter (its override, else the default)."""
    from saps_mjx.operators import operator_params
    from saps_mjx.policies import policy_params

    kind, _, field = axis.name.partition(".")
    params = (policy_params(study.policy, **study.policy_params) if kind == "policy"
              else operator_params(study.operator, **study.operator_params))
    return float(getattr(params, field))


def run_map(study: Study, axis: MapAxis, settings: RunSettings = RunSettings(), episodes: int | None = None,
            budgets: Sequence[float] = MAP_BUDGETS, on_progress: Callable[[int, int], None] | None = None) -> dict:
    """The map of ``study`` over ``axis``: every point's means, the pick per budget, and one sentence per
    budget (:func:`saps_mjx.statistics.decision_map.map_sentence`)."""
    episodes = episodes or study.episodes
    points = []
    for value in axis.values:
        rows, _ = run.run_study(at(study, axis, value).replace(episodes=episodes), settings, on_progress=on_progress)
        success, intervention = dm.point_summary(rows)
        points.append({"value": value, "success": success, "intervention": intervention})
    methods = [m.display for m in study.methods if m.name not in BASELINES]
    chosen = dm.picks(points, budgets, methods)
    here = current_value(study, axis)
    sentences = {b: dm.map_sentence(axis.name, axis.values, [c["picks"][b] for c in chosen], here) for b in budgets}
    return {"axis": dataclasses.asdict(axis), "episodes": episodes, "budgets": list(budgets), "methods": methods,
            "points": points, "picks": chosen, "here": here, "sentences": sentences}
