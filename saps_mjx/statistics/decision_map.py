"""Decisions that say what they rest on: the pick under each intervention budget over the plausible
range of a parameter no input fixes, and where it changes.

A map is a list of points, one per value of the unknown parameter, each with every method's mean
success and intervention there (the same episodes' common random numbers at every point). At each
point and budget the pick is the method with the highest success among those within the budget
(:func:`saps_mjx.statistics.accuracy.best_within_budget`); :func:`map_sentence` says in one line
what the episodes say: one method everywhere, or which method holds up to which value.
"""

from __future__ import annotations

import math
from typing import Sequence

from saps_mjx.statistics.accuracy import best_within_budget

NONE = "none"  # no method within the budget


def point_summary(rows: list[dict]) -> tuple[dict[str, float], dict[str, float]]:
    """Each shared-autonomy method's mean success and intervention over ``rows`` (one map point)."""
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    mean = lambda rs, k: sum(float(r[k]) for r in rs) / len(rs)
    return ({m: mean(rs, "success") for m, rs in by.items()},
            {m: mean(rs, "intervention_rate") for m, rs in by.items()})


def picks(points: Sequence[dict], budgets: Sequence[float], methods: Sequence[str]) -> list[dict]:
    """Per point (``{"value", "success", "intervention"}``) and budget, the pick among ``methods``."""
    out = []
    for p in points:
        success = {m: p["success"][m] for m in methods if m in p["success"]}
        intervention = {m: p["intervention"][m] for m in methods if m in p["intervention"]}
        out.append({"value": p["value"], "picks": {b: best_within_budget(success, intervention, b) or NONE
                                                   for b in budgets}})
    return out


def segments(values: Sequence[float], chosen: Sequence[str]) -> list[tuple[str, float, float]]:
    """Runs of equal picks along the axis: (pick, first value, last value)."""
    out = []
    for v, c in zip(values, chosen):
        if out and out[-1][0] == c:
            out[-1] = (c, out[-1][1], v)
        else:
            out.append((c, v, v))
    return out


def fmt(x: float) -> str:
    return f"{x:.3g}"


def map_sentence(axis: str, values: Sequence[float], chosen: Sequence[str], here: float | None = None) -> str:
    """What the pick rests on, in one line: ``Takeover whatever AXIS`` or ``Takeover while AXIS <= a,
    Cosine from b`` (the change lies between the grid values a and b); ``here``: the value this run
    used, and the pick there."""
    runs = segments(values, chosen)
    if len(runs) == 1:
        text = f"{runs[0][0]} over the whole range of {axis} ({fmt(values[0])} to {fmt(values[-1])})"
    else:
        parts = [f"{runs[0][0]} while {axis} <= {fmt(runs[0][2])}"]
        parts += [f"{pick} from {fmt(first)}" + (f" to {fmt(last)}" if last != first and i < len(runs) - 1 else "")
                  for i, (pick, first, last) in enumerate(runs[1:], start=1)]
        text = ", ".join(parts)
    if here is not None and not math.isnan(here):
        nearest = min(range(len(values)), key=lambda i: abs(values[i] - here))
        text += f"; this run's {axis} = {fmt(here)} (pick there: {chosen[nearest]})"
    return text
