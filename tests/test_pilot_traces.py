"""Pilot traces as numbers: per-cell statistics of hand-made traces with known answers, the
summary command, and a trace folder as a calibration target (parsed, not fitted)."""

import json
import math

import numpy as np
import pytest

from saps_mjx import pilot

from saps_mjx.traces import pilot_traces

DT = 0.05  # the hand-made traces' control period (the pick scene's 20 Hz)


def trace_columns(active, success, speeds):
    """A trace's columns: ``speeds[i]`` m/s along +x at step ``i``."""
    n = len(active)
    command = np.zeros((n, 7))
    command[:, 0] = speeds
    return {"time_s": np.arange(n) * DT, "active": np.array(active, bool), "success": np.array(success, bool),
            "command": command}


# teleop on nominal: taken over at step 2, let go for 3 steps, a success seen at step 8
A = trace_columns([0, 0, 1, 1, 0, 0, 0, 1, 1, 0], [0] * 8 + [1, 1], [0, 0, .2, .2, 0, 0, 0, .1, .1, 0])
# teleop on nominal: active throughout, no success (so the full 24 s time limit)
B = trace_columns([1] * 6, [0] * 6, [.2] * 6)


def write_folder(folder, episodes, scene="pick"):
    """A trace folder as ``saps-mjx pilot`` writes it, with only the columns the statistics read;
    ``episodes`` are (columns, method, variant, practice, outcome)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (columns, method, variant, practice, outcome) in enumerate(episodes):
        name = pilot.episode_file(i)
        pq.write_table(pa.table({"time_s": columns["time_s"], "active": columns["active"],
                                 "success": columns["success"],
                                 "command": pa.array(list(columns["command"].astype(np.float32)),
                                                     pa.list_(pa.float32()))}), folder / name)
        entries.append({"file": name, "entry": i, "method": method, "variant": variant, "episode": i,
                        "practice": practice, "outcome": outcome, "time_limit_s": 24.0})
    (folder / "manifest.json").write_text(json.dumps({"format": pilot.TRACE_FORMAT, "scene": scene, "ctrl_dt": DT,
                                                      "episodes": entries}))
    return folder


@pytest.fixture
def folder(tmp_path):
    return write_folder(tmp_path / "traces", [
        (A, "teleop", "nominal", False, "ended"),
        (B, "teleop", "nominal", False, "stopped"),
        (A, "teleop", "nominal", True, "ended"),        # practice: left out
        (B, "teleop", "nominal", False, "interrupted"),  # the page went away: left out
        (A, "cosine", "nominal", False, "ended"),
    ])


def test_one_trace_s_statistics():
    assert pilot_traces.active_runs(A["active"]) == [(2, 4), (7, 9)]
    assert pilot_traces.pause_steps(A["active"]) == [3]
    assert pilot_traces.pause_steps([0, 1, 0, 0]) == []  # idle before the first / after the last run is no pause
    assert pilot_traces.release_count(A["active"]) == 2 and pilot_traces.release_count(B["active"]) == 0
    assert pilot_traces.onset_s(A["time_s"], A["active"]) == pytest.approx(0.10)
    assert pilot_traces.onset_s(A["time_s"], np.zeros(10, bool)) is None
    a = pilot_traces.episode_statistics(A, DT, 24.0)
    assert a["success"] and a["completion_time_s"] == pytest.approx(0.40) and a["intervention_rate"] == 0.4
    np.testing.assert_allclose(a["active_speeds"], [.2, .2, .1, .1])
    assert a["pauses_s"] == [pytest.approx(0.15)]
    b = pilot_traces.episode_statistics(B, DT, 24.0)
    assert not b["success"] and b["completion_time_s"] == 24.0 and b["onset_s"] == 0.0 and b["pauses_s"] == []


def test_a_folder_is_summarized_per_cell_without_practice_or_interrupted_episodes(folder):
    rows = pilot_traces.summarize(folder)
    assert [(r["method"], r["variant"], r["n"]) for r in rows] == [("cosine", "nominal", 1), ("teleop", "nominal", 2)]
    teleop = rows[1]
    assert teleop["success_rate"] == 0.5 and teleop["intervention_rate"] == pytest.approx(0.7)
    assert teleop["completion_time_s"] == pytest.approx(12.2)
    assert teleop["completion_time_sd_s"] == pytest.approx(23.6 / math.sqrt(2))
    speeds = [.2, .2, .1, .1] + [.2] * 6
    assert teleop["active_speed_mean_m_s"] == pytest.approx(0.18)
    assert teleop["active_speed_sd_m_s"] == pytest.approx(np.std(speeds, ddof=1))
    assert (teleop["pauses"], teleop["pause_mean_s"], teleop["pause_sd_s"]) == (1, pytest.approx(0.15), None)
    assert (teleop["onset_n"], teleop["onset_mean_s"]) == (2, pytest.approx(0.05))
    assert teleop["releases_mean"] == 1.0 and teleop["releases_sd"] == pytest.approx(math.sqrt(2))
    assert rows[0]["completion_time_sd_s"] is None  # one episode: no spread
    assert pilot_traces.pooled(folder, "teleop", ["other"])["n"] == 0


def test_a_missing_or_foreign_folder_is_a_one_line_error(tmp_path):
    with pytest.raises(ValueError, match=r"^pilot: .* is not a pilot trace folder \(no manifest.json\)$"):
        pilot_traces.summarize(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match=r"is not a pilot trace manifest"):
        pilot_traces.summarize(tmp_path)


def test_the_summary_command_prints_and_writes_summary_csv(folder, capsys):
    from saps_mjx.cli import pilot as command
    from saps_mjx.cli.common import CLIError, Parser
    from saps_mjx.io.files import read_csv

    parser = Parser(prog="saps-mjx")
    command.add_parser(parser.add_subparsers(dest="command", parser_class=Parser))
    assert command.run(parser.parse_args(["pilot", "--summary", str(folder)]), []) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:4] == ["method", "variant", "n", "success_rate"]
    assert out[2].split()[:4] == ["teleop", "nominal", "2", "0.500"]
    rows = read_csv(folder / "summary.csv")
    assert [r["method"] for r in rows] == ["cosine", "teleop"] and rows[1]["intervention_rate"] == pytest.approx(0.7)
    with pytest.raises(CLIError, match=r"^--summary: the traces name their methods; drop --method$"):
        command.run(parser.parse_args(["pilot", "--summary", str(folder), "--method", "teleop"]), [])
    with pytest.raises(CLIError, match=r"^--summary: .* is not a pilot trace folder"):
        command.run(parser.parse_args(["pilot", "--summary", str(folder / "nope")]), [])


# ---------------------------------------------------------------------------------- calibration targets

def calibration(folder, allow=False, **target):
    from saps_mjx.analyses.calibration import parse_config
    from saps_mjx.experiments import get_study

    config = {"study": "libero-distance", "episodes": 2, "seed": 5, "allow_outcome_targets": allow,
              "targets": [{"pilot": str(folder), "method": "teleop", "statistic": "success_rate", **target}],
              "parameters": [{"name": "operator_scale", "fields": ["speed"], "low": 0.5, "high": 2.0}]}
    return parse_config(config, get_study)


def test_a_teleop_pilot_cell_is_an_input_target(folder):
    from saps_mjx.analyses.calibration import _rate_se

    (target,) = calibration(folder).targets
    assert (target.method, target.statistic, target.variants, target.n) == ("teleop", "success_rate", ("nominal",), 2)
    assert target.value == 0.5 and target.se == pytest.approx(_rate_se(0.5, 2)) and target.role == "input-teleop-pilot"
    assert target.source.startswith("pilot ") and target.source.endswith("[teleop]")
    (time,) = calibration(folder, statistic="completion_time_s", variants=["nominal"]).targets
    assert time.value == pytest.approx(12.2) and time.se == pytest.approx(23.6 / math.sqrt(2) / math.sqrt(2))


def test_a_bad_pilot_target_is_a_one_line_error(folder, tmp_path):
    with pytest.raises(ValueError, match=r"^targets.0.pilot: '.*nowhere' is not a pilot trace folder"):
        calibration(tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"^targets.0.method: 'cosine' is a shared-autonomy method"):
        calibration(folder, method="cosine")
    with pytest.raises(ValueError, match=r"^targets.0.statistic: a pilot target is one of"):
        calibration(folder, statistic=None)
    with pytest.raises(ValueError, match=r"^targets.0.value: a pilot target's value is read from its traces"):
        calibration(folder, value=0.4)
    with pytest.raises(ValueError, match=r"^targets.0.n: a pilot target's n is read from its traces"):
        calibration(folder, n=5)
    with pytest.raises(ValueError, match=r"^targets.0: completion_time_s over 1 pilot episode\(s\) has no spread"):
        calibration(folder, method="cosine", statistic="completion_time_s", allow=True)
    with pytest.raises(ValueError, match=r"^targets.0.variants: scene 'pick' has no variant 'far'"):
        calibration(folder, variants=["far"])
    with pytest.raises(ValueError, match=r"^targets.0.pilot: .* has no measured episode of 'policy'"):
        calibration(folder, method="policy")
    with pytest.raises(ValueError, match=r"^targets.0.pilot: the traces are of scene 'drawer'"):
        calibration(write_folder(tmp_path / "drawer", [(A, "teleop", "nominal", False, "ended")], scene="drawer"))


def test_an_outcome_pilot_target_needs_the_flag(folder):
    from saps_mjx.analyses.calibration import parse_config
    from saps_mjx.experiments import get_study

    config = {"study": "libero-distance", "episodes": 2, "seed": 5, "allow_outcome_targets": True,
              "targets": [{"pilot": str(folder), "method": "cosine", "statistic": "intervention_rate"}],
              "parameters": [{"name": "operator_scale", "fields": ["speed"], "low": 0.5, "high": 2.0}]}
    (target,) = parse_config(config, get_study).targets
    assert target.role == "outcome" and target.value == pytest.approx(0.4) and target.n == 1


def test_a_tiny_calibration_fits_to_a_pilot_target(folder):
    """One generation of two candidates on two episodes: the pilot target reaches the fit report."""
    from saps_mjx.analyses.calibration import calibrate, parse_config
    from saps_mjx.experiments import get_study

    config = {"study": "libero-distance", "episodes": 2, "seed": 5, "generations": 1, "population_size": 2,
              "targets": [{"pilot": str(folder), "method": "teleop", "statistic": "success_rate"}],
              "parameters": [{"name": "operator_scale", "fields": ["speed"], "low": 0.5, "high": 2.0}]}
    record = calibrate(parse_config(config, get_study))
    (target,) = record["targets"]
    assert (target["method"], target["role"], target["target"], target["target_n"]) == \
        ("teleop", "input-teleop-pilot", 0.5, 2)
    assert target["source"].startswith("pilot ")


def test_load_of_a_pilot_folder_is_its_steps_with_the_manifest(tmp_path):
    import saps_mjx
    from saps_mjx.experiments import get_study

    study = get_study("libero-distance")
    with pilot.PilotEpisode(study, "teleop", "nominal", 0) as episode:
        for keys in [["KeyW"]] * 3 + [[]] * 2:
            episode.step(pilot.keys_to_command(keys))
        pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(0, "teleop", "nominal", 0, True, -1),
                            outcome="stopped")
        pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(1, "teleop", "nominal", 0, False, 0),
                            outcome="interrupted")
    frame = saps_mjx.load(tmp_path)
    assert len(frame) == 10 and list(frame.columns[:8]) == ["file", "entry", "method", "variant", "episode",
                                                            "practice", "round", "outcome"]
    assert frame["file"].tolist() == ["episode-0000.parquet"] * 5 + ["episode-0001.parquet"] * 5
    assert frame["outcome"].tolist() == ["stopped"] * 5 + ["interrupted"] * 5 and frame["practice"].tolist()[:5] == [True] * 5
    assert frame["step"].tolist() == [0, 1, 2, 3, 4] * 2 and frame["active"].tolist()[:5] == [True] * 3 + [False] * 2
    np.testing.assert_array_equal(np.stack(frame["command"][:5]), np.stack([s.command for s in episode.steps]))
    assert frame.attrs["manifest"]["format"] == pilot.TRACE_FORMAT and len(frame.attrs["manifest"]["episodes"]) == 2
    (tmp_path / "episode-0001.parquet").unlink()
    with pytest.raises(ValueError, match=r"^pilot: .*episode-0001.parquet is listed in .*manifest.json but missing$"):
        saps_mjx.load(tmp_path)


def test_a_trace_folder_exports_to_lerobot_s_layout(tmp_path, capsys):
    import pyarrow.parquet as pq

    from saps_mjx.cli.common import CLIError
    from saps_mjx.experiments import get_study
    from tests.test_pilot import pilot_command

    study = get_study("libero-distance")
    with pilot.PilotEpisode(study, "teleop", "nominal", 0) as episode:
        for keys in [["KeyD"]] * 4 + [[]]:
            episode.step(pilot.keys_to_command(keys))
        for index, practice, outcome in ((0, True, "stopped"), (1, False, "stopped"), (2, False, "interrupted")):
            pilot.write_episode(tmp_path, episode, entry=pilot.PlanEntry(index, "teleop", "nominal", 0, practice, 0),
                                outcome=outcome)
    command, args = pilot_command(["--export", "lerobot", str(tmp_path)])
    assert command.run(args, []) == 0
    out = tmp_path / "lerobot"
    assert capsys.readouterr().out.strip() == f"pilot: wrote 1 episodes (5 frames) as a LeRobot v2.1 dataset to {out}"
    info = json.loads((out / "meta" / "info.json").read_text())
    assert (info["codebase_version"], info["total_episodes"], info["total_frames"], info["fps"]) == ("v2.1", 1, 5, 20)
    data = pq.read_table(out / info["data_path"].format(episode_chunk=0, episode_index=0)).to_pydict()
    assert data["frame_index"] == [0, 1, 2, 3, 4] and data["episode_index"] == [0] * 5 and data["index"] == list(range(5))
    np.testing.assert_array_equal(np.array(data["action"], np.float32), np.stack([s.action for s in episode.steps]))
    np.testing.assert_allclose(np.array(data["observation.state"]), np.stack([s.physics for s in episode.steps]),
                               rtol=1e-6)
    for name, feature in info["features"].items():  # what info.json declares is what the file holds
        assert name in data and (feature["shape"] == [1] or len(data[name][0]) == feature["shape"][0])
    (episode_line,) = (out / "meta" / "episodes.jsonl").read_text().splitlines()
    assert json.loads(episode_line)["length"] == 5 and json.loads(episode_line)["source_file"] == "episode-0001.parquet"
    task = json.loads((out / "meta" / "tasks.jsonl").read_text())
    assert task == {"task_index": 0, "task": "LIBERO-style: pick the cream-cheese box and place it in the basket (nominal)"}
    stats = json.loads((out / "meta" / "episodes_stats.jsonl").read_text())["stats"]
    assert stats["action"]["count"] == [5] and len(stats["action"]["mean"]) == 7
    with pytest.raises(CLIError, match=r"^--export: .*lerobot exists already; give a new folder$"):
        command.run(pilot_command(["--export", "lerobot", str(tmp_path)])[1], [])
    with pytest.raises(CLIError, match=r"^--export: unknown format 'hdf5'; choose from lerobot$"):
        command.run(pilot_command(["--export", "hdf5", str(tmp_path)])[1], [])
