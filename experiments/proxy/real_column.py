"""The real column: the held-out LIBERO-PRO prediction run again on the real tasks, beside the proxy's.

``saps-mjx validate libero-pro-human --protocol fit-distance`` predicts every LIBERO-PRO cell on the
project's ``libero-pro`` scene. This runs the same study (the shipped input calibration, the stand-in's
``near_sight_m`` carried over from the distance study, 25 episodes per cell, the pre-registered seed,
so each episode's key is the proxy's) on the real LIBERO-PRO tasks (``libero-pro-real``, host backend)
and puts both scenes' input gate, coverage, error, rank and decision agreement side by side.

The calibrated per-task constants were fitted on the proxy scene; they are carried to the real tasks
by task name, as they are. That is the point of the comparison: the same simulated pi0.5 and operator
on both scenes, so a difference is the scene's. The real side's input gate says whether the inputs
fitted on the proxy still hold on the real tasks.

Runs in parts (a task subset per call; each task's rows go to ``OUT/real/<task>.csv``), then
``--report`` joins them::

    LIBERO_CONFIG_PATH=$(mktemp -d) python -m saps_mjx.experiments.proxy.real_column --variants swap_juice \\
        --workers 16 --out experiments/proxy/real_column
    python -m saps_mjx.experiments.proxy.real_column --report --out experiments/proxy/real_column
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import time

from saps_mjx.experiments.proxy.proxy_check import read_rows, write_rows

FITTED = pathlib.Path(__file__).resolve().parents[1] / "calibrations" / "fitted" / "libero-pro-fit-distance"
SCENES = {"proxy": "libero-pro", "real": "libero-pro-real"}
BUDGET = 0.3  # the protocol's pre-registered budget (preregistration.json)
# The plan names the study as it was called when it ran: "libero-pro" was then the scripted stand-in's
# study, which is "libero-pro-scripted" now that "libero-pro" runs the goal-choice stand-in.
NAMED_THEN = {"libero-pro": "libero-pro-scripted"}


def prediction_study(scene: str, episodes: int):
    """The fit-distance protocol's prediction study on ``scene``: what validate ran, scene aside."""
    from saps_mjx.sim.calibration_file import apply_calibration, carried_over, read_calibration
    from saps_mjx.experiments import get_study

    prereg = json.loads((FITTED / "preregistration.json").read_text())
    study = get_study(NAMED_THEN.get(prereg["study"], prereg["study"])).replace(episodes=episodes, seed=prereg["seed"])
    record = carried_over(read_calibration(FITTED / "calibration.json"), study)
    return apply_calibration(study, record).replace(scene=scene).validated()


def run_side(side: str, variants: tuple[str, ...], episodes: int, workers: int) -> tuple[list[dict], dict]:
    from saps_mjx.rollout.run import run_study
    from saps_mjx.core.run_settings import RunSettings

    study = prediction_study(SCENES[side], episodes)
    if variants:
        study = study.replace(variants=variants).validated()
    t0 = time.perf_counter()
    if side == "proxy":
        rows = run_study(study)[0]
    else:
        from saps_mjx.backends.host_backend import HostBackend
        from saps_mjx.scenes import get_scene

        backend = HostBackend(get_scene(SCENES[side]), n_workers=workers)
        try:
            rows = run_study(study, settings=RunSettings(backend=backend))[0]
        finally:
            backend.close()
    wall = time.perf_counter() - t0
    import jax

    return rows, {"machine": f"{os.cpu_count()} cores, jax {jax.__version__}", "side": side,
                  "variants": list(study.variants), "episodes": len(rows), "wall_s": round(wall, 1),
                  "env_steps": sum(int(float(r["steps"])) for r in rows),
                  "workers": workers if side == "real" else 0, "seed": study.seed}


def side_accuracy(rows: list[dict]) -> dict:
    from saps_mjx.analyses import claims_check
    from saps_mjx.experiments.claims import CELLS

    cells = CELLS["libero-pro-human"](())
    return {"gate": claims_check.input_gate(cells, rows), "accuracy": claims_check.accuracy(cells, rows, BUDGET)}


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def tasks_teleop_can_do(gate: dict) -> list[str]:
    """Tasks whose teleoperation input passes the gate: where the scripted expert can do the task."""
    return sorted(i["task"] for i in gate["inputs"] if i["method"] == "teleop" and i["passed"])


def accuracy_table(checked: dict[str, dict], tasks) -> list[str]:
    """Markdown rows: each side's input gate, coverage, error, rank and decision agreement."""
    gate = {s: c["gate"] for s, c in checked.items()}
    acc = {s: c["accuracy"] for s, c in checked.items()}
    lines = ["| | proxy | real |", "|---|---|---|"]
    row = lambda label, f: lines.append(f"| {label} | {f('proxy')} | {f('real')} |")
    row("inputs that pass the gate (Holm, 5% family-wise, with the margins)",
        lambda s: f"{sum(i['passed'] for i in gate[s]['inputs'])}/{len(gate[s]['inputs'])}")
    row("inputs that fail", lambda s: ", ".join(gate[s]["failed"]) or "none")
    for metric, label in (("success_rate", "success"), ("intervention_rate", "intervention")):
        row(f"{label}: skill against the best null (mean absolute error)",
            lambda s, m=metric: f"{acc[s]['skill'][m]['mae']['skill']:+.2f}" if acc[s]["skill"].get(m) else "-")
        row(f"{label} cells equivalent (TOST) / inside the study's interval / not rejected",
            lambda s, m=metric: (f"{acc[s]['skill'][m]['equivalent']} / {acc[s]['skill'][m]['inside_study_interval']}"
                                 f" / {acc[s]['not_rejected'][m]} of {acc[s]['n_cells'][m]}")
            if acc[s]["skill"].get(m) else "-")
        row(f"{label} mean absolute error", lambda s, m=metric: f"{100 * acc[s]['mae'][m]:.1f} pp")
    row("mean Kendall tau over the shared-autonomy methods (all methods)",
        lambda s: f"{acc[s]['mean_kendall_tau_sa']:.2f} ({acc[s]['mean_kendall_tau_all_methods']:.2f})")
    row(f"pooled decision at a {pct(BUDGET)} budget: the same pick",
        lambda s: "yes" if (acc[s]["decision"]["pooled"] or {}).get("same_pick") else "no")
    row("tasks with the same pick", lambda s: f"{acc[s]['decision']['tasks_same_pick']}/{len(tasks)}")
    return lines


def report(sides: dict[str, list[dict]], runs: list[dict]) -> str:
    """Markdown: how it ran, each side's gate and accuracy, and every cell side by side."""
    checked = {s: side_accuracy(rows) for s, rows in sides.items()}
    tasks = sorted({r["variant"] for r in sides["real"]})
    lines = ["# The real column: the fit-distance prediction on the proxy scene and on the real LIBERO-PRO tasks", "",
             "Generated by `python -m saps_mjx.experiments.proxy.real_column --report`. The same study on both "
             "scenes: the shipped input calibration of libero-pro, the stand-in's near_sight_m carried over from "
             "the distance study, the human operator, the pre-registered seed, 25 episodes per cell. The per-task "
             "constants were fitted on the proxy scene and are carried to the real tasks as they are. Nothing was "
             "fitted to either side's shared-autonomy numbers.", "",
             f"Tasks on the real side: {len(tasks)} ({', '.join(tasks)}). Both sides are compared on these tasks only.",
             "", "| run | machine | tasks | episodes | env steps | workers | wall s |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['side']} | {r.get('machine', '')} | {', '.join(r['variants'])} | {r['episodes']} | {r['env_steps']} | {r['workers']} | "
                     f"{r['wall_s']} |")
    expert_tasks = tasks_teleop_can_do(checked["real"]["gate"])
    lines += ["", "## Gate and accuracy", ""]
    lines += accuracy_table(checked, tasks)
    if set(expert_tasks) != set(tasks):
        kept = {s: [r for r in rows if r["variant"] in expert_tasks] for s, rows in sides.items()}
        lines += ["", f"On the tasks where the real side's teleoperation input passes ({', '.join(expert_tasks)}: "
                  "the scripted expert can do them there):", ""]
        lines += accuracy_table({s: side_accuracy(rows) for s, rows in kept.items()}, expert_tasks)
    gate = {s: c["gate"] for s, c in checked.items()}
    acc = {s: c["accuracy"] for s, c in checked.items()}
    lines += ["", "## Cells", "", "Study value with its n; each side's simulated value (n = 25) and whether the "
              "95% interval of (simulated - study) holds 0.", "",
              "| task | method | metric | study | proxy | real |", "|---|---|---|---|---|---|"]
    every = {s: {(c["task"], c["method"], c["metric"]): c for c in a["cells"]} for s, a in acc.items()}
    for s, g in gate.items():
        every[s].update({(c["task"], c["method"], c["metric"]): {**c, "predicted": c["simulated"],
                                                                   "covered": c["passed"]} for c in g["inputs"]})
    keys = sorted(set(every["real"]))
    for k in keys:
        p, r = every["proxy"].get(k), every["real"][k]
        fmt = lambda c: "-" if c is None else f"{pct(c['predicted'])}{'' if c['covered'] else ' (out)'}"
        lines.append(f"| {k[0]} | {k[1]} | {k[2].replace('_rate', '')} | {pct(r['study'])} | {fmt(p)} | {fmt(r)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default="", help="comma-separated tasks for this part (default: all ten)")
    ap.add_argument("--episodes", type=int, default=25, help="per cell (the paper's n)")
    ap.add_argument("--workers", type=int, default=os.cpu_count(), help="LIBERO worker processes")
    ap.add_argument("--side", choices=tuple(SCENES), default="real")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "real_column"))
    ap.add_argument("--report", action="store_true", help="join the parts in --out into report.md")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    if args.report:
        sides = {s: [r for p in sorted((out / s).glob("*.csv")) for r in read_rows(str(p))] for s in SCENES}
        tasks = {r["variant"] for r in sides["real"]}
        sides["proxy"] = [r for r in sides["proxy"] if r["variant"] in tasks]
        runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
        (out / "report.md").write_text(report(sides, runs))
        print(f"report: {out / 'report.md'}")
        return
    variants = tuple(v for v in args.variants.split(",") if v)
    rows, run = run_side(args.side, variants, args.episodes, args.workers)
    (out / args.side).mkdir(parents=True, exist_ok=True)
    for task in dict.fromkeys(r["variant"] for r in rows):
        write_rows(str(out / args.side / f"{task}.csv"), [r for r in rows if r["variant"] == task])
    with open(out / "runs.jsonl", "a") as f:
        f.write(json.dumps(run) + "\n")
    print(json.dumps(run))


if __name__ == "__main__":
    main()
