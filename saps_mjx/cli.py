"""The ``saps-mjx`` command: run studies, list what exists, benchmark the engine."""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import os
import pathlib
import sys

PROG = "saps-mjx"


def offscreen_gl() -> None:
    """Choose EGL for offscreen rendering (no display) where the machine has it; mujoco reads
    MUJOCO_GL once, at import. Without an EGL library it is left alone, as forcing it would break
    ``import mujoco`` itself."""
    import ctypes.util

    if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


offscreen_gl()


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and go through CLIError."""

    def error(self, message):
        raise CLIError(message)


# ---- argument types (argparse prefixes the option name to their messages) -------------------------
def int_in(low: int, high: int = 2**31 - 1):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not low <= v <= high:
            allowed = f"an integer >= {low}" if high == 2**31 - 1 else f"an integer in [{low}, {high}]"
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return v
    return parse


def nonneg_float(upper=math.inf):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(v) or not 0 <= v <= upper:
            allowed = f"in [0, {upper:g}]" if math.isfinite(upper) else ">= 0"
            raise argparse.ArgumentTypeError(f"must be a finite number {allowed}, got {text!r}")
        return v
    return parse


def csv_list(text):
    return [t.strip() for t in text.split(",") if t.strip()]


def int_list():
    def parse(text):
        out = [int_in(1)(t) for t in csv_list(text)]
        if not out:
            raise argparse.ArgumentTypeError("give at least one positive integer")
        return out
    return parse


# ---- commands -----------------------------------------------------------------------------
def build_parser() -> Parser:
    p = Parser(prog=PROG, description="Pre-screen shared-autonomy arbitration methods with synthetic "
                                      "operators in batched MuJoCo / MJX simulation.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    r = sub.add_parser("run", help="run a study and write episodes.csv, summary.csv, report.md, manifest.json",
                       description="Run a study (default: libero-distance) and write its results folder.")
    r.add_argument("study", nargs="?", default=None, help="study name (see `saps-mjx list`)")
    r.add_argument("--episodes", type=int_in(1), help="episodes per (variant, method) cell")
    r.add_argument("--seed", type=int_in(0), help="random seed (default 0)")
    r.add_argument("--out", help="output folder (default results/STUDY)")
    r.add_argument("--backend", default="auto", choices=["auto", "mjx", "mujoco"],
                   help="physics engine: auto = MuJoCo C engine on CPU, MJX on GPU/TPU")
    r.add_argument("--batch-size", type=int_in(1),
                   help="episodes stepped at once per device (results depend on it only with MJX)")
    r.add_argument("--methods", type=csv_list, help="comma-separated subset of the study's methods")
    r.add_argument("--variants", type=csv_list, help="comma-separated subset of the scene's variants")
    r.add_argument("--k", type=nonneg_float(), help="override cosine's sigmoid steepness k")
    r.add_argument("--eps", type=nonneg_float(), help="override the activity threshold eps")
    r.add_argument("--alpha", type=nonneg_float(1.0), help="override blending's alpha")
    r.add_argument("--policy", help="policy stand-in: scripted or learned (default: the study's)")
    r.add_argument("--quiet", action="store_true", help="no progress display")

    sub.add_parser("list", help="list scenes, variants, studies, methods, operators and policies",
                   description="List scenes (with their variants), studies, methods, operators and policies.")

    b = sub.add_parser("bench", help="physics and full-loop throughput at several batch sizes",
                       description="Measure raw-physics and full-loop steps/s on this machine.")
    b.add_argument("--backend", default="auto", choices=["auto", "mjx", "mujoco", "all"])
    b.add_argument("--scene", default="pick", help="scene name, comma-separated names, or all")
    b.add_argument("--batch-sizes", type=int_list(), help="comma-separated, e.g. 64,256")
    b.add_argument("--steps", type=int_in(1), default=20, help="control steps per timed call")
    b.add_argument("--out", help="folder for bench.csv and bench.json")

    v = sub.add_parser("render", help="GIF of one episode per method side by side, and a plot of alpha",
                       description="Roll out one episode of a study's variant for each method from the same "
                                   "initial state and write episode.gif and alpha.png into --out.")
    v.add_argument("study", nargs="?", default=None, help="study name (default: libero-distance)")
    v.add_argument("--variant", help="which variant (default: the scene's first)")
    v.add_argument("--episode", type=int_in(0), default=0, help="episode index within the cell")
    v.add_argument("--methods", type=csv_list, help="comma-separated subset of the study's methods")
    v.add_argument("--seed", type=int_in(0))
    v.add_argument("--policy", help="policy stand-in: scripted or learned")
    v.add_argument("--camera", help="model camera to render from (default: its first)")
    v.add_argument("--stride", type=int_in(1), default=2, help="render every Nth control step")
    v.add_argument("--width", type=int_in(16, 1920), default=320)
    v.add_argument("--height", type=int_in(16, 1080), default=240)
    v.add_argument("--out", help="output folder (default results/STUDY/render)")

    w = sub.add_parser("sweep", help="run a parameter-grid sweep (TOML) into a resumable results store",
                       description="Expand a sweep config into one grid of arms, run it in chunks into --out "
                                   "(resuming where a previous run stopped) and write the report when complete.")
    w.add_argument("config", help="sweep config file (TOML); built-in ones are in experiments/sweeps/")
    w.add_argument("--out", help="results store (default results/sweeps/NAME)")
    w.add_argument("--backend", default="auto", choices=["auto", "mjx", "mujoco"])
    w.add_argument("--batch-size", type=int_in(1),
                   help="episodes per device per call; a chunk is that x the devices (both fixed once a store exists)")
    w.add_argument("--budget", type=nonneg_float(1.0),
                   help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                        "config's budget, else 0.3)")
    w.add_argument("--coordinator", help="host:port of process 0, to run across hosts with jax.distributed")
    w.add_argument("--num-processes", type=int_in(1), default=1)
    w.add_argument("--process-id", type=int_in(0), default=0)
    w.add_argument("--quiet", action="store_true", help="no progress display")

    rp = sub.add_parser("report", help="statistics, plots and a pre-screening recommendation for results",
                        description="Write report.md with PNGs (parameter curves, heatmaps, Pareto front, "
                                    "per-operator-type breakdown) and the recommendation for an intervention "
                                    "budget, from a run's or a sweep's results folder.")
    rp.add_argument("results", help="a results folder (episodes.csv) or a sweep store")
    rp.add_argument("--budget", type=nonneg_float(1.0), default=0.3,
                    help="intervention-rate budget for the recommendation (fraction of steps)")

    t = sub.add_parser("train-policy", help="behaviour-clone the learned policy stand-in from expert demos",
                       description="Collect expert demos in the training layout and fit the chunked MLP "
                                   "policy; writes saps_mjx/weights/SCENE_bc.msgpack (or --out).")
    t.add_argument("--scene", default="pick")
    t.add_argument("--demos", type=int_in(1), default=400, help="demonstration episodes")
    t.add_argument("--steps", type=int_in(1), default=6000, help="optimiser steps")
    t.add_argument("--seed", type=int_in(0), default=0)
    t.add_argument("--out", help="weights file to write (default: the shipped one)")
    return p


def _study_from_args(args):
    from experiments import DEFAULT_STUDY, get_study

    study = get_study(args.study or DEFAULT_STUDY)
    changes = {}
    if args.episodes is not None:
        changes["episodes"] = args.episodes
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.policy is not None:
        changes["policy"], changes["policy_params"] = args.policy, {}
    if args.variants:
        changes["variants"] = tuple(args.variants)
    methods = study.methods
    if args.methods:
        by_label = {m.display: m for m in methods}
        unknown = [m for m in args.methods if m not in by_label]
        if unknown:
            raise CLIError(f"--methods: unknown method {unknown[0]!r} in study {study.name!r}; "
                           f"choose from {', '.join(by_label)}")
        methods = tuple(by_label[m] for m in args.methods)
    overrides = {f: getattr(args, f) for f in ("k", "eps", "alpha") if getattr(args, f) is not None}
    if overrides:
        methods = tuple(m.with_params(**overrides) for m in methods)
    changes["methods"] = methods
    return study.replace(**changes).validated()


def _manifest(study, info, argv) -> dict:
    from saps_mjx.bench import machine, versions

    return {"study": study.name, "scene": study.scene, "episodes": study.episodes, "seed": study.seed,
            "config": study.to_dict(), "versions": versions(), "machine": machine(),
            "device": machine()["device"], "command": " ".join([PROG] + argv),
            "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **info}


def cmd_run(args, argv) -> int:
    from saps_mjx.files import check_writable_dir

    study = _study_from_args(args)
    out = check_writable_dir(args.out or os.path.join("results", study.name))
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    from saps_mjx.evaluate import run_study
    from saps_mjx.files import write_csv, write_json
    from saps_mjx.report import format_summary_table, write_report

    from scenes import get_scene

    console = Console(stderr=True)
    n_variants = len(study.variants) if study.variants is not None else len(get_scene(study.scene).variants)
    n_cells = len(study.methods) * n_variants
    console.print(f"[bold]{study.name}[/]: {n_cells} cells x {study.episodes} episodes on scene "
                  f"{study.scene!r} -> {out}")
    if args.quiet:
        rows, info = run_study(study, backend=args.backend, batch_size=args.batch_size)
    else:
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      TextColumn("eta"), TimeRemainingColumn(), console=console, transient=False) as bar:
            task = bar.add_task("compiling + rolling out", total=None)
            rows, info = run_study(study, backend=args.backend, batch_size=args.batch_size,
                                   on_progress=lambda done, total: bar.update(
                                       task, completed=done, total=total, description="episodes"))
    manifest = _manifest(study, info, argv)
    # An older run's manifest would make a half-rewritten folder look complete: drop it first.
    (out / "manifest.json").unlink(missing_ok=True)
    write_csv(out / "episodes.csv", rows)
    result = write_report(out, rows, manifest)
    write_json(out / "manifest.json", manifest)  # written last: its presence marks a complete folder
    Console(width=None if sys.stdout.isatty() else 120).print(format_summary_table(result["summary"]))
    from saps_mjx.report import chain_section
    for text in chain_section(rows)[1:2]:
        console.print(text)
    for t in result["tests"]:
        console.print(f"  {t['method']:>10} vs {t['baseline']}: success {t['success_rate']:.1%} vs "
                      f"{t['baseline_success_rate']:.1%}, McNemar one-sided p = {t['mcnemar_p_greater']:.2g}")
    console.print(f"backend {info['backend']}, {info['episodes_total']} episodes in {info['wall_s']:.1f} s "
                  f"(compile {info['compile_s']:.1f} s). Results: {out}/report.md")
    return 0


def cmd_list(args, argv) -> int:
    from rich.console import Console

    from experiments import STUDIES
    from operators import OPERATORS
    from saps_mjx.arbitration import METHODS
    from saps_mjx.policies import POLICIES
    from scenes import SCENES, get_scene

    c = Console()
    c.print("[bold]scenes[/]")
    for name in SCENES:
        s = get_scene(name)
        c.print(f"  {name}: {s.description} (horizon {s.horizon} steps at {1 / s.ctrl_dt:g} Hz)")
        for v in s.variants:
            c.print(f"    - {v.name}  ({v.distance_m:.3f} m)  {v.description}")
    c.print("[bold]studies[/]")
    for name, st in STUDIES.items():
        c.print(f"  {name}: {st.description} [{', '.join(m.display for m in st.methods)}]")
    c.print("[bold]methods[/]  " + ", ".join(METHODS))
    c.print("[bold]operators[/]  " + ", ".join(OPERATORS))
    c.print("[bold]policies[/]  " + ", ".join(POLICIES))
    return 0


def cmd_bench(args, argv) -> int:
    from rich.console import Console

    from saps_mjx import bench
    from saps_mjx.evaluate import default_backend_name
    from scenes import get_scene

    from scenes import SCENES

    scenes = list(SCENES) if args.scene == "all" else csv_list(args.scene)
    for name in scenes:
        get_scene(name)  # validates the name
    out = None
    if args.out:
        from saps_mjx.files import check_writable_dir
        out = check_writable_dir(args.out)
    backends = ["mujoco", "mjx"] if args.backend == "all" else [
        default_backend_name() if args.backend == "auto" else args.backend]
    c = Console(width=None if sys.stdout.isatty() else 120)
    c.print(bench.versions())
    c.print(bench.machine())
    rows = []
    for be, scene in [(be, scene) for be in backends for scene in scenes]:
        for batch in args.batch_sizes or bench.default_batches():
            try:
                rows.append(bench.bench_one(be, scene, batch, args.steps))
            except Exception as exc:  # the device ran out of memory: larger batches will too
                if not bench.is_out_of_memory(exc):
                    raise
                c.print(f"  {be} {scene} batch {batch}: does not fit ({str(exc).splitlines()[0][:120]}); stopping here")
                break
            c.print(f"  {be} {scene} batch {batch}: loop {rows[-1]['loop_physics_steps_per_s']:,.0f} physics steps/s")
    if not rows:
        raise CLIError("--batch-sizes: no batch size fitted in memory")
    c.print(bench.format_rows(rows))
    c.print(bench.summary_line(rows))
    if out is not None:
        from saps_mjx.files import atomic_write_bytes, write_csv, write_json
        write_csv(out / "bench.csv", rows)
        atomic_write_bytes(out / "bench.png", bench.plot_throughput(rows))
        write_json(out / "bench.json", {"rows": rows, "versions": bench.versions(), "machine": bench.machine()})
    return 0


def cmd_render(args, argv) -> int:
    from saps_mjx import render
    from saps_mjx.files import atomic_write_bytes, check_writable_dir
    from scenes import get_scene

    for name in ("episodes", "variants", "batch_size", "k", "eps", "alpha"):
        setattr(args, name, None)
    study = _study_from_args(args)
    scene = get_scene(study.scene)
    variant = args.variant or scene.variants[0].name
    scene.select_variants([variant])  # validates the name
    if args.width > scene.model.vis.global_.offwidth or args.height > scene.model.vis.global_.offheight:
        raise CLIError(f"--width/--height: at most {scene.model.vis.global_.offwidth}x"
                       f"{scene.model.vis.global_.offheight} for scene {scene.name!r}")
    out = check_writable_dir(args.out or os.path.join("results", study.name, "render"))
    labels, trace = render.record(study, variant, args.episode)
    frames = render.render_frames(scene, labels, trace, stride=args.stride, width=args.width,
                                  height=args.height, camera=args.camera)
    atomic_write_bytes(out / "alpha.png", render.alpha_plot(labels, trace, scene.ctrl_dt))
    atomic_write_bytes(out / "episode.gif", render.gif_bytes(frames, fps=1 / (scene.ctrl_dt * args.stride)))
    print(f"wrote {out / 'episode.gif'} ({len(frames)} frames, {', '.join(labels)}) and {out / 'alpha.png'}")
    return 0


def _progress_bar(console, quiet):
    """(context manager, on_progress callback): a rich bar with an ETA, or nothing when quiet."""
    import contextlib

    if quiet:
        return contextlib.nullcontext(), None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("eta"), TimeRemainingColumn(), console=console, transient=False)
    task = bar.add_task("compiling + rolling out", total=None)
    return bar, lambda done, total: bar.update(task, completed=done, total=total, description="episodes")


def cmd_sweep(args, argv) -> int:
    from rich.console import Console

    from saps_mjx import sweep
    from saps_mjx.report import write_report

    config, study = sweep.load(args.config)
    budget = args.budget if args.budget is not None else config.get("budget", 0.3)
    if args.num_processes > 1 or args.coordinator:
        if not args.coordinator or args.process_id >= args.num_processes:
            raise CLIError("--coordinator/--num-processes/--process-id: give all three, with process-id < num-processes")
        import jax
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    out = pathlib.Path(args.out or os.path.join("results", "sweeps", study.name))
    console = Console(stderr=True)
    console.print(f"[bold]{study.name}[/]: {len(study.methods)} arms on scene {study.scene!r}, "
                  f"{study.episodes} episodes per cell -> {out}")
    bar, on_progress = _progress_bar(console, args.quiet)
    with bar:
        status = sweep.run(study, out, backend=args.backend, batch_size=args.batch_size, on_progress=on_progress,
                           process_index=args.process_id, process_count=args.num_processes)
    console.print(f"chunks {status['chunks_done']}/{status['chunks_total']} in the store "
                  f"({status['resumed_from']} were there already)")
    if not status["complete"]:
        console.print("other processes' chunks are still missing: run again (or wait for them) to finish")
        return 0
    store = sweep.Store(out)
    rows = store.rows()
    manifest = {"study": study.name, "scene": study.scene, "episodes": study.episodes, "seed": study.seed,
                "config": config, "fingerprint": sweep.fingerprint(study), "command": " ".join([PROG] + argv),
                "budget": budget, **_machine_info(),
                **{k: status[k] for k in ("batch_size", "episodes_total", "chunks_total") if k in status}}
    (out / "manifest.json").unlink(missing_ok=True)
    from saps_mjx.files import write_csv, write_json
    write_csv(out / "episodes.csv", rows)
    from saps_mjx.sweep_report import write_sweep_report
    write_report(out / "per-variant", rows, manifest)
    result = write_sweep_report(out, rows, manifest, budget=budget)
    write_json(out / "manifest.json", manifest)  # last: its presence marks a complete folder
    _print_recommendation(console, result["recommendation"])
    print(f"sweep complete: {len(rows)} episodes; report {out / 'report.md'}")
    return 0


def _print_recommendation(console, rec: dict) -> None:
    best = rec.get("best")
    if not best:
        console.print(f"no arm stays within the intervention budget {rec['budget']:.0%}")
        return
    same = [a["arm"] if isinstance(a, dict) else str(a) for a in rec.get("indistinguishable", [])]
    console.print(f"best within an intervention budget of {rec['budget']:.0%}: [bold]{best.get('arm')}[/] "
                  f"(success {best.get('success_rate', float('nan')):.1%}); statistically indistinguishable: "
                  f"{', '.join(same[:8]) or 'none'}{' ...' if len(same) > 8 else ''}")


def cmd_report(args, argv) -> int:
    from rich.console import Console

    from saps_mjx import sweep
    from saps_mjx.files import read_csv
    from saps_mjx.report import write_report
    from saps_mjx.sweep_report import write_sweep_report

    root = pathlib.Path(args.results)
    episodes = root / "episodes.csv"
    if episodes.is_file():
        rows = read_csv(episodes)
        for r in rows:
            r["success"], r["diverged"] = bool(r["success"]), bool(r["diverged"])
    elif sweep.Store(root).done_chunks():
        rows = sweep.Store(root).rows()  # an unfinished sweep: report what is there
    else:
        raise CLIError(f"RESULTS {root}: no episodes.csv and no sweep chunks there")
    if not rows:
        raise CLIError(f"RESULTS {root}: no episodes")
    manifest_path = root / "manifest.json"
    import json
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {"study": root.name}
    write_report(root / "per-variant", rows, manifest)
    result = write_sweep_report(root, rows, manifest, budget=args.budget)
    _print_recommendation(Console(stderr=True), result["recommendation"])
    print(f"wrote {root / 'report.md'} ({len(rows)} episodes)")
    return 0


def _machine_info() -> dict:
    from saps_mjx.bench import machine, versions

    return {"versions": versions(), "machine": machine(), "device": machine()["device"],
            "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}


def cmd_train_policy(args, argv) -> int:
    from saps_mjx import learned
    from scenes import get_scene

    get_scene(args.scene)  # validates the name
    out = args.out or learned.weights_path(args.scene)
    bundle = learned.train(learned.TrainConfig(scene=args.scene, demos=args.demos, steps=args.steps,
                                               seed=args.seed), log=lambda m: print(m, file=sys.stderr))
    learned.save_bundle(out, bundle)
    print(f"wrote {out} (final loss {bundle['final_loss']:.4f})")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    try:
        args = build_parser().parse_args(argv)
        commands = {"run": cmd_run, "list": cmd_list, "bench": cmd_bench, "render": cmd_render, "sweep": cmd_sweep, "report": cmd_report,
                    "train-policy": cmd_train_policy}
        return commands[args.command](args, argv)
    except CLIError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # validation errors from configs, scenes, models
        print(f"{PROG}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; no results were written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
