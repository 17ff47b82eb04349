"""Check a study's predictions against a published human study's claims (``saps-mjx validate``).

The protocol a real user would follow (docs/trust.md):

1. **calibrate** on what needs no shared-autonomy study (:mod:`saps_mjx.analyses.calibration`; the config in
   ``experiments/calibrations/STUDY.toml`` may name only policy-only and teleoperation targets);
2. **predict**: run the study with the calibration, on a seed the calibration never saw;
3. **check** each of the paper's qualitative claims (:class:`~saps_mjx.core.paper_data.Claim`, listed in
   ``experiments/claims.py``) on the predicted episodes, with a test and a verdict:
   ``holds`` (the test is significant in the claimed direction), ``contradicted`` (significant the
   other way), or ``not shown`` (neither). A claim that fails is a result, reported as such.

Tests (paired: every method of an episode meets the same initial state and operator): success
differences by the exact McNemar test, times and intervention by the Wilcoxon signed-rank test, each
one-sided at 0.05; intervals are 95% percentile bootstraps of the paired per-episode differences;
"similar" claims hold when that interval lies within the margin; a trend with distance is a Pearson
correlation over the variants' success rates (the paper's test).

Then the human study's cells (:func:`input_gate`, :func:`accuracy`; :func:`rescore` for a shipped
folder without new simulation): the inputs gated with Holm's correction and a practical margin; the
outcomes scored against null models that need no shared-autonomy run (skill), by equivalence within
the paper data's margins, by whether they fall inside the study's interval, by Kendall's tau over
the shared-autonomy methods, and by the budget decision with its probability under resampling.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from saps_mjx.core.paper_data import Claim  # noqa: F401 (checked here; the claims are data of the paper)
from saps_mjx.io.results import METRIC_COLUMNS, RATE_METRICS
from saps_mjx.core.errors import UserError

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
# The null models, computed from inputs alone (no shared-autonomy run): what a prediction must beat.
NULLS = {
    "teleop_task": "success: each shared-autonomy method succeeds as often as teleoperation on that task "
                   "(the study's teleoperation cell, at its own n)",
    "teleop_pooled": "success: a constant, teleoperation's rate pooled over tasks (pseudo-n: teleoperation's mean "
                     "n per task, what one task's rate rests on, not the pooled n, which no single cell has)",
    "as_policy": "intervention: as the policy alone, 0 (no person acts); exact, so scored with the widest spread a "
                 "share can have (sd 0.5 per episode)",
    "as_teleop": "intervention: as teleoperation, 100% of steps; exact, scored with the widest spread",
}
NULLS_OF = {"success_rate": ("teleop_task", "teleop_pooled"), "intervention_rate": ("as_policy", "as_teleop")}
# No other constant share follows from the inputs: between the policy alone's 0 and teleoperation's 100%
# any value (a midpoint, "in the order of the methods' authority") is a choice, so none is scored.
NO_NULL = {"intervention_rate": "no other input-only intervention share is defensible (any value between the "
                                "policy alone's 0% and teleoperation's 100% is a choice); none is scored"}
# The paper's LIBERO distance study reports no teleoperation; its operator did LIBERO-PRO too (Appendix A3: one
# operator without robot experience for LIBERO, LIBERO-PRO and the real robot), so that pilot stands in.
SAME_OPERATOR = {"fig:perturb-success": ("libero_pro", "success", "teleop")}
Z95 = 1.959964  # the normal quantile of a two-sided 95% interval (a cell's intervention near the budget)


def margins() -> dict[str, float]:
    """Each metric's equivalence margin (also the gate's practical margin), a fraction, from the paper data."""
    from saps_mjx.core.paper_data import equivalence_margins

    return {m: e["value"] for m, e in equivalence_margins().items()}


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


def input_row(c) -> dict:
    """An input cell (simulated against the study) as the gate takes it."""
    return {"task": c.task, "method": c.method, "metric": c.metric, "simulated": c.predicted, "n": c.n_predicted,
            "study": c.study, "n_study": c.n_study, "simulated_sd": c.predicted_sd, "study_sd": c.study_sd}


def input_gate(study_cells, rows: list[dict]) -> dict:
    """Every calibration input (policy alone, teleoperation) re-measured in ``rows``, gated by :func:`gate_verdict`."""
    cells = (predicted_cell(s, rows) for s in study_cells if s.role.startswith("input-"))
    return gate_verdict([input_row(c) for c in cells if c is not None])


GATE_RULE = ("an input fails when its two-sided test (the score test of two rates, Welch's t for means) is "
             "significant at 5% family-wise after Holm's correction over every input AND its difference is "
             "larger than the margin")


def gate_verdict(inputs: list[dict], margin_of: dict[str, float] | None = None) -> dict:
    """The gate over ``inputs`` (:func:`input_row` dicts): :data:`GATE_RULE`. ``passed``: no input fails;
    ``failures``: each failing input with its difference and how far past the margin; the old
    uncorrected verdict (each 95% interval of the difference holds 0) is kept as ``passed_uncorrected``;
    ``false_failure_rate``: how often each rule fails a perfect simulator at these rates and n."""
    from saps_mjx.statistics import skill as sk
    from saps_mjx.statistics.accuracy import Cell
    from saps_mjx.statistics.significance import holm

    margin_of = margin_of or margins()
    checked = []
    for c in inputs:
        old = Cell(c["task"], c["method"], c["metric"], c["simulated"], c["n"], c["study"], c["n_study"],
                   c.get("simulated_sd", math.nan), c.get("study_sd", math.nan))
        p = (float(sk.two_rates_p(c["simulated"], c["n"], c["study"], c["n_study"])) if c["metric"] == "success_rate"
             else sk.two_means_p(c["simulated"], c.get("simulated_sd", math.nan), c["n"], c["study"],
                                 c.get("study_sd", math.nan), c["n_study"]))
        checked.append({**c, "difference": c["simulated"] - c["study"], "p": p, "margin": margin_of[c["metric"]],
                        "difference_ci": old.interval(), "passed_uncorrected": old.covered})
    if checked:
        fails = sk.gate_failures([c["difference"] for c in checked], [c["p"] for c in checked],
                                 [c["margin"] for c in checked])
        for c, p_holm, failed in zip(checked, holm([c["p"] for c in checked]), fails):
            c.update(p_holm=p_holm, beyond_margin=abs(c["difference"]) - c["margin"], passed=not bool(failed))
    label = lambda c: f"{c['method']} {c['metric']} on {c['task']}"
    rates = [c for c in checked if c["metric"] == "success_rate"]
    measure = lambda corrected: sk.gate_false_failure_rate(
        [c["simulated"] for c in rates], [c["n"] for c in rates], [c["n_study"] for c in rates],
        [c["margin"] for c in rates], corrected=corrected)
    return {"passed": bool(checked) and all(c["passed"] for c in checked), "inputs": checked,
            "failed": [label(c) for c in checked if not c["passed"]],
            "failures": [{"input": label(c), "difference": c["difference"], "beyond_margin": c["beyond_margin"],
                          "p_holm": c["p_holm"]} for c in checked if not c["passed"]],
            "passed_uncorrected": bool(checked) and all(c["passed_uncorrected"] for c in checked),
            "failed_uncorrected": [label(c) for c in checked if not c["passed_uncorrected"]],
            "rule": GATE_RULE, "alpha": sk.FAMILY_ALPHA,
            "false_failure_rate": {"corrected": measure(True), "uncorrected": measure(False),
                                   "draws": sk.GATE_DRAWS} if rates else None}


def intervention_on_successes(rows: list[dict]) -> dict[str, float]:
    """Each method's mean intervention over its successful episodes (the paper's SA episodes were
    mostly short successes; a failure runs to the time limit)."""
    out = {}
    for method in dict.fromkeys(r["method"] for r in rows):
        x = [float(r["intervention_rate"]) for r in rows if r["method"] == method and r["success"]]
        out[method] = float(np.mean(x)) if x else math.nan
    return out


# ---- null models and proper scores ------------------------------------------------------------------
def teleop_inputs(study_cells) -> dict:
    """Teleoperation's success per task (rate, n) from the study's input cells, and pooled over tasks
    (rate, pseudo-n); a paper study without teleoperation takes that of its operator's other study
    (:data:`SAME_OPERATOR`), named in ``carried_from``."""
    per_task = {c.task: (c.value, c.n) for c in study_cells
                if c.role == "input-teleop-pilot" and c.metric == "success_rate" and c.method == "teleop"}
    carried = None
    if not per_task:
        carried = next((key for label, key in SAME_OPERATOR.items() if any(label in c.source for c in study_cells)),
                       None)
        if carried is None:
            return {"per_task": {}, "pooled": None, "carried_from": None}
        from saps_mjx.core.paper_data import paper_values

        pilot = [(v.value / 100, v.n) for v in paper_values(role="input-teleop-pilot")
                 if (v.study, v.block, v.method) == carried and v.row not in (None, "mean")]
        pooled = (float(np.mean([p for p, _ in pilot])), float(np.mean([n for _, n in pilot])))
        return {"per_task": {}, "pooled": pooled, "carried_from": ".".join(carried)}
    pooled = (float(np.mean([p for p, _ in per_task.values()])), float(np.mean([n for _, n in per_task.values()])))
    return {"per_task": per_task, "pooled": pooled, "carried_from": None}


def null_predictions(cell, teleop: dict) -> dict[str, tuple[float, float]]:
    """Each null's (value, n behind it) for ``cell``; n inf: a value exact by definition."""
    if cell.metric == "success_rate":
        out = {}
        if cell.task in teleop["per_task"]:
            out["teleop_task"] = teleop["per_task"][cell.task]
        if teleop["pooled"] is not None:
            out["teleop_pooled"] = teleop["pooled"]
        return out
    return {"as_policy": (0.0, math.inf), "as_teleop": (1.0, math.inf)}


def cell_loss(metric: str, study: float, n_study: int, predicted: float, n_predicted: float, sd: float,
              decimals: int) -> float:
    """The negative log predictive probability of the study's reported value, printed at ``decimals``
    (:mod:`saps_mjx.statistics.skill`)."""
    from saps_mjx.statistics import skill as sk

    if metric == "success_rate":
        return -sk.rate_log_probability(study, n_study, predicted, n_predicted, decimals)
    return -sk.mean_log_probability(study, n_study, predicted, sd, n_predicted, decimals)


def scored_cell(c, nulls: dict[str, tuple[float, float]], margin: float, n_study: int, decimals: int) -> dict:
    """The n-dependent scores of one cell with the study's n read as ``n_study`` (its value printed at ``decimals``)."""
    from saps_mjx.statistics import skill as sk

    rate = c.metric == "success_rate"
    spread = lambda sd: sd if sd > 0 else sk.WIDEST_SD  # a null, or a cell with no spread: the widest
    if rate:
        ci, equivalent = sk.rate_equivalence(c.predicted, c.n_predicted, c.study, n_study, margin)
        inside = sk.inside_rate_interval(c.predicted, c.study, n_study)
    else:
        ci, equivalent = sk.mean_equivalence(c.predicted, c.predicted_sd, c.n_predicted, c.study, c.study_sd, n_study,
                                             margin)
        inside = sk.inside_mean_interval(c.predicted, c.study, c.study_sd, n_study)
    return {"not_rejected": bool(dataclasses.replace(c, n_study=n_study).covered), "equivalence_ci": ci,
            "equivalent": equivalent, "inside_study_interval": inside,
            "loss": cell_loss(c.metric, c.study, n_study, c.predicted, c.n_predicted, c.predicted_sd, decimals),
            "null_losses": {k: cell_loss(c.metric, c.study, n_study, v, n, spread(math.nan), decimals)
                            for k, (v, n) in nulls.items()}}


def metric_summary(cells, scores: list[dict], nulls: list[dict], metric: str) -> dict | None:
    """Skill (MAE and log score) against each null defined on every cell of ``metric``, and the
    agreement counts."""
    from saps_mjx.statistics import skill as sk

    idx = [i for i, c in enumerate(cells) if c.metric == metric]
    if not idx:
        return None
    names = [k for k in NULLS_OF[metric] if all(k in nulls[i] for i in idx)]
    mae = float(np.mean([abs(cells[i].predicted - cells[i].study) for i in idx]))
    null_mae = {k: float(np.mean([abs(nulls[i][k][0] - cells[i].study) for i in idx])) for k in names}
    loss = float(np.mean([scores[i]["loss"] for i in idx]))
    null_loss = {k: float(np.mean([scores[i]["null_losses"][k] for i in idx])) for k in names}
    (skill_mae, best_mae), (skill_log, best_log) = sk.skill(mae, null_mae), sk.skill(loss, null_loss)
    count = lambda key: sum(bool(scores[i][key]) for i in idx)
    return {"n": len(idx),
            "mae": {"model": mae, "nulls": null_mae, "best_null": best_mae, "skill": skill_mae},
            "log_score": {"model": loss, "nulls": null_loss, "best_null": best_log, "skill": skill_log},
            "equivalent": count("equivalent"), "inside_study_interval": count("inside_study_interval"),
            "not_rejected": count("not_rejected")}


def with_perfect_simulator(summary: dict, cells, n_multiple: int, decimals: dict[str, int]) -> dict:
    """``summary`` with, under its success skill, what a simulator that knew every cell's true rate would
    score at the run's episodes per cell against the same best nulls
    (:func:`saps_mjx.statistics.skill.perfect_simulator`): the reach of the ruler on these cells."""
    from saps_mjx.statistics.skill import perfect_simulator

    s = summary.get("success_rate")
    rates = [c for c in cells if c.metric == "success_rate"]
    if not s or not rates or len({c.n_study for c in rates}) != 1:
        return summary
    best = lambda score: s[score]["nulls"].get(s[score]["best_null"], math.nan)
    s["perfect_simulator"] = perfect_simulator([c.study for c in rates], rates[0].n_study * n_multiple,
                                               [int(c.n_predicted) for c in rates], best("mae"), best("log_score"),
                                               s["mae"]["model"], decimals.get("success_rate"))
    return summary


def implied_multiple(cells) -> int:
    """How many times the stated n the study's reported success rates imply (1: they are whole counts of it)."""
    from saps_mjx.statistics.skill import implied_multiple as multiple

    rates = [c for c in cells if c.metric == "success_rate"]
    return multiple([c.study for c in rates], [c.n_study for c in rates]) if rates else 1


def printed_decimals(cells) -> dict[str, int]:
    """Each metric's printed precision over the study's cells (a table's, not one value's)."""
    from saps_mjx.statistics.skill import table_decimals

    return {m: table_decimals([c.study for c in cells if c.metric == m]) for m in dict.fromkeys(c.metric for c in cells)}


# ---- decisions under resampling -----------------------------------------------------------------------
def decision_arrays(cells) -> tuple[list[str], list[str], dict[str, np.ndarray]]:
    """Tasks, methods and (task, method) arrays of both sides' success and intervention, over the tasks
    where every method has both."""
    by = {(c.task, c.method, c.metric): c for c in cells}
    methods = list(dict.fromkeys(c.method for c in cells if c.metric == "intervention_rate"))
    tasks = [t for t in dict.fromkeys(c.task for c in cells)
             if all((t, m, x) in by for m in methods for x in ("success_rate", "intervention_rate"))]
    get = lambda metric, field: np.array([[float(getattr(by[(t, m, metric)], field)) for m in methods] for t in tasks])
    arrays = {f"{side}_{what}": get(metric, f"{prefix}{field}")
              for side, prefix in (("sim", "predicted"), ("study", "study"))
              for what, metric, field in (("success", "success_rate", ""), ("intervention", "intervention_rate", ""),
                                          ("sd", "intervention_rate", "_sd"))}
    arrays |= {"sim_n": get("success_rate", "n_predicted"), "sim_n_intervention": get("intervention_rate", "n_predicted"),
               "study_n": get("success_rate", "n_study"), "study_n_intervention": get("intervention_rate", "n_study")}
    return tasks, methods, arrays


def _within_noise(success, intervention, sd, n, budget: float, methods: list[str], pooled: bool) -> list[str]:
    """The picks a side can make when its interventions near the budget move by their 95% noise."""
    from saps_mjx.statistics.skill import picks_within_noise

    if pooled:  # the mean over tasks: its standard error from every task's
        se = np.sqrt(np.nansum(np.nan_to_num(sd) ** 2 / n, axis=0)) / sd.shape[0]
        success, intervention = success.mean(axis=0), intervention.mean(axis=0)
    else:
        se = np.nan_to_num(sd) / np.sqrt(n)
    found = picks_within_noise(success, intervention, intervention - Z95 * se, intervention + Z95 * se, budget)
    return sorted(methods[j] if j >= 0 else "none" for j in found)


def decision_summary(cells, budget: float, n_multiple: int = 1, *, budgets=None,
                     draws: int | None = None, seed: int = 0) -> dict | None:
    """The budget decision per task and pooled over tasks: each side's pick, agreement (the same
    method; "none vs none" apart; the study-cannot-tell-apart reading kept as ``agrees``), its
    probability under a parametric bootstrap of both sides' cells (the study's at ``n_multiple`` times
    its stated n), the picks within noise of the budget, and the "always X" nulls the same way."""
    from saps_mjx.statistics import skill as sk
    from saps_mjx.statistics.accuracy import decision_agreement, pick_agreement

    tasks, methods, a = decision_arrays(cells)
    if not tasks or not methods:
        return None
    draws = draws or sk.DECISION_DRAWS
    rng = np.random.default_rng(seed)
    study_n, study_ni = a["study_n"] * n_multiple, a["study_n_intervention"] * n_multiple
    sim_s = sk.resample_rates(a["sim_success"], a["sim_n"], draws, rng)
    sim_i = sk.resample_means(a["sim_intervention"], a["sim_sd"], a["sim_n_intervention"], draws, rng)
    stu_s = sk.resample_rates(a["study_success"], study_n, draws, rng)
    stu_i = sk.resample_means(a["study_intervention"], a["study_sd"], study_ni, draws, rng)
    n_pooled = int(round(float(study_n.mean())))
    named = lambda dist: {**{m: float(dist[j]) for j, m in enumerate(methods)}, "none": float(dist[-1])}

    def at(b: float) -> dict:
        per_task = {}
        p_sim = sk.pick_distribution(sk.picks(sim_s, sim_i, b), len(methods))     # (task, method + none)
        p_stu = sk.pick_distribution(sk.picks(stu_s, stu_i, b), len(methods))
        for t, task in enumerate(tasks):
            row = lambda side: {m: float(a[f"{side}_success"][t, j]) for j, m in enumerate(methods)}
            inter = lambda side: {m: float(a[f"{side}_intervention"][t, j]) for j, m in enumerate(methods)}
            d = decision_agreement(row("sim"), inter("sim"), row("study"), inter("study"), int(study_n[t, 0]), b)
            per_task[task] = d | {
                "p_agree": float(np.dot(p_sim[t, :-1], p_stu[t, :-1])), "p_none_both": float(p_sim[t, -1] * p_stu[t, -1]),
                "p_simulated": named(p_sim[t]), "p_study": named(p_stu[t]),
                "recommended_within_noise": _within_noise(a["sim_success"][t], a["sim_intervention"][t], a["sim_sd"][t],
                                                          a["sim_n_intervention"][t], b, methods, False),
                "study_best_within_noise": _within_noise(a["study_success"][t], a["study_intervention"][t],
                                                         a["study_sd"][t], study_ni[t], b, methods, False)}
        q_sim = sk.pick_distribution(sk.picks(sim_s.mean(axis=1), sim_i.mean(axis=1), b), len(methods))
        q_stu = sk.pick_distribution(sk.picks(stu_s.mean(axis=1), stu_i.mean(axis=1), b), len(methods))
        mean = lambda key: {m: float(a[key][:, j].mean()) for j, m in enumerate(methods)}
        pooled = decision_agreement(mean("sim_success"), mean("sim_intervention"), mean("study_success"),
                                    mean("study_intervention"), n_pooled, b) | {
            "p_agree": float(np.dot(q_sim[:-1], q_stu[:-1])), "p_none_both": float(q_sim[-1] * q_stu[-1]),
            "p_simulated": named(q_sim), "p_study": named(q_stu),
            "recommended_within_noise": _within_noise(a["sim_success"], a["sim_intervention"], a["sim_sd"],
                                                      a["sim_n_intervention"], b, methods, True),
            "study_best_within_noise": _within_noise(a["study_success"], a["study_intervention"], a["study_sd"],
                                                     study_ni, b, methods, True)}
        nulls = {}
        for j, m in enumerate(methods):
            points = [pick_agreement(m, {x: float(a["study_success"][t, i]) for i, x in enumerate(methods)},
                                     {x: float(a["study_intervention"][t, i]) for i, x in enumerate(methods)},
                                     int(study_n[t, 0]), b) for t in range(len(tasks))]
            pooled_point = pick_agreement(m, mean("study_success"), mean("study_intervention"), n_pooled, b)
            nulls[f"always {m}"] = {"tasks_same_pick": sum(p["same_pick"] for p in points),
                                    "tasks_agreeing": sum(p["agrees"] for p in points),
                                    "expected_tasks_agreeing": float(p_stu[:, j].sum()),
                                    "pooled_same_pick": pooled_point["same_pick"], "pooled_agrees": pooled_point["agrees"],
                                    "p_pooled_agree": float(q_stu[j])}
        return {"budget": b, "per_task": per_task, "pooled": pooled, "nulls": nulls, "tasks": len(tasks),
                "tasks_same_pick": sum(d["same_pick"] for d in per_task.values()),
                "tasks_agreeing": sum(d["agrees"] for d in per_task.values()),
                "tasks_none_both": sum(d["none_both"] for d in per_task.values()),
                "expected_tasks_agreeing": float(sum(d["p_agree"] for d in per_task.values()))}

    out = at(budget)
    out["by_budget"] = [at(b) for b in (DECISION_BUDGETS if budgets is None else budgets)]
    return out | {"methods": methods, "draws": draws, "n_multiple": n_multiple}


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


# ---- rank agreement ---------------------------------------------------------------------------------
def kendall_taus(cells) -> dict[str, float]:
    """Kendall's tau-b of the methods in ``cells`` per task (success)."""
    from saps_mjx.statistics.accuracy import rank_agreement

    out = {}
    for task in dict.fromkeys(c.task for c in cells):
        success = [c for c in cells if c.task == task and c.metric == "success_rate" and math.isfinite(c.predicted)]
        out[task] = rank_agreement({c.method: c.predicted for c in success}, {c.method: c.study for c in success})
    return out


def finite_mean(values) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


# ---- the accuracy --------------------------------------------------------------------------------------
def accuracy(study_cells, rows: list[dict], budget: float) -> dict:
    """:func:`score_cells` of the outcome cells (the shared-autonomy methods) predicted by ``rows``,
    with the study's inputs for the nulls, and the intervention on successful episodes."""
    cells = [c for c in (predicted_cell(s, rows) for s in study_cells if s.role == "outcome") if c is not None]
    inputs = [c for c in (predicted_cell(s, rows) for s in study_cells if s.role.startswith("input-")) if c is not None]
    return score_cells(cells, inputs, teleop_inputs(study_cells), budget) | {
        "intervention_on_successes": intervention_on_successes(rows)}


def score_cells(cells, inputs, teleop: dict, budget: float, margin_of: dict[str, float] | None = None) -> dict:
    """Every score of the outcome ``cells`` (:class:`~saps_mjx.statistics.accuracy.Cell`), first the skill
    against the null models (:data:`NULLS`, from the study's ``teleop`` inputs: :func:`teleop_inputs`),
    then equivalence within the margin, "inside the study's interval", the old "not rejected" count,
    Kendall's tau over the shared-autonomy methods (and over every method with ``inputs``, the old one),
    and the decision under ``budget``. Where the study's reported rates cannot be whole counts of its
    stated n, every n-dependent score is given again at the n they imply (``readings``)."""
    from saps_mjx.core.paper_data import equivalence_margins
    from saps_mjx.statistics.accuracy import coverage, mean_absolute_error

    margin_of = margin_of or margins()
    nulls = [null_predictions(c, teleop) for c in cells]
    multiple = implied_multiple(list(cells) + list(inputs))
    decimals = printed_decimals(list(cells) + list(inputs))
    readings = []
    for j in sorted({1, multiple}):
        scores = [scored_cell(c, nl, margin_of[c.metric], c.n_study * j, decimals[c.metric])
                  for c, nl in zip(cells, nulls)]
        stated = cells[0].n_study if cells else 0
        readings.append({"n_multiple": j, "label": (f"n = {stated} as the paper states" if j == 1 else
                                                    f"n = {stated * j}, the least n whose whole counts give every "
                                                    "reported rate"),
                         "scores": scores, "summary": with_perfect_simulator(
                             {m: metric_summary(cells, scores, nulls, m) for m in NULLS_OF}, cells, j, decimals),
                         "decision": decision_summary(cells, budget, j, budgets=())})
    first = readings[0]
    rows = [cell_row(c, nl, s, readings[-1]["scores"][i] if multiple > 1 else None, multiple)
            for i, (c, nl, s) in enumerate(zip(cells, nulls, first["scores"]))]
    by_metric = {m: [c for c in cells if c.metric == m] for m in ("success_rate", "intervention_rate")}
    sa_taus = kendall_taus(cells)
    all_taus = kendall_taus(list(cells) + [c for c in inputs if math.isfinite(c.predicted)])
    decision = decision_summary(cells, budget)
    if decision is not None:  # the pooled decision at each budget, with the nulls' pooled agreement there
        decision["by_budget"] = [d["pooled"] | {"nulls": {k: {"same_pick": v["pooled_same_pick"],
                                                               "p_agree": v["p_pooled_agree"]}
                                                           for k, v in d["nulls"].items()}}
                                 for d in decision["by_budget"]]
    return {
        "skill": {m: s for m, s in first["summary"].items() if s},
        "nulls": {k: NULLS[k] for m in NULLS_OF for k in NULLS_OF[m]} | {"no_other_null": NO_NULL,
                                                                        "teleop_carried_from": teleop["carried_from"]},
        "margins": equivalence_margins(),
        "readings": [{"n_multiple": r["n_multiple"], "label": r["label"], "summary": r["summary"],
                      "decision": None if r["decision"] is None else
                      {k: r["decision"][k] for k in ("tasks", "tasks_same_pick", "tasks_agreeing", "tasks_none_both",
                                                     "expected_tasks_agreeing", "nulls")}
                      | {"pooled_p_agree": r["decision"]["pooled"]["p_agree"]}} for r in readings],
        "cells": rows,
        "not_rejected": {m: int(sum(c.covered for c in cs)) for m, cs in by_metric.items()},
        "covered": {m: int(sum(c.covered for c in cs)) for m, cs in by_metric.items()},  # the old name of not_rejected
        "coverage": {m: coverage(cs) for m, cs in by_metric.items()} | {"all": coverage(cells)},
        "n_cells": {m: len(cs) for m, cs in by_metric.items()},
        "mae": {m: mean_absolute_error(cs) for m, cs in by_metric.items()},
        "kendall_tau_sa": sa_taus, "mean_kendall_tau_sa": finite_mean(sa_taus.values()),
        "kendall_tau_all_methods": all_taus, "mean_kendall_tau_all_methods": finite_mean(all_taus.values()),
        "kendall_tau": all_taus, "mean_kendall_tau": finite_mean(all_taus.values()),  # the old names of *_all_methods
        "decision": decision or {"pooled": None, "per_task": {}, "tasks_agreeing": 0, "by_budget": []},
        "budget": budget,
    }


def cell_row(c, nulls: dict, scores: dict, implied: dict | None, multiple: int) -> dict:
    """One cells.csv row: the cell, its interval, its scores and every null's prediction and scores."""
    from saps_mjx.statistics import skill as sk

    error = abs(c.predicted - c.study)
    null_error = {k: abs(v - c.study) for k, (v, _) in nulls.items()}
    row = dataclasses.asdict(c) | {"difference_ci": c.interval(), "covered": c.covered,
                                   "not_rejected": scores["not_rejected"], "equivalence_ci": scores["equivalence_ci"],
                                   "equivalent": scores["equivalent"],
                                   "inside_study_interval": scores["inside_study_interval"],
                                   "abs_error": error, "loss": scores["loss"]}
    for k in NULLS:
        row |= {f"null_{k}": nulls[k][0] if k in nulls else math.nan,
                f"null_{k}_abs_error": null_error.get(k, math.nan),
                f"null_{k}_loss": scores["null_losses"].get(k, math.nan)}
    row["skill_mae"] = sk.skill(error, null_error)[0]
    row["skill_log_score"] = sk.skill(scores["loss"], scores["null_losses"])[0]
    row["n_study_implied"] = c.n_study * multiple
    for key in ("not_rejected", "equivalent", "inside_study_interval", "loss"):
        row[f"{key}_implied_n"] = (implied or scores)[key]
    return row


# ---- re-scoring a shipped validation folder -----------------------------------------------------------
def read_cells(path) -> list:
    """cells.csv of a validation folder as :class:`~saps_mjx.statistics.accuracy.Cell` objects."""
    import csv

    from saps_mjx.statistics.accuracy import Cell

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    number = lambda r, k: float(r[k]) if r.get(k) not in (None, "") else math.nan
    try:
        return [Cell(r["task"], r["method"], r["metric"], number(r, "predicted"), int(r["n_predicted"]),
                     number(r, "study"), int(r["n_study"]), number(r, "predicted_sd"), number(r, "study_sd"))
                for r in rows]
    except KeyError as e:
        raise UserError(f"{path}: missing column {e.args[0]!r}") from None


# validation.md's input-gate row: "| policy on task_x | 34.0% (n = 25) | 32.0% (n = 25) | ..."
GATE_ROW = r"^\| (\S+) on (.+?) \| [\d.]+% \(n = \d+\) \| ([\d.]+)% \(n = (\d+)\) \|"


def simulated_inputs(path) -> dict[tuple[str, str], tuple[float, int]]:
    """The simulated inputs a validation.md's gate table printed: (method, task) -> (rate, n); the rate
    back to the whole count it was printed from."""
    import re

    text = pathlib.Path(path).read_text(encoding="utf-8") if pathlib.Path(path).exists() else ""
    return {(m, t): (round(float(p) / 100 * int(n)) / int(n), int(n))
            for m, t, p, n in re.findall(GATE_ROW, text, flags=re.M)}


def rescore(folder, study_cells, budget: float | None = None) -> dict:
    """The scores of :func:`score_cells` for a shipped validation folder, from its cells.csv, the
    paper's inputs (``study_cells``: the human study's, e.g. ``experiments.claims.study_cells_of``) and
    the simulated inputs its validation.md printed (for the corrected gate and the old tau over every method), with no new
    simulation; ``old``: the numbers the folder's own report gave (coverage as "not rejected", MAE, the
    tau over every method, tasks agreeing with "none vs none" counted)."""
    import json

    folder = pathlib.Path(folder)
    cells_file = folder / "cells.csv"
    if not cells_file.exists():
        raise UserError(f"{cells_file}: missing (nothing to re-score)")
    cells = read_cells(cells_file)
    prereg = folder / "preregistration.json"
    if budget is None:
        from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

        budget = json.loads(prereg.read_text(encoding="utf-8")).get("budget", DEFAULT_BUDGET) if prereg.exists() \
            else DEFAULT_BUDGET
    from saps_mjx.statistics.accuracy import Cell

    simulated = simulated_inputs(folder / "validation.md")
    inputs = [Cell(s.task, s.method, s.metric, *simulated.get((s.method, s.task), (math.nan, 0)), s.value, s.n,
                   math.nan, math.nan if s.sd is None else s.sd)
              for s in study_cells if s.role.startswith("input-") and s.metric == "success_rate"]
    measured = [c for c in inputs if c.n_predicted > 0]
    acc = score_cells(cells, measured, teleop_inputs(study_cells), budget)
    gate = gate_verdict([input_row(c) for c in measured]) if measured else None
    gates = None
    if gate is not None:
        multiple = implied_multiple(cells + measured)
        gates = [gate] + ([gate_verdict([input_row(dataclasses.replace(c, n_study=c.n_study * multiple))
                                         for c in measured])] if multiple > 1 else [])
    old_decision = acc["decision"]
    return {"folder": str(folder), "budget": budget, "accuracy": acc, "gate": gate, "gate_readings": gates,
            "old": {"not_rejected": acc["covered"], "n_cells": acc["n_cells"], "mae": acc["mae"],
                    "mean_kendall_tau_all_methods": acc["mean_kendall_tau_all_methods"],
                    "tasks_agreeing_with_none_vs_none": (old_decision["tasks_agreeing"] +
                                                         old_decision.get("tasks_none_both", 0)),
                    "gate_passed_uncorrected": None if gate is None else gate["passed_uncorrected"]}}
