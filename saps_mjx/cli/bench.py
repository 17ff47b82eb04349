"""``saps-mjx bench``: time physics and the full loop, or a whole study."""

from __future__ import annotations

from saps_mjx.cli.common import (
    CLIError,
    add_backend_option,
    console,
    csv_list,
    int_in,
    int_list,
)

NAME = "bench"


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="physics and full-loop throughput at several batch sizes, or of a whole study",
                       description="Measure raw-physics and full-loop steps/s on this machine; with --study, "
                                   "a whole study's episodes/s and useful physics steps/s against raw physics.")
    add_backend_option(p, extra=("all",), combinations=True,
                       help="auto, all (every backend here; with --study on a GPU also the GPU backend and the C engine "
                        "together), a backend name, or with --study a combination such as warp+mujoco")
    p.add_argument("--scene", default="pick", help="scene name, comma-separated names, or all (not with --study)")
    p.add_argument("--batch-sizes", type=int_list(), help="comma-separated, e.g. 64,256 (with --study: per device; "
                                                          "default the backend's)")
    p.add_argument("--steps", type=int_in(1), default=20, help="control steps per timed call (of raw physics)")
    p.add_argument("--study", help="time this whole study instead of fixed-length calls")
    p.add_argument("--episodes", type=int_in(1), help="episodes per cell of --study (default: the study's)")
    p.add_argument("--out", help="folder for bench.csv and bench.json (with --study: study_bench.csv/.json)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files an earlier bench wrote there (default: refuse, before any work)")


def jax_platform() -> str:
    import jax

    return jax.default_backend()


def run(args, argv) -> int:
    from saps_mjx.analyses import bench
    from saps_mjx.backends import resolve_backend_name
    from saps_mjx.backends.base import capabilities_of, physics_backends
    from saps_mjx.experiments import get_study
    from saps_mjx.io.run_metadata import machine, versions
    from saps_mjx.scenes import SCENES, get_scene

    if args.episodes is not None and args.study is None:
        raise CLIError("--episodes: only with --study")
    study = bench.study_for_bench(get_study(args.study), args.episodes) if args.study is not None else None
    # "all": the MuJoCo scenes (a host scene, e.g. real LIBERO, has no model for mujoco or mjx)
    scenes = [n for n in SCENES if not hasattr(get_scene(n), "host_adapter")] if args.scene == "all" \
        else csv_list(args.scene)
    if not scenes:
        raise CLIError(f"--scene: give a scene name, comma-separated names, or all; got {args.scene!r}")
    for name in scenes:
        SCENES.check(name)
    out = None
    if args.out:
        from saps_mjx.io.files import check_writable_dir
        from saps_mjx.io.results_folder import check_unwritten
        out = check_writable_dir(args.out)
        names = (("study_bench.csv", "study_bench.json") if study is not None
                 else ("bench.csv", "bench.png", "bench.json"))
        check_unwritten(out, names, args.overwrite, what="bench")
    from saps_mjx.rollout.run import combination

    together = combination(args.backend) is not None
    if together and study is None:
        raise CLIError(f"--backend {args.backend}: a combination is timed on a whole study (add --study)")
    backends = list(physics_backends()) if args.backend == "all" \
        else [args.backend] if together else [resolve_backend_name(args.backend)]
    c = console()
    if args.backend == "all":
        from saps_mjx.backends import warp_backend
        if not warp_backend.available():
            for name in [b for b in backends if capabilities_of(b).extra == "warp"]:  # MuJoCo Warp's kernels
                backends.remove(name)
                c.print(f"{name}: left out (warp-lang is not installed: pip install -e '.[warp]')")
    c.print(versions())
    c.print(machine())
    if study is not None:  # a whole study: one row per backend x batch
        together_here = []
        if args.backend == "all" and jax_platform() != "cpu":  # the GPU's backend and the host's cores together
            gpu_best = next(b for b in ("mjx-warp", "warp", "mjx") if b in backends)  # fastest first (docs/benchmarks.md)
            together_here = [gpu_best + "+mujoco"]
        keep = args.backend == "all" and not args.batch_sizes  # every backend here at its own batch: auto's pick
        from saps_mjx.backends import measured_choice
        rows = bench.study_rows(backends, study, args.batch_sizes or [None], args.steps, log=c.print)
        if together_here:
            if keep:  # kept before the combination runs: its slots are sized by these rates
                measured_choice.record(study.name, rows)
            rows += bench.study_rows(together_here, study, args.batch_sizes or [None], args.steps, log=c.print)
        c.print(bench.format_study_rows(rows))
        c.print(bench.fastest(rows))
        if keep:
            c.print(f"kept for --backend auto on this machine: {measured_choice.record(study.name, rows)}")
        if out is not None:
            from saps_mjx.io.files import write_csv, write_json
            write_csv(out / "study_bench.csv", rows)
            write_json(out / "study_bench.json", {"rows": rows, "versions": versions(), "machine": machine()})
        return 0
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
        from saps_mjx.io.files import atomic_write_bytes, write_csv, write_json
        write_csv(out / "bench.csv", rows)
        atomic_write_bytes(out / "bench.png", bench.plot_throughput(rows))
        write_json(out / "bench.json", {"rows": rows, "versions": versions(), "machine": machine()})
    return 0
