"""``saps-mjx render``: render one episode per method side by side, and alpha over time."""

from __future__ import annotations

import os

from saps_mjx.cli.common import (
    CLIError,
    add_seed_option,
    int_in,
    name_list,
    study_from_args,
)

NAME = "render"


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="video of one episode per method side by side, and a plot of alpha",
                       description="Roll out one episode of a study's variant for each method from the same "
                                   "initial state (or, with --from, draw one that run --trajectories stored) "
                                   "and write episode.mp4 (or episode.gif) and alpha.png into --out.")
    p.add_argument("study", nargs="?", default=None, help="study name (default: libero-distance)")
    p.add_argument("--variant", help="which variant (default: the scene's first)")
    p.add_argument("--episode", type=int_in(0), default=None,
                   help="episode index within the cell (default: the first of the cell's first few in "
                        "which the operator acts and the methods' runs differ, else 0)")
    p.add_argument("--methods", type=name_list, help="comma-separated subset of the study's methods")
    add_seed_option(p)
    p.add_argument("--policy", help="policy stand-in: scripted or learned")
    p.add_argument("--camera", help="model camera to render from (default: its first)")
    p.add_argument("--stride", type=int_in(1), default=2, help="render every Nth control step")
    p.add_argument("--width", type=int_in(16, 1920), default=320)
    p.add_argument("--height", type=int_in(16, 1080), default=240)
    p.add_argument("--format", choices=("mp4", "gif"), default="mp4",
                   help="mp4: H.264 (even --width/--height); gif: 256 colours, any size (default mp4)")
    p.add_argument("--from", dest="from_file", metavar="FILE",
                   help="draw a stored episode from a run's trajectories.parquet (saps-mjx run --trajectories) "
                        "instead of rolling one out; --variant and --episode pick it (default: the first stored)")
    p.add_argument("--out", help="output folder (default results/STUDY/render; with --from, render/ beside FILE)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the files an earlier render wrote there (default: refuse, before any work)")


def check_view(args, scene) -> None:
    """Refuse a frame size, format or camera the scene's model cannot give, in one line."""
    if args.width > scene.model.vis.global_.offwidth or args.height > scene.model.vis.global_.offheight:
        raise CLIError(f"--width/--height: at most {scene.model.vis.global_.offwidth}x"
                       f"{scene.model.vis.global_.offheight} for scene {scene.name!r}")
    if args.format == "mp4" and (args.width % 2 or args.height % 2):
        raise CLIError(f"--width/--height: H.264 MP4 needs both even, got {args.width}x{args.height} "
                       f"(or use --format gif)")
    cameras = [scene.model.camera(i).name for i in range(scene.model.ncam)]
    if args.camera is not None and args.camera not in cameras:
        raise CLIError(f"--camera: unknown camera {args.camera!r}; scene {scene.name!r} has "
                       f"{', '.join(cameras) or 'none'}")


def stored_episode(args):
    """(scene, labels, trace, which episode in words, default output folder, outcomes) of the episode
    ``--from``'s file holds that ``--variant``/``--episode``/``--methods`` pick; checked, no rollout."""
    import mujoco

    from saps_mjx.traces import trajectories
    from saps_mjx.scenes import get_scene

    given = [name for name, value in (("STUDY", args.study), ("--seed", args.seed), ("--policy", args.policy))
             if value is not None]
    if given:
        raise CLIError(f"--from: the study, its seed and policy are the file's; drop {', '.join(given)}")
    frame, info = trajectories.read(args.from_file)
    scene = get_scene(info["scene"])
    size = mujoco.mj_stateSize(scene.model, getattr(mujoco.mjtState, info["physics_state"]))
    if info["physics_size"] != size:
        raise CLIError(f"--from {args.from_file}: its physics states hold {info['physics_size']} numbers, scene "
                       f"{scene.name!r}'s model takes {size}; it was recorded with another model")
    check_view(args, scene)
    variant, episode = trajectories.pick_episode(trajectories.stored_episodes(frame), args.variant, args.episode)
    labels, trace = trajectories.stored_trace(frame, variant, episode)
    if args.methods:
        unknown = [m for m in args.methods if m not in labels]
        if unknown:
            raise CLIError(f"--methods: {unknown[0]!r} is not stored; the file holds {', '.join(labels)}")
        keep = [labels.index(m) for m in args.methods]
        labels, trace = list(args.methods), [{k: v[keep] for k, v in step.items()} for step in trace]
    folder = os.path.dirname(os.path.abspath(args.from_file))
    rows = frame[(frame["variant"] == variant) & (frame["episode"] == episode)]
    outcomes = [bool(rows[rows["method"] == label]["success"].any()) for label in labels]  # complete at some step
    return scene, labels, trace, f"{variant}:{episode}", os.path.join(folder, "render"), outcomes


def rolled_out_episode(args):
    """(scene, labels, trace, which episode in words, default output folder, outcomes) of one episode
    of the study rolled out for every method, the view checked before the rollout."""
    from saps_mjx.traces import render
    from saps_mjx.io.files import check_writable_dir
    from saps_mjx.scenes import get_scene

    for name in ("episodes", "variants", "batch_size", "method_params"):
        setattr(args, name, None)
    study = study_from_args(args)
    scene = get_scene(study.scene)
    variant = args.variant or scene.variants[0].name
    scene.select_variants([variant])  # validates the name
    check_view(args, scene)
    out = check_writable_dir(args.out or os.path.join("results", study.name, "render"))
    check_unwritten_render(args, out)  # before the rollout
    if args.episode is None:
        episode, labels, trace, why = render.default_episode(study, variant)
        print(why)
    else:
        episode = args.episode
        labels, trace = render.record(study, variant, episode)
    return scene, labels, trace, str(episode), out, render.episode_outcomes(scene, variant, trace)


def check_unwritten_render(args, out) -> None:
    """Refuse, before any work, to write over an earlier render's files (unless ``--overwrite``)."""
    from saps_mjx.io.results_folder import check_unwritten

    check_unwritten(out, ("alpha.png", f"episode.{args.format}"), args.overwrite, what="render")


def run(args, argv) -> int:
    from saps_mjx.traces import render
    from saps_mjx.io.files import atomic_write_bytes, check_writable_dir

    if args.from_file is not None:
        scene, labels, trace, episode, default_out, outcomes = stored_episode(args)
    else:
        scene, labels, trace, episode, default_out, outcomes = rolled_out_episode(args)
    out = check_writable_dir(args.out or default_out)
    check_unwritten_render(args, out)
    frames = render.render_frames(scene, labels, trace, stride=args.stride, width=args.width,
                                  height=args.height, camera=args.camera, outcomes=outcomes)
    atomic_write_bytes(out / "alpha.png", render.alpha_plot(labels, trace, scene.ctrl_dt))
    fps = 1 / (scene.ctrl_dt * args.stride)
    video = out / f"episode.{args.format}"
    if args.format == "mp4":
        render.write_mp4(video, frames, fps)
    else:
        atomic_write_bytes(video, render.gif_bytes(frames, fps))
    print(f"wrote {video} (episode {episode}, {len(frames)} frames, {', '.join(labels)}) and {out / 'alpha.png'}")
    return 0
