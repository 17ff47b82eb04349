"""saps-mjx calibrate's progress: a fit killed mid-generation resumes to the same file, and a
progress folder that is another fit's, or damaged, is refused before any simulation."""

import json
import math
import pathlib

import pytest

from saps_mjx.analyses import calibration as C
from saps_mjx.cli import main
from saps_mjx.experiments import get_study

TINY_FIT = """
study = "libero-distance-human"
episodes = 2
generations = 3
population_size = 2
backend = "mujoco"
batch_size = 2
[[targets]]
method = "policy"
variants = ["nominal"]
statistic = "completion_time_s"
value = 4.0
se = 0.3
[[parameters]]
name = "policy.speed"
low = 0.05
high = 0.5
"""  # a time, not a rate: every candidate's loss differs, so a resume that lost the optimiser's state shows

# A calibrate that is SIGKILLed once its second generation's episodes are simulated, before CMA-ES is told.
KILLED_IN_GENERATION_2 = """
import os, signal, sys
from saps_mjx.rollout import candidates
from saps_mjx.cli import main
rows, calls = candidates.CandidateRoller.rows, []
def rows_then_death(self, studies):
    out = rows(self, studies)
    calls.append(1)
    if len(calls) == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return out
candidates.CandidateRoller.rows = rows_then_death
sys.exit(main(sys.argv[1:]))
"""


def without_wall_time(data: bytes) -> bytes:
    """A calibration file's bytes less the one measurement of the run itself, its wall time."""
    import re

    return re.sub(rb'"wall_s": [0-9.e+-]+', b'"wall_s": 0', data)


@pytest.mark.slow  # three fits of 3 generations of 4 episodes, one in a process of its own: about 30 s
def test_a_calibrate_killed_mid_generation_resumes_to_the_same_file(tmp_path):
    import subprocess
    import sys

    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    killed = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", KILLED_IN_GENERATION_2, "calibrate", str(config), "--out",
                           str(killed)], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    assert not (killed / "calibration.json").exists()
    state = json.loads((killed / "progress" / "generations.json").read_text())
    assert len(state["generations"]) == 1 and len(state["curve"]) == 1  # generation 2's episodes were lost
    assert sorted(p.name for p in (killed / "progress").iterdir()) == ["generations.json", "identity.json"]
    assert main(["calibrate", str(config), "--out", str(killed)]) == 0  # the same command: resumes
    assert main(["calibrate", str(config), "--out", str(tmp_path / "whole")]) == 0
    resumed, whole = (killed / "calibration.json").read_bytes(), (tmp_path / "whole" / "calibration.json").read_bytes()
    curve = json.loads(resumed)["loss_curve"]
    assert [g["generation"] for g in curve] == [0, 1, 2] and curve[2]["best_loss"] < curve[0]["best_loss"]
    assert without_wall_time(resumed) == without_wall_time(whole)
    assert not (killed / "progress").exists()


def test_a_folder_with_another_fits_progress_is_refused_before_any_work(tmp_path, capsys):
    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    progress = tmp_path / "out" / "progress"
    progress.mkdir(parents=True)
    (progress / "identity.json").write_text(json.dumps({"command": "calibrate", "fingerprint": "other"}))
    assert main(["calibrate", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds the progress of other work" in err[0]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["progress"]


def tiny_fit_with_progress(tmp_path, monkeypatch) -> tuple[pathlib.Path, pathlib.Path]:
    """TINY_FIT's config and an output folder holding this fit's progress identity (what a killed
    calibrate leaves), with simulation set up to fail the test: a refusal must come before it."""
    import saps_mjx.rollout.setup
    from saps_mjx.analyses.probe import with_probe_studies
    from saps_mjx.store.progress import Progress, config_identity

    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    out = tmp_path / "out"
    # as the command reads it (saps_mjx.cli.calibrate), so that the identity is the command's
    parsed = C.load_config(config, with_probe_studies(get_study), probe=None, settings=[], episodes=None,
                           generations=None, population_size=None, backend=None, batch_size=None)
    Progress(out, "calibrate", config_identity(parsed)).start()

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulation set up for a refused resume")

    monkeypatch.setattr(saps_mjx.rollout.setup, "set_up", no_simulation)
    return config, out


def refusal(capsys) -> str:
    """The one line a refused calibrate wrote, after at most its heading."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) in (1, 2) and all(line.startswith("calibrate ") for line in err[:-1]), err
    return err[-1]


class RunsCode:
    """Unpickled, runs a command that creates ``marker`` (what a crafted pickle can do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os
        import shlex

        return os.system, (f"touch {shlex.quote(str(self.marker))}",)


@pytest.mark.parametrize("name", ["generations.pkl", "generations.json", "other.pkl"])
def test_a_pickle_in_the_progress_folder_is_refused_unread(tmp_path, monkeypatch, capsys, name):
    import pickle

    config, out = tiny_fit_with_progress(tmp_path, monkeypatch)
    live = tmp_path / "live"
    pickle.loads(pickle.dumps(RunsCode(live)))
    assert live.exists()  # the payload works: reading this file would run the command
    marker = tmp_path / "marker"
    (out / "progress" / name).write_bytes(pickle.dumps(RunsCode(marker)))
    assert main(["calibrate", str(config), "--out", str(out)]) == 2
    err = refusal(capsys)
    assert f"{out / 'progress' / name} is damaged" in err and f"remove {out / 'progress'} to start again" in err
    assert not marker.exists()
    assert not (out / "calibration.json").exists()


@pytest.mark.parametrize("state", [
    [],
    {"generations": [], "best": [], "curve": []},
    {"generations": [{"asked": [[[0.5], [0.4]]], "told": [[1.0, "2"]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
    {"generations": [{"asked": [[[0.5, 0.1], [0.4, 0.1]]], "told": [[1.0, 2.0]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
    {"generations": [{"asked": [[[math.nan], [0.4]]], "told": [[1.0, 2.0]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
], ids=["a list", "no generation", "a string loss", "two numbers per 1-D candidate", "a NaN candidate"])
def test_a_tampered_progress_file_is_refused_before_any_simulation(tmp_path, monkeypatch, capsys, state):
    config, out = tiny_fit_with_progress(tmp_path, monkeypatch)
    path = out / "progress" / "generations.json"
    path.write_text(json.dumps(state))
    assert main(["calibrate", str(config), "--out", str(out)]) == 2
    err = refusal(capsys)
    assert f"{path} is damaged (" in err and "to start again" in err
    assert not (out / "calibration.json").exists()
