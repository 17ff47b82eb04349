"""``saps-mjx calibrate``: fit the stand-in and operators to inputs."""

from __future__ import annotations

import os

from saps_mjx.cli.common import (
    CLIError,
    add_backend_option,
    add_batch_size_option,
    add_log_option,
    add_set_option,
    check_log_option,
    claim_out,
    console,
    int_in,
)

NAME = "calibrate"


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="fit the policy stand-in and operators to policy-only / teleoperation numbers",
                       description="Fit a config's free parameters (per-variant stand-in constants, policy "
                                   "parameters, operator factors) to its targets by CMA-ES over batched "
                                   "simulations with common random numbers; writes calibration.json (for "
                                   "--calibration), calibration.md and calibration_loss.png into --out.")
    p.add_argument("config", help="calibration config (TOML); built-in ones are in experiments/calibrations/")
    add_set_option(p)
    p.add_argument("--out", help="output folder (default results/calibrations/STUDY)")
    p.add_argument("--episodes", type=int_in(1), help="episodes per cell and candidate (default: the config's)")
    p.add_argument("--generations", type=int_in(1), help="CMA-ES generations (default: the config's)")
    p.add_argument("--population-size", type=int_in(2), help="candidates per block and generation")
    p.add_argument("--probe", metavar="FILE", help="the probe.json of every target that names a probe file "
                                                   "(a calibration to your own policy's probe)")
    add_backend_option(p, default=None, help="auto or a backend name (default: the config's)")
    add_batch_size_option(p)
    add_log_option(p, "each generation's best loss, its own least loss and the episodes so far")


def run(args, argv) -> int:
    from saps_mjx.store.chunk_store import Store
    from saps_mjx.store.progress import Progress, config_identity
    from saps_mjx.analyses import calibration
    from saps_mjx.experiments import get_study
    from saps_mjx.analyses.probe import with_probe_studies
    from saps_mjx.reports.calibration_report import summary_lines

    check_log_option(args)
    config = calibration.load_config(args.config, with_probe_studies(get_study), probe=args.probe, settings=args.settings,
                                     episodes=args.episodes, generations=args.generations,
                                     population_size=args.population_size, backend=args.backend,
                                     batch_size=args.batch_size)
    out = claim_out(args, args.out, os.path.join("results", "calibrations"), config.study.name)
    progress = Progress(out, "calibrate", config_identity(config))
    resumable = progress.check()  # another fit's progress is refused here, before any work
    done = out / "calibration.json"
    if not resumable and done.exists():  # a finished fit is never written over
        raise CLIError(f"--out {out}: holds a finished calibration ({done.name}), kept as it is; name another "
                       f"folder, or remove it to run again")
    err = console(stderr=True)
    err.print(f"[bold]calibrate {config.study.name}[/]: {len(config.parameters)} parameters to {len(config.targets)} "
              f"targets -> {out}" + (" (resuming)" if resumable else ""))
    log = None
    if args.log:
        import contextlib

        from saps_mjx.store.run_log import open_run_log

        log = args.claims.enter_context(contextlib.closing(open_run_log(args.log, out)))
        err.print(f"logging to {log.folder}")
    with Store(out).locked():  # one fit per folder: a second one into it is refused, not run twice
        progress.start()
        record = calibration.calibrate(config, log=err.print, progress=progress,
                                       on_generation=log.generation if log is not None else None)
        paths = calibration.write(out, record)
        progress.clear()  # after the results: a crash before this resumes to the same file
    for line in summary_lines(record):
        err.print(f"  {line}")
    print(f"wrote {paths['file']} ({record['cost']['episodes']} episodes in {record['cost']['wall_s']:.0f} s); "
          f"fit report {paths['report']}")
    return 0
