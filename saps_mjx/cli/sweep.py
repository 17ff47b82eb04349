"""``saps-mjx sweep``: run a parameter grid into a resumable results store."""

from __future__ import annotations

import os
import pathlib
import sys

from saps_mjx.cli.common import (
    PROG,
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
    p.add_argument("--workers", type=int_in(1), default=1,
                   help="worker processes on this machine, sharing --out (default 1); on a cluster, start "
                        "the same command on each node into a shared --out instead")
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def sweep_config(args):
    """A sweep config file's table, its study (with ``--calibration``) and the budget (``--budget`` first)."""
    from saps_mjx import sweep
    from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

    config, study = sweep.load(args.config, args.settings)
    budget = args.budget if args.budget is not None else config.get("budget", DEFAULT_BUDGET)
    return config, with_calibration(study, args.calibration), budget


def without_workers(argv: list[str]) -> list[str]:
    """``argv`` less its ``--workers N`` (or ``--workers=N``): one worker's command line."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == "--workers":
            skip = True
        elif not arg.startswith("--workers="):
            out.append(arg)
    return out


def run_workers(argv: list[str], count: int) -> int:
    """Start ``count`` workers (this command without ``--workers``, quiet) into the same store and wait
    for them all; the exit status is the first failing worker's, else 0."""
    import subprocess

    worker = [sys.executable, "-m", "saps_mjx.cli", *without_workers(argv), "--quiet"]
    procs = [subprocess.Popen(worker) for _ in range(count)]
    try:
        codes = [proc.wait() for proc in procs]
    except KeyboardInterrupt:  # the workers got it too (one process group): let them keep their chunks
        codes = [proc.wait() for proc in procs]
        print(f"{PROG}: interrupted; the finished chunks are kept: run the same command again to resume",
              file=sys.stderr)
        return 130
    return next((code for code in codes if code), 0)


def run(args, argv) -> int:
    from saps_mjx import chunk_store, sweep
    from saps_mjx.faults import EpisodeFault

    config, study, budget = sweep_config(args)
    out = pathlib.Path(args.out or os.path.join("results", "sweeps", study.name))
    err = console(stderr=True)
    err.print(f"[bold]{study.name}[/]: {len(study.methods)} arms on scene {study.scene!r}, "
              f"{study.episodes} episodes per cell -> {out}"
              + (f" with {args.workers} workers" if args.workers > 1 else ""))
    if args.workers > 1:
        sweep.opened(study, out, run_settings(args))  # refused once here, not once per worker
        return run_workers(argv, args.workers)
    bar, on_progress = progress_bar(err, args.quiet)
    try:
        with bar:
            status = sweep.run(study, out, settings=run_settings(args), on_progress=on_progress)
    except KeyboardInterrupt:
        kept = len(chunk_store.Store(out).done_chunks())
        print(f"{PROG}: interrupted; the {kept} finished chunks are kept in {out}: run the same command "
              f"again to resume", file=sys.stderr)
        return 130
    except EpisodeFault as exc:  # a user's policy failed: the chunks before it are whole and kept
        kept = len(chunk_store.Store(out).done_chunks())
        print(f"{PROG}: error: {exc}; the {kept} finished chunks are kept in {out}: run the same command "
              f"again to resume", file=sys.stderr)
        return 1
    for index, why in status["repaired"].items():
        err.print(f"chunk {index} was damaged ({why}); set aside as .bad and run again")
    err.print(f"chunks {status['chunks_done']}/{status['chunks_total']} in the store "
              f"({status['resumed_from']} were there already, {status['chunks_run']} run by this worker)")
    if not status["complete"]:
        err.print(f"nothing left to claim: {status['chunks_missing']} chunks are still with other workers, "
                  f"the last of which writes the report (if one died, run again after its lease of "
                  f"{chunk_store.LEASE_S:.0f} s)")
        return 0
    record = manifest(study, argv, config=config, budget=budget,
                      **{k: status[k] for k in ("fingerprint", "backend", "batch_size", "chunk_size",
                                                "episodes_total", "chunks_total")})
    result = sweep.finish(out, record, budget, rewrite=status["found_complete"])
    if result is None:
        err.print("the store is complete; another worker writes (or wrote) its report")
        return 0
    print_recommendation(err, result["recommendation"])
    print(f"sweep complete: {result['episodes']} episodes; report {out / 'report.md'}")
    return 0
