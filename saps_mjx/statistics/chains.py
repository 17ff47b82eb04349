"""The SAPS paper's CALVIN long-horizon columns, computed from run_study rows of chain episodes.

A chain is five subtasks run in order with persistent state; it stops at its first failure. From a
row's ``stages_done`` (subtasks completed, 0..n_stages) and ``n_stages``:

- a chain *attempted* ``stages_done + 1`` subtasks if it failed, all ``n_stages`` if it completed;
- ST-SR = subtasks succeeded / subtasks attempted (pooled over the method's chains);
- Mean/5 = mean subtasks completed per chain;
- ST-k = fraction of chains with ``stages_done >= k`` (k = 1..5);
- EE path (m) and Timesteps are per attempted subtask (pooled): the paper's Teleoperation row has
  299.7 timesteps under a 360-step subtask timeout and its 3x-timeout row 484.8 > 360, so its
  columns are per subtask, not per chain;
- Human % = mean per-episode fraction of steps with active human input (``intervention_rate``).
"""

from __future__ import annotations

from saps_mjx.statistics.rows import group_rows
from saps_mjx.core.errors import UserError

N_POSITIONS = 5  # subtasks per chain in the paper's CALVIN evaluation


def attempted(row: dict) -> int:
    """Subtasks a chain attempted: up to and including its first failure."""
    done, n = int(row["stages_done"]), int(row["n_stages"])
    return n if done >= n else done + 1


def _method_row(method: str, rows: list[dict]) -> dict:
    n = len(rows)
    done = [int(r["stages_done"]) for r in rows]
    tries = sum(attempted(r) for r in rows)
    out = {"method": method, "chains": n,
           "st_sr": sum(done) / tries,
           "mean_completed": sum(done) / n}
    for k in range(1, N_POSITIONS + 1):
        out[f"st_{k}"] = sum(d >= k for d in done) / n
    out["ee_path_m"] = sum(float(r["ee_path_m"]) for r in rows) / tries
    out["timesteps"] = sum(float(r["steps"]) for r in rows) / tries
    out["human_pct"] = 100.0 * sum(float(r["intervention_rate"]) for r in rows) / n
    return out


def chain_table(rows: list[dict]) -> list[dict]:
    """One dict of the paper's CALVIN columns per method, in the order methods first appear."""
    return [_method_row(m, rs) for m, rs in group_rows(rows, lambda r: r["method"]).items()]


# ---- scored against the paper's Table 1, with null models ----------------------------------------
# The chain cells scored per method: ST-SR and ST-1..ST-5 (rates), Mean/5 (subtasks) and the human
# share (per cent of steps). Each group is scored on its own scale: rates and the share in percentage
# points, Mean/5 in subtasks.
RATE_METRICS = ("st_sr",) + tuple(f"st_{k}" for k in range(1, N_POSITIONS + 1))
GROUPS = {"success": RATE_METRICS, "mean_of_5": ("mean_completed",), "human": ("human_pct",)}
METRICS = RATE_METRICS + ("mean_completed", "human_pct")
# The paper's Table 1 prints every rate and share with two decimals.
PAPER_DECIMALS = 2
# The null models: Cosine's whole row is one input's row of the paper's Table 1 (no shared-autonomy run
# needed). Each applies to every metric, its human share included (0% for the policy, 100% for teleoperation).
NULLS = {
    "as_policy": "Cosine's chains are the policy alone's (the paper's pi0.5 row): shared autonomy adds nothing "
                 "to the policy, and no one steps in (human share 0%)",
    "as_teleop": "Cosine's chains are teleoperation's at the same subtask timeout (the paper's 1x row): the "
                 "chains' analogue of LIBERO-PRO's 'as often as teleoperation' (human share 100%)",
    "as_teleop_3x": "Cosine's chains are teleoperation's given three times the timeout (the paper's 3x row): "
                    "what the person reaches alone when time does not cut them off (human share 100%)",
}
NULL_SOURCE = {"as_policy": "policy", "as_teleop": "teleop", "as_teleop_3x": "teleop_3x"}
PREDICTED_METHODS = ("cosine",)          # the chains' shared-autonomy method (the paper's Table 1)
INPUT_METHODS = ("policy", "teleop")     # measured without shared autonomy; gated, not scored for skill


def paper_chains(results: dict) -> dict[str, dict]:
    """The paper's Table 1 rows (``results`` is :func:`saps_mjx.core.paper_data.paper_results`) on
    :func:`chain_table`'s scales: rates as fractions, Mean/5 in subtasks, the human share in per cent,
    with ``chains`` (the paper's n) and ``attempted`` (the subtasks its ST-SR is over: completed / ST-SR)."""
    block = results["calvin_chains"]
    n = int(block["st_sr"]["n"])
    out = {}
    for method in block["st_sr"]["values"]:
        row = {"method": method, "chains": n, "st_sr": block["st_sr"]["values"][method] / 100,
               "mean_completed": float(block["mean_of_5"]["values"][method]),
               "human_pct": float(block["human"]["values"][method])}
        row |= {f"st_{k}": v / 100 for k, v in enumerate(block["st_k"]["values"][method], start=1)}
        row["attempted"] = round(row["mean_completed"] * n / row["st_sr"]) if row["st_sr"] > 0 else n
        out[method] = row
    return out


def simulated_attempted(row: dict) -> int:
    """Subtasks a :func:`chain_table` row's ST-SR is over (completed / ST-SR; all chains failing at the
    first subtask attempted one each)."""
    done = row["mean_completed"] * row["chains"]
    return round(done / row["st_sr"]) if row["st_sr"] > 0 else int(row["chains"])


def points(metric: str, value: float) -> float:
    """A cell on its scored scale: rates in percentage points, Mean/5 in subtasks, the share in per cent."""
    return 100 * float(value) if metric in RATE_METRICS else float(value)


def _n_of(metric: str, row: dict) -> int:
    return int(row["attempted"]) if metric == "st_sr" else int(row["chains"])


def chain_cells(simulated: list[dict], paper: dict[str, dict], methods=PREDICTED_METHODS) -> list[dict]:
    """One scored cell per (method, metric) of ``methods`` found in ``simulated`` (:func:`chain_table`):
    the study's value, the simulated one, every null's, and their absolute errors (on :func:`points`
    scales); rate cells also carry the n on both sides for the log score."""
    by_method = {r["method"]: r for r in simulated}
    cells = []
    for method in methods:
        if method not in by_method:
            continue
        sim = {**by_method[method], "attempted": simulated_attempted(by_method[method])}
        study = paper[method]
        for metric in METRICS:
            s, p = points(metric, study[metric]), points(metric, sim[metric])
            nulls = {k: points(metric, paper[src][metric]) for k, src in NULL_SOURCE.items() if src in paper}
            cell = {"method": method, "metric": metric, "study": s, "predicted": p, "abs_error": abs(p - s),
                    "nulls": nulls, "null_abs_errors": {k: abs(v - s) for k, v in nulls.items()}}
            if metric in RATE_METRICS:
                cell |= {"n_study": _n_of(metric, study), "n_predicted": _n_of(metric, sim),
                         "null_n": {k: _n_of(metric, paper[src]) for k, src in NULL_SOURCE.items() if src in paper}}
            cells.append(cell)
    return cells


def _rate_loss(study_pp: float, n_study: int, predicted_pp: float, n_predicted: int) -> float:
    from saps_mjx.statistics import skill as sk

    return -sk.rate_log_probability(study_pp / 100, n_study, predicted_pp / 100, n_predicted, PAPER_DECIMALS)


def group_skill(cells: list[dict]) -> dict[str, dict]:
    """Per group of :data:`GROUPS`: the mean absolute error of the model and of every null over the
    group's cells, and skill = 1 - model / best null (:func:`saps_mjx.statistics.skill.skill`); the
    success group also by the beta-binomial log score of the study's k of n (each null at the n behind
    its input row)."""
    from saps_mjx.statistics import skill as sk

    out = {}
    for group, metrics in GROUPS.items():
        mine = [c for c in cells if c["metric"] in metrics]
        if not mine:
            continue
        names = [k for k in NULLS if all(k in c["nulls"] for c in mine)]
        model = sum(c["abs_error"] for c in mine) / len(mine)
        nulls = {k: sum(c["null_abs_errors"][k] for c in mine) / len(mine) for k in names}
        value, best = sk.skill(model, nulls)
        entry = {"cells": len(mine), "mae": {"model": model, "nulls": nulls, "best_null": best, "skill": value}}
        if group == "success":
            loss = sum(_rate_loss(c["study"], c["n_study"], c["predicted"], c["n_predicted"]) for c in mine) / len(mine)
            null_loss = {k: sum(_rate_loss(c["study"], c["n_study"], c["nulls"][k], c["null_n"][k]) for c in mine)
                         / len(mine) for k in names}
            value, best = sk.skill(loss, null_loss)
            entry["log_score"] = {"model": loss, "nulls": null_loss, "best_null": best, "skill": value}
        out[group] = entry
    return out


def input_gate(simulated: list[dict], paper: dict[str, dict], margin: float, methods=INPUT_METHODS) -> dict:
    """The inputs (the policy alone and teleoperation: ST-SR and ST-1..ST-5) re-measured in the run
    against the paper's: an input fails when its score test is significant after Holm's correction over
    all of them and its difference exceeds ``margin`` (a fraction) (:func:`saps_mjx.statistics.skill.gate_failures`)."""
    from saps_mjx.statistics import skill as sk

    by_method = {r["method"]: {**r, "attempted": simulated_attempted(r)} for r in simulated}
    inputs = [(m, metric) for m in methods if m in by_method and m in paper for metric in RATE_METRICS]
    sim = [by_method[m][metric] for m, metric in inputs]
    stu = [paper[m][metric] for m, metric in inputs]
    n_sim = [_n_of(metric, by_method[m]) for m, metric in inputs]
    n_stu = [_n_of(metric, paper[m]) for m, metric in inputs]
    diff = [a - b for a, b in zip(sim, stu)]
    p = sk.two_rates_p(sim, n_sim, stu, n_stu) if inputs else []
    fails = sk.gate_failures(diff, p, margin) if inputs else []
    rows = [{"method": m, "metric": metric, "simulated": a, "study": b, "n_simulated": ns, "n_study": nt,
             "difference": d, "p": float(pv), "failed": bool(f)}
            for (m, metric), a, b, ns, nt, d, pv, f in zip(inputs, sim, stu, n_sim, n_stu, diff, p, fails)]
    return {"inputs": rows, "failed": [f"{r['method']}/{r['metric']}" for r in rows if r["failed"]],
            "passed": not any(r["failed"] for r in rows), "margin": margin}


def paired_breaks(rows: list[dict], method: str = "cosine", baseline: str = "policy") -> dict:
    """Paired chains (same variant and episode: common random numbers): in how many ``baseline``
    completed more subtasks than ``method``, fewer, or the same; and per chain (variant) the mean
    subtasks completed by each."""
    done = {(r["method"], r["variant"], int(r["episode"])): int(r["stages_done"]) for r in rows}
    keys = sorted({(v, e) for (m, v, e) in done if m == method and (baseline, v, e) in done})
    worse = sum(done[(method, v, e)] < done[(baseline, v, e)] for v, e in keys)
    better = sum(done[(method, v, e)] > done[(baseline, v, e)] for v, e in keys)
    per_chain = {}
    for v in dict.fromkeys(v for v, _ in keys):
        eps = [e for w, e in keys if w == v]
        per_chain[v] = {m: sum(done[(m, v, e)] for e in eps) / len(eps) for m in (baseline, method)}
    return {"pairs": len(keys), "method_fewer": worse, "method_more": better,
            "same": len(keys) - worse - better, "per_chain": per_chain}


def score_chains(rows: list[dict], results: dict, margin: float) -> dict:
    """The chain table of ``rows`` (run_study rows), its cells scored against the paper with the null
    models (:func:`chain_cells`, :func:`group_skill`), the input gate and the paired breaks."""
    simulated = chain_table(rows)
    paper = paper_chains(results)
    cells = chain_cells(simulated, paper)
    return {"table": simulated, "cells": cells, "skill": group_skill(cells),
            "input_gate": input_gate(simulated, paper, margin), "paired": paired_breaks(rows),
            "nulls": dict(NULLS)}


# ---- the pre-entered rule for the chains' default, and the report ----------------------------------
# Success skills within this of each other are a tie, broken by the human share's skill: the same
# tie as the LIBERO-PRO default's rule (experiments/revision-log.md, G2), entered before either ran.
TIE = 0.05


CHAIN_RULES = ("success", "human-share")


def chain_default(skills: dict[str, dict], incumbent: str, tie: float = TIE, rule: str = "success",
                  gate_passed: dict[str, bool] | None = None) -> dict:
    """Which of two versions ``run calvin-chains`` runs. ``rule = "success"``: the one whose success skill
    (mean absolute error against the best null over Cosine's ST-SR and ST-1..ST-5, :func:`group_skill`) is
    ahead by more than ``tie``; within it, the higher human-share skill; the ``incumbent`` when those agree
    too. ``rule = "human-share"`` (a version made for the human share): the other version only if its
    success skill is no more than ``tie`` below the incumbent's, its human-share skill is ahead by more
    than ``tie`` and its input gate (``gate_passed``) passes; otherwise the incumbent."""
    if len(skills) != 2 or incumbent not in skills:
        raise UserError(f"skills: two versions, the incumbent {incumbent!r} among them, are needed; got "
                        f"{', '.join(skills) or 'none'}")
    if rule not in CHAIN_RULES:
        raise UserError(f"rule: one of {', '.join(CHAIN_RULES)}, not {rule!r}")
    (other,) = [k for k in skills if k != incumbent]
    success = {k: v["success"]["mae"]["skill"] for k, v in skills.items()}
    human = {k: v["human"]["mae"]["skill"] for k, v in skills.items()}
    gap = success[other] - success[incumbent]
    if rule == "human-share":
        gate = True if gate_passed is None else bool(gate_passed[other])
        held, ahead = gap >= -tie, human[other] - human[incumbent] > tie
        pick = other if held and ahead and gate else incumbent
        by = (f"human-share skill with success held (success {gap:+.2f} against -{tie}, human share "
              f"{human[other] - human[incumbent]:+.2f} against +{tie}, input gate "
              f"{'passes' if gate else 'fails'})")
        return {"default": pick, "by": by, "incumbent": incumbent, "tie": tie, "rule": rule,
                "success_skill": success, "human_skill": human}
    if abs(gap) > tie:
        pick, by = (other if gap > 0 else incumbent), "success skill"
    elif human[other] != human[incumbent]:
        pick, by = (other if human[other] > human[incumbent] else incumbent), "human-share skill (success within the tie)"
    else:
        pick, by = incumbent, "the incumbent (success and human-share skill tie)"
    return {"default": pick, "by": by, "incumbent": incumbent, "tie": tie, "success_skill": success,
            "human_skill": human}


def _pct(x: float) -> str:
    return f"{100 * x:.2f}%"


def chains_markdown(record: dict) -> str:
    """A chain protocol's report: per version the chain table beside the paper's, the skill of Cosine's
    cells against each null, the input gate and the paired chains; then the rule's pick."""
    pre = record["preregistration"]
    lines = [f"# {pre['name']}: CALVIN chains scored against the paper's Table 1", "",
             f"Seed {pre['seed']} (drawn from the pre-registration), {pre['episodes_per_cell']} episodes per chain. "
             f"Pre-registration {'held' if pre.get('held') else 'DID NOT HOLD: ' + ', '.join(pre.get('problems', []))}"
             + (f"; registered in {pre['binding']['commit'][:12]}, run on {pre['binding']['run_commit'][:12]}, "
                f"model files changed since: {', '.join(pre['binding']['changed_since']) or 'none'}"
                if pre.get("binding") else "; not pre-registered (exploratory)") + ".", "",
             "Null models (inputs alone):", ""]
    lines += [f"- `{k}`: {v}" for k, v in NULLS.items()] + [""]
    for name, s in record["scores"].items():
        lines += [f"## {name}", "", "| method | chains | ST-SR | Mean/5 | ST-1 | ST-2 | ST-3 | ST-4 | ST-5 | human % |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in s["table"]:
            lines.append(f"| {r['method']} | {r['chains']} | {_pct(r['st_sr'])} | {r['mean_completed']:.3f} | "
                         + " | ".join(_pct(r[f'st_{k}']) for k in range(1, N_POSITIONS + 1)) + f" | {r['human_pct']:.1f} |")
        lines += ["", "| group | cells | model MAE | " + " | ".join(f"{k} MAE" for k in NULLS)
                  + " | best null | skill (MAE) | skill (log score) |",
                  "|---|---|---|" + "---|" * len(NULLS) + "---|---|---|"]
        for group, g in s["skill"].items():
            mae = g["mae"]
            log = g.get("log_score", {}).get("skill")
            lines.append(f"| {group} | {g['cells']} | {mae['model']:.2f} | "
                         + " | ".join(f"{mae['nulls'][k]:.2f}" if k in mae["nulls"] else "–" for k in NULLS)
                         + f" | {mae['best_null']} | {mae['skill']:+.2f} | {'–' if log is None else f'{log:+.2f}'} |")
        gate = s["input_gate"]
        lines += ["", f"Input gate (policy alone and teleoperation, ST-SR and ST-1..ST-5, Holm with a "
                      f"{100 * gate['margin']:.0f}-point margin): "
                      + ("passes" if gate["passed"] else "fails on " + ", ".join(gate["failed"])) + ".",
                  f"Paired chains (same chain and episode): Cosine completes fewer subtasks than the policy "
                  f"alone in {s['paired']['method_fewer']} of {s['paired']['pairs']}, more in {s['paired']['method_more']}.", ""]
    d = record["decision"]
    lines += ["## The pre-entered rule", "", pre["decides"], "",
              "Success skill: " + ", ".join(f"{k} {v:+.2f}" for k, v in d["success_skill"].items())
              + "; human-share skill: " + ", ".join(f"{k} {v:+.2f}" for k, v in d["human_skill"].items())
              + f". Decided by {d['by']}: **{d['default']}**.", ""]
    return "\n".join(lines)
