"""``saps-mjx report``: re-write a run's or a sweep's report (another budget)."""

from __future__ import annotations

import pathlib

from saps_mjx.cli.common import CLIError, console, float_in, print_recommendation, read_manifest
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

NAME = "report"


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="statistics, plots and a pre-screening recommendation for results",
                        description="Write report.md with PNGs (parameter curves, heatmaps, Pareto front, "
                                    "per-operator-type breakdown) and the recommendation for an intervention "
                                    "budget, from a run's or a sweep's results folder.")
    p.add_argument("results", help="a results folder (episodes.csv) or a sweep store")
    p.add_argument("--calibration", metavar="FILE",
                    help="check that the results were made with this calibration.json (refused otherwise)")
    p.add_argument("--budget", type=float_in(0.0, 1.0),
                    help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                         "one the results were made with, else 0.3); another budget's report goes to "
                         "RESULTS/budget-B/, beside the original")


def check_calibrated_with(record: dict, path: str) -> None:
    """Refuse (one line) unless the results' manifest records the calibration in the file at ``path``."""
    from saps_mjx.calibration import calibration_label, read_calibration

    made_with = (record.get("config") or {}).get("calibration", "")
    expected = calibration_label(read_calibration(path))
    if made_with != expected:
        raise CLIError(f"--calibration {path}: these results were made with "
                       f"{made_with or 'no calibration'}, not {expected}")


def run(args, argv) -> int:
    from saps_mjx import chunk_store, sweep
    from saps_mjx.files import check_writable_dir
    from saps_mjx.results import read_episodes

    root = pathlib.Path(args.results)
    episodes = root / "episodes.csv"
    if episodes.is_file():
        rows = read_episodes(episodes)
    elif chunk_store.Store(root).done_chunks():
        rows = chunk_store.Store(root).rows()  # an unfinished sweep: report what is there
    else:
        raise CLIError(f"RESULTS {root}: no episodes.csv and no sweep chunks there")
    if not rows:
        raise CLIError(f"RESULTS {root}: no episodes")
    record = read_manifest(root)
    if args.calibration:
        check_calibrated_with(record, args.calibration)
    made_with = record.get("budget", DEFAULT_BUDGET)
    budget = args.budget if args.budget is not None else made_with
    # Another budget's report goes beside the original, which stays as it was made.
    out = root if budget == made_with else root / f"budget-{budget:g}"
    check_writable_dir(out, "RESULTS")
    result = sweep.write_reports(out, rows, record, budget)
    print_recommendation(console(stderr=True), result["recommendation"])
    print(f"wrote {out / 'report.md'} ({len(rows)} episodes, budget {budget:g})")
    return 0
