"""``saps-mjx sweep``: run a parameter grid into a resumable results store."""

from __future__ import annotations

import os
import pathlib
import sys

from saps_mjx.cli.common import (
    PROG,
    CLIError,
    backend_name,
    console,
    float_in,
    int_in,
    manifest,
    print_recommendation,
    progress_bar,
    run_settings,
    with_calibration,
)

NAME = "sweep"


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="run a parameter-grid sweep (TOML) into a resumable results store",
                       description="Expand a sweep config into one grid of arms, run it in chunks into --out "
                                   "(resuming where a previous run stopped) and write the report when complete.")
    p.add_argument("config", help="sweep config file (TOML); built-in ones are in experiments/sweeps/")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="change one field of the config (TOML value; dotted keys for tables, e.g. "
                        "episodes=20 or screen.confidence=0.9); repeatable")
    p.add_argument("--out", help="results store (default results/sweeps/NAME)")
    p.add_argument("--backend", default="auto", type=backend_name(), help="auto or a backend name")
    p.add_argument("--batch-size", type=int_in(1),
                   help="episodes per device per call; a chunk is that x the devices (both fixed once a store exists)")
    p.add_argument("--budget", type=float_in(0.0, 1.0),
                   help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                        "config's budget, else 0.3)")
    p.add_argument("--coordinator", help="host:port of process 0, to run across hosts with jax.distributed")
    p.add_argument("--num-processes", type=int_in(1), default=1)
    p.add_argument("--process-id", type=int_in(0), default=0)
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def sweep_config(args):
    """A sweep config file's table, its study (with ``--calibration``) and the budget (``--budget`` first)."""
    from saps_mjx import sweep
    from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

    config, study = sweep.load(args.config, args.settings)
    budget = args.budget if args.budget is not None else config.get("budget", DEFAULT_BUDGET)
    return config, with_calibration(study, args.calibration), budget


def run(args, argv) -> int:
    from saps_mjx import sweep

    config, study, budget = sweep_config(args)
    if args.num_processes > 1 or args.coordinator:
        if not args.coordinator or args.process_id >= args.num_processes:
            raise CLIError("--coordinator/--num-processes/--process-id: give all three, with process-id < num-processes")
        import jax
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    out = pathlib.Path(args.out or os.path.join("results", "sweeps", study.name))
    err = console(stderr=True)
    err.print(f"[bold]{study.name}[/]: {len(study.methods)} arms on scene {study.scene!r}, "
              f"{study.episodes} episodes per cell -> {out}")
    bar, on_progress = progress_bar(err, args.quiet)
    try:
        with bar:
            status = sweep.run(study, out, settings=run_settings(args), on_progress=on_progress,
                               process_index=args.process_id, process_count=args.num_processes)
    except KeyboardInterrupt:
        kept = len(sweep.Store(out).done_chunks())
        print(f"{PROG}: interrupted; the {kept} finished chunks are kept in {out}: run the same command "
              f"again to resume", file=sys.stderr)
        return 130
    for index, why in status["repaired"].items():
        err.print(f"chunk {index} was damaged ({why}); set aside as .bad and run again")
    err.print(f"chunks {status['chunks_done']}/{status['chunks_total']} in the store "
              f"({status['resumed_from']} were there already)")
    if not status["complete"]:
        err.print("other processes' chunks are still missing: run again (or wait for them) to finish")
        return 0
    record = manifest(study, argv, config=config, budget=budget,
                      **{k: status[k] for k in ("fingerprint", "backend", "batch_size", "chunk_size",
                                                "episodes_total", "chunks_total")})
    result = sweep.finish(out, record, budget)
    print_recommendation(err, result["recommendation"])
    print(f"sweep complete: {result['episodes']} episodes; report {out / 'report.md'}")
    return 0
