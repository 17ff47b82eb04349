"""The Pareto front of arms and the pre-screening recommendation for an intervention budget."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from saps_mjx.statistics.comparisons import compare_with_baseline, rank_key
from saps_mjx.statistics.intervals import check_confidence
from saps_mjx.statistics.power import episodes_to_separate
from saps_mjx.statistics.rows import ARM, NAN, group_rows, is_finite, is_number, param_columns, with_arms
from saps_mjx.statistics.summaries import summarize_arms
from saps_mjx.core.errors import UserError

# A choice: the paper's largest shared-autonomy mean intervention (Cosine's 30% on LIBERO-PRO).
DEFAULT_BUDGET = 0.3


def pareto_front(points: list[dict], maximise: Sequence[str] = ("success_rate",),
                 minimise: Sequence[str] = ("intervention_rate",)) -> list[dict]:
    """The non-dominated points, sorted by the first minimised objective (then the first maximised).

    A point is dominated when another is at least as good on every objective and strictly better
    on one. Points with a non-finite objective are left out; equal points all stay.
    """
    objectives = [*maximise, *minimise]
    if not objectives:
        raise UserError("pareto_front: need at least one objective")
    pts = [p for p in points if all(is_finite(p.get(o)) for o in objectives)]
    # Flip minimised objectives so "larger is better" everywhere.
    vals = np.array([[float(p[o]) for o in maximise] + [-float(p[o]) for o in minimise] for p in pts])
    front = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(vals >= vals[i], axis=1) & np.any(vals > vals[i], axis=1))
        if not dominated:
            front.append(p)
    sort_keys = [*minimise[:1], *maximise[:1]]
    return sorted(front, key=lambda p: tuple(float(p[o]) for o in sort_keys))


def param_ranges(rows: list[dict], arms: list[str]) -> dict[str, dict[str, dict]]:
    """Per method_name of the given arms: per parameter, min, max and the distinct values."""
    chosen = [r for r in rows if r[ARM] in set(arms)]
    params = param_columns(rows)
    out: dict[str, dict[str, dict]] = {}
    for name, group in group_rows(chosen, lambda r: r["method_name"]).items():
        ranges = {}
        for p in params:
            present = [r[p] for r in group if r.get(p) is not None]
            nums = sorted({float(v) for v in present if is_finite(v)})
            if nums:
                ranges[p] = {"min": nums[0], "max": nums[-1], "values": nums}
            elif present and not all(is_number(v) for v in present):
                labels = sorted({str(v) for v in present})
                ranges[p] = {"min": labels[0], "max": labels[-1], "values": labels}
        out[name] = ranges
    return out


def _select(rows: list[dict], budget: float, confidence: float) -> dict:
    """Within-budget arms, the best of them and the arms indistinguishable from it."""
    summaries = summarize_arms(rows, confidence=confidence)
    within = [s for s in summaries if is_finite(s["intervention_rate"]) and s["intervention_rate"] <= budget]
    best = min(within, key=rank_key) if within else None
    indistinct: list[dict] = []
    if best is not None:
        eligible = {s[ARM] for s in within}
        tests = compare_with_baseline([r for r in rows if r[ARM] in eligible], baseline=best[ARM])
        indistinct = [{ARM: best[ARM], "success_p_holm": NAN, "success_diff": 0.0, "is_best": True}]
        indistinct += [
            {ARM: t[ARM], "success_p_holm": t["success_p_holm"], "success_diff": t["success_diff"], "is_best": False}
            for t in tests if not t["success_p_holm"] < 1 - confidence  # NaN (no test) counts as not shown worse
        ]
    return {"summaries": summaries, "within": within, "best": best, "indistinct": indistinct}


def _arm_brief(s: dict) -> dict:
    """The numbers the recommendation quotes for one arm."""
    keys = ("arm", "method_name", "episodes", "success_rate", "success_ci_low", "success_ci_high",
            "intervention_rate", "intervention_rate_ci_low", "intervention_rate_ci_high", "completion_time_s")
    return {k: s[k] for k in keys}


def _gap(best: dict, other: dict | None, indistinct: set[str], alpha: float) -> dict | None:
    """How ``other`` compares with the best: distinguishable at this n, and the episodes per arm that
    would separate them at the observed rates."""
    if other is None:
        return None
    return {ARM: other[ARM], "success_rate": other["success_rate"], "distinguishable": other[ARM] not in indistinct,
            "episodes_needed": episodes_to_separate(best["success_rate"], other["success_rate"], alpha)}


def separation(overall: dict, confidence: float) -> dict:
    """The best's gap to the runner-up within budget and to the policy alone (see :func:`_gap`)."""
    best = overall["best"]
    if best is None:
        return {"comparisons": 0, "alpha": 1 - confidence, "runner_up": None, "policy": None}
    indistinct = {d[ARM] for d in overall["indistinct"]}
    others = sorted((s for s in overall["within"] if s[ARM] != best[ARM]), key=rank_key)
    policy = next((s for s in overall["summaries"] if s["method_name"] == "policy" and s[ARM] != best[ARM]), None)
    # The recommendation's tests are Holm-adjusted over the other within-budget arms: Bonferroni's
    # level is what the first of them must pass, so the episodes needed are not understated.
    comparisons = max(len(overall["within"]) - 1, 1)
    alpha = (1 - confidence) / comparisons
    return {"comparisons": comparisons, "alpha": alpha, "runner_up": _gap(best, others[0] if others else None, indistinct, alpha),
            "policy": _gap(best, policy, indistinct, alpha)}


def check_budget(budget: float) -> None:
    if not (is_number(budget) and 0.0 <= float(budget) <= 1.0):
        raise UserError(f"budget: intervention budget must be a number in [0, 1], got {budget!r}")


def recommend(rows: list[dict], budget: float, confidence: float = 0.95) -> dict:
    """Pre-screening advice for an intervention budget (max mean intervention rate, in [0, 1]).

    Returns a dict with: budget, confidence, n_arms, within_budget and over_budget (arm labels),
    best (its success with Wilson interval, intervention with bootstrap interval; None when no
    arm fits the budget), indistinguishable (the best and every within-budget arm whose paired
    McNemar test against it has Holm-adjusted p >= 1 - confidence), ranges (per method_name, the
    min / max / values of every parameter column over the indistinguishable arms),
    by_operator_type (per type: that type's best within-budget arm, and whether the overall best
    is within budget and indistinguishable from it there) and robust (the overall best is
    indistinguishable from the best for every type; None when undefined), separation (the best's gap
    to the runner-up within budget and to the policy alone: distinguishable at this n, and the
    episodes per arm that would separate them at the observed rates, :mod:`~saps_mjx.statistics.power`).
    """
    check_budget(budget)
    check_confidence(confidence)
    rows = with_arms(rows)
    overall = _select(rows, budget, confidence)
    within = {s[ARM] for s in overall["within"]}
    best = overall["best"]
    by_type = []
    for op_type, group in group_rows(rows, lambda r: str(r.get("operator_type", ""))).items():
        sel = _select(group, budget, confidence)
        in_set = best is not None and any(d[ARM] == best[ARM] for d in sel["indistinct"])
        by_type.append({
            "operator_type": op_type,
            "best": _arm_brief(sel["best"]) if sel["best"] else None,
            "overall_best": next((_arm_brief(s) for s in sel["summaries"] if best and s[ARM] == best[ARM]), None),
            "overall_best_within_budget": best is not None and best[ARM] in {s[ARM] for s in sel["within"]},
            "overall_best_indistinguishable": in_set,
            "n_indistinguishable": len(sel["indistinct"]),
        })
    summaries = {s[ARM]: s for s in overall["summaries"]}
    indistinct = [{**_arm_brief(summaries[d[ARM]]), **d} for d in overall["indistinct"]]
    return {
        "budget": float(budget),
        "confidence": confidence,
        "n_arms": len(summaries),
        "within_budget": [a for a in summaries if a in within],
        "over_budget": [a for a in summaries if a not in within],
        "best": _arm_brief(best) if best else None,
        "indistinguishable": indistinct,
        "ranges": param_ranges(rows, [d[ARM] for d in indistinct]),
        "by_operator_type": by_type,
        "robust": all(t["overall_best_indistinguishable"] for t in by_type) if best and by_type else None,
        "separation": separation(overall, confidence),
    }
