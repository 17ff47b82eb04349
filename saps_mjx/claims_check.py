"""Check a study's predictions against a published human study's claims (``saps-mjx validate``).

The protocol a real user would follow (docs/trust.md):

1. **calibrate** on what needs no shared-autonomy study (:mod:`saps_mjx.calibration`; the config in
   ``experiments/calibrations/STUDY.toml`` may name only policy-only and teleoperation targets);
2. **predict**: run the study with the calibration, on a seed the calibration never saw;
3. **check** each of the paper's qualitative claims (:class:`~saps_mjx.paper_data.Claim`, listed in
   ``experiments/claims.py``) on the predicted episodes, with a test and a verdict:
   ``holds`` (the test is significant in the claimed direction), ``contradicted`` (significant the
   other way), or ``not shown`` (neither). A claim that fails is a result, reported as such.

Tests (paired: every method of an episode meets the same initial state and operator): success
differences by the exact McNemar test, times and intervention by the Wilcoxon signed-rank test, each
one-sided at 0.05; intervals are 95% percentile bootstraps of the paired per-episode differences;
"similar" claims hold when that interval lies within the margin; a trend with distance is a Pearson
correlation over the variants' success rates (the paper's test).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from saps_mjx.paper_data import Claim  # noqa: F401 (checked here; the claims are data of the paper)
from saps_mjx.results import METRIC_COLUMNS, RATE_METRICS

ALPHA = 0.05  # one-sided significance level of every claim's test (a choice, the usual one)
def _paired(rows: list[dict], a: str, b: str, column: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode values of methods ``a`` and ``b`` over their common (variant, episode) keys."""
    by = lambda m: {(r["variant"], r["episode"]): float(r[column]) for r in rows if r["method"] == m}
    ra, rb = by(a), by(b)
    keys = sorted(k for k in ra if k in rb)
    return np.array([ra[k] for k in keys]), np.array([rb[k] for k in keys])


def _mean_ci(x: np.ndarray, rate: bool) -> tuple[float, float, float]:
    from saps_mjx.statistics.intervals import bootstrap_ci, wilson_interval

    if x.size == 0:
        return math.nan, math.nan, math.nan
    lo, hi = wilson_interval(int(x.sum()), x.size) if rate else bootstrap_ci(x)
    return float(x.mean()), lo, hi


def _one_sided(xa: np.ndarray, xb: np.ndarray, metric: str) -> tuple[float, float, str]:
    """(p that a > b, p that a < b, test name), paired."""
    from saps_mjx.statistics.significance import mcnemar_exact, wilcoxon_p

    if metric == "success_rate":
        sa, sb = xa > 0.5, xb > 0.5
        _, p_greater = mcnemar_exact(int(np.sum(sa & ~sb)), int(np.sum(~sa & sb)))
        _, p_less = mcnemar_exact(int(np.sum(~sa & sb)), int(np.sum(sa & ~sb)))
        return p_greater, p_less, "exact McNemar, one-sided, paired episodes"
    d = xa - xb
    p_greater, _ = wilcoxon_p(d, "greater")
    p_less, _ = wilcoxon_p(d, "less")
    return p_greater, p_less, "Wilcoxon signed-rank, one-sided, paired episodes"


def check_claim(claim: Claim, rows: list[dict], distance_of: dict[str, float]) -> dict:
    """The claim's predicted values, interval, test and verdict on ``rows`` (a run's episodes)."""
    from saps_mjx.statistics.intervals import bootstrap_ci

    rows = [r for r in rows if distance_of.get(r["variant"], 0.0) >= claim.min_distance_m]
    column = METRIC_COLUMNS[claim.metric]
    out = {"id": claim.id, "claim": claim.text, "metric": claim.metric, "kind": claim.kind, "a": claim.a,
           "b": claim.b, "paper_a": claim.paper_a, "paper_b": claim.paper_b, "source": claim.source}
    if claim.kind == "falls_with_distance":
        import scipy.stats as sps

        variants = sorted({r["variant"] for r in rows if r["method"] == claim.a})
        d = np.array([distance_of[v] for v in variants])
        y = np.array([np.mean([float(r[column]) for r in rows if r["method"] == claim.a and r["variant"] == v])
                      for v in variants])
        test = f"Pearson r over {len(variants)} variants' {claim.metric}, one-sided"
        out.update(predicted_a_ci=(math.nan, math.nan), predicted_b=math.nan, predicted_b_ci=(math.nan, math.nan),
                   n=len(variants))
        if len(variants) < 3 or np.ptp(y) == 0 or np.ptp(d) == 0:  # no correlation is defined
            out.update(predicted_a=math.nan, difference=math.nan, difference_ci=(math.nan, math.nan), p=math.nan,
                       test=test, verdict="not shown")
            return out
        res = sps.pearsonr(d, y, alternative="less")
        r_value, p_less = float(res.statistic), float(res.pvalue)
        p_greater = float(sps.pearsonr(d, y, alternative="greater").pvalue)
        interval = tuple(sps.pearsonr(d, y).confidence_interval())  # two-sided 95%
        out.update(predicted_a=r_value, difference=r_value, difference_ci=interval, p=p_less, test=test,
                   verdict="holds" if p_less < ALPHA else "contradicted" if p_greater < ALPHA else "not shown")
        return out
    xa, xb = _paired(rows, claim.a, claim.b, column)
    ma, la, ha = _mean_ci(xa, claim.metric == "success_rate")
    mb, lb, hb = _mean_ci(xb, claim.metric == "success_rate")
    diff = xa - xb
    dlo, dhi = bootstrap_ci(diff) if diff.size else (math.nan, math.nan)
    out.update(predicted_a=ma, predicted_a_ci=(la, ha), predicted_b=mb, predicted_b_ci=(lb, hb),
               difference=float(diff.mean()) if diff.size else math.nan, difference_ci=(dlo, dhi), n=int(diff.size))
    if claim.kind == "similar":
        inside = -claim.margin <= dlo and dhi <= claim.margin
        outside = dlo > claim.margin or dhi < -claim.margin
        out.update(p=math.nan, test=f"95% interval of the paired difference within +-{claim.margin:g}",
                   verdict="holds" if inside else "contradicted" if outside else "not shown")
        return out
    p_greater, p_less, test = _one_sided(xa, xb, claim.metric)
    p_for, p_against = (p_greater, p_less) if claim.kind == "greater" else (p_less, p_greater)
    out.update(p=p_for, test=test,
               verdict="holds" if p_for < ALPHA else "contradicted" if p_against < ALPHA else "not shown")
    return out


def check_claims(claims, rows: list[dict], scene) -> list[dict]:
    distance_of = {v.name: v.distance_m for v in scene.variants}
    return [check_claim(c, rows, distance_of) for c in claims]


def calibration_check(record: dict, rows: list[dict]) -> list[dict]:
    """Each calibration target measured again in the prediction run (an unseen seed): whether the fit
    carries over, the way a user re-measures a pilot."""
    from saps_mjx.statistics.intervals import bootstrap_ci, wilson_interval

    out = []
    for t in record["targets"]:
        x = np.array([float(r[METRIC_COLUMNS[t["statistic"]]]) for r in rows
                      if r["method"] == t["method"] and r["variant"] in t["variants"]])
        if x.size == 0:
            continue
        lo, hi = wilson_interval(int(x.sum()), x.size) if t["statistic"] == "success_rate" else bootstrap_ci(x)
        se = math.sqrt(t["target_se"] ** 2 + (x.std(ddof=1) / math.sqrt(x.size) if x.size > 1 else 0.0) ** 2)
        out.append({"target": t["label"], "statistic": t["statistic"], "target_value": t["target"],
                    "predicted": float(x.mean()), "ci": (lo, hi), "n": int(x.size),
                    "z": (float(x.mean()) - t["target"]) / se if se > 0 else math.nan,
                    "rate": t["statistic"] in RATE_METRICS})
    return out


def flat(result: dict) -> dict:
    """A claim result as one CSV row (intervals split into low/high)."""
    row = {}
    for k, v in result.items():
        if isinstance(v, (tuple, list)):
            row[f"{k}_low"], row[f"{k}_high"] = v
        else:
            row[k] = v
    return row




# ---- the input gate and the accuracy against a human study's cells --------------------------------
def predicted_cell(cell, rows: list[dict]):
    """The simulation's value of a study cell (an :class:`~saps_mjx.statistics.accuracy.Cell`), or None
    when the run has none of its episodes."""
    from saps_mjx.statistics.accuracy import Cell

    x = np.array([float(r[METRIC_COLUMNS[cell.metric]]) for r in rows
                  if r["method"] == cell.method and r["variant"] in cell.variants])
    if x.size == 0:
        return None
    return Cell(cell.task, cell.method, cell.metric, float(x.mean()), int(x.size), cell.value, cell.n,
                float(x.std(ddof=1)) if x.size > 1 else 0.0, math.nan if cell.sd is None else cell.sd)


def input_gate(study_cells, rows: list[dict]) -> dict:
    """Every calibration input (policy alone, teleoperation) re-measured in ``rows``: it passes when the
    95% interval of (simulated - study), both sides' n counted, holds 0. ``passed``: every one did."""
    checked = []
    for cell in study_cells:
        if not cell.role.startswith("input-"):
            continue
        c = predicted_cell(cell, rows)
        if c is not None:
            checked.append({"task": c.task, "method": c.method, "metric": c.metric, "simulated": c.predicted,
                            "n": c.n_predicted, "study": c.study, "n_study": c.n_study,
                            "difference_ci": c.interval(), "passed": c.covered})
    return {"passed": bool(checked) and all(c["passed"] for c in checked), "inputs": checked,
            "failed": [f"{c['method']} {c['metric']} on {c['task']}" for c in checked if not c["passed"]]}


def intervention_on_successes(rows: list[dict]) -> dict[str, float]:
    """Each method's mean intervention over its successful episodes (the paper's SA episodes were
    mostly short successes; a failure runs to the time limit)."""
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        x = [float(r["intervention_rate"]) for r in rows if r["method"] == method and r["success"]]
        out[method] = float(np.mean(x)) if x else math.nan
    return out


def accuracy(study_cells, rows: list[dict], budget: float) -> dict:
    """Coverage, mean absolute error, rank agreement per task and decision agreement under ``budget``
    of the outcome cells (the shared-autonomy methods), from the prediction run's ``rows``."""
    from saps_mjx.statistics.accuracy import (coverage, decision_agreement, mean_absolute_error,
                                              rank_agreement)

    cells = [c for c in (predicted_cell(s, rows) for s in study_cells if s.role == "outcome") if c is not None]
    every = [c for c in (predicted_cell(s, rows) for s in study_cells) if c is not None]
    by_metric = {m: [c for c in cells if c.metric == m] for m in ("success_rate", "intervention_rate")}
    tasks = list(dict.fromkeys(c.task for c in every))
    taus, decisions = {}, {}
    for task in tasks:
        success = [c for c in every if c.task == task and c.metric == "success_rate"]
        taus[task] = rank_agreement({c.method: c.predicted for c in success}, {c.method: c.study for c in success})
        sa = {c.method for c in cells if c.task == task}
        inter = {c.method: c for c in cells if c.task == task and c.metric == "intervention_rate"}
        if inter:
            ok = [c for c in success if c.method in sa and c.method in inter]
            decisions[task] = decision_agreement({c.method: c.predicted for c in ok},
                                                 {m: inter[m].predicted for m in inter},
                                                 {c.method: c.study for c in ok}, {m: inter[m].study for m in inter},
                                                 ok[0].n_study if ok else 0, budget)
    pooled = pooled_decision(cells, budget)
    finite_taus = [t for t in taus.values() if not math.isnan(t)]
    return {
        "cells": [dataclasses.asdict(c) | {"difference_ci": c.interval(), "covered": c.covered} for c in cells],
        "coverage": {m: coverage(cs) for m, cs in by_metric.items()} | {"all": coverage(cells)},
        "covered": {m: sum(c.covered for c in cs) for m, cs in by_metric.items()},
        "n_cells": {m: len(cs) for m, cs in by_metric.items()},
        "mae": {m: mean_absolute_error(cs) for m, cs in by_metric.items()},
        "kendall_tau": taus, "mean_kendall_tau": float(np.mean(finite_taus)) if finite_taus else math.nan,
        "decision": {"pooled": pooled, "per_task": decisions,
                     "tasks_agreeing": sum(d["agrees"] for d in decisions.values()),
                     "by_budget": [pooled_decision(cells, b) for b in DECISION_BUDGETS]},
        "intervention_on_successes": intervention_on_successes(rows),
        "budget": budget,
    }


# Budgets the pooled decision is also checked at (a choice: from a strict 10% to no budget at all), so
# that an agreement that holds only at the one budget asked for shows as such.
DECISION_BUDGETS = (0.1, 0.2, 0.3, 0.5, 1.0)


def pooled_decision(cells, budget: float) -> dict | None:
    """The decision over the benchmark: each method's success and intervention averaged over tasks."""
    from saps_mjx.statistics.accuracy import decision_agreement

    mean = lambda metric, side: {m: float(np.mean([getattr(c, side) for c in cells if c.method == m and
                                                    c.metric == metric]))
                                 for m in dict.fromkeys(c.method for c in cells if c.metric == metric)}
    if not any(c.metric == "intervention_rate" for c in cells):
        return None
    n = sum(c.n_study for c in cells if c.metric == "success_rate") // max(1, len(mean("success_rate", "study")))
    return decision_agreement(mean("success_rate", "predicted"), mean("intervention_rate", "predicted"),
                              mean("success_rate", "study"), mean("intervention_rate", "study"), n, budget)
