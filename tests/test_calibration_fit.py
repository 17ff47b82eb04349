"""saps-mjx calibrate's fit: a small fit that moves the stand-in toward its target, the file round
trip, and what the command writes and says around a fit."""

import pathlib

import pytest

from saps_mjx.analyses import calibration as C
from saps_mjx.sim import calibration_file as F
from saps_mjx.cli import main
from saps_mjx.experiments import get_study
from saps_mjx.sim.study import MethodSpec, Study

REPO = pathlib.Path(__file__).resolve().parents[1]

PICK = {"study": "libero-distance-human", "episodes": 2,
        "targets": [{"paper": "libero_distance.success_far", "method": "policy", "min_distance_m": 0.15}],
        "parameters": [{"name": "policy.pull_per_m", "low": 0.5, "high": 30.0}]}


@pytest.mark.slow
def test_a_small_fit_moves_the_pull_toward_the_target_and_round_trips(tmp_path):
    """From a pull that makes far offsets easy (success far above 22.9%), two generations must find a
    larger pull and a lower loss; the file applies to the study and is refused for another scene."""
    config = C.parse_config({**PICK, "parameters": [{"name": "policy.pull_per_m", "low": 0.5, "high": 30.0}],
                             "generations": 2, "population_size": 3, "episodes": 2}, get_study)
    record = C.calibrate(config)
    fitted = record["parameters"][0]["fitted"]
    assert fitted > record["parameters"][0]["start"]
    assert record["loss_curve"][-1]["best_loss"] <= record["loss_curve"][0]["best_loss"]
    assert record["cost"]["episodes"] == 2 * 3 * 7 * 2  # generations x candidates x far variants x episodes
    paths = C.write(tmp_path, record)
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG" and "Fitted parameters" in paths["report"].read_text()
    back = F.read_calibration(paths["file"])
    study = F.apply_calibration(config.study, back)
    assert study.policy_params["pull_per_m"] == pytest.approx(fitted) and study.calibration
    with pytest.raises(ValueError, match="made for scene 'pick'"):
        F.apply_calibration(Study(name="x", scene="libero-pro", methods=(MethodSpec("policy"),)), back)


def test_the_calibrate_command_writes_and_summarises_a_fit(tmp_path, monkeypatch, capsys):
    # The fit itself is replaced by a shipped record: this checks what the command does around it.
    shipped = F.read_calibration(REPO / "experiments/calibrations/fitted/libero-pro-human/calibration.json")
    def fit(config, log=None, progress=None, on_generation=None):
        for point in shipped["loss_curve"]:
            on_generation(point)
        return shipped
    monkeypatch.setattr(C, "calibrate", fit)
    out = tmp_path / "fit"
    assert main(["calibrate", str(REPO / "experiments/calibrations/libero-pro-human.toml"), "--out", str(out),
                 "--log", "tensorboard"]) == 0
    assert {"calibration.json", "calibration.md", "calibration.html", "calibration_loss.png"} <= {p.name for p in out.iterdir()}
    err = capsys.readouterr().err
    assert "variant.task_mugs.confusion: 0.95 -> 0.9443" in err
    from tests.test_run_videos_and_log import read_scalars  # each generation's loss, as TensorBoard reads it

    (logdir,) = (tmp_path / "tensorboard" / "fit").iterdir()
    best = read_scalars(logdir)["calibrate/best_loss"]
    assert best == [(g["generation"] + 1, pytest.approx(g["best_loss"])) for g in shipped["loss_curve"]]


def test_the_fit_report_says_when_its_targets_include_outcomes():
    from saps_mjx.reports.calibration_report import targets_sentence

    inputs = {"targets": [{"method": "policy", "role": "input-policy-only"}]}
    held_out = {"targets": [*inputs["targets"], {"method": "cosine", "role": "outcome"}]}
    assert "nothing here is a prediction" in targets_sentence(inputs)
    text = targets_sentence(held_out)
    assert "Held-out protocol" in text and "cosine" in text and "nothing here is a prediction" not in text
