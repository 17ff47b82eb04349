"""``saps-mjx pilot``: drive episodes of a study yourself in the browser, or replay a recorded one."""

from __future__ import annotations

import os

from saps_mjx.cli.common import CLIError, int_in, study_from_args

NAME = "pilot"
HOST = "127.0.0.1"  # this machine only: the page drives a simulation, it is not a public service


def add_parser(sub) -> None:
    p = sub.add_parser("pilot", help="drive one episode at a time in the browser, recording every step",
                       description="Serve a page on 127.0.0.1 that drives episodes of a study's variant under one "
                                   "method with the keyboard (W/S, A/D, Q/E, Space), with the study's policy, "
                                   "arbitration and controller, and write every step of each episode to --out "
                                   "as episode-NNNN.parquet with a manifest.json. With --replay, re-run a "
                                   "recorded episode's commands and say whether it comes out bit for bit the same.")
    p.add_argument("study", nargs="?", default=None, help="study name (default: libero-distance)")
    p.add_argument("--method", help="which of the study's methods arbitrates (required unless --replay)")
    p.add_argument("--variant", help="which variant (default: the scene's first)")
    p.add_argument("--episode", type=int_in(0, 2**31 - 2), default=0,
                   help="the first episode's index in the cell (its initial state); later ones count up")
    p.add_argument("--seed", type=int_in(0))
    p.add_argument("--policy", help="policy stand-in: scripted or learned")
    p.add_argument("--port", type=int_in(1, 65535), default=8765)
    p.add_argument("--camera", help="model camera to render from (default: its first)")
    # 320x240: what a software renderer makes at the control rate's order (the page scales it up)
    p.add_argument("--width", type=int_in(16, 1920), default=320)
    p.add_argument("--height", type=int_in(16, 1080), default=240)
    p.add_argument("--out", help="trace folder, one per study, method and variant (default results/STUDY/pilot/METHOD/VARIANT)")
    p.add_argument("--replay", metavar="TRACE", help="an episode-NNNN.parquet that pilot wrote")


def pilot_set_up(args):
    """(study, variant, output folder) from the command line, every choice checked first."""
    from saps_mjx.files import check_writable_dir
    from saps_mjx.pilot import method_of, pilot_study
    from saps_mjx.scenes import get_scene

    for name in ("episodes", "variants", "methods", "batch_size", "method_params"):
        setattr(args, name, None)
    study = study_from_args(args)
    labels = ", ".join(m.display for m in study.methods)
    if args.method is None:
        raise CLIError(f"--method: required; study {study.name!r} has {labels}")
    try:
        method_of(study, args.method)
    except ValueError:
        raise CLIError(f"--method: unknown method {args.method!r} in study {study.name!r}; choose from {labels}") \
            from None
    scene = get_scene(study.scene)
    variant = args.variant or scene.variants[0].name
    names = [v.name for v in scene.variants]
    if variant not in names:
        raise CLIError(f"--variant: scene {scene.name!r} has no variant {variant!r}; choose from {', '.join(names)}")
    cameras = [scene.model.camera(i).name for i in range(scene.model.ncam)]
    if args.camera is not None and args.camera not in cameras:
        raise CLIError(f"--camera: unknown camera {args.camera!r}; scene {scene.name!r} has {', '.join(cameras) or 'none'}")
    limit = scene.model.vis.global_
    if args.width > limit.offwidth or args.height > limit.offheight:
        raise CLIError(f"--width/--height: at most {limit.offwidth}x{limit.offheight} for scene {scene.name!r}")
    pilot_study(study, args.method, variant, args.episode)
    out = check_writable_dir(args.out or os.path.join("results", study.name, "pilot", args.method, variant))
    return study, variant, out


def check_port(port: int) -> None:
    """Refuse a port this machine cannot serve on now (another server has it), before any work."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as aiohttp binds
        try:
            probe.bind((HOST, port))
        except OSError as exc:
            raise CLIError(f"--port: cannot serve on {HOST}:{port} ({exc.strerror}); choose another port") from None


def replay(args) -> int:
    from saps_mjx import pilot

    given = [f"--{name}" for name in ("method", "variant", "seed", "policy", "camera", "out")
             if getattr(args, name) is not None] + (["STUDY"] if args.study is not None else [])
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


def run(args, argv=()) -> int:
    if args.replay is not None:
        return replay(args)
    check_port(args.port)
    study, variant, out = pilot_set_up(args)

    try:
        from aiohttp import web
    except ImportError:
        raise CLIError("pilot: the page needs aiohttp; pip install -e \".[pilot]\"") from None

    from saps_mjx import pilot

    app = pilot.make_app(lambda index: pilot.PilotEpisode(study, args.method, variant, index), args.episode, out,
                         width=args.width, height=args.height, camera=args.camera)
    print(f"pilot: {study.name} / {args.method} / {variant}: open http://{HOST}:{args.port}/ ; traces go to {out}")
    web.run_app(app, host=HOST, port=args.port, print=None)
    return 0
