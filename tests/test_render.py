"""Rollout pictures: offscreen frames are not blank, the methods sit side by side, alpha is plotted."""

import io
import re

import numpy as np
import pytest
from PIL import Image

from saps_mjx.traces import render
from saps_mjx.cli import main
from saps_mjx.experiments import get_study
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.scenes import get_scene


def test_frames_show_the_scene_and_every_method():
    study = Study(name="r", scene="pick", methods=(MethodSpec("policy"), MethodSpec("cosine")), episodes=1)
    labels, trace = render.record(study, "d0.29_dx-0.08_dy-0.28", 0)
    assert labels == ["policy", "cosine"]
    frames = render.render_frames(get_scene("pick"), labels, trace[:9], stride=4, width=96, height=72)
    assert len(frames) == 3 and frames[0].size == (2 * 96, 72)
    img = np.asarray(frames[-1]).astype(float)
    assert img.std() > 10 and img.mean() > 10  # not blank: table, arm and basket are drawn
    # the arm moved between the first and the last frame
    assert np.abs(np.asarray(frames[0]).astype(float) - img).mean() > 0.5
    steps = render.per_step(trace)
    assert steps["alpha"].shape == (2, len(trace)) and np.nanmax(steps["alpha"][0]) == 1.0


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's, as read_frames starts ffmpeg
def test_render_command_writes_mp4_and_alpha_plot(tmp_path, capsys):
    import imageio_ffmpeg

    out = tmp_path / "r"
    rc = main(["render", "--variant", "nominal", "--methods", "policy,teleop", "--stride", "20",
               "--width", "64", "--height", "48", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert re.search(r"^episode \d+: ", captured.out, re.M)  # the default episode, and why
    assert sorted(p.name for p in out.iterdir()) == ["alpha.png", "episode.mp4"]  # no temporary left behind
    mp4 = (out / "episode.mp4").read_bytes()
    assert mp4[4:8] == b"ftyp"  # an ISO base media file: its first box says which brand
    reader = imageio_ffmpeg.read_frames(str(out / "episode.mp4"))
    meta = next(reader)
    frames = list(reader)
    assert meta["size"] == (128, 48) and meta["codec"].startswith("h264")
    assert len(frames) == int(re.search(r"(\d+) frames", captured.out).group(1)) >= 2
    assert all(len(f) == 128 * 48 * 3 for f in frames)
    png = Image.open(io.BytesIO((out / "alpha.png").read_bytes()))
    assert png.size[0] > 200


def test_render_refuses_an_odd_mp4_size(tmp_path, capsys):
    assert main(["render", "--width", "65", "--height", "48", "--methods", "policy", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--width/--height" in err and "even" in err and err.count("\n") == 1
    frames = [Image.new("RGB", (65, 48))] * 2
    with pytest.raises(ValueError, match="even width and height"):
        render.write_mp4(tmp_path / "odd.mp4", frames, fps=10)
    assert list(tmp_path.iterdir()) == []


def test_gif_format_is_still_written():
    gif = Image.open(io.BytesIO(render.gif_bytes([Image.new("RGB", (33, 17), c) for c in ("red", "blue")], 10)))
    assert gif.size == (33, 17) and gif.n_frames == 2


def test_default_episode_is_one_where_the_operator_acts(monkeypatch):
    # a near variant: the operator leaves most episodes to the policy, but not all
    study = get_study("libero-distance")
    study = study.replace(methods=tuple(m for m in study.methods if m.display in ("policy", "cosine")), episodes=4)
    recorded = []
    record_episodes = render.record_episodes

    def spy(*args):
        labels, traces = record_episodes(*args)
        recorded.extend(traces)
        return labels, traces

    monkeypatch.setattr(render, "record_episodes", spy)
    episode, labels, trace, why = render.default_episode(study, "d0.08_dx+0.00_dy-0.08")
    assert labels == ["policy", "cosine"] and why.startswith(f"episode {episode}: the first where the operator acts")
    steps = render.per_step(trace)
    assert steps["active"].any()
    assert not np.array_equal(steps["alpha"][0], steps["alpha"][1], equal_nan=True)
    assert trace is recorded[episode]
    assert not any(render.per_step(t)["active"].any() for t in recorded[:episode])  # the first such


def _trace(alpha, active, physics):
    """A recorded trace of len(alpha[0]) steps for len(alpha) methods, none of which ends."""
    alpha, active = np.asarray(alpha, float), np.asarray(active, int)
    return [{"alpha_sum": alpha[:, :t + 1].sum(1), "active_steps": active[:, :t + 1].sum(1),
             "done": np.zeros(len(alpha), bool), "physics": np.asarray(physics, float)[:, t:t + 1]}
            for t in range(alpha.shape[1])]


def test_default_episode_skips_idle_and_identical_runs_and_falls_back_to_0(monkeypatch):
    idle = _trace([[1, 1], [1, 1]], [[0, 0], [0, 0]], [[0, 1], [0, 2]])  # nobody acts
    same = _trace([[1, 0], [1, 0]], [[0, 1], [0, 1]], [[0, 1], [0, 1]])  # acts, but the runs are one
    acts = _trace([[1, 0], [1, 1]], [[0, 1], [0, 0]], [[0, 1], [0, 2]])
    study = Study(name="r", scene="pick", methods=(MethodSpec("policy"), MethodSpec("cosine")), episodes=3)
    for traces, expected in (([idle, same, acts], 2), ([idle, same], 0)):
        monkeypatch.setattr(render, "record_episodes", lambda *a, traces=traces: (["policy", "cosine"], traces))
        episode, _, trace, why = render.default_episode(study, "nominal")
        assert (episode, trace) == (expected, traces[expected])
        assert why.startswith(f"episode {expected}: ") and ("none of the first 2" in why) == (expected == 0)


def test_render_refuses_unknown_camera_and_variant(tmp_path, capsys):
    assert main(["render", "--variant", "nope", "--out", str(tmp_path)]) == 2
    assert "variant" in capsys.readouterr().err
    assert main(["render", "--camera", "nope", "--methods", "policy", "--stride", "50", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "camera" in err and err.count("\n") == 1


def test_an_ended_tile_says_success_or_failure():
    assert render.status_text(0.4, True, False, False, True) == "alpha 0.40 human"  # still running
    assert render.status_text(1.0, False, True, False, True) == "SUCCESS"
    assert render.status_text(1.0, False, True, False, False) == "FAILURE"
    assert render.status_text(1.0, False, False, True, False) == "FAILURE (time limit)"  # the recording ran out
    assert render.status_text(1.0, False, True, False, None) == "ended"  # a stored trace without its stage


def test_outcomes_come_from_the_stages_done():
    scene = get_scene("pick")
    trace = [{"stage": np.array([0, 0])}, {"stage": np.array([1, 0])}]
    assert render.episode_outcomes(scene, "nominal", trace) == [True, False]
    assert render.episode_outcomes(scene, "nominal", [{"done": np.array([True])}]) is None


GL_PROBE = """
import os
os.environ.pop("MUJOCO_GL", None)
os.environ.pop("PYOPENGL_PLATFORM", None)
import mujoco
import numpy as np
from saps_mjx.traces import render
from saps_mjx.scenes import get_scene
model = get_scene("pick").model
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
state = np.zeros(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
mujoco.mj_getState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
renderer = render.FrameRenderer(model, 32, 24, None)
image = renderer.frame(state)
renderer.close()
print(os.environ["MUJOCO_GL"], float(image.std()))
"""


def test_rendering_from_python_picks_an_offscreen_platform_itself():
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", GL_PROBE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    platform, spread = done.stdout.split()
    assert platform in render.GL_PLATFORMS and float(spread) > 5  # a drawn scene, not a blank frame
