"""``run --videos N``: an MP4 per variant and episode beside the episodes, linked from report.html,
each method's outcome in the report the one its row in episodes.csv records; ``run --log
tensorboard``: event files TensorBoard's own reader loads, holding the run's numbers."""

from __future__ import annotations

import re

import pytest

import saps_mjx

from saps_mjx.cli import main
from saps_mjx.io.files import read_csv
from saps_mjx.store.run_log import RunLog, TensorBoardSink

VARIANT = "nominal"


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's, as ffmpeg starts
def test_run_videos_and_log_write_linked_mp4s_and_event_files_matching_the_episodes(tmp_path, capsys):
    import imageio_ffmpeg

    out = tmp_path / "run"
    # The scene check's one method on the nominal box: the shortest episode there is to record.
    rc = main(["run", "oracle", "--variants", VARIANT, "--episodes", "1", "--videos", "1", "--backend", "mujoco",
               "--log", "tensorboard", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0, err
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
    (logdir,) = (tmp_path / "tensorboard" / "run").iterdir()  # one run per invocation, beside the results
    assert f"logging to {logdir}" in err.replace("\n", "")
    scalars = read_scalars(logdir)
    assert scalars["summary/teleop/success_rate"] == [(0, float(episode["success"]))]
    assert scalars["success_by_variant/teleop"] == [(0, float(episode["success"]))]
    assert scalars["progress/episodes_done"][-1][1] >= 1


def test_videos_are_refused_on_the_real_benchmark(tmp_path, capsys):
    assert main(["run", "libero-pro", "--backend", "libero", "--videos", "1", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--videos: not with --backend libero" in err and err.count("\n") == 1


def read_scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    """Every scalar series in ``logdir``'s event files, loaded as TensorBoard's scalars dashboard
    loads them: its plugin event accumulator, the series its scalars plugin owns."""
    from tensorboard.backend.event_processing.plugin_event_accumulator import EventAccumulator
    from tensorboard.util import tensor_util

    events = EventAccumulator(str(logdir), size_guidance={"tensors": 0})  # 0: keep every point
    events.Reload()
    return {tag: [(e.step, float(tensor_util.make_ndarray(e.tensor_proto))) for e in events.Tensors(tag)]
            for tag in events.Tags()["tensors"] if events.SummaryMetadata(tag).plugin_data.plugin_name == "scalars"}


def test_the_log_counts_episodes_across_phases_and_keeps_every_cell(tmp_path):
    log = RunLog(TensorBoardSink(tmp_path / "tb"))
    for done in (0, 5, 10):  # the study's 10 episodes
        log.progress(done, 10)
    for done in (2, 4):  # its decision map's, counted from zero again
        log.progress(done, 4)
    summary = [{"method": m, "variant_index": v, "success_rate": 0.1 * v + (m == "cosine") * 0.5,
                "intervention_rate": 0.2} for m in ("policy", "cosine") for v in range(3)]
    pooled = [{"method": m, "success_rate": 0.4, "intervention_rate": 0.1, "completion_time_s": 6.5}
              for m in ("policy", "cosine")]
    log.results(summary, pooled, {"best": {"success_rate": 0.6}})
    log.close()
    scalars = read_scalars(tmp_path / "tb")
    assert [step for step, _ in scalars["progress/episodes_done"]] == [0, 5, 10, 12, 14]
    assert scalars["success_by_variant/cosine"] == [(v, pytest.approx(0.5 + 0.1 * v)) for v in range(3)]
    assert scalars["summary/policy/completion_time_s"] == [(0, 6.5)]
    assert scalars["summary/best_within_budget/success_rate"] == [(0, pytest.approx(0.6))]


def test_log_names_a_missing_extra(monkeypatch, tmp_path, capsys):
    import saps_mjx.store.run_log

    monkeypatch.setattr(saps_mjx.store.run_log, "missing_package", lambda kind: kind)
    assert main(["run", "oracle", "--log", "tensorboard", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--log tensorboard: needs the tensorboard extra" in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()


def test_a_sweep_logs_its_progress_and_each_arm(tmp_path, capsys):
    config = tmp_path / "two.toml"
    config.write_text('name = "two"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = 2\nseed = 3\n'
                      '[[methods]]\nname = "policy"\n[[methods]]\nname = "teleop"\n')
    out = tmp_path / "sweeps" / "two"
    assert main(["sweep", str(config), "--out", str(out), "--backend", "mujoco", "--log", "tensorboard",
                 "--quiet"]) == 0
    (logdir,) = (tmp_path / "sweeps" / "tensorboard" / "two").iterdir()  # beside the store
    assert f"logging to {logdir}" in capsys.readouterr().err.replace("\n", "")
    scalars = read_scalars(logdir)
    assert scalars["progress/episodes_done"][-1][1] == 4
    arms = saps_mjx.load_sweep(out).groupby("arm", observed=True).success.mean()
    for arm, success in arms.items():
        assert scalars[f"arms/{arm}/success_rate"] == [(0, pytest.approx(success))]
