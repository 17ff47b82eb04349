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


def pp(x: float, signed: bool = False) -> str:
    """A difference of rates in percentage points."""
    return "-" if not isinstance(x, (int, float)) or math.isnan(x) else (f"{100 * x:+.1f} pp" if signed else
                                                                        f"{100 * x:.1f} pp")


def num(x, digits: int = 2) -> str:
    return "-" if x is None or not isinstance(x, (int, float)) or math.isnan(x) else f"{x:.{digits}f}"


def gate_markdown(gate: dict) -> str:
    """The input gate: every calibration input re-measured in the prediction run against the study,
    Holm-corrected with a practical margin (the old uncorrected verdict beside it)."""
    rows = [[f"{c['method']} on {c['task']}", pct(c["study"]) + f" (n = {c['n_study']})",
             pct(c["simulated"]) + f" (n = {c['n']})", pp(c["difference"], True), f"{c['p_holm']:.2g}",
             pp(c["margin"]), "pass" if c["passed"] else "**fail**", "pass" if c["passed_uncorrected"] else "fail"]
            for c in gate["inputs"]]
    failures = gate["failures"]
    verdict = (f"No input is off beyond the margin with significance after Holm's correction ({gate['rule']}): "
               "the shared-autonomy numbers below are **predictions**." if gate["passed"] else
               f"**The gate failed** on {len(failures)} of {len(gate['inputs'])} inputs ("
               + "; ".join(f"{f['input']}: {pp(f['difference'], True)}, {pp(f['beyond_margin'])} past the margin, "
                           f"Holm p = {f['p_holm']:.2g}" for f in failures[:6]) + (" ..." if len(failures) > 6 else "")
               + f"; rule: {gate['rule']}): the simulated operator or stand-in does not reproduce what it was "
               "calibrated on, so the shared-autonomy numbers below are **simulated outcomes, not predictions** of "
               "the study's people.")
    lines = [verdict]
    ffr = gate.get("false_failure_rate")
    if ffr:
        lines.append(f"How often each rule fails a perfect simulator (run and study both drawn {ffr['draws']} times "
                     f"from these simulated rates at these n): this gate {pct(ffr['corrected'])}, the uncorrected one "
                     f"(every 95% interval of a difference must hold 0; it "
                     f"{'passed' if gate['passed_uncorrected'] else 'failed'} here) {pct(ffr['uncorrected'])}.")
    lines.append(md_table(["input", "study", "simulated", "difference", "Holm p", "margin", "gate",
                           "uncorrected gate"], rows))
    return "\n\n".join(lines)


SCORE_NAMES = {"mae": "mean absolute error", "log_score": "log score (mean -log P of the study's value)"}


def skill_markdown(acc: dict) -> str:
    """Skill against the null models, the first thing a reviewer looks for: per metric and score, the
    model's score beside every null's, and 1 - model / best null."""
    rows = []
    for metric, s in acc["skill"].items():
        for score, label in SCORE_NAMES.items():
            x = s[score]
            fmt = (lambda v: pp(v)) if score == "mae" else (lambda v: num(v))
            rows.append([metric, label, fmt(x["model"]), "; ".join(f"{k} {fmt(v)}" for k, v in x["nulls"].items()),
                         x["best_null"] or "-", f"**{num(x['skill'])}**"])
    nulls = acc["nulls"]
    used = [k for s in acc["skill"].values() for k in s["mae"]["nulls"]]
    lines = ["Skill = 1 - score(model) / score(best null), lower scores better: above 0 only where the simulator "
             "beats every rule that needs no shared-autonomy run.",
             md_table(["metric", "score", "model", "nulls", "best null", "skill"], rows),
             "Nulls: " + "; ".join(f"**{k}**: {nulls[k]}" for k in dict.fromkeys(used)) + "."]
    perfect = (acc["skill"].get("success_rate") or {}).get("perfect_simulator")
    if perfect:
        lo, hi = perfect["mae_range"]
        per_cell = ", ".join(map(str, perfect["n_predicted"]))
        lines.append(
            f"The ruler's reach: a simulator that knew every cell's true success rate, run at this prediction's "
            f"{per_cell} episodes per cell, would miss these cells by {pp(perfect['mae'])} "
            f"({100 * lo:.1f}-{100 * hi:.1f} pp, 5-95%) and beat the best null with chance "
            f"{perfect['beats_null_mae']:.2f} by mean error and {perfect['beats_null_log_score']:.2f} by log score; "
            f"a perfect simulator errs at least as much as this model with chance {perfect['p_model_mae']:.2f} "
            "(small: the model is distinguishably wrong).")
    if nulls.get("teleop_carried_from"):
        lines.append(f"The study reports no teleoperation: its operator's teleoperation is taken from "
                     f"{nulls['teleop_carried_from']} (the same operator).")
    lines += [f"Intervention: {t}." for m, t in (nulls.get("no_other_null") or {}).items() if m in acc["skill"]]
    agree = [[m, f"{s['equivalent']} of {s['n']}", f"{s['inside_study_interval']} of {s['n']}",
              f"{s['not_rejected']} of {s['n']}"] for m, s in acc["skill"].items()]
    margins = acc.get("margins") or {}
    within = ", ".join(f"{100 * v['value']:g} points ({m})" for m, v in margins.items())
    lines += [f"Agreement per cell: **equivalent** when the 90% interval of (simulated - study) lies within "
              f"+-{within} (two one-sided "
              "tests at 5%); **inside the study's interval** when the simulated value lies in the study's own 95% "
              "interval; **not rejected** when the 95% interval of the difference holds 0 (the old \"covered\", "
              "which more noise passes).", md_table(["metric", "equivalent", "inside the study's interval",
                                                      "not rejected"], agree)]
    if len(acc.get("readings") or ()) > 1:
        lines.append("The paper's n is doubtful (its reported rates cannot be whole counts of it); every score "
                     "that depends on n, under each reading:")
        lines.append(readings_table(acc["readings"]))
    return "\n\n".join(lines)


def readings_table(readings: list[dict]) -> str:
    rows = []
    for r in readings:
        for metric, s in r["summary"].items():
            if s:
                rows.append([r["label"], metric, num(s["log_score"]["skill"]), f"{s['equivalent']} of {s['n']}",
                             f"{s['inside_study_interval']} of {s['n']}", f"{s['not_rejected']} of {s['n']}"])
        d = r.get("decision")
        if d:
            nulls = ", ".join(f"{k} {v['expected_tasks_agreeing']:.1f}" for k, v in d["nulls"].items())
            rows.append([r["label"], "decision", "-", f"expected tasks agreeing {d['expected_tasks_agreeing']:.1f} "
                         f"of {d['tasks']} ({nulls}); pooled P(agree) {d['pooled_p_agree']:.2f}", "-", "-"])
    return md_table(["reading", "metric", "log-score skill", "equivalent", "inside the study's interval",
                     "not rejected"], rows)


def accuracy_markdown(acc: dict, gate_passed: bool) -> str:
    """Error, rank agreement and decision agreement of the outcome cells (skill first: :func:`skill_markdown`)."""
    what = "predictions" if gate_passed else "simulated outcomes (the gate failed: not predictions)"
    n = acc["n_cells"]
    fitted = acc.get("fitted_methods") or []
    held = (f"every shared-autonomy cell of the study but {', '.join(fitted)}'s, which the calibration was fitted "
            f"to (so {', '.join(fitted)}'s numbers are not predictions)" if fitted else
            "every shared-autonomy cell of the study (none was fitted)")
    skill = acc.get("skill") or {}
    lines = [f"Held-out cells: {held}, as {what}.",
             md_table(["metric", "cells", "equivalent", "inside the study's interval", "not rejected",
                       "mean absolute error"],
                      [[m, n[m], skill[m]["equivalent"] if m in skill else "-",
                        skill[m]["inside_study_interval"] if m in skill else "-", acc["covered"][m],
                        pp(acc["mae"][m])] for m in ("success_rate", "intervention_rate") if n[m]])]
    taus = acc.get("kendall_tau_sa") or {}
    if taus:
        fmt = lambda d: ", ".join(f"{t} {'n/a' if math.isnan(v) else f'{v:.2f}'}" for t, v in d.items())
        lines.append("Rank agreement of the shared-autonomy methods' success per task (Kendall's tau-b; n/a where "
                     f"one side ranks every method equal): mean **{num(acc['mean_kendall_tau_sa'])}**; {fmt(taus)}. "
                     "Over every method, the policy alone and teleoperation included (their order is easy): mean "
                     f"{num(acc['mean_kendall_tau_all_methods'])}.")
    d = acc["decision"]
    if d.get("pooled"):
        lines.append(decision_markdown(d))
    if any(d.get("by_budget") or ()):
        lines.append("The pooled decision at other budgets (success and intervention averaged over tasks):")
        lines.append(decisions_table([b for b in d["by_budget"] if b]))
    ios = acc.get("intervention_on_successes") or {}
    if ios:
        lines.append("Intervention on successful episodes only (the paper's shared-autonomy episodes were mostly "
                     "successes; a failure runs to the time limit): "
                     + ", ".join(f"{m} {pct(v)}" for m, v in ios.items()) + ".")
    return "\n\n".join(lines)


def _noise(picks: list[str]) -> str:
    return "" if len(picks) < 2 else f" (within noise of the budget: it could be {' or '.join(picks)})"


def decision_markdown(d: dict) -> str:
    """The budget decision, pooled and per task, with its probability and the "always X" nulls."""
    p = d["pooled"]
    verdict = ("the same pick" if p["same_pick"] else "neither side picks a method (not counted as agreement)"
               if p["none_both"] else "a pick the study cannot tell from its best" if p["agrees"] else
               "**disagreement**")
    rows = [["pre-screen", "yes" if p["same_pick"] else "no", f"{p['p_agree']:.2f}",
             f"{d['tasks_same_pick']} of {d['tasks']}", f"{d['tasks_agreeing']}", f"{d['expected_tasks_agreeing']:.1f}"]]
    rows += [[k, "yes" if v["pooled_same_pick"] else "no", f"{v['p_pooled_agree']:.2f}",
              f"{v['tasks_same_pick']} of {d['tasks']}", f"{v['tasks_agreeing']}", f"{v['expected_tasks_agreeing']:.1f}"]
             for k, v in d["nulls"].items()]
    return "\n\n".join([
        f"Decision under an intervention budget of {p['budget']:.0%} (success averaged over tasks): the pre-screen "
        f"recommends **{p['recommended'] or 'none'}**{_noise(p['recommended_within_noise'])}, the human study's best "
        f"is **{p['study_best'] or 'none'}**{_noise(p['study_best_within_noise'])}: {verdict}. Under resampling of "
        f"both sides ({d['draws']} parametric bootstrap draws of every cell from its n), the two pick the same method "
        f"with probability {p['p_agree']:.2f}; the study picks "
        + ", ".join(f"{m} {v:.2f}" for m, v in p["p_study"].items()) + f". Per task: the same pick on "
        f"{d['tasks_same_pick']} of {d['tasks']}, a pick the study cannot tell from its best on {d['tasks_agreeing']}, "
        f"none vs none on {d['tasks_none_both']} (not counted as agreement).",
        md_table(["rule", "pooled: same pick", "pooled P(same pick)", "tasks: same pick",
                  "tasks: not told apart", "tasks: expected same pick"], rows)])


def decisions_table(decisions: list[dict]) -> str:
    def verdict(p):
        if p.get("none_both"):
            return "none vs none (not agreement)"
        if not p["agrees"]:
            return "disagreement"
        return "the same pick" if p.get("same_pick", True) else "agreement (indistinguishable in the study)"
    nulls = lambda p: ", ".join(f"{k} {v['p_agree']:.2f}" for k, v in (p.get("nulls") or {}).items()) or "-"
    return md_table(["budget", "pre-screen recommends", "study's best", "verdict", "P(same pick)",
                     "always X: P(same pick)"],
                    [[f"{p['budget']:.0%}", (p["recommended"] or "none") + _noise(p.get("recommended_within_noise", [])),
                      (p["study_best"] or "none") + _noise(p.get("study_best_within_noise", [])), verdict(p),
                      num(p.get("p_agree")), nulls(p)] for p in decisions])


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


def preregistration_markdown(pr: dict) -> str:
    """Where the run's plan was committed, what changed since, and whether it was followed."""
    seed = ("(chosen by hand, **not** the pre-registered one)" if pr.get("seed_chosen_by_hand")
            else "(drawn from the plan's content)")
    held = "unchanged." if pr["held"] else f"**{'; '.join(pr['problems'])}**."
    plan = (f"config {pr['config_sha256'][:12]}, model {pr['model']['version']}, n = {pr['episodes_per_cell']}, "
            f"seed {pr['seed']} {seed}; read back after the run: {held}")
    binding = pr.get("binding")
    if binding is None:
        return (f"**Not pre-registered**: an exploratory run (plan sha256 {pr['sha256'][:12]}: {plan}). Its "
                "shared-autonomy numbers are not predictions.")
    changed = binding["changed_since"]
    since = (f"model files changed since: {', '.join(changed)}" if changed else "no model file changed since")
    return (f"Pre-registration {pr['name']} (sha256 {pr['sha256'][:12]}), committed in {binding['commit'][:12]}; "
            f"this run on commit {binding['run_commit'][:12]}, {since}. Plan: {plan}")


def own_study_gate_markdown(own: dict) -> str:
    """The input gate of the study a carried-over fit was made on, with the fitted values applied."""
    fitted = ", ".join(f"{k} = {v:.3g}" for k, v in own["fitted"].items())
    head = (f"The fit ({fitted}) applied to {own['study']}, the study it was fitted on, with that study's inputs "
            f"re-measured on the prediction seed: " + ("its input gate **passes**." if own["passed"] else
                                                       "it **breaks that study's input gate**, so the carried "
                                                       "value does not hold where it was fitted."))
    return head + "\n\n" + gate_markdown(own)


def validation_markdown(study, record: dict, results: list[dict], check: list[dict], info: dict, alpha: float,
                        gate: dict | None = None, accuracy: dict | None = None,
                        preregistration: dict | None = None, own_study_gate: dict | None = None) -> str:
    pct_or_s = lambda c, x: f"{100 * x:.1f}%" if c["rate"] else f"{x:.2f} s"
    check_rows = [[c["target"], pct_or_s(c, c["target_value"]), f"{pct_or_s(c, c['predicted'])} "
                   f"[{pct_or_s(c, c['ci'][0])}, {pct_or_s(c, c['ci'][1])}], n = {c['n']}", f"{c['z']:+.1f}"]
                  for c in check]
    cost = record["cost"]
    fit = fit_markdown(record).split("\n", 1)[1].replace("# ", "### ").replace("![loss](", "![calibration loss](")
    passed = gate is None or gate["passed"]
    parts = [f"# Validation of {study.name} against the SAPS paper"]
    if accuracy and accuracy.get("skill"):
        parts += ["## Skill against null models" + ("" if passed else " (on simulated outcomes: the input gate failed)"),
                  skill_markdown(accuracy)]
    parts += [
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
        parts.append(preregistration_markdown(preregistration))
    if gate is not None and gate["inputs"]:
        parts += ["## Input gate", gate_markdown(gate)]
    if own_study_gate and own_study_gate["inputs"]:
        parts += ["## The carried fit on its own study", own_study_gate_markdown(own_study_gate)]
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


def rescored_table(rescored: dict[str, dict]) -> str:
    """The shipped validations scored again from their files, the old counts beside the new: per
    folder, skill against the best null, equivalence, inside the study's interval, the old "not
    rejected" count, the decision at the budget against always-X, tau over the shared-autonomy
    methods and the corrected gate. ``rescored``: folder name -> :func:`saps_mjx.analyses.claims_check.rescore`."""
    head = ["validation", "success MAE: model / best null", "success skill (MAE, log score)",
            "intervention skill (MAE, log score)", "success: equivalent / inside / not rejected (old)",
            "pick at the budget: model / always Takeover, Blending, Cosine (tasks with the same pick)",
            "tau over SA methods (old, all methods)", "gate: Holm with margins (old)",
            "a perfect simulator at the run's n: success MAE (5-95%), chance of skill > 0 by MAE, log score "
            "(at the implied n)", "the model's MAE from a perfect simulator (p)"]
    rows = []
    for name, r in rescored.items():
        acc, old, gate = r["accuracy"], r["old"], r["gate"]
        sk = acc["skill"]
        s, i = sk.get("success_rate"), sk.get("intervention_rate")
        both = lambda x: f"{x['mae']['skill']:+.2f}, {x['log_score']['skill']:+.2f}" if x else "–"
        d = acc["decision"]
        nulls = d.get("nulls", {})
        always = ", ".join(str(nulls[f"always {m}"]["tasks_same_pick"]) if f"always {m}" in nulls else "–"
                           for m in ("takeover", "blending", "cosine"))
        pick = f"{d['tasks_same_pick']} of {d['tasks']} / {always}" if d.get("tasks") else "–"
        failed = lambda names: f"fails {len(names)}" if names else "passes"
        rows.append([name, f"{100 * s['mae']['model']:.1f} / {100 * s['mae']['nulls'][s['mae']['best_null']]:.1f} pp",
                     both(s), both(i), f"{s['equivalent']} / {s['inside_study_interval']} / {s['not_rejected']} of {s['n']}",
                     pick, f"{num(acc['mean_kendall_tau_sa'])} ({num(old['mean_kendall_tau_all_methods'])})",
                     f"{failed(gate['failed'])} ({failed(gate['failed_uncorrected'])})", *perfect_cells(acc)])
    return md_table(head, rows)


def perfect_cells(acc: dict) -> list[str]:
    """The rescored table's two columns on what a perfect simulator would score (the ruler's reach):
    its MAE range and chances of skill at the stated n (and at the implied n), and the model's p."""
    readings = [r["summary"].get("success_rate") or {} for r in acc.get("readings", [])]
    perfect = [r["perfect_simulator"] for r in readings if r.get("perfect_simulator")]
    if not perfect:
        return ["–", "–"]
    first = perfect[0]
    chances = lambda x: f"{x['beats_null_mae']:.2f}, {x['beats_null_log_score']:.2f}"
    implied = f" ({chances(perfect[-1])})" if len(perfect) > 1 else ""
    lo, hi = first["mae_range"]
    return [f"{100 * first['mae']:.1f} pp ({100 * lo:.1f}-{100 * hi:.1f}); {chances(first)}{implied}",
            f"{first['p_model_mae']:.2f}"]
