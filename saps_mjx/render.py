"""``saps-mjx render``: look at what happened -- a GIF of chosen episodes and a plot of alpha.

The chosen episode is rolled out once per method from the same initial state and operator noise
(the study's common random numbers) on the C engine, recording each control step's physics state.
Frames are rendered offscreen by MuJoCo (EGL, which needs no display; ``MUJOCO_GL`` may choose
another platform), the methods side by side, each labelled with its name, the step and the alpha
it executed. A second image plots alpha over time with the human's active segments shaded.
"""

from __future__ import annotations

import io as _bytesio

import jax
import numpy as np

from saps_mjx.study import Study

def record(study: Study, variant: str, episode: int) -> tuple[list[str], list[dict]]:
    """Roll out episode ``episode`` of ``variant`` for every method of ``study``; returns
    (method labels, per-step trace dicts with a leading method axis)."""
    from saps_mjx.grid import build_cells, chunk_specs
    from saps_mjx.setup import set_up_study

    study = study.replace(variants=(variant,), episodes=max(study.episodes, episode + 1)).validated()
    if not 0 <= episode < study.episodes:
        raise ValueError(f"episode: must be an integer in [0, {study.episodes - 1}], got {episode}")
    setup = set_up_study(study, backend="mujoco")  # the C engine records every step's physics state
    cells, meta = build_cells(study, setup.scene)
    total = len(meta) * study.episodes
    one = [chunk_specs(cells, study.seed, study.episodes, i * study.episodes + episode, 1, total, study.population)
           for i in range(len(meta))]
    specs = jax.tree.map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]), *one)
    trace: list = []
    with setup:
        setup.rollout()(specs, trace=trace)
    return [m["method"] for m in meta], trace


def per_step(trace: list[dict]) -> dict[str, np.ndarray]:
    """(methods, T) arrays of the executed alpha, the human's activity and doneness per step."""
    alpha_sum = np.stack([t["alpha_sum"] for t in trace], 1)
    active = np.stack([t["active_steps"] for t in trace], 1)
    done = np.stack([t["done"] for t in trace], 1)
    alpha = np.diff(alpha_sum, axis=1, prepend=0.0)
    human = np.diff(active, axis=1, prepend=0) > 0
    return {"alpha": np.where(done, np.nan, alpha), "active": human & ~done, "done": done}


class FrameRenderer:
    """Offscreen MuJoCo renderer for a scene's model (closed explicitly: EGL dislikes late cleanup)."""

    def __init__(self, model, width: int, height: int, camera: str | None):
        import mujoco

        self.mujoco, self.model = mujoco, model
        self.data = mujoco.MjData(model)
        if camera is None:
            camera = model.camera(0).name if model.ncam else None
        elif camera not in {model.camera(i).name for i in range(model.ncam)}:
            raise ValueError(f"camera: unknown camera {camera!r}; the model has "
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


def render_frames(scene, labels: list[str], trace: list[dict], *, stride: int = 2, width: int = 320,
                  height: int = 240, camera: str | None = None) -> list:
    """PIL frames, methods side by side, until every method's episode has ended (plus a moment)."""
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
                a = steps["alpha"][b, t]
                status = "done" if steps["done"][b, t] else f"alpha {a:.2f}" + (" human" if steps["active"][b, t] else "")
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
