"""``saps-mjx pilot``: drive a session of a study's episodes yourself in the browser (or, with
``--watch``, watch the policy alone and flag when you would step in), replay a recorded one, or
summarize a folder of them."""

from __future__ import annotations

import os

from saps_mjx.cli.common import (
    CLIError,
    add_seed_option,
    int_in,
    study_from_args,
)

NAME = "pilot"
HOST = "127.0.0.1"  # this machine only by default: the page drives a session, it is not a public service


def add_parser(sub) -> None:
    p = sub.add_parser("pilot", help="drive a session of episodes in the browser, recording every step",
                       description="Serve a page on 127.0.0.1 that drives a session of a study's episodes -- a "
                                   "practice block, then every method x variant x repeat in a counterbalanced "
                                   "order -- with the keyboard (W/S, A/D, Q/E, Space) or a gamepad, with the "
                                   "study's policy, arbitration and controller. The plan goes to --out as "
                                   "session.json before the first episode and every step of each episode as "
                                   "episode-NNNN.parquet with a manifest.json; the same command resumes a "
                                   "session. With --replay, re-run a recorded episode's commands and say whether "
                                   "it comes out bit for bit the same; with --summary, print a folder's "
                                   "statistics per method and variant and write its summary.csv. With --watch, "
                                   "a watch-and-flag session: the policy runs alone (you never drive it) and you "
                                   "hold Space while you would step in; --summary of such a folder fits the "
                                   "releasing operator's onset and release thresholds (watch_thresholds.json).")
    p.add_argument("study", nargs="?", default=None, help="study name (default: libero-distance)")
    p.add_argument("--method", help="a one-method session: which of the study's methods arbitrates")
    p.add_argument("--variant", help="a one-variant session: which variant (default: the scene's first)")
    p.add_argument("--methods", dest="session_methods", type=names_list,
                   help="comma-separated methods of the session (instead of --method)")
    p.add_argument("--variants", dest="session_variants", type=names_list,
                   help="comma-separated variants of the session (instead of --variant)")
    p.add_argument("--repeats", type=int_in(1), default=1, help="episodes of every method and variant")
    p.add_argument("--practice", type=int_in(0), default=0,
                   help="practice episodes first (teleop where the study has it, on the first variant)")
    p.add_argument("--session-seed", type=int_in(0), help="draws the session's order (default: the study's seed)")
    p.add_argument("--episode", type=int_in(0, 2**31 - 2), default=0,
                   help="the first repeat's episode index in each cell (its initial state); later ones count up")
    add_seed_option(p)
    p.add_argument("--policy", help="policy stand-in: scripted or learned")
    p.add_argument("--port", type=int_in(1, 65535), default=8765)
    p.add_argument("--host", default=HOST, metavar="ADDR",
                   help="address to serve on (default 127.0.0.1, this machine only); another one is reached "
                        "with the printed token, though an SSH tunnel to 127.0.0.1 is the usual way")
    p.add_argument("--camera", help="model camera the view starts from and the keys go by (default: its first)")
    p.add_argument("--view", choices=("3d", "jpeg"), default="3d",
                   help="3d: the browser draws the scene from each step's body poses (default); jpeg: frames "
                        "rendered here, --width x --height, for a browser without WebGL")
    # 320x240: what a software renderer makes at the control rate's order (the page scales it up)
    p.add_argument("--width", type=int_in(16, 1920), default=320)
    p.add_argument("--height", type=int_in(16, 1080), default=240)
    p.add_argument("--out", help="trace folder, one per session (default results/STUDY/pilot/METHOD/VARIANT for "
                                 "one cell, results/STUDY/pilot/session-SEED otherwise)")
    p.add_argument("--replay", metavar="TRACE", help="an episode-NNNN.parquet that pilot wrote")
    p.add_argument("--summary", metavar="DIR", help="a trace folder to summarize per method and variant")
    p.add_argument("--export", nargs=2, metavar=("FORMAT", "DIR"),
                   help="write trace folder DIR's driven episodes as a dataset: lerobot (LeRobot's v2.1 layout, "
                        "Parquet and metadata, no videos) into DIR/lerobot")
    p.add_argument("--watch", action="store_true",
                   help="watch and flag: watch the study's policy alone and hold Space while you would step in")


def names_list(text: str) -> list[str]:
    """A comma-separated list of names, none empty."""
    import argparse

    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"a comma-separated list of names, got {text!r}")
    return names


def watch_method(study) -> str:
    """The study's policy-alone method (its label), which a watch-and-flag session shows."""
    alone = [m.display for m in study.methods if m.name == "policy"]
    if not alone:
        raise CLIError(f"--watch: study {study.name!r} has no policy-alone method to watch; its methods are "
                       f"{', '.join(m.display for m in study.methods)}")
    return alone[0]


def session_cells(args, study, scene) -> tuple[list[str], list[str]]:
    """The session's methods and variants from --method(s) and --variant(s), checked against the study
    (a watch session: the study's policy alone, and no --method)."""
    labels = [m.display for m in study.methods]
    for one, many in (("method", "session_methods"), ("variant", "session_variants")):
        if getattr(args, one) is not None and getattr(args, many) is not None:
            raise CLIError(f"--{one}/--{one}s: give one of them")
    if args.watch:
        given = "--method" if args.method is not None else "--methods" if args.session_methods is not None else None
        if given:
            raise CLIError(f"--watch: a watch session shows the policy alone; drop {given}")
        args.session_methods = [watch_method(study)]
    methods = args.session_methods or ([args.method] if args.method is not None else None)
    if methods is None:
        raise CLIError(f"--methods: required (or --method); study {study.name!r} has {', '.join(labels)}")
    option = "--method" if args.session_methods is None else "--methods"
    for m in methods:
        if m not in labels:
            raise CLIError(f"{option}: unknown method {m!r} in study {study.name!r}; choose from {', '.join(labels)}")
    names = [v.name for v in scene.variants]
    variants = args.session_variants or [args.variant or names[0]]
    option = "--variant" if args.session_variants is None else "--variants"
    for v in variants:
        if v not in names:
            raise CLIError(f"{option}: scene {scene.name!r} has no variant {v!r}; choose from {', '.join(names)}")
    for option, given in (("--methods", methods), ("--variants", variants)):
        if len(set(given)) != len(given):
            raise CLIError(f"{option}: each at most once, got {', '.join(given)}")
    return methods, variants


def pilot_set_up(args):
    """(study, plan, output folder) from the command line, every choice checked first; the plan is
    written to the folder's session.json unless the folder already holds that very session."""
    from saps_mjx import pilot
    from saps_mjx.io.files import check_writable_dir, write_json
    from saps_mjx.scenes import get_scene

    for name in ("episodes", "variants", "methods", "batch_size", "method_params"):
        setattr(args, name, None)
    study = study_from_args(args)
    scene = get_scene(study.scene)
    methods, variants = session_cells(args, study, scene)
    cameras = [scene.model.camera(i).name for i in range(scene.model.ncam)]
    if args.camera is not None and args.camera not in cameras:
        raise CLIError(f"--camera: unknown camera {args.camera!r}; scene {scene.name!r} has {', '.join(cameras) or 'none'}")
    limit = scene.model.vis.global_
    if args.width > limit.offwidth or args.height > limit.offheight:
        raise CLIError(f"--width/--height: at most {limit.offwidth}x{limit.offheight} for scene {scene.name!r}")
    seed = args.session_seed if args.session_seed is not None else study.seed
    practice_method = methods[0] if args.watch else pilot.practice_method_of([m.display for m in study.methods])
    last = args.episode + args.repeats + args.practice - 1  # practice takes the episodes after the repeats
    if last > 2**31 - 2:
        raise CLIError(f"--episode/--repeats/--practice: the last episode index {last} is past 2^31 - 2")
    plan = pilot.session_plan(methods, variants, args.repeats, args.practice, seed, practice_method, args.episode)
    for entry in {(e.method, e.variant) for e in plan}:
        pilot.pilot_study(study, *entry, last)
    single = len(methods) == 1 and len(variants) == 1
    default = (os.path.join("results", study.name, "pilot", f"watch-{seed}") if args.watch else
               os.path.join("results", study.name, "pilot", methods[0], variants[0]) if single else
               os.path.join("results", study.name, "pilot", f"session-{seed}"))
    out = check_writable_dir(args.out or default)
    settings = {"methods": methods, "variants": variants, "repeats": args.repeats, "practice": args.practice,
                "practice_method": practice_method, "session_seed": seed, "first_episode": args.episode,
                "camera": args.camera, "config": study.to_dict(), **({"mode": pilot.WATCH} if args.watch else {})}
    record = pilot.session_record(study.name, plan, settings)
    path = out / "session.json"
    try:
        if path.is_file():
            held = pilot.read_session(path)
            differ = [k for k in ("study", "mode", *settings, "plan") if held.get(k) != record.get(k)]
            if differ:
                raise CLIError(f"--out: {out} holds another session (its {differ[0]} differs); rerun with its "
                               f"options or choose another folder")
        if (out / "manifest.json").is_file():
            check_traces_fit(out, pilot.read_manifest(out / "manifest.json"), record["config"])
    except ValueError as exc:
        raise CLIError(f"--out: {str(exc).split(': ', 1)[-1]}") from None
    if not path.is_file():
        write_json(path, record)
    return study, plan, out


def check_traces_fit(out, manifest: dict, config: dict) -> None:
    """Refuse, before any episode, a folder whose traces another study configuration or other
    versions wrote (its next trace would be refused once driven: a replay needs the same)."""
    from saps_mjx.pilot import json_ready
    from saps_mjx.io.run_metadata import versions

    if manifest.get("config") != config:
        raise CLIError(f"--out: {out} holds traces of another study configuration; choose another folder")
    if manifest.get("versions") != json_ready(versions()):
        raise CLIError(f"--out: {out} holds traces written with other package versions (a replay needs the "
                       f"same); choose another folder")


def check_port(port: int, host: str = HOST) -> None:
    """Refuse an address or port this machine cannot serve on now (another server has the port),
    before any work."""
    import socket

    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
    except socket.gaierror as exc:
        raise CLIError(f"--host: cannot serve on {host!r} ({exc.strerror}); give an address of this machine") from None
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as aiohttp binds
        try:
            probe.bind((host, port))
        except OSError as exc:
            option = "--host" if exc.errno == 99 else "--port"  # EADDRNOTAVAIL: not an address of this machine
            raise CLIError(f"{option}: cannot serve on {host}:{port} ({exc.strerror}); choose another "
                           f"{option[2:] if option == '--port' else 'address'}") from None


def session_options_given(args) -> list[str]:
    """The session's options given on the command line (a replay or a summary takes none)."""
    named = {"method": "--method", "variant": "--variant", "session_methods": "--methods",
             "session_variants": "--variants", "seed": "--seed", "policy": "--policy", "camera": "--camera",
             "out": "--out", "session_seed": "--session-seed"}
    return [flag for name, flag in named.items() if getattr(args, name) is not None] + \
        (["--host"] if getattr(args, "host", HOST) != HOST else []) + \
        (["--watch"] if getattr(args, "watch", False) else []) + (["STUDY"] if args.study is not None else [])


def summary(args) -> int:
    """Print a trace folder's statistics per method and variant; write them to its summary.csv. A
    folder of watch-and-flag episodes gets the releasing operator's thresholds fitted from them
    (printed, and written to its watch_thresholds.json) instead."""
    from saps_mjx.traces import pilot_traces
    from saps_mjx.io.files import write_csv, write_json

    given = session_options_given(args) + (["--replay"] if args.replay is not None else [])
    if given:
        raise CLIError(f"--summary: the traces name their methods; drop {', '.join(given)}")
    try:
        rows = pilot_traces.summarize(args.summary)
        _, watched = pilot_traces.watch_episodes(args.summary)
        fit = pilot_traces.watch_thresholds(args.summary) if watched else None
    except ValueError as exc:
        raise CLIError(f"--summary: {str(exc).split(': ', 1)[-1]}") from None
    if rows or fit is None:
        print(pilot_traces.summary_table(rows))
        write_csv(os.path.join(args.summary, "summary.csv"), rows, list(pilot_traces.SUMMARY_COLUMNS))
    if fit is not None:
        print(pilot_traces.watch_table(fit))
        write_json(os.path.join(args.summary, "watch_thresholds.json"), fit)
    return 0


def replay(args) -> int:
    from saps_mjx import pilot

    given = session_options_given(args)
    if given:
        raise CLIError(f"--replay: the trace names its study, method and variant; drop {', '.join(given)}")
    try:
        result = pilot.replay(args.replay)
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    if result.matched:
        print(f"{args.replay}: replay matched bit for bit ({result.steps} steps)")
        return 0
    print(f"{args.replay}: replay did not match: {result.what} differs at step {result.first_mismatch}")
    return 1


def show_server_log() -> None:
    """The server's own lines (a page refused, gone, a message dropped) on stderr, one line each."""
    import logging
    import sys

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    server = logging.getLogger("saps_mjx.pilot")
    server.addHandler(handler)
    server.setLevel(logging.INFO)
    server.propagate = False


def export(args) -> int:
    """Write a trace folder's driven episodes as a dataset of the field's format."""
    from saps_mjx.traces import pilot_traces

    given = session_options_given(args) + (["--replay"] if args.replay is not None else [])
    if given:
        raise CLIError(f"--export: the traces name their methods; drop {', '.join(given)}")
    kind, folder = args.export
    if kind != "lerobot":
        raise CLIError(f"--export: unknown format {kind!r}; choose from lerobot")
    target = os.path.join(folder, "lerobot")
    try:
        info = pilot_traces.export_lerobot(folder, target)
    except ValueError as exc:
        raise CLIError(f"--export: {str(exc).split(': ', 1)[-1]}") from None
    print(f"pilot: wrote {info['total_episodes']} episodes ({info['total_frames']} frames) as a LeRobot "
          f"{info['codebase_version']} dataset to {target}")
    return 0


def run(args, argv=()) -> int:
    if args.export is not None:
        return export(args)
    if args.summary is not None:
        return summary(args)
    if args.replay is not None:
        return replay(args)
    check_port(args.port, args.host)
    try:
        from aiohttp import web
    except ImportError:
        raise CLIError("pilot: the page needs aiohttp; pip install -e \".[pilot]\"") from None
    study, plan, out = pilot_set_up(args)  # writes session.json: after every check

    from saps_mjx import pilot

    entry = pilot.next_entry(plan, out)
    if entry is None:
        print(f"pilot: the session in {out} is complete ({len(plan)} episodes)")
        return 0
    token = pilot.new_token()
    app = pilot.make_app(lambda e: pilot.PilotEpisode(study, e.method, e.variant, e.episode, watch=args.watch),
                         plan, out, token=token, address=args.host, view=args.view, width=args.width,
                         height=args.height, camera=args.camera)
    methods = ", ".join(dict.fromkeys(e.method for e in plan if not e.practice))
    what = f"watching {methods} (hold Space while you would step in)" if args.watch else methods
    shown = HOST if args.host in pilot.EVERY_INTERFACE else f"[{args.host}]" if ":" in args.host else args.host
    print(f"pilot: {study.name} / {what}: episode {entry.index + 1} of {len(plan)} next; traces go to {out}")
    print(f"pilot: open http://{shown}:{args.port}/?token={token}")
    show_server_log()
    web.run_app(app, host=args.host, port=args.port, print=None, access_log=None)
    return 0
