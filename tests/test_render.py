"""Rollout pictures: offscreen frames are not blank, the methods sit side by side, alpha is plotted."""

import io

import numpy as np
from PIL import Image

from saps_mjx import render
from saps_mjx.cli import main
from saps_mjx.study import MethodSpec, Study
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


def test_render_command_writes_gif_and_alpha_plot(tmp_path, capsys):
    out = tmp_path / "r"
    rc = main(["render", "--variant", "nominal", "--methods", "policy,teleop", "--stride", "20",
               "--width", "64", "--height", "48", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    gif = Image.open(out / "episode.gif")
    assert gif.size == (128, 48) and gif.n_frames >= 2
    png = Image.open(io.BytesIO((out / "alpha.png").read_bytes()))
    assert png.size[0] > 200


def test_render_refuses_unknown_camera_and_variant(tmp_path, capsys):
    assert main(["render", "--variant", "nope", "--out", str(tmp_path)]) == 2
    assert "variant" in capsys.readouterr().err
    assert main(["render", "--camera", "nope", "--methods", "policy", "--stride", "50", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "camera" in err and err.count("\n") == 1
