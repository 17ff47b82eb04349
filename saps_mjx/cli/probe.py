"""``saps-mjx probe``: the policy's steerability with no human (hand-over curve, nudge, blend authority)."""

from __future__ import annotations

import os

from saps_mjx.cli.common import (
    add_backend_option,
    add_batch_size_option,
    add_seed_option,
    claim_out,
    console,
    int_in,
    manifest,
    name_list,
    progress_bar,
    run_settings,
    study_from_args,
)

NAME = "probe"


def positive_floats(text: str) -> tuple[float, ...]:
    import argparse

    try:
        values = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        values = ()
    if not values or any(not (v > 0 and v < float("inf")) for v in values):
        raise argparse.ArgumentTypeError(f"give positive numbers, comma-separated, got {text!r}")
    return values


def add_parser(sub) -> None:
    p = sub.add_parser("probe", help="how steerable the policy is, with no human: hand-over curve, nudge, authority",
                       description="Probe a study's policy on its scene and variants with a scripted operator: the "
                                   "hand-over curve (success after the gripper is brought within r of the right "
                                   "object), nudge and release (success after a push of T s), blend authority (how "
                                   "long a held command needs under each rule). Writes probe.json (a calibration "
                                   "input), probe.md, probe.png, episodes.csv and manifest.json into --out.")
    p.add_argument("study", nargs="?", default=None, help="the study whose scene, variants and policy are probed")
    p.add_argument("--probes", type=name_list, help="comma-separated: handover, nudge, authority, stages (default: "
                                                    "the first three; stages: do the first stage, let go as the "
                                                    "second begins)")
    p.add_argument("--radii", type=positive_floats, help="hand-over radii in m (default 0.01,0.02,0.04,0.08,0.16)")
    p.add_argument("--nudge-s", type=positive_floats, help="push durations in s (default 0.5,1,2,4)")
    p.add_argument("--episodes", type=int_in(1), help="episodes per arm and variant (default: the study's)")
    p.add_argument("--variants", type=name_list, help="comma-separated subset of the scene's variants")
    add_seed_option(p, help="random seed (default: the study's)")
    p.add_argument("--policy", help="the policy to probe (default: the study's; a registered or --import'ed one)")
    p.add_argument("--calibration", metavar="FILE", help="apply a calibration.json first (the stand-in's values)")
    add_backend_option(p)
    add_batch_size_option(p)
    p.add_argument("--out", help="output folder (default results/probes/STUDY)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files an earlier probe wrote there (default: refuse, before any work)")
    p.add_argument("--quiet", action="store_true", help="no progress display")


def run(args, argv) -> int:
    from saps_mjx.analyses import probe
    from saps_mjx.reports.dataframes import write_episodes
    from saps_mjx.io.files import atomic_write_bytes, write_json
    from saps_mjx.reports.page import write_html_beside
    from saps_mjx.reports.probe_report import markdown, plot

    args.methods, args.method_params = None, {}
    study = study_from_args(args)
    plan = probe.ProbePlan(study, probes=tuple(args.probes or probe.DEFAULT_PROBES),
                           radii_m=args.radii or probe.DEFAULT_RADII_M, nudge_s=args.nudge_s or probe.DEFAULT_NUDGE_S)
    probe.probe_study(plan)  # refuses a scene without task objects before any work
    out = claim_out(args, args.out, os.path.join("results", "probes"), study.name)
    from saps_mjx.io.results_folder import check_unwritten

    check_unwritten(out, ("manifest.json", "probe.json", "probe.md", "probe.html", "probe.png", "episodes.csv",
                          "episodes.parquet"), args.overwrite, what="probe")
    err = console(stderr=True)
    err.print(f"[bold]probe {study.policy}[/] on {study.scene}: {', '.join(plan.probes)} -> {out}")
    bar, on_progress = progress_bar(err, args.quiet)
    with bar:
        record, rows, info = probe.run_probe(plan, run_settings(args), on_progress=on_progress)
    (out / "manifest.json").unlink(missing_ok=True)
    write_episodes(out, rows)
    write_json(out / "probe.json", record)
    atomic_write_bytes(out / "probe.md", markdown(record).encode())
    atomic_write_bytes(out / "probe.png", plot(record))
    write_html_beside(out / "probe.md")
    write_json(out / "manifest.json", manifest(probe.probe_study(plan), argv, **info))
    for key in ("handover", "nudge", "authority", "stages"):
        if key in record:
            err.print(f"  {key}: " + ", ".join(f"{p['arm']} {p['success_rate']:.0%}" for p in record[key]))
    print(f"probe of {study.policy} on {study.scene}: {out / 'probe.md'}")
    return 0
