"""The real column: a LIBERO-PRO prediction of validate run again on the real tasks, beside the proxy's.

``saps-mjx validate`` predicts every LIBERO-PRO cell on the project's ``libero-pro`` scene. This runs
the same prediction study (its shipped calibration applied as validate applied it, 25 episodes per
cell, the pre-registered seed, so each episode's key is the proxy's) on the real LIBERO-PRO tasks
(``libero-pro-real``, host backend) and puts both scenes' input gate, coverage, error, skill, rank and
decision agreement side by side. Each protocol (:data:`PROTOCOLS`) has its own folder:

- ``fit-distance`` (``real_column/``): the scripted stand-in of ``libero-pro-human`` with the shipped
  input calibration and ``near_sight_m`` carried over from the distance study;
- ``inputs-g3`` (``real_column_g3/``): G3, ``libero-pro-human-goal-choice-3`` (the steered goal-choice
  stand-in, the restoring human operator) with its shipped input calibration;
- ``inputs-g5`` (``real_column_g5/``): the default model G5, ``libero-pro-human-goal-choice-5`` (G3 with
  the carried correction and the operator's authority-dependent hold) with its shipped input calibration.

The calibrated per-task constants were fitted on the proxy scene; they are carried to the real tasks
by task name, as they are. That is the point of the comparison: the same simulated pi0.5 and operator
on both scenes, so a difference is the scene's. The real side's input gate says whether the inputs
fitted on the proxy still hold on the real tasks.

Runs in parts (a task subset per call; each task's rows go to ``OUT/<side>/<task>.csv`` as soon as
that task's episodes are done), then ``--report`` joins them::

    LIBERO_CONFIG_PATH=$(mktemp -d) python -m saps_mjx.experiments.proxy.real_column --protocol inputs-g3 \\
        --variants swap_juice --workers 16
    python -m saps_mjx.experiments.proxy.real_column --protocol inputs-g3 --side proxy
    python -m saps_mjx.experiments.proxy.real_column --protocol inputs-g3 --report
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import signal
import sys
import time

from saps_mjx.experiments.proxy.proxy_check import read_rows, write_rows

HERE = pathlib.Path(__file__).resolve().parent
FITTED_ROOT = HERE.parent / "calibrations" / "fitted"
SCENES = {"proxy": "libero-pro", "real": "libero-pro-real"}
# The plan names the study as it was called when it ran: "libero-pro" was then the scripted stand-in's
# study, which is "libero-pro-scripted" now that "libero-pro" runs the goal-choice stand-in.
NAMED_THEN = {"libero-pro": "libero-pro-scripted"}


@dataclasses.dataclass(frozen=True)
class Protocol:
    """One validate protocol whose prediction the real column runs again: where its shipped
    calibration and pre-registration are, whether only the fit's stand-in parameters are carried over
    (validate's ``carry_over``), the folder its parts and report go to, and the report's opening."""

    fitted: str
    carry_over: bool
    folder: str
    title: str
    summary: str
    cells_of: str = ""  # the study whose paper cells are scored (default: the pre-registered one)
    # The null models' table and the episodes per cell on each side; the fit-distance report was
    # kept before either existed and keeps its form, so that it still regenerates from its rows.
    detailed: bool = True

    def preregistration(self) -> dict:
        return json.loads((FITTED_ROOT / self.fitted / "preregistration.json").read_text())

    def calibration_file(self) -> pathlib.Path:
        """The input calibration the pre-registered run applied, which a later version may share with an
        earlier one (G5 runs on G3's), found beside this file whether the project is a checkout or
        installed."""
        named = self.preregistration()["calibration"].get("file", "")
        if not named:  # the plan's own run calibrated, into its own folder
            return FITTED_ROOT / self.fitted / "calibration.json"
        return FITTED_ROOT / pathlib.PurePosixPath(named).relative_to("experiments/calibrations/fitted")

    @property
    def budget(self) -> float:
        return float(self.preregistration()["budget"])


PROTOCOLS = {
    "fit-distance": Protocol(
        "libero-pro-fit-distance", True, "real_column", cells_of="libero-pro-human", detailed=False,
        title="The real column: the fit-distance prediction on the proxy scene and on the real LIBERO-PRO tasks",
        summary="The same study on both scenes: the shipped input calibration of libero-pro, the stand-in's "
                "near_sight_m carried over from the distance study, the human operator, the pre-registered seed, "
                "25 episodes per cell. The per-task constants were fitted on the proxy scene and are carried to the "
                "real tasks as they are. Nothing was fitted to either side's shared-autonomy numbers."),
    "inputs-g3": Protocol(
        "libero-pro-human-goal-choice-3", False, "real_column_g3",
        # the title its kept report was written with, when G3 was the default
        title="The real column of the default model G3: its inputs-protocol prediction on the proxy scene and on "
              "the real LIBERO-PRO tasks",
        summary="The same study on both scenes: libero-pro-human-goal-choice-3 (the goal-choice stand-in steered "
                "by the hand's motion its own command does not explain, the human operator who lets go on progress "
                "and restores an undone stage) with its shipped input calibration (pi0.5's and teleoperation's "
                "success) and the pre-registered seed, so each episode's key is the proxy's. The per-task constants were "
                "fitted on the proxy scene and are carried to the real tasks as they are. Nothing was fitted to either "
                "side's shared-autonomy numbers."),
    "inputs-g5": Protocol(
        "libero-pro-human-goal-choice-5", False, "real_column_g5",
        title="The real column of the default model G5: its inputs-protocol prediction on the proxy scene and on "
              "the real LIBERO-PRO tasks",
        summary="The same study on both scenes: libero-pro-human-goal-choice-5 (G3's steered goal-choice stand-in "
                "with a correction carried to the next stage, and the restoring human operator whose hold lasts "
                "longer the less of the robot's motion its own command made) with its shipped input calibration "
                "(pi0.5's and teleoperation's success) and the pre-registered seed, so each episode's key is the "
                "proxy's. The per-task constants were fitted on the proxy scene and are carried to the real tasks "
                "as they are. Nothing was fitted to either side's shared-autonomy numbers."),
}


def prediction_study(scene: str, episodes: int, protocol: str = "fit-distance"):
    """``protocol``'s prediction study on ``scene``: what validate ran, scene aside."""
    from saps_mjx.sim.calibration_file import apply_calibration, carried_over, read_calibration
    from saps_mjx.experiments import get_study

    proto = PROTOCOLS[protocol]
    prereg = proto.preregistration()
    study = get_study(NAMED_THEN.get(prereg["study"], prereg["study"])).replace(episodes=episodes, seed=prereg["seed"])
    record = read_calibration(proto.calibration_file())
    if proto.carry_over:
        record = carried_over(record, study)
    return apply_calibration(study, record).replace(scene=scene).validated()


def machine() -> str:
    import jax
    import mujoco

    return (f"{os.cpu_count()} cores, Python {platform.python_version()}, jax {jax.__version__}, "
            f"mujoco {mujoco.__version__}")


def run_one(study, side: str, workers: int) -> tuple[list[dict], dict]:
    """``study``'s episodes on ``side``'s scene and where the real side's time went; the real side on
    LIBERO workers of its own, started and closed here. A second real task in the same process still
    stalled before its first environment, with workers of its own too, so run the real side one task
    per call."""
    from saps_mjx.rollout.run import run_study
    from saps_mjx.core.run_settings import RunSettings

    if side != "real":
        return run_study(study)[0], {}
    from saps_mjx.backends.host_backend import HostBackend
    from saps_mjx.scenes import get_scene

    backend = HostBackend(get_scene(SCENES[side]), n_workers=workers)
    try:
        rows, info = run_study(study, settings=RunSettings(backend=backend))
    finally:
        backend.close()
    return rows, time_spent(rows, info, workers)


def time_spent(rows: list[dict], info: dict, workers: int) -> dict:
    """Where a real run's rollout time went: waiting for the environments (the rest is the controller
    and the loop), and how busy the slots were (episode steps over lockstep steps times slots; below 1
    where slots wait for the last long episodes)."""
    steps, lockstep = sum(int(float(r["steps"])) for r in rows), info.get("host_control_steps", 0)
    return {"rollout_s": info["wall_s"], "env_wait_s": info.get("physics_s"), "control_steps": lockstep,
            "slots_busy": round(steps / (lockstep * max(1, workers)), 3) if lockstep else None}


def part_of(study, variants: tuple[str, ...], methods: tuple[str, ...]):
    """``study`` cut to the tasks and methods (display labels) of one part, checked before any episode
    runs: an unknown name is a one-line error naming the option and what is allowed."""
    unknown = [v for v in variants if v not in study.variants]
    if unknown:
        raise SystemExit(f"--variants: unknown task {unknown[0]!r}; choose from {', '.join(study.variants)}")
    by_label = {m.display: m for m in study.methods}
    unknown = [m for m in methods if m not in by_label]
    if unknown:
        raise SystemExit(f"--methods: unknown method {unknown[0]!r}; choose from {', '.join(by_label)}")
    return study.replace(variants=variants or study.variants,
                         methods=tuple(by_label[m] for m in methods) if methods else study.methods).validated()


def part_name(task: str, study, methods: tuple[str, ...]) -> str:
    """The file a part's rows go to: the task, and the methods when the part holds only some of them."""
    return task if not methods or len(methods) == len(study.methods) else f"{task}--{'-'.join(methods)}"


def run_side(side: str, variants: tuple[str, ...], episodes: int, workers: int, protocol: str = "fit-distance",
             on_task=lambda rows, run: None, methods: tuple[str, ...] = ()) -> tuple[list[dict], dict]:
    """``protocol``'s study on ``side``'s scene, one task after another (``methods``: only these of its
    methods); ``on_task(rows, run)`` gets each task's episodes and run record as it ends, so that a run
    cut short keeps what finished. Returns every episode and the whole run's record."""
    study = part_of(prediction_study(SCENES[side], episodes, protocol), variants, methods)
    tasks = study.variants
    record = lambda rows, tasks, wall: {
        "machine": machine(), "protocol": protocol, "side": side, "variants": list(tasks), "episodes": len(rows),
        "wall_s": round(wall, 1), "env_steps": sum(int(float(r["steps"])) for r in rows),
        "workers": workers if side == "real" else 0, "seed": study.seed,
        **({"methods": list(methods)} if methods else {})}
    start, rows = time.perf_counter(), []
    for task in tasks:
        # One task at a time: an episode's key comes from (seed, the scene's variant index, episode),
        # not from the method or the part, so these are the episodes of a run over every task and method.
        t0 = time.perf_counter()
        done, spent = run_one(study.replace(variants=(task,)).validated(), side, workers)
        on_task(done, {**record(done, (task,), time.perf_counter() - t0), **spent})
        rows += done
    return rows, record(rows, tasks, time.perf_counter() - start)


def side_accuracy(rows: list[dict], protocol: str = "fit-distance") -> dict:
    from saps_mjx.analyses import claims_check
    from saps_mjx.experiments.claims import CELLS

    proto = PROTOCOLS[protocol]
    cells = CELLS[proto.cells_of or proto.preregistration()["study"]](())
    return {"gate": claims_check.input_gate(cells, rows),
            "accuracy": claims_check.accuracy(cells, rows, proto.budget)}


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def tasks_teleop_can_do(gate: dict) -> list[str]:
    """Tasks whose teleoperation input passes the gate: where the scripted expert can do the task."""
    return sorted(i["task"] for i in gate["inputs"] if i["method"] == "teleop" and i["passed"])


def accuracy_table(checked: dict[str, dict], tasks, budget: float) -> list[str]:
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
    row(f"pooled decision at a {pct(budget)} budget: the same pick",
        lambda s: "yes" if (acc[s]["decision"]["pooled"] or {}).get("same_pick") else "no")
    row("tasks with the same pick", lambda s: f"{acc[s]['decision']['tasks_same_pick']}/{len(tasks)}")
    return lines


def episodes_per_cell(rows: list[dict]) -> str:
    """The episodes of each (task, method) cell: one number, or the range where cells differ."""
    counts = {}
    for r in rows:
        counts[(r["variant"], r["method_name"])] = counts.get((r["variant"], r["method_name"]), 0) + 1
    low, high = min(counts.values()), max(counts.values())
    return str(low) if low == high else f"{low}-{high}"


def skill_table(checked: dict[str, dict]) -> list[str]:
    """Markdown rows: success's score under the model and each null, per side, and the skill against the best."""
    lines = ["| success | score | proxy | real |", "|---|---|---|---|"]
    skill = {s: c["accuracy"]["skill"]["success_rate"] for s, c in checked.items()}
    for score, label, fmt in (("mae", "mean absolute error", lambda x: f"{100 * x:.1f} pp"),
                              ("log_score", "log score (mean -log P of the study's value)", lambda x: f"{x:.2f}")):
        lines.append(f"| model | {label} | {fmt(skill['proxy'][score]['model'])} | {fmt(skill['real'][score]['model'])} |")
        for null in skill["real"][score]["nulls"]:
            lines.append(f"| null {null} | {label} | {fmt(skill['proxy'][score]['nulls'][null])} | "
                         f"{fmt(skill['real'][score]['nulls'][null])} |")
        lines.append(f"| skill against the best null ({skill['real'][score]['best_null']}) | {label} | "
                     f"{skill['proxy'][score]['skill']:+.2f} | {skill['real'][score]['skill']:+.2f} |")
    return lines


def report(sides: dict[str, list[dict]], runs: list[dict], protocol: str = "fit-distance") -> str:
    """Markdown: how it ran, each side's gate and accuracy, and every cell side by side."""
    proto = PROTOCOLS[protocol]
    checked = {s: side_accuracy(rows, protocol) for s, rows in sides.items()}
    tasks = sorted({r["variant"] for r in sides["real"]})
    lines = [f"# {proto.title}", "",
             f"Generated by `python -m saps_mjx.experiments.proxy.real_column"
             f"{'' if protocol == 'fit-distance' else ' --protocol ' + protocol} --report`. {proto.summary}", "",
             f"Tasks on the real side: {len(tasks)} ({', '.join(tasks)}). Both sides are compared on these tasks only.",
             "", "| run | machine | tasks | episodes | env steps | workers | wall s |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['side']} | {r.get('machine', '')} | {', '.join(r['variants'])} | {r['episodes']} | {r['env_steps']} | {r['workers']} | "
                     f"{r['wall_s']} |")
    if proto.detailed:
        lines += ["", "Episodes per cell: " + "; ".join(f"{s} {episodes_per_cell(rows)}" for s, rows in sides.items())
                  + " (the protocol's n is 25; fewer are its first episodes, the same keys)."]
    expert_tasks = tasks_teleop_can_do(checked["real"]["gate"])
    lines += ["", "## Gate and accuracy", ""]
    lines += accuracy_table(checked, tasks, proto.budget)
    if proto.detailed:
        lines += ["", "Success against the null models, per side over these tasks (the nulls use the study's "
                  "inputs alone, so they are the same on both sides):", ""] + skill_table(checked)
    if set(expert_tasks) != set(tasks):
        kept = {s: [r for r in rows if r["variant"] in expert_tasks] for s, rows in sides.items()}
        lines += ["", f"On the tasks where the real side's teleoperation input passes ({', '.join(expert_tasks)}: "
                  "the scripted expert can do them there):", ""]
        kept_checked = {s: side_accuracy(rows, protocol) for s, rows in kept.items()}
        lines += accuracy_table(kept_checked, expert_tasks, proto.budget)
        if proto.detailed:
            lines += [""] + skill_table(kept_checked)
    gate = {s: c["gate"] for s, c in checked.items()}
    acc = {s: c["accuracy"] for s, c in checked.items()}
    n_sim = "at the episodes per cell above" if proto.detailed else "(n = 25)"
    lines += ["", "## Cells", "", f"Study value with its n; each side's simulated value {n_sim} and whether the "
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


def read_sides(out: pathlib.Path) -> dict[str, list[dict]]:
    """Both sides' kept rows in ``out``, the proxy's on the real side's tasks only."""
    sides = {s: [r for p in sorted((out / s).glob("*.csv")) for r in read_rows(str(p))] for s in SCENES}
    tasks = {r["variant"] for r in sides["real"]}
    sides["proxy"] = [r for r in sides["proxy"] if r["variant"] in tasks]
    return sides


def methods_missing(sides: dict[str, list[dict]], study) -> str:
    """The first task of a side whose rows lack some of the study's methods, said in words; "" if none."""
    wanted = [m.display for m in study.methods]
    for side, rows in sides.items():
        for task in sorted({r["variant"] for r in rows}):
            have = {r["method_name"] for r in rows if r["variant"] == task}
            lacking = [m for m in wanted if m not in have]
            if lacking:
                return f"{side} side, task {task}: no {', '.join(lacking)} episodes"
    return ""


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", choices=tuple(PROTOCOLS), default="fit-distance",
                    help="whose prediction to run again (each has its own default --out)")
    ap.add_argument("--variants", default="", help="comma-separated tasks for this part (default: all ten)")
    ap.add_argument("--methods", default="", help="comma-separated methods for this part (default: all; a long "
                    "task can run in parts this way, each to its own file)")
    ap.add_argument("--episodes", type=int, default=25, help="per cell (the paper's n)")
    ap.add_argument("--workers", type=int, default=os.cpu_count(), help="LIBERO worker processes")
    ap.add_argument("--side", choices=tuple(SCENES), default="real")
    ap.add_argument("--out", default="", help="the parts' folder (default: the protocol's, beside this file)")
    ap.add_argument("--report", action="store_true", help="join the parts in --out into report.md")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out or HERE / PROTOCOLS[args.protocol].folder)
    if args.report:
        runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
        sides = read_sides(out)
        missing = methods_missing(sides, prediction_study(SCENES["proxy"], args.episodes, args.protocol))
        if missing:
            raise SystemExit(f"--report: {missing}; the report scores whole tasks (its gate needs the policy "
                             "alone and teleoperation), so run that task's other methods first")
        (out / "report.md").write_text(report(sides, runs, args.protocol))
        print(f"report: {out / 'report.md'}")
        return
    variants = tuple(v for v in args.variants.split(",") if v)
    methods = tuple(m for m in args.methods.split(",") if m)
    whole = prediction_study(SCENES[args.side], args.episodes, args.protocol)
    part_of(whole, variants, methods)  # the names are checked before anything is written
    (out / args.side).mkdir(parents=True, exist_ok=True)
    # A run stopped by a time limit (SIGTERM) still closes its LIBERO workers on the way out, so that
    # none of them keeps the machine's cores busy for the next part.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit("real_column: stopped (SIGTERM); finished tasks are kept"))

    def keep(rows, run):
        write_rows(str(out / args.side / f"{part_name(run['variants'][0], whole, methods)}.csv"), rows)
        with open(out / "runs.jsonl", "a") as f:
            f.write(json.dumps(run) + "\n")
        print(json.dumps(run), flush=True)

    run_side(args.side, variants, args.episodes, args.workers, args.protocol, on_task=keep, methods=methods)


if __name__ == "__main__":
    main()
