"""``saps-mjx sensitivity``: morris or Sobol sensitivity of a study's answers."""

from __future__ import annotations

import os

from saps_mjx.cli.common import (
    CLIError,
    add_backend_option,
    add_batch_size_option,
    add_set_option,
    claim_out,
    console,
    int_in,
    manifest,
)

NAME = "sensitivity"


def add_parser(sub) -> None:
    p = sub.add_parser("sensitivity", help="Morris or Sobol sensitivity of a study's answers, and the "
                                            "recommendation's stability",
                        description="Sample a config's factors (method parameters and nuisance assumptions) with "
                                    "SALib, run every point as one batch with common random numbers, and write "
                                    "sensitivity.md, sensitivity.png, sensitivity.json and points.csv into --out.")
    p.add_argument("config", help="sensitivity config (TOML); built-in ones are in experiments/sensitivity/")
    add_set_option(p)
    p.add_argument("--out", help="output folder (default results/sensitivity/STUDY)")
    p.add_argument("--episodes", type=int_in(1), help="episodes per cell and point (default: the config's)")
    p.add_argument("--samples", type=int_in(1),
                    help="Morris trajectories or Sobol base samples (default: the config's)")
    add_backend_option(p, default=None, help="auto or a backend name (default: the config's)")
    add_batch_size_option(p)


def run(args, argv) -> int:
    from saps_mjx.store.chunk_store import Store
    from saps_mjx.store.progress import Progress, config_identity
    from saps_mjx.analyses import sensitivity
    from saps_mjx.experiments import get_study
    from saps_mjx.reports.sensitivity_report import mattering

    config = sensitivity.load_config(args.config, get_study, args.settings, episodes=args.episodes, samples=args.samples, backend=args.backend,
                                     batch_size=args.batch_size)
    out = claim_out(args, args.out, os.path.join("results", "sensitivity"), config.study.name)
    progress = Progress(out, "sensitivity", config_identity(config))
    resumable = progress.check()  # another run's progress is refused here, before any work
    done = out / "manifest.json"
    if not resumable and done.exists():  # a finished analysis is never written over
        raise CLIError(f"--out {out}: holds a finished sensitivity analysis ({done.name}), kept as it is; name "
                       f"another folder, or remove it to run again")
    err = console(stderr=True)
    err.print(f"[bold]sensitivity of {config.study.name}[/]: {len(config.factors)} factors, {config.design} design "
              f"-> {out}")
    with Store(out).locked():  # one run per folder: a second one into it is refused, not run twice
        progress.start()
        record = sensitivity.sensitivity(config, log=err.print, progress=progress)
        paths = sensitivity.write(out, record, manifest(config.study, argv, config_file=config.source,
                                                        config_sha256=config.sha256, **record["cost"]))
        progress.clear()  # after the results: a crash before this resumes to the same files
    for output in record["outputs"]:
        err.print(f"  {output}: " + "; ".join(f"{m}: {', '.join(mattering(record, m, output)) or 'none'}"
                                              for m in record["methods"]))
    st = record["stability"]
    if st:
        err.print(f"  recommendation {st['recommended']}: within the indistinguishable set at {st['held']} of "
                  f"{st['n']} nuisance points")
    print(f"wrote {paths['report']} and {paths['plot']} ({record['cost']['episodes']} episodes in "
          f"{record['cost']['wall_s']:.0f} s)")
    return 0
