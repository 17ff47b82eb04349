"""``saps-mjx sweep``: run a parameter grid into a resumable results store."""

from __future__ import annotations

import os
import pathlib
import shlex
import sys

from saps_mjx.cli.common import (
    PROG,
    add_backend_option,
    add_batch_size_option,
    add_log_option,
    add_set_option,
    check_log_option,
    console,
    float_in,
    int_in,
    manifest,
    print_recommendation,
    progress_bar,
    run_settings,
    with_calibration,
)

from saps_mjx.workflows.study_run import chained

NAME = "sweep"
# The exit status of a worker that ends with chunks (or the report) still with other workers, so with no
# report of its own: EX_TEMPFAIL of BSD's sysexits.h, "a temporary failure: the user is invited to retry".
STILL_WITH_OTHERS = 75


def add_parser(sub) -> None:
    from saps_mjx.store.chunk_store import LEASE_S

    p = sub.add_parser("sweep", help="run a parameter-grid sweep (TOML) into a resumable results store",
                       description="Expand a sweep config into one grid of arms, run it in chunks into --out "
                                   "(resuming where a previous run stopped) and write the report when complete.",
                       epilog=f"exit status: 0 once the store's report is written (by this worker or another); "
                              f"{STILL_WITH_OTHERS} when chunks or the report are still with other workers, so "
                              f"no report yet (run again once they end, or use --wait); 1 when the run fails "
                              f"(finished chunks are kept); 2 for a bad config or option; 130 when interrupted")
    p.add_argument("config", help="sweep config file (TOML); built-in ones are in experiments/sweeps/")
    add_set_option(p)
    p.add_argument("--out", help="results store (default results/sweeps/NAME)")
    add_backend_option(p)
    add_batch_size_option(p, help="episodes per device per call; a chunk is that x the devices (both fixed once a "
                                   "store exists)")
    p.add_argument("--budget", type=float_in(0.0, 1.0),
                   help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                        "config's budget, else 0.3)")
    p.add_argument("--workers", type=int_in(1), default=1,
                   help="workers sharing --out (default 1): processes on this machine (one killed by a signal "
                        "is restarted), or the array tasks of --slurm, or the tasks of --ray")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--slurm", action="store_true",
                       help="write OUT/slurm/sweep.sbatch, a job array of --workers tasks each running one "
                            "worker into --out (a shared filesystem), and print the sbatch line; runs nothing")
    where.add_argument("--ray", metavar="ADDRESS",
                       help="run --workers worker tasks on the Ray cluster at ADDRESS (auto: this node's; needs "
                            "pip install 'saps-mjx[ray]' and --out on a filesystem every node shares)")
    p.add_argument("--wait", action="store_true",
                   help=f"stay until the store is complete and its report written, taking over the chunks (and "
                        f"the report) of workers that die: at once on this host, after their lease of "
                        f"{LEASE_S:.0f} s on another; --slurm and --ray workers do")
    add_log_option(p, "this worker's progress, each arm's means and the answer")
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    add_size_limits(p)


def add_size_limits(p) -> None:
    """``--max-arms`` and ``--max-episodes``, the size a grid must stay within (checked before any work)."""
    from saps_mjx.analyses.sweep import MAX_ARMS, MAX_EPISODES

    p.add_argument("--max-arms", type=int_in(1), default=MAX_ARMS,
                   help=f"refuse a grid of more arms than this (default {MAX_ARMS:,})")
    p.add_argument("--max-episodes", type=int_in(1), default=MAX_EPISODES,
                   help=f"refuse a grid of more episodes than this (default {MAX_EPISODES:,})")


def sweep_config(args):
    """A sweep config file's table, its study (with ``--calibration``) and the budget (``--budget`` first)."""
    from saps_mjx.analyses import sweep
    from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

    config, study = sweep.load(args.config, args.settings, args.max_arms, args.max_episodes)
    budget = args.budget if args.budget is not None else config.get("budget", DEFAULT_BUDGET)
    return config, with_calibration(study, args.calibration), budget


def without_workers(argv: list[str]) -> list[str]:
    """``argv`` less its launcher options (``--workers N``, ``--slurm``, ``--ray ADDRESS``): one worker's
    command line."""
    from saps_mjx.store.launch import worker_argv

    return worker_argv(argv)


def run_workers(argv: list[str], count: int, out: pathlib.Path) -> int:
    """Start ``count`` workers (this command without ``--workers``, quiet) into the store ``out`` and wait
    for them all, starting again one killed by a signal while the store is unfinished (at most ``count``
    restarts); 0 once the store's report is written, else the first failing worker's status, else
    STILL_WITH_OTHERS. A worker ending with STILL_WITH_OTHERS finished its share while others worked on:
    no failure here, since the supervisor waits for them all."""
    import subprocess

    from saps_mjx.store.chunk_store import Store
    from saps_mjx.store.launch import supervise, worker_command
    from saps_mjx.analyses.sweep import report_is_current

    store = Store(out)

    def restarted(slot: int, code: int) -> None:
        print(f"{PROG}: worker {slot + 1} was killed (signal {-code}); starting it again", file=sys.stderr)

    try:
        # a choice: as many restarts as workers, one each on average; a worker killed again and again
        # (the OOM killer at this batch) stops the run instead of looping
        codes = supervise(lambda: subprocess.Popen(worker_command(argv)), count, count,
                          lambda: report_is_current(store), restarted)
    except KeyboardInterrupt:  # the workers got it too (one process group): let them keep their chunks
        print(f"{PROG}: interrupted; the finished chunks are kept: run the same command again to resume",
              file=sys.stderr)
        return 130
    if report_is_current(store):
        return 0
    failed = [code for code in codes if code not in (0, STILL_WITH_OTHERS)]
    if failed:
        return failed[0]
    print(f"{PROG}: --out {out}: its workers ended with chunks or the report still with workers outside this "
          f"run, so no report yet; run the same command again once they end, or with --wait", file=sys.stderr)
    return STILL_WITH_OTHERS


def launch_slurm(argv: list[str], count: int, out: pathlib.Path, name: str) -> int:
    """Write the sbatch job-array script of ``count`` workers into ``out`` and print how to submit it."""
    from saps_mjx.store.launch import slurm_script, worker_command, write_slurm_script

    out = out.resolve()
    command = worker_command(argv, "--wait")
    path = write_slurm_script(out, slurm_script(command, count, name, out / "slurm", pathlib.Path.cwd()))
    err = console(stderr=True)
    err.print(f"wrote {path}: a job array of {count} workers into {out} (put --out on a filesystem every node "
              f"sees; add your site's --partition, --account, --time to the sbatch line)")
    print(shlex.join(["sbatch", str(path)]))
    return 0


def launch_ray(argv: list[str], count: int, out: pathlib.Path, address: str) -> int:
    """Run ``count`` worker tasks on the Ray cluster at ``address``; 0 once the store's report is written."""
    from saps_mjx.store.chunk_store import Store
    from saps_mjx.store.launch import run_on_ray, worker_argv
    from saps_mjx.analyses.sweep import report_is_current

    codes = run_on_ray(address, [*worker_argv(argv), "--quiet", "--wait"], count, os.getcwd())
    if report_is_current(Store(out)):
        print(f"sweep complete: {count} Ray workers; report {out / 'report.md'}")
        return 0
    return next((code for code in codes if code), 1)


def open_log(args, out: pathlib.Path, err):
    """The sweep's TensorBoard log (``--log``), held for the command; None without it."""
    if not getattr(args, "log", None):
        return None
    import contextlib

    from saps_mjx.store.run_log import open_run_log

    log = args.claims.enter_context(contextlib.closing(open_run_log(args.log, out)))
    err.print(f"logging to {log.folder}")
    return log


def run(args, argv) -> int:
    from saps_mjx.store import chunk_store
    from saps_mjx.analyses import sweep
    from saps_mjx.core.faults import EpisodeFault
    from saps_mjx.io.files import default_folder

    check_log_option(args)
    config, study, budget = sweep_config(args)
    out = pathlib.Path(args.out) if args.out else default_folder(os.path.join("results", "sweeps"), study.name)
    if args.ray:
        from saps_mjx.store.launch import require_ray

        require_ray()  # before the store is made: a missing extra leaves nothing behind
    err = console(stderr=True)
    err.print(f"[bold]{study.name}[/]: {len(study.methods)} arms on scene {study.scene!r}, "
              f"{study.episodes} episodes per cell -> {out}"
              + (f" with {args.workers} workers" if args.workers > 1 else ""))
    if args.workers > 1 or args.slurm or args.ray:
        sweep.opened(study, out, run_settings(args))  # refused once here, not once per worker
        if args.slurm:
            return launch_slurm(argv, args.workers, out, study.name)
        if args.ray:
            return launch_ray(argv, args.workers, out, args.ray)
        return run_workers(argv, args.workers, out)
    bar, on_progress = progress_bar(err, args.quiet)
    log = open_log(args, out, err)
    if log is not None:
        on_progress = chained(on_progress, log.progress)
    try:
        with bar:
            status = sweep.run(study, out, settings=run_settings(args), on_progress=on_progress, wait=args.wait)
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
    except chunk_store.StorageFull as exc:
        kept = len(chunk_store.Store(out).done_chunks())
        print(f"{PROG}: error: --out {out}: the filesystem is full ({exc.strerror}); the store keeps its {kept} "
              f"finished chunks, each whole: free space and run the same command again to resume",
              file=sys.stderr)
        return 1
    for index, why in status["repaired"].items():
        err.print(f"chunk {index} was damaged ({why}); set aside as .bad and run again")
    err.print(f"chunks {status['chunks_done']}/{status['chunks_total']} in the store "
              f"({status['resumed_from']} were there already, {status['chunks_run']} run by this worker)")
    if not status["complete"]:
        print(f"{PROG}: --out {out}: {status['chunks_missing']} of {status['chunks_total']} chunks are still "
              f"with other workers, so no report yet; run the same command again once they end, or with --wait "
              f"to stay until they do (a dead worker's chunks are taken over once its lease of "
              f"{chunk_store.LEASE_S:.0f} s runs out)", file=sys.stderr)
        return STILL_WITH_OTHERS
    record = manifest(study, argv, config=config, budget=budget,
                      **{k: status[k] for k in ("fingerprint", "backend", "batch_size", "chunk_size",
                                                "episodes_total", "chunks_total")})
    # a rerun of a complete store keeps the report its chunks have (nothing is written over; `saps-mjx
    # report` writes another beside it)
    try:
        result = sweep.finish(out, record, budget, wait=args.wait)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; the store {out} is complete: run the same command again to write its "
              f"report", file=sys.stderr)
        return 130
    if result is None:
        if sweep.report_is_current(chunk_store.Store(out)):
            err.print(f"the store was complete already; its report {out / 'report.md'} is kept as it was "
                      f"(saps-mjx report {out} writes another beside it)" if status["found_complete"] else
                      "the store is complete; another worker wrote its report")
            return 0
        print(f"{PROG}: --out {out}: the store is complete but another worker is writing its report; run the "
              f"same command again once it ends, or with --wait to stay until it does", file=sys.stderr)
        return STILL_WITH_OTHERS
    print_recommendation(err, result["recommendation"])
    if log is not None:
        log.arm_results(result["summary"], result["recommendation"])
    print(f"sweep complete: {result['episodes']} episodes; report {out / 'report.md'}")
    return 0
