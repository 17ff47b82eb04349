"""``saps-mjx run``: run a study and write its results folder."""

from __future__ import annotations

from saps_mjx.cli.common import (
    PROG,
    add_backend_option,
    add_batch_size_option,
    add_log_option,
    add_method_param_options,
    add_seed_option,
    console,
    int_in,
    name_list,
    progress_bar,
    study_from_args,
)

NAME = "run"


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run a study and write episodes.csv, summary.csv, report.md, report.html, manifest.json",
                       description="Run a study (default: libero-distance) and write its results folder: "
                                   "episodes.csv, summary.csv, report.md with report.html (the same report as one "
                                   "page to open in a browser, its plots inside), manifest.json.")
    p.add_argument("study", nargs="?", default=None, help="study name (see `saps-mjx list`)")
    p.add_argument("--episodes", type=int_in(1), help="episodes per (variant, method) cell")
    add_seed_option(p, help="random seed (default 0)")
    p.add_argument("--out", help="output folder (default results/STUDY)")
    add_backend_option(p, combinations=True,
                       help="physics engine: auto = the fastest `bench --study S --backend all` measured on this machine, "
                        "else MuJoCo C engine (mujoco) on CPU, MuJoCo Warp (warp) on an NVIDIA GPU "
                        "with the warp extra, else MJX (mjx); "
                        "libero = the real LIBERO-PRO tasks (the libero extra); "
                        "A+B (e.g. warp+mujoco) = both take episodes from one grid, each row says which ran it")
    p.add_argument("--camera", action="store_true",
                   help="with --backend libero: render LIBERO's agentview and wrist images for a host policy")
    add_batch_size_option(p, help="episodes stepped at once per device (results depend on it only with MJX)")
    p.add_argument("--methods", type=name_list, help="comma-separated subset of the study's methods")
    p.add_argument("--variants", type=name_list, help="comma-separated subset of the scene's variants")
    add_method_param_options(p)
    p.add_argument("--policy", help="policy stand-in: scripted or learned (default: the study's)")
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    p.add_argument("--overwrite", action="store_true",
                   help="replace what --out holds even when it is another run's (default: refuse)")
    p.add_argument("--trajectories", metavar="SPEC",
                   help="also keep every step of chosen episodes, for every method, in trajectories.parquet: "
                        "EPISODE (of every variant) or VARIANT:EPISODE, comma-separated, e.g. 0,1 or nominal:0")
    p.add_argument("--no-map", action="store_true",
                   help="skip the decision map: the study's shared-autonomy methods again over the range of each "
                        "parameter no input fixes (the stand-in's steerability), and the pick under each budget")
    p.add_argument("--map-episodes", type=int_in(1),
                   help="episodes per cell at each point of the decision map (default: a quarter of the study's, "
                        "at least 4)")
    p.add_argument("--videos", type=int_in(1), metavar="N",
                   help="also record the first N episodes of every variant as MP4 (every method side by side, "
                        "each tile saying success or failure) under videos/, linked from report.html")
    add_log_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress display")


def run(args, argv) -> int:
    from saps_mjx.reports.run_report import chain_section, format_summary_table
    from saps_mjx.workflows import run_to_folder

    err = console(stderr=True)
    bar, on_progress = progress_bar(err, args.quiet)
    with bar:
        outcome = run_to_folder(
            study_from_args(args), args.out, backend=args.backend, batch_size=args.batch_size,
            overwrite=getattr(args, "overwrite", False), trajectories=getattr(args, "trajectories", None),
            maps=not getattr(args, "no_map", False), map_episodes=getattr(args, "map_episodes", None),
            videos=getattr(args, "videos", None) or 0, log=getattr(args, "log", None),
            camera=getattr(args, "camera", False), command=" ".join([PROG, *argv]), on_progress=on_progress,
            say=err.print)
    console().print(format_summary_table(outcome.report["summary"]))
    for text in chain_section(outcome.rows)[1:2]:
        err.print(text)
    for t in outcome.report["tests"]:
        err.print(f"  {t['method']:>10} vs {t['baseline']}: success {t['success_rate']:.1%} vs "
                  f"{t['baseline_success_rate']:.1%}, McNemar one-sided p = {t['success_p_greater']:.2g}")
    for m in outcome.maps:
        err.print(f"the pick over {m['axis']['name']} (a parameter no input fixes; {m['episodes']} episodes per cell "
                  f"at each value):")
        for budget, sentence in m["sentences"].items():
            err.print(f"  within a {budget:.0%} budget: {sentence}")
    info = outcome.info
    err.print(f"backend {info['backend']}, {info['episodes_total']} episodes in {info['wall_s']:.1f} s "
              f"(compile {info['compile_s']:.1f} s). Results: {outcome.folder}/report.md (and report.html)")
    return 0
