"""Per-step trajectories: the spec's grammar, the file a run keeps, and render --from drawing from it."""

import json
import math
import os
import re

import numpy as np
import pandas as pd
import pytest

from saps_mjx.traces import render

from saps_mjx.traces import trajectories
from saps_mjx.cli import main
from saps_mjx.cli.common import CLIError
from saps_mjx.io.files import FILE_MODE
from saps_mjx.sim.study import MethodSpec, Study

VARIANTS = ("nominal", "d0.29_dx-0.08_dy-0.28")
TINY_RUN = ["run", "--episodes", "2", "--methods", "policy,cosine", "--variants", "nominal", "--quiet"]


def test_spec_names_episodes_of_every_variant_or_of_one():
    assert trajectories.parse_spec("1,0", VARIANTS, 2) == (
        ("nominal", 0), ("nominal", 1), ("d0.29_dx-0.08_dy-0.28", 0), ("d0.29_dx-0.08_dy-0.28", 1))
    # in the study's variant order, each once, whatever order and repeats the spec has
    assert trajectories.parse_spec("d0.29_dx-0.08_dy-0.28:3, nominal:0,nominal:0", VARIANTS, 4) == (
        ("nominal", 0), ("d0.29_dx-0.08_dy-0.28", 3))
    assert trajectories.parse_spec("0,nominal:2", VARIANTS, 3) == (
        ("nominal", 0), ("nominal", 2), ("d0.29_dx-0.08_dy-0.28", 0))
    pairs = trajectories.parse_spec("nominal:1,d0.29_dx-0.08_dy-0.28:0", VARIANTS, 2)
    assert trajectories.parse_spec(trajectories.spec_text(pairs), VARIANTS, 2) == pairs


@pytest.mark.parametrize("spec, says", [
    ("", "empty"), ("x", "'x' is neither"), ("nominal:", "'nominal:' is neither"), (":1", "':1' is neither"),
    ("-1", "'-1' is neither"), ("0,,1", "'' is neither"), ("1.5", "'1.5' is neither"), ("²", "is neither"),
    ("2", "episode 2 in '2' is past the study's 2 episode(s) per cell (0 to 1)"),
    ("nope:0", "unknown variant 'nope'; the study runs nominal, d0.29"),
])
def test_bad_specs_say_what_is_allowed(spec, says):
    with pytest.raises(ValueError) as caught:
        trajectories.parse_spec(spec, VARIANTS, 2)
    message = str(caught.value)
    assert message.startswith("--trajectories: ") and says in message and "\n" not in message


def test_bad_spec_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    from saps_mjx.rollout import run as run_module

    monkeypatch.setattr(run_module, "run_study", lambda *a, **k: pytest.fail("ran before refusing the spec"))
    for spec in ("nominal:2", "d0.29_dx-0.08_dy-0.28:0", "a,b"):  # past the episodes; a variant not run
        assert main([*TINY_RUN, "--out", str(tmp_path / "out"), "--trajectories", spec]) == 2
        err = capsys.readouterr().err
        assert "--trajectories" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_trajectories_are_refused_on_the_real_benchmark():
    from saps_mjx.workflows.study_run import kept_trajectories

    study = Study(name="t", scene="pick", methods=(MethodSpec("policy"),), episodes=2)
    with pytest.raises(ValueError, match="^--trajectories: not with --backend libero"):
        kept_trajectories("0", study, "libero")
    assert kept_trajectories(None, study, "libero") == ()


def _disk_full(*args, **kwargs):
    raise OSError("disk full")


def _trace(n_steps, done_at, n_methods=2, n_state=5):
    """A recorded trace with every key a real one has; method b is done from step done_at[b]."""
    rng = np.random.default_rng(0)
    alpha = rng.uniform(0, 1, (n_methods, n_steps)).astype(np.float32)
    active = rng.uniform(0, 1, (n_methods, n_steps)) > 0.5
    done = np.arange(n_steps)[None] >= np.asarray(done_at)[:, None]
    alpha, active = np.where(done, 0, alpha), active & ~done
    return [{"alpha_sum": alpha[:, :t + 1].sum(1), "active_steps": active[:, :t + 1].sum(1), "done": done[:, t],
             "stage": done[:, t].astype(np.int32), "sensordata": rng.normal(size=(n_methods, 6)).astype(np.float32),
             "action": rng.normal(size=(n_methods, 7)).astype(np.float32),
             "physics": rng.normal(size=(n_methods, n_state))} for t in range(n_steps)]


def _frame(parts):
    """A table of the given (variant, episode, trace) parts, as record builds it."""
    columns = [{"variant": v, "episode": e, **trajectories.episode_columns(
        ["policy", "cosine"], trace, ctrl_dt=0.05, stages=1, ee=slice(0, 3))} for v, e, trace in parts]
    return trajectories.trajectory_frame("t", "pick", columns)


def test_a_stored_episode_renders_as_the_recorded_one():
    trace = _trace(6, done_at=[4, 6])
    frame = _frame([("nominal", 1, trace)])
    assert list(frame.columns) == list(trajectories.COLUMNS)
    assert len(frame) == 2 * 6 and frame["time_s"].iloc[-1] == pytest.approx(5 * 0.05)
    labels, stored = trajectories.stored_trace(frame, "nominal", 1)
    assert labels == ["policy", "cosine"] and len(stored) == len(trace)
    recorded, drawn = render.per_step(trace), render.per_step(stored)
    np.testing.assert_allclose(drawn["alpha"], recorded["alpha"], rtol=1e-6)  # NaN where done, in both
    for key in ("active", "done"):
        np.testing.assert_array_equal(drawn[key], recorded[key])
    np.testing.assert_array_equal(np.stack([s["physics"] for s in stored], 1),
                                  np.stack([s["physics"] for s in trace], 1))


def test_the_file_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    study = Study(name="t", scene="pick", methods=(MethodSpec("policy"), MethodSpec("cosine")), episodes=2)
    pairs = (("nominal", 0), ("nominal", 1))
    frame = _frame([("nominal", 0, _trace(3, [2, 3])), ("nominal", 1, _trace(4, [4, 1]))])
    path = tmp_path / trajectories.FILE
    info = trajectories.write(path, study, pairs, frame)
    assert os.stat(path).st_mode & 0o777 == FILE_MODE  # a normal file's mode, not a temporary's 0600
    before = path.read_bytes()
    monkeypatch.setattr("pyarrow.parquet.write_table", _disk_full)
    with pytest.raises(OSError):
        trajectories.write(path, study, pairs, frame.iloc[:2])
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == [trajectories.FILE]
    monkeypatch.undo()
    read, stored_info = trajectories.read(path)
    assert stored_info == info and stored_info["episodes"] == "nominal:0,nominal:1"
    assert trajectories.stored_episodes(read) == list(pairs)
    pd.testing.assert_frame_equal(read.drop(columns=["action", "physics"]), frame.drop(columns=["action", "physics"]))
    assert np.stack(read["physics"]).shape == (2 * 3 + 2 * 4, 5)


def test_stored_episodes_are_picked_or_listed():
    stored = [("nominal", 0), ("nominal", 3), ("far", 3)]
    assert trajectories.pick_episode(stored, None, None) == ("nominal", 0)
    assert trajectories.pick_episode(stored, "far", None) == ("far", 3)
    assert trajectories.pick_episode(stored, None, 3) == ("nominal", 3)
    for variant, episode, asked in (("far", 0, "far:0"), ("near", None, "variant 'near'"), (None, 1, "episode 1")):
        with pytest.raises(ValueError, match=f"^--from: {asked} is not stored; the file holds "
                                             "nominal:0,nominal:3,far:3$"):
            trajectories.pick_episode(stored, variant, episode)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A tiny run that keeps episode 1 of its one variant."""
    out = tmp_path_factory.mktemp("traj") / "res"
    assert main([*TINY_RUN, "--out", str(out), "--trajectories", "1"]) == 0
    return out


def test_run_keeps_every_step_of_every_method(run_folder):
    import mujoco

    from saps_mjx.scenes import get_scene

    frame = pd.read_parquet(run_folder / trajectories.FILE)
    assert list(frame.columns) == list(trajectories.COLUMNS)
    dtypes = {c: str(t) for c, t in frame.dtypes.items()}
    assert {c: dtypes[c] for c in trajectories.NAME_COLUMNS} == dict.fromkeys(trajectories.NAME_COLUMNS, "category")
    assert [dtypes[c] for c in ("episode", "step", "stage")] == ["int64"] * 3
    assert [dtypes[c] for c in ("human_active", "done", "success")] == ["bool"] * 3
    assert [dtypes[c] for c in ("time_s", "alpha", "ee_x", "ee_y", "ee_z")] == ["float64"] * 5
    assert set(frame["study"]) == {"libero-distance"} and set(frame["scene"]) == {"pick"}
    assert trajectories.stored_episodes(frame) == [("nominal", 1)]
    per_method = frame.groupby("method", observed=True)["step"]
    assert sorted(per_method.groups) == ["cosine", "policy"]
    n_steps = per_method.size().iloc[0]
    for _, steps in per_method:  # one row per step, every method as long as the episode's longest
        assert steps.tolist() == list(range(n_steps))
    scene = get_scene("pick")
    np.testing.assert_allclose(frame["time_s"], frame["step"] * scene.ctrl_dt)
    assert {len(p) for p in frame["physics"]} == {mujoco.mj_stateSize(scene.model,
                                                                       mujoco.mjtState.mjSTATE_FULLPHYSICS)}
    assert {len(a) for a in frame["action"]} == {7}
    assert os.stat(run_folder / trajectories.FILE).st_mode & 0o777 == FILE_MODE
    manifest = json.loads((run_folder / "manifest.json").read_text())
    assert manifest["trajectories"] == {"spec": "1", "episodes": "nominal:1", "file": trajectories.FILE,
                                        "engine": "mujoco"}
    assert not [p for p in run_folder.iterdir() if p.name.startswith(".")]


def test_recorded_episodes_agree_with_the_run(run_folder):
    """Common random numbers: recorded again after the run, the episode is the run's."""
    frame = pd.read_parquet(run_folder / trajectories.FILE)
    episodes = pd.read_csv(run_folder / "episodes.csv")
    for method, rows in frame.groupby("method", observed=True):
        row = episodes[(episodes["method"] == method) & (episodes["episode"] == 1)].iloc[0]
        last = rows.iloc[-1]
        assert (~rows["done"]).sum() == row["steps"]  # the steps the controller acted
        assert last["stage"] == row["stages_done"] and bool(last["success"]) == bool(row["success"])
        assert last["done"] and not rows["done"].iloc[0]
        live = rows[~rows["done"]]
        assert live["alpha"].mean() == pytest.approx(row["mean_alpha"], rel=1e-5)
        assert live["human_active"].mean() == pytest.approx(row["intervention_rate"], rel=1e-6)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's, as read_frames starts ffmpeg
def test_render_from_draws_the_stored_episode_without_a_rollout(run_folder, tmp_path, capsys, monkeypatch):
    import imageio_ffmpeg

    from saps_mjx.rollout import setup

    monkeypatch.setattr(setup, "set_up_study", lambda *a, **k: pytest.fail("render --from rolled out"))
    monkeypatch.setattr(render, "record_episodes", lambda *a, **k: pytest.fail("render --from rolled out"))
    file = run_folder / trajectories.FILE
    out = tmp_path / "r"
    assert main(["render", "--from", str(file), "--stride", "20", "--width", "64", "--height", "48",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    n_steps = len(pd.read_parquet(file).query("method == 'policy'"))
    assert re.search(r"episode nominal:1, (\d+) frames, policy, cosine", printed)
    assert sorted(p.name for p in out.iterdir()) == ["alpha.png", "episode.mp4"]
    reader = imageio_ffmpeg.read_frames(str(out / "episode.mp4"))
    assert next(reader)["size"] == (2 * 64, 48)
    assert len(list(reader)) == math.ceil(n_steps / 20)

    assert main(["render", "--from", str(file), "--episode", "0", "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err
    assert "--from: episode 0 is not stored; the file holds nominal:1" in err and err.count("\n") == 1
    assert main(["render", "--from", str(run_folder / "episodes.parquet"), "--out", str(tmp_path / "no")]) == 2
    assert "not a trajectories file" in capsys.readouterr().err
    assert main(["render", "libero-distance", "--from", str(file), "--out", str(tmp_path / "no")]) == 2
    assert "drop STUDY" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


def test_a_failed_recording_leaves_no_results(tmp_path, monkeypatch):
    monkeypatch.setattr(trajectories, "record", _disk_full)
    with pytest.raises(OSError):
        main([*TINY_RUN, "--out", str(tmp_path / "res"), "--trajectories", "0"])
    assert list(tmp_path.iterdir()) == []  # the staging folder is gone, and nothing was published
