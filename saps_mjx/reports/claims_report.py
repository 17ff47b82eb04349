"""``validation.md`` and the console's claim table: the paper's claims with what was predicted, the
inputs re-measured on the prediction seed, and the calibration behind them."""

from __future__ import annotations

import math

from saps_mjx.reports.calibration_report import fit_markdown
from saps_mjx.reports.tables import md_table


def metric_text(metric: str, x: float, diff: bool = False) -> str:
    """A claim's number as it reads: times in seconds, rates in percent (differences signed)."""
    if not isinstance(x, (int, float)) or math.isnan(x):
        return "-"
    if metric == "completion_time_s":
        return f"{x:+.1f} s" if diff else f"{x:.1f} s"
    return f"{100 * x:+.1f} pp" if diff else f"{100 * x:.1f}%"


def claims_markdown(results: list[dict], alpha: float) -> str:
    """The claims table; ``alpha``: the one-sided level every claim was tested at."""
    rows = []
    for r in results:
        if r["kind"] == "falls_with_distance":
            predicted = f"r = {r['predicted_a']:.2f} [{r['difference_ci'][0]:.2f}, {r['difference_ci'][1]:.2f}]"
            paper = f"r = {r['paper_a']:.2f}" if not math.isnan(r["paper_a"]) else "-"
        else:
            m = r["metric"]
            predicted = (f"{r['a']} {metric_text(m, r['predicted_a'])} vs {r['b']} {metric_text(m, r['predicted_b'])}; "
                         f"difference {metric_text(m, r['difference'], True)} [{metric_text(m, r['difference_ci'][0], True)}, "
                         f"{metric_text(m, r['difference_ci'][1], True)}], n = {r['n']}")
            paper = f"{metric_text(m, r['paper_a'])} vs {metric_text(m, r['paper_b'])}"
        p = "" if math.isnan(r["p"]) else f"; p = {r['p']:.2g}"
        rows.append([r["id"], r["claim"], predicted, paper, f"**{r['verdict']}**", r["test"] + p])
    tally = {v: sum(r["verdict"] == v for r in results) for v in ("holds", "not shown", "contradicted")}
    return "\n\n".join([
        md_table(["claim", "the paper says", "predicted (95% interval)", "paper", "verdict", "test"], rows),
        f"{tally['holds']} of {len(results)} claims hold, {tally['not shown']} are not shown, "
        f"{tally['contradicted']} are contradicted (one-sided tests at {alpha:g}).",
    ])


def claims_console(results: list[dict]) -> str:
    lines = [f"{'claim':<34} {'verdict':<13} predicted difference (95% interval)"]
    for r in results:
        if r["kind"] == "falls_with_distance":
            what = f"r = {r['predicted_a']:.2f}"
        else:
            what = (f"{metric_text(r['metric'], r['difference'], True)} [{metric_text(r['metric'], r['difference_ci'][0], True)}, "
                    f"{metric_text(r['metric'], r['difference_ci'][1], True)}]")
        lines.append(f"{r['id']:<34} {r['verdict']:<13} {what}")
    tally = {v: sum(r["verdict"] == v for r in results) for v in ("holds", "not shown", "contradicted")}
    lines.append(f"{tally['holds']} hold, {tally['not shown']} not shown, {tally['contradicted']} contradicted")
    return "\n".join(lines)


def validation_markdown(study, record: dict, results: list[dict], check: list[dict], info: dict, alpha: float) -> str:
    pct = lambda c, x: f"{100 * x:.1f}%" if c["rate"] else f"{x:.2f} s"
    check_rows = [[c["target"], pct(c, c["target_value"]), f"{pct(c, c['predicted'])} [{pct(c, c['ci'][0])}, "
                   f"{pct(c, c['ci'][1])}], n = {c['n']}", f"{c['z']:+.1f}"] for c in check]
    cost = record["cost"]
    fit = fit_markdown(record).split("\n", 1)[1].replace("# ", "### ").replace("![loss](", "![calibration loss](")
    return "\n\n".join([
        f"# Validation of {study.name} against the SAPS paper",
        "The protocol (docs/trust.md): **calibrate** on what needs no shared-autonomy "
        "study (the policy alone; a teleoperation pilot), **predict** every shared-autonomy condition on a seed "
        "the calibration never saw, and **check** each of the paper's claims on the predictions. Nothing was "
        "fitted to any shared-autonomy result; a claim that is not reproduced is a result of this run, not a "
        "reason to tune the model.",
        f"Prediction run: {info['episodes_total']} episodes ({study.episodes} per cell, seed {study.seed}) in "
        f"{info['wall_s']:.0f} s on backend {info['backend']}; calibration: {cost['episodes']} episodes in "
        f"{cost['wall_s']:.0f} s (file {record.get('path', '')}).",
        "## Claims",
        claims_markdown(results, alpha),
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
