"""``saps-mjx render``: look at what happened -- a video of a chosen episode and a plot of alpha.

The chosen episode (by default the first in which the operator acts and the methods' runs differ:
:func:`default_episode`) is rolled out once per method from the same initial state and operator noise
(the study's common random numbers) on the C engine, recording each control step's physics state.
Frames are rendered offscreen by MuJoCo with the platform ``MUJOCO_GL`` names, or, when it is unset,
the first of EGL and OSMesa that renders on this machine (:func:`choose_gl`; neither needs a
display), the methods side by side, each labelled with its name, the step and the alpha
it executed, and written as an H.264 MP4 (or a GIF). A second image plots alpha over time with the
human's active segments shaded.
"""

from __future__ import annotations

import io as _bytesio
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Iterable

import numpy as np

from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

# How far into a cell the default episode is looked for (a choice): enough that a population's
# operators have acted in some episode of most cells, while the look stays one batched rollout.
SCAN_EPISODES = 32


def record(study: Study, variant: str, episode: int) -> tuple[list[str], list[dict]]:
    """Roll out episode ``episode`` of ``variant`` for every method of ``study``; returns
    (method labels, per-step trace dicts with a leading method axis)."""
    labels, traces = record_episodes(study, variant, [episode])
    return labels, traces[0]


def record_episodes(study: Study, variant: str, episodes: Iterable[int]) -> tuple[list[str], list[list[dict]]]:
    """Roll out the episodes ``episodes`` of ``variant`` for every method of ``study`` in one batch;
    returns (method labels, one trace per episode as :func:`record` gives it)."""
    from saps_mjx.rollout.grid import build_cells, chunk_specs
    from saps_mjx.rollout.setup import set_up_study

    episodes = [int(e) for e in episodes]
    if not episodes:
        raise UserError("episodes: at least one episode index is needed")
    study = study.replace(variants=(variant,), episodes=max(study.episodes, max(episodes) + 1)).validated()
    for episode in episodes:
        if not 0 <= episode < study.episodes:
            raise UserError(f"episode: must be an integer in [0, {study.episodes - 1}], got {episode}")
    setup = set_up_study(study, backend="mujoco")  # the C engine records every step's physics state
    cells, meta = build_cells(study, setup.scene)
    n_eps = len(episodes)
    flat = np.array([i * study.episodes + e for i in range(len(meta)) for e in episodes])  # (method, episode)
    specs = chunk_specs(cells, study.seed, study.episodes, 0, len(flat), len(meta) * study.episodes,
                        study.population, flat=flat)
    trace: list = []
    with setup:
        setup.rollout()(specs, trace=trace)
    traces = []
    for j in range(n_eps):
        rows = np.arange(len(meta)) * n_eps + j
        one = [{k: v[rows] for k, v in step.items()} for step in trace]
        # the batch runs until its longest episode ends: stop where this one's methods have all ended
        ended = np.flatnonzero([step["done"].all() for step in one])
        traces.append(one[:int(ended[0]) + 1] if ended.size else one)
    return [m["method"] for m in meta], traces


def shows_the_operator(trace: list[dict]) -> bool:
    """Whether a trace is worth looking at side by side: the human acts at some step in some method,
    and (with several methods) the methods' runs differ in alpha or in physics."""
    steps = per_step(trace)
    if not steps["active"].any():
        return False
    alpha, physics = steps["alpha"], np.stack([t["physics"] for t in trace], 1)
    if len(alpha) == 1:
        return True
    return any(not np.array_equal(alpha[0], alpha[b], equal_nan=True) or not np.array_equal(physics[0], physics[b])
               for b in range(1, len(alpha)))


def default_episode(study: Study, variant: str) -> tuple[int, list[str], list[dict], str]:
    """The first of the cell's first :data:`SCAN_EPISODES` episodes that :func:`shows_the_operator`
    (else episode 0), with its labels, its trace and a line saying why it was chosen."""
    labels, traces = record_episodes(study, variant, range(min(SCAN_EPISODES, study.episodes)))
    several = " and the methods' runs differ" if len(labels) > 1 else ""
    for episode, trace in enumerate(traces):
        if shows_the_operator(trace):
            return episode, labels, trace, f"episode {episode}: the first where the operator acts{several}"
    return 0, labels, traces[0], (f"episode 0: none of the first {len(traces)} has the operator acting{several}, "
                                  f"so the first is shown")


def per_step(trace: list[dict]) -> dict[str, np.ndarray]:
    """(methods, T) arrays of the executed alpha, the human's activity and doneness per step."""
    alpha_sum = np.stack([t["alpha_sum"] for t in trace], 1)
    active = np.stack([t["active_steps"] for t in trace], 1)
    done = np.stack([t["done"] for t in trace], 1)
    alpha = np.diff(alpha_sum, axis=1, prepend=0.0)
    human = np.diff(active, axis=1, prepend=0) > 0
    return {"alpha": np.where(done, np.nan, alpha), "active": human & ~done, "done": done}


# Offscreen platforms tried in order when MUJOCO_GL is unset: EGL (a GPU's, or Mesa's on a CPU), then
# OSMesa (software only); both are platforms mujoco's Python bindings accept on Linux, neither needs a display.
GL_PLATFORMS = ("egl", "osmesa")
_GL_PROBE = ("import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8); "
             "r.render(); r.close()")
_GL_PROBE_TIMEOUT_S = 120  # an import of mujoco and one tiny frame; a hung driver must not hang the caller


def gl_platform_works(name: str) -> bool:
    """Whether mujoco renders one frame with ``MUJOCO_GL=name``, tried in a fresh interpreter (a
    failed platform cannot be unloaded from this one)."""
    env = {**os.environ, "MUJOCO_GL": name, "PYOPENGL_PLATFORM": name}
    with warnings.catch_warnings():  # JAX warns of any fork; this one is subprocess's, straight into exec
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        try:
            done = subprocess.run([sys.executable, "-c", _GL_PROBE], env=env, capture_output=True,
                                  timeout=_GL_PROBE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return False
    return done.returncode == 0


def _use_gl_context(name: str) -> None:
    """Make mujoco's renderer open ``name``'s context even though mujoco was imported before it was chosen."""
    import importlib

    import mujoco
    from mujoco.rendering.classic import gl_context

    context = importlib.import_module(f"mujoco.{name}").GLContext
    gl_context.GLContext = mujoco.GLContext = context


def choose_gl() -> str:
    """The offscreen platform renders use: ``MUJOCO_GL`` as set, else the first of
    :data:`GL_PLATFORMS` that works here, then set for this process. Raises a one-line RuntimeError
    when none works."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        return chosen
    for name in GL_PLATFORMS:
        if gl_platform_works(name):
            os.environ["MUJOCO_GL"] = name
            os.environ.setdefault("PYOPENGL_PLATFORM", name)
            _use_gl_context(name)
            return name
    raise RuntimeError("rendering: neither EGL nor OSMesa renders on this machine; install libegl1 (or "
                       "libosmesa6) or set MUJOCO_GL to a platform that works")


class FrameRenderer:
    """Offscreen MuJoCo renderer for a scene's model (closed explicitly: EGL dislikes late cleanup)."""

    def __init__(self, model, width: int, height: int, camera: str | None):
        import mujoco

        choose_gl()
        self.mujoco, self.model = mujoco, model
        self.data = mujoco.MjData(model)
        if camera is None:
            camera = model.camera(0).name if model.ncam else None
        elif camera not in {model.camera(i).name for i in range(model.ncam)}:
            raise UserError(f"camera: unknown camera {camera!r}; the model has "
                            f"{', '.join(model.camera(i).name for i in range(model.ncam)) or 'none'}")
        self.camera = camera if camera is not None else -1
        self.renderer = mujoco.Renderer(model, height, width)

    def frame(self, physics_state: np.ndarray) -> np.ndarray:
        mj = self.mujoco
        mj.mj_setState(self.model, self.data, physics_state, mj.mjtState.mjSTATE_FULLPHYSICS)
        mj.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return self.renderer.render().copy()

    def close(self):
        self.renderer.close()


def _label(img: np.ndarray, lines: list[str]):
    from PIL import Image, ImageDraw

    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    for i, text in enumerate(lines):
        draw.text((6, 4 + 12 * i), text, fill=(255, 255, 255), stroke_width=2, stroke_fill=(0, 0, 0))
    return pil


def episode_outcomes(scene, variant: str, trace: list[dict]) -> list[bool] | None:
    """Per method, whether its episode succeeded: every stage of the variant's task done by the
    trace's last step (None for a trace that does not record the stage)."""
    if "stage" not in trace[-1]:
        return None
    n_stages = int(scene.select_variants([variant])[0].params["n_stages"])
    return [bool(s >= n_stages) for s in np.asarray(trace[-1]["stage"])]


def status_text(alpha: float, active: bool, done: bool, at_end: bool, succeeded: bool | None) -> str:
    """A tile's third line: alpha while the episode runs; once it has ended (or the recording has),
    success or failure where the outcome is known."""
    if not (done or at_end):
        return f"alpha {alpha:.2f}" + (" human" if active else "")
    if succeeded is None:
        return "ended" if done else f"alpha {alpha:.2f}"
    if succeeded:
        return "SUCCESS"
    return "FAILURE" if done else "FAILURE (time limit)"


def render_frames(scene, labels: list[str], trace: list[dict], *, stride: int = 2, width: int = 320,
                  height: int = 240, camera: str | None = None, outcomes: list[bool] | None = None) -> list:
    """PIL frames, methods side by side, until every method's episode has ended (plus a moment).
    With ``outcomes`` (per method, :func:`episode_outcomes`) an
    ended tile says success or failure."""
    from PIL import Image

    steps = per_step(trace)
    done_all = np.flatnonzero(steps["done"].all(0))
    last = min(len(trace) - 1, int(done_all[0]) + 6 if done_all.size else len(trace) - 1)
    r = FrameRenderer(scene.model, width, height, camera)
    frames = []
    try:
        for t in range(0, last + 1, stride):
            tiles = []
            for b, label in enumerate(labels):
                status = status_text(steps["alpha"][b, t], steps["active"][b, t], steps["done"][b, t],
                                     t + stride > len(trace) - 1,  # the recording's last frame drawn
                                     None if outcomes is None else outcomes[b])
                tiles.append(_label(r.frame(trace[t]["physics"][b]), [label, f"step {t}", status]))
            sheet = Image.new("RGB", (width * len(tiles), height))
            for i, tile in enumerate(tiles):
                sheet.paste(tile, (i * width, 0))
            frames.append(sheet)
    finally:
        r.close()
    return frames


def gif_bytes(frames: list, fps: float) -> bytes:
    buf = _bytesio.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    return buf.getvalue()


def write_mp4(path, frames: list, fps: float) -> None:
    """``frames`` (PIL RGB images of one size) as an H.264 MP4 in yuv420p, which browsers and players
    read, written atomically: ffmpeg writes into a temporary folder beside ``path``, then the file is
    renamed over it."""
    import imageio_ffmpeg

    width, height = frames[0].size
    if width % 2 or height % 2:
        raise UserError(f"frames: H.264 in yuv420p needs an even width and height, got {width}x{height}")
    target = pathlib.Path(path)
    folder = tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.")
    tmp = os.path.join(folder, target.name)  # ffmpeg picks the container by the name; open() sets the mode
    try:
        writer = imageio_ffmpeg.write_frames(
            tmp, (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2,  # yuv420p's chroma is half size each way; the size was checked even above
            output_params=["-movflags", "+faststart"],  # index first: a browser plays it while it loads
            ffmpeg_log_level="error")
        with warnings.catch_warnings():  # JAX warns of any fork; this one is subprocess's, straight into exec
            warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
            writer.send(None)  # start ffmpeg
        try:
            for frame in frames:
                writer.send(np.ascontiguousarray(np.asarray(frame.convert("RGB"), np.uint8)))
        finally:
            writer.close()
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def alpha_plot(labels: list[str], trace: list[dict], ctrl_dt: float) -> bytes:
    """PNG: alpha against time per method, with the steps the human was active shaded."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    steps = per_step(trace)
    t = np.arange(steps["alpha"].shape[1]) * ctrl_dt
    fig = Figure(figsize=(8, 1.6 + 1.2 * len(labels)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(labels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, label, alpha, active in zip(axes, labels, steps["alpha"], steps["active"]):
        ax.fill_between(t, 0, 1, where=active, color="tab:orange", alpha=0.25, step="post", label="human active")
        ax.step(t, alpha, where="post", color="tab:blue", label="alpha (policy weight)")
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(label)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    buf = _bytesio.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# Videos beside a run's episodes (``run --videos N``): the frame size and stride of ``render``'s defaults.
VIDEO_WIDTH, VIDEO_HEIGHT = 320, 240
VIDEO_STRIDE = 2
VIDEO_FOLDER = "videos"


def write_videos(study: Study, folder, n_episodes: int, *, stride: int = VIDEO_STRIDE, width: int = VIDEO_WIDTH,
                 height: int = VIDEO_HEIGHT) -> list[dict]:
    """The first ``n_episodes`` episodes of every variant of ``study``, each an MP4 of every method side
    by side (the same episode of the run: same seed, variant and index), under
    ``folder/videos/VARIANT/episode_E.mp4``. Returns per video its variant, episode, file (relative
    to ``folder``) and each method's outcome."""
    from saps_mjx.scenes import get_scene

    if n_episodes < 1:
        raise UserError(f"videos: at least 1 episode per variant, got {n_episodes}")
    folder = pathlib.Path(folder)
    scene = get_scene(study.scene)
    fps = 1 / (scene.ctrl_dt * stride)
    videos = []
    for variant in scene.select_variants(study.variants):
        labels, traces = record_episodes(study, variant.name, range(min(n_episodes, study.episodes)))
        for episode, trace in enumerate(traces):
            outcomes = episode_outcomes(scene, variant.name, trace)
            frames = render_frames(scene, labels, trace, stride=stride, width=width, height=height, outcomes=outcomes)
            path = folder / VIDEO_FOLDER / variant.name / f"episode_{episode}.mp4"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_mp4(path, frames, fps)
            videos.append({"variant": variant.name, "episode": episode, "file": path.relative_to(folder).as_posix(),
                           "outcomes": dict(zip(labels, outcomes or [None] * len(labels)))})
    return videos
