"""``saps-mjx report``: a run's or a sweep's report again (another budget, a newer version), written
beside the results in ``RESULTS/budget-B/``, never over the files the run or sweep wrote."""

from __future__ import annotations

import pathlib

from saps_mjx.cli.common import CLIError, console, float_in, print_recommendation, read_manifest
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET

NAME = "report"


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="statistics, plots and a pre-screening recommendation for results",
                        description="Write report.md and report.html with their PNGs into RESULTS/budget-B/, "
                                    "beside the results, never over them: for a run folder the run report (tests "
                                    "against the policy alone, the per-variant table), for a sweep the sweep "
                                    "report (parameter curves, heatmaps, Pareto front, per-operator-type "
                                    "breakdown) with its per-variant report; each opens with the answer for the "
                                    "intervention budget.")
    p.add_argument("results", help="a results folder (episodes.csv) or a sweep store")
    p.add_argument("--calibration", metavar="FILE",
                    help="check that the results were made with this calibration.json (refused otherwise)")
    p.add_argument("--budget", type=float_in(0.0, 1.0),
                    help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                         "one the results were made with, else 0.3)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files an earlier report for this budget wrote there (default: refuse, "
                        "before any work)")


def check_calibrated_with(record: dict, path: str) -> None:
    """Refuse (one line) unless the results' manifest records the calibration in the file at ``path``."""
    from saps_mjx.sim.calibration_file import calibration_label, read_calibration

    made_with = (record.get("config") or {}).get("calibration", "")
    expected = calibration_label(read_calibration(path))
    if made_with != expected:
        raise CLIError(f"--calibration {path}: these results were made with "
                       f"{made_with or 'no calibration'}, not {expected}")


def report_folder(root: pathlib.Path, budget: float) -> pathlib.Path:
    """Where the report for ``budget`` goes: a folder of its own inside the results, so the run's or
    sweep's own files stay as they were made."""
    return root / f"budget-{budget:g}"


def write_results_report(root: pathlib.Path, rows: list[dict], record: dict, budget: float, sweep_store: bool,
                         overwrite: bool = False) -> dict:
    """The report of ``rows`` into :func:`report_folder`: a sweep's reports for a sweep store, a run's
    for a run folder; one there already is kept (refused) unless ``overwrite``. Returns the report's
    result with its ``recommendation``."""
    from saps_mjx.analyses import sweep
    from saps_mjx.io.files import check_writable_dir
    from saps_mjx.reports.run_report import write_report
    from saps_mjx.io.results_folder import check_unwritten

    out = report_folder(root, budget)
    if out.is_dir():
        check_unwritten(out, sorted(p.name for p in out.iterdir()), overwrite, "RESULTS", "report for this budget")
    made = not out.exists()
    try:
        check_writable_dir(out, "RESULTS")
    except ValueError:
        if made and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # a refused report leaves nothing behind
        raise
    if sweep_store:
        return sweep.write_reports(out, rows, record, budget)
    return write_report(out, rows, record, budget=budget)


def run(args, argv) -> int:
    from saps_mjx.store import chunk_store
    from saps_mjx.io.results import read_episodes

    root = pathlib.Path(args.results)
    episodes = root / "episodes.csv"
    sweep_store = bool(chunk_store.Store(root).done_chunks())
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
    result = write_results_report(root, rows, record, budget, sweep_store, getattr(args, "overwrite", False))
    print_recommendation(console(stderr=True), result["recommendation"])
    out = report_folder(root, budget)
    print(f"wrote {out / 'report.md'} and {out / 'report.html'} ({len(rows)} episodes, budget {budget:g})")
    return 0
