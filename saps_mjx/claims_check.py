"""Check a study's predictions against a published human study's claims (``saps-mjx validate``).

The protocol a real user would follow (README, "How far to trust a prediction"):

1. **calibrate** on what needs no shared-autonomy study (:mod:`saps_mjx.calibration`; the config in
   ``experiments/calibrations/STUDY.toml`` may name only policy-only and teleoperation targets);
2. **predict**: run the study with the calibration, on a seed the calibration never saw;
3. **check** each of the paper's qualitative claims (:class:`Claim`, listed in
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

from saps_mjx.results import METRIC_COLUMNS, RATE_METRICS

ALPHA = 0.05  # one-sided significance level of every claim's test (a choice, the usual one)
KINDS = ("greater", "less", "similar", "falls_with_distance")


@dataclasses.dataclass(frozen=True)
class Claim:
    """One qualitative statement of the paper about shared-autonomy outcomes.

    ``a`` is ``kind`` than ``b`` on ``metric`` (method labels of the study), over the variants at least
    ``min_distance_m`` away (0: all); ``falls_with_distance`` needs only ``a``; ``similar`` holds
    within ``margin`` (a fraction for rates). ``paper_a``/``paper_b`` are the paper's values, as
    fractions for rates and seconds for times.
    """
    id: str
    text: str
    metric: str
    kind: str
    a: str
    b: str = ""
    paper_a: float = math.nan
    paper_b: float = math.nan
    source: str = ""
    min_distance_m: float = 0.0
    margin: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS or self.metric not in METRIC_COLUMNS:
            raise ValueError(f"claim {self.id}: kind must be one of {KINDS} and metric one of {tuple(METRIC_COLUMNS)}")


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


def _fmt(metric: str, x: float, diff: bool = False) -> str:
    if not isinstance(x, (int, float)) or math.isnan(x):
        return "-"
    if metric == "completion_time_s":
        return f"{x:+.1f} s" if diff else f"{x:.1f} s"
    return f"{100 * x:+.1f} pp" if diff else f"{100 * x:.1f}%"


def claims_markdown(results: list[dict]) -> str:
    from saps_mjx.reports.tables import md_table

    rows = []
    for r in results:
        if r["kind"] == "falls_with_distance":
            predicted = f"r = {r['predicted_a']:.2f} [{r['difference_ci'][0]:.2f}, {r['difference_ci'][1]:.2f}]"
            paper = f"r = {r['paper_a']:.2f}" if not math.isnan(r["paper_a"]) else "-"
        else:
            m = r["metric"]
            predicted = (f"{r['a']} {_fmt(m, r['predicted_a'])} vs {r['b']} {_fmt(m, r['predicted_b'])}; "
                         f"difference {_fmt(m, r['difference'], True)} [{_fmt(m, r['difference_ci'][0], True)}, "
                         f"{_fmt(m, r['difference_ci'][1], True)}], n = {r['n']}")
            paper = f"{_fmt(m, r['paper_a'])} vs {_fmt(m, r['paper_b'])}"
        p = "" if math.isnan(r["p"]) else f"; p = {r['p']:.2g}"
        rows.append([r["id"], r["claim"], predicted, paper, f"**{r['verdict']}**", r["test"] + p])
    tally = {v: sum(r["verdict"] == v for r in results) for v in ("holds", "not shown", "contradicted")}
    return "\n\n".join([
        md_table(["claim", "the paper says", "predicted (95% interval)", "paper", "verdict", "test"], rows),
        f"{tally['holds']} of {len(results)} claims hold, {tally['not shown']} are not shown, "
        f"{tally['contradicted']} are contradicted (one-sided tests at {ALPHA:g}).",
    ])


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


def claims_console(results: list[dict]) -> str:
    lines = [f"{'claim':<34} {'verdict':<13} predicted difference (95% interval)"]
    for r in results:
        if r["kind"] == "falls_with_distance":
            what = f"r = {r['predicted_a']:.2f}"
        else:
            what = (f"{_fmt(r['metric'], r['difference'], True)} [{_fmt(r['metric'], r['difference_ci'][0], True)}, "
                    f"{_fmt(r['metric'], r['difference_ci'][1], True)}]")
        lines.append(f"{r['id']:<34} {r['verdict']:<13} {what}")
    tally = {v: sum(r["verdict"] == v for r in results) for v in ("holds", "not shown", "contradicted")}
    lines.append(f"{tally['holds']} hold, {tally['not shown']} not shown, {tally['contradicted']} contradicted")
    return "\n".join(lines)


def validation_markdown(study, record: dict, results: list[dict], check: list[dict], info: dict) -> str:
    from saps_mjx.calibration import fit_markdown
    from saps_mjx.reports.tables import md_table

    pct = lambda c, x: f"{100 * x:.1f}%" if c["rate"] else f"{x:.2f} s"
    check_rows = [[c["target"], pct(c, c["target_value"]), f"{pct(c, c['predicted'])} [{pct(c, c['ci'][0])}, "
                   f"{pct(c, c['ci'][1])}], n = {c['n']}", f"{c['z']:+.1f}"] for c in check]
    cost = record["cost"]
    fit = fit_markdown(record).split("\n", 1)[1].replace("# ", "### ").replace("![loss](", "![calibration loss](")
    return "\n\n".join([
        f"# Validation of {study.name} against the SAPS paper",
        "The protocol (README, \"How far to trust a prediction\"): **calibrate** on what needs no shared-autonomy "
        "study (the policy alone; a teleoperation pilot), **predict** every shared-autonomy condition on a seed "
        "the calibration never saw, and **check** each of the paper's claims on the predictions. Nothing was "
        "fitted to any shared-autonomy result; a claim that is not reproduced is a result of this run, not a "
        "reason to tune the model.",
        f"Prediction run: {info['episodes_total']} episodes ({study.episodes} per cell, seed {study.seed}) in "
        f"{info['wall_s']:.0f} s on backend {info['backend']}; calibration: {cost['episodes']} episodes in "
        f"{cost['wall_s']:.0f} s (file {record.get('path', '')}).",
        "## Claims",
        claims_markdown(results),
        f"Notes: completion time counts a failed episode at its time limit (the scene's step limits x "
        f"{study.time_limit_scale:g}, the study's time_limit_scale), and the paper's times (e.g. teleoperation "
        "46.0 s on LIBERO-PRO) are not on the simulator's clock, so only their orderings are compared. "
        "Intervention is the fraction of control steps with the operator's command above eps.",
        "## Calibration check (inputs re-measured on the prediction seed)",
        md_table(["input", "target", "prediction run (95% interval)", "z"], check_rows) if check_rows else
        "_no calibration target is in this run_",
        "## Calibration",
        fit,
        "See report.md for every method's numbers per variant, and its provenance section.",
    ]) + "\n"
