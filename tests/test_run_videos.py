"""``run --videos N``: an MP4 per variant and episode beside the episodes, linked from report.html,
each method's outcome in the report the one its row in episodes.csv records."""

from __future__ import annotations

import re

import pytest

from saps_mjx.cli import main
from saps_mjx.files import read_csv

VARIANT = "nominal"


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's, as ffmpeg starts
def test_run_videos_writes_linked_mp4s_whose_outcomes_match_the_episodes(tmp_path, capsys):
    import imageio_ffmpeg

    out = tmp_path / "run"
    # The scene check's one method on the nominal box: the shortest episode there is to record.
    rc = main(["run", "oracle", "--variants", VARIANT, "--episodes", "1", "--videos", "1", "--backend", "mujoco",
               "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    video = out / "videos" / VARIANT / "episode_0.mp4"
    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    assert meta["codec"].startswith("h264") and meta["size"] == (320, 240) and len(list(reader)) >= 2
    page = (out / "report.html").read_text()
    assert f'href="videos/{VARIANT}/episode_0.mp4"' in page
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith(f"| {VARIANT} | 0 |"))
    shown = [cell.strip() for cell in row.strip("|").split("|")][2]
    (episode,) = read_csv(out / "episodes.csv")
    assert shown == ("success" if episode["success"] else "failure")
    assert not [p for p in out.rglob("*") if re.match(r"^\.", p.name)]  # no temporary left behind


def test_videos_are_refused_on_the_real_benchmark(tmp_path, capsys):
    assert main(["run", "libero-pro", "--backend", "libero", "--videos", "1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--videos: not with --backend libero" in err and err.count("\n") == 1
