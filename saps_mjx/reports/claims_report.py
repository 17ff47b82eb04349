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
        f"{tally['holds']} of {len(results)} claims hold, {tally['not shown']} {are(tally['not shown'])} not shown, "
        f"{tally['contradicted']} {are(tally['contradicted'])} contradicted (one-sided tests at {alpha:g}).",
    ])


def are(count: int) -> str:
    return "is" if count == 1 else "are"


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


def pct(x: float) -> str:
    return "-" if not isinstance(x, (int, float)) or math.isnan(x) else f"{100 * x:.1f}%"


def gate_markdown(gate: dict) -> str:
    """The input gate: every calibration input re-measured in the prediction run against the study."""
    rows = [[f"{c['method']} on {c['task']}", pct(c["study"]) + f" (n = {c['n_study']})",
             pct(c["simulated"]) + f" (n = {c['n']})",
             f"[{100 * c['difference_ci'][0]:+.1f}, {100 * c['difference_ci'][1]:+.1f}] pp",
             "pass" if c["passed"] else "**fail**"] for c in gate["inputs"]]
    verdict = ("Every input lands inside the human study's 95% interval: the shared-autonomy numbers below "
               "are **predictions**." if gate["passed"] else
               f"**The gate failed** on {len(gate['failed'])} of {len(gate['inputs'])} inputs "
               f"({', '.join(gate['failed'][:6])}{' ...' if len(gate['failed']) > 6 else ''}): the simulated "
               "operator or stand-in does not reproduce what it was calibrated on, so the shared-autonomy "
               "numbers below are **simulated outcomes, not predictions** of the study's people.")
    return "\n\n".join([verdict, md_table(["input", "study", "simulated", "difference (95%)", "gate"], rows)])


def accuracy_markdown(acc: dict, gate_passed: bool) -> str:
    """Coverage, MAE, rank agreement and decision agreement of the outcome cells."""
    what = "predictions" if gate_passed else "simulated outcomes (the gate failed: not predictions)"
    cov, n, covered = acc["coverage"], acc["n_cells"], acc["covered"]
    fitted = acc.get("fitted_methods") or []
    held = (f"every shared-autonomy cell of the study but {', '.join(fitted)}'s, which the calibration was fitted "
            f"to (so {', '.join(fitted)}'s numbers are not predictions)" if fitted else
            "every shared-autonomy cell of the study (none was fitted)")
    lines = [f"Held-out cells: {held}, as {what}. A cell is "
             "covered when the 95% interval of (simulated - study), both sides' n counted, holds 0.",
             md_table(["metric", "cells covered", "coverage", "mean absolute error"],
                      [[m, f"{covered[m]} of {n[m]}", pct(cov[m]), f"{100 * acc['mae'][m]:.1f} pp"]
                       for m in ("success_rate", "intervention_rate") if n[m]])]
    taus = acc["kendall_tau"]
    if taus:
        lines.append("Rank agreement of the methods' success per task (Kendall's tau-b; n/a where one side ranks "
                     f"every method equal): mean {acc['mean_kendall_tau']:.2f}; " + ", ".join(
                         f"{t} {'n/a' if math.isnan(v) else f'{v:.2f}'}" for t, v in taus.items()) + ".")
    d = acc["decision"]
    if d["pooled"]:
        p = d["pooled"]
        lines.append(f"Decision under an intervention budget of {p['budget']:.0%} (success averaged over tasks): "
                     f"the pre-screen recommends **{p['recommended'] or 'none'}**, the human study's best is "
                     f"**{p['study_best'] or 'none'}**: "
                     + ("agreement" + (" (the study cannot tell them apart)" if p["indistinguishable"] else "")
                        if p["agrees"] else "**disagreement**") + f"; per task, {d['tasks_agreeing']} of "
                     f"{len(d['per_task'])} agree.")
    if any(d.get("by_budget") or ()):
        lines.append("The same decision at other budgets (success and intervention averaged over tasks):")
        lines.append(decisions_table([b for b in d["by_budget"] if b]))
    ios = acc["intervention_on_successes"]
    lines.append("Intervention on successful episodes only (the paper's shared-autonomy episodes were mostly "
                 "successes; a failure runs to the time limit): " + ", ".join(f"{m} {pct(v)}" for m, v in ios.items())
                 + ".")
    return "\n\n".join(lines)


def decisions_table(decisions: list[dict]) -> str:
    def verdict(p):
        if not p["agrees"]:
            return "disagreement"
        return "agreement" + (" (indistinguishable in the study)" if p["indistinguishable"] else "")
    return md_table(["budget", "pre-screen recommends", "study's best", "verdict"],
                    [[f"{p['budget']:.0%}", p["recommended"] or "none", p["study_best"] or "none", verdict(p)]
                     for p in decisions])


def fitted_outcomes_markdown(record: dict) -> str:
    """What the calibration was fitted to, said where a reader looks first: inputs only, or (a held-out
    protocol) shared-autonomy outcomes too, which are then no longer predictions."""
    outcomes = sorted({f"{t['method']} ({', '.join(t['variants'][:3])}{', ...' if len(t['variants']) > 3 else ''})"
                       for t in record["targets"] if t["role"] == "outcome"})
    carried = record.get("carried_over_from")
    if carried:
        params = ", ".join(record["values"]["policy_params"])
        fitted_to = f"its shared-autonomy outcomes ({'; '.join(outcomes)})" if outcomes else "inputs only"
        return (f"**Held-out protocol.** The calibration was fitted on study {carried['study']} (scene "
                f"{carried['scene']}) to {fitted_to}; only the stand-in's {params} carried over to this study. "
                "Nothing was fitted to this study's shared-autonomy results: every cell of it is held out.")
    if not outcomes:
        return "The calibration was fitted to inputs only: nothing was fitted to any shared-autonomy result."
    return (f"**Held-out protocol.** The calibration was fitted to shared-autonomy outcomes: "
            f"{'; '.join(outcomes)}. Those numbers are not predictions; every other shared-autonomy cell is.")


def validation_markdown(study, record: dict, results: list[dict], check: list[dict], info: dict, alpha: float,
                        gate: dict | None = None, accuracy: dict | None = None,
                        preregistration: dict | None = None) -> str:
    pct_or_s = lambda c, x: f"{100 * x:.1f}%" if c["rate"] else f"{x:.2f} s"
    check_rows = [[c["target"], pct_or_s(c, c["target_value"]), f"{pct_or_s(c, c['predicted'])} "
                   f"[{pct_or_s(c, c['ci'][0])}, {pct_or_s(c, c['ci'][1])}], n = {c['n']}", f"{c['z']:+.1f}"]
                  for c in check]
    cost = record["cost"]
    fit = fit_markdown(record).split("\n", 1)[1].replace("# ", "### ").replace("![loss](", "![calibration loss](")
    passed = gate is None or gate["passed"]
    parts = [
        f"# Validation of {study.name} against the SAPS paper",
        "The protocol (docs/trust.md): **pre-register** the run, **calibrate** on what needs no shared-autonomy "
        "study (the policy alone; a teleoperation pilot), **predict** every shared-autonomy condition on the "
        "pre-registered seed, **gate** on the inputs re-measured there, and **check** the paper's claims and "
        "cells. A claim that is not reproduced is a result of this run, not a reason to tune the model.",
        fitted_outcomes_markdown(record),
        f"Prediction run: {info['episodes_total']} episodes ({study.episodes} per cell, seed {study.seed}) in "
        f"{info['wall_s']:.0f} s on backend {info['backend']}; calibration: {cost['episodes']} episodes in "
        f"{cost['wall_s']:.0f} s (file {record.get('path', '')}).",
    ]
    if preregistration:
        pr = preregistration
        code = pr["code"]
        parts.append(f"Pre-registration (preregistration.json, sha256 {pr['sha256'][:12]}): config "
                     f"{pr['config_sha256'][:12]}, code {code['commit'] or code['version']}"
                     f"{' with uncommitted changes' if code.get('dirty') else ''}, n = {pr['episodes_per_cell']}, "
                     f"seed {pr['seed']} " + ("(chosen by hand, **not** the pre-registered one)"
                                              if pr.get("seed_chosen_by_hand") else "(drawn from its hash)")
                     + "; read back after the run: " + ("unchanged." if pr["held"] else
                                                         f"**{'; '.join(pr['problems'])}**."))
    if gate is not None and gate["inputs"]:
        parts += ["## Input gate", gate_markdown(gate)]
    if accuracy:
        parts += ["## Accuracy against the human study", accuracy_markdown(accuracy, passed)]
    parts += [
        "## Claims" + ("" if passed else " (on simulated outcomes: the input gate failed)"),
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
    ]
    return "\n\n".join(parts) + "\n"
