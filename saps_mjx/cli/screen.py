"""``saps-mjx screen``: answer a sweep's question by racing its arms."""

from __future__ import annotations

import os
import pathlib
import sys

from saps_mjx.cli.common import (
    CLIError,
    PROG,
    add_backend_option,
    add_batch_size_option,
    add_log_option,
    add_set_option,
    check_log_option,
    claim_out,
    console,
    float_in,
    manifest,
    print_recommendation,
    run_settings,
)
from saps_mjx.cli.sweep import add_size_limits, sweep_config

NAME = "screen"


def add_parser(sub) -> None:
    p = sub.add_parser("screen", help="a sweep's recommendation by racing its arms (fewer episodes), resumable",
                        description="Race a sweep config's arms in rounds of episodes on common random numbers, "
                                    "dropping arms clearly worse than the best or clearly over the intervention "
                                    "budget (paired tests, Holm per look, Bonferroni over looks); writes "
                                    "screen.md, screen.json, episodes.csv and manifest.json into --out.")
    p.add_argument("config", help="sweep config (TOML), optionally with a [screen] table (rounds, confidence)")
    add_set_option(p)
    p.add_argument("--out", help="results store (default results/screens/NAME)")
    add_backend_option(p)
    add_batch_size_option(p, help="episodes per device per call (fixed once a store exists)")
    p.add_argument("--budget", type=float_in(0.0, 1.0),
                    help="intervention-rate budget (fraction of steps; default: the config's budget, else 0.3)")
    p.add_argument("--compare", metavar="SWEEP_DIR",
                    help="a finished sweep of the same config: report whether the screen's decision matches it")
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    add_log_option(p, "the episodes spent as each cell finishes, each round's arms and drops, and the pick")
    add_size_limits(p)


def run(args, argv) -> int:
    from saps_mjx.analyses import screen
    from saps_mjx.io.results import read_episodes

    check_log_option(args)
    config, study, budget = sweep_config(args)
    plan = screen.parse(config, study, budget)
    full = None
    if args.compare:
        full_csv = pathlib.Path(args.compare) / "episodes.csv"
        if not full_csv.is_file():
            raise CLIError(f"--compare: {args.compare} holds no episodes.csv (a finished sweep of this config)")
        full = read_episodes(full_csv)
    out = claim_out(args, args.out, os.path.join("results", "screens"), study.name)
    err = console(stderr=True)
    err.print(f"[bold]screen {study.name}[/]: {len(study.methods)} arms on scene {study.scene!r}, rounds to "
              f"{', '.join(map(str, plan.rounds))} episodes per cell -> {out}")
    log = None
    if getattr(args, "log", None):
        import contextlib

        from saps_mjx.store.run_log import open_run_log

        log = args.claims.enter_context(contextlib.closing(open_run_log(args.log, out)))
        err.print(f"logging to {log.folder}")
    runner = screen.Screen(plan, out, settings=run_settings(args), log=err.print,
                           on_progress=log.screen_progress if log is not None else None,
                           on_round=log.screen_round if log is not None else None)
    was_complete = screen.is_complete(out)
    try:
        result = runner.run()
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; the finished cells are kept in {out}: run the same command again to resume",
              file=sys.stderr)
        return 130
    print_recommendation(err, result["recommendation"])
    if log is not None:
        log.arm_results(screen.arm_means(runner.rows, result["arms"]), result["recommendation"])
    if was_complete:  # a finished screen's files are kept as they were (nothing is written over)
        print(f"screen complete already; its files are kept as they were: report {out / 'screen.md'}"
              + (" (--compare: compare into another --out)" if full is not None else ""))
        return 0
    record = {"study": study.name, "scene": study.scene, "budget": budget, "schedule": list(plan.rounds),
              "confidence": plan.confidence, **result}
    if full is not None:
        record["comparison"] = screen.compare_with_sweep(result, runner.rows, full, budget, plan.confidence)
    paths = screen.write(out, record, runner.rows, manifest(study, argv, config=config, budget=budget,
                                                            backend=runner.backend, batch_size=runner.batch))
    print(f"screen complete: {result['episodes_spent']} of {result['episodes_full_grid']} episodes of the full grid; "
          f"report {paths['report']}")
    return 0
