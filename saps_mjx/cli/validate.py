"""``saps-mjx validate``: calibrate, predict on an unseen seed, check the paper's claims."""

from __future__ import annotations

import os

from saps_mjx.cli.common import CLIError, backend_name, console, int_in, manifest, progress_bar, run_settings

NAME = "validate"


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="calibrate on cheap inputs, predict, and check the paper's claims",
                        description="The trust protocol (docs/trust.md): calibrate on "
                                    "the policy alone and teleoperation (experiments/calibrations/STUDY.toml), "
                                    "predict every shared-autonomy condition on an unseen seed, and write the "
                                    "paper's claims with predicted values, intervals and verdicts (validation.md).")
    p.add_argument("study", help="a study with claims: libero-distance-human or libero-pro-human")
    p.add_argument("--episodes", type=int_in(1), help="prediction episodes per cell (default: the study's)")
    p.add_argument("--seed", type=int_in(0), default=0, help="prediction seed (must differ from the calibration's)")
    p.add_argument("--calibration", metavar="FILE", help="reuse a calibration.json instead of calibrating")
    p.add_argument("--calibration-episodes", type=int_in(1), help="calibration episodes per cell and candidate")
    p.add_argument("--generations", type=int_in(1), help="CMA-ES generations (default: the config's)")
    p.add_argument("--out", help="output folder (default results/validate/STUDY)")
    p.add_argument("--backend", default="auto", type=backend_name(), help="auto or a backend name")
    p.add_argument("--batch-size", type=int_in(1), help="episodes per device per call")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def run(args, argv) -> int:
    from saps_mjx import calibration
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.claims import CALIBRATIONS, CLAIMS
    from saps_mjx.files import check_writable_dir
    from saps_mjx.reports.claims_report import claims_console
    from saps_mjx.scenes import get_scene
    from saps_mjx.validate import check_prediction_seed, validate

    if args.study not in CLAIMS:
        raise CLIError(f"STUDY: no claims are listed for {args.study!r}; choose from {', '.join(CLAIMS)}")
    config = calibration.load_config(CALIBRATIONS / f"{args.study}.toml", get_study,
                                     episodes=args.calibration_episodes, generations=args.generations,
                                     backend=args.backend, batch_size=args.batch_size)
    study = get_study(args.study).replace(seed=args.seed, **({"episodes": args.episodes} if args.episodes else {}))
    study = study.validated()
    check_prediction_seed(study, config)
    record = calibration.read_calibration(args.calibration) if args.calibration else None
    out = check_writable_dir(args.out or os.path.join("results", "validate", args.study))
    err = console(stderr=True)
    bar, on_progress = progress_bar(err, args.quiet)
    with bar:
        written = validate(study, CLAIMS[args.study](), config, get_scene(study.scene), out,
                           settings=run_settings(args), record=record, log=err.print, on_progress=on_progress,
                           manifest=lambda study, **info: manifest(study, argv, **info))
    console().print(claims_console(written["claims"]))
    print(f"validation of {args.study}: {out / 'validation.md'}")
    return 0
