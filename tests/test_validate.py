"""The trust protocol end to end on a few episodes: the pre-registration is written first, draws the
seed and is checked after the run; the input gate and the accuracy land in validation.md."""

import json
import pathlib

import pytest

from saps_mjx.analyses import calibration

from saps_mjx.sim import calibration_file
from saps_mjx.experiments import get_study
from saps_mjx.experiments.claims import CALIBRATIONS, CELLS, CLAIMS
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.scenes import get_scene
from saps_mjx.analyses.validate import PREREGISTRATION, preregistration, validate

ROOT = pathlib.Path(__file__).resolve().parents[1]
FITTED = ROOT / "experiments/calibrations/fitted/libero-distance-human/calibration.json"
FAR = "d0.29_dx-0.08_dy-0.28"


def small_study():
    return get_study("libero-distance-human").replace(episodes=2, variants=("nominal", FAR)).validated()


def test_the_seed_comes_from_the_preregistration_and_moves_with_the_plan():
    config = calibration.load_config(CALIBRATIONS / "libero-distance-human.toml", get_study)
    claims, cells = CLAIMS["libero-distance-human"](), CELLS["libero-distance-human"]((FAR,))
    a = preregistration(small_study(), claims, cells, config, 0.3)
    assert a == preregistration(small_study(), claims, cells, config, 0.3)  # the same plan, the same seed
    assert a["seed"] != config.study.seed
    assert preregistration(small_study().replace(episodes=3), claims, cells, config, 0.3)["seed"] != a["seed"]
    assert preregistration(small_study(), claims, cells, config, 0.5)["seed"] != a["seed"]


def test_a_held_out_protocol_leaves_the_fitted_methods_cells_out(tmp_path):
    from saps_mjx.cli import main

    assert main(["validate", "libero-distance-human", "--protocol", "fit-takeover", "--out", str(tmp_path)]) == 2
    config = calibration.load_config(CALIBRATIONS / "libero-pro-fit-takeover.toml", get_study)
    assert {t.method for t in config.targets} == {"takeover"} and {t.role for t in config.targets} == {"outcome"}
    assert sorted(p.name for p in config.parameters) == ["policy.near_sight_m", "policy.rebind_m"]


def test_validate_preregisters_gates_and_reports_accuracy(tmp_path):
    config = calibration.load_config(CALIBRATIONS / "libero-distance-human.toml", get_study)
    study = small_study()
    written = validate(study, CLAIMS["libero-distance-human"](), config, get_scene("pick"), tmp_path,
                       cells=CELLS["libero-distance-human"]((FAR,)), settings=RunSettings(backend="mujoco"),
                       record=calibration_file.read_calibration(FITTED), fitted_methods=("cosine",))
    prereg = json.loads((tmp_path / PREREGISTRATION).read_text())
    assert written["preregistration"]["held"]
    assert prereg["seed"] == written["preregistration"]["seed"] and not prereg["seed_chosen_by_hand"]
    episodes = (tmp_path / "episodes.csv").read_text().splitlines()
    assert len(episodes) == 1 + 2 * 5 * 2 and all(f",{prereg['seed']}," in line for line in episodes[1:])
    gate = written["input_gate"]
    assert [(c["method"], c["n"]) for c in gate["inputs"]] == [("policy", 2)]  # the far offset's 2 episodes
    acc = written["accuracy"]
    assert acc["n_cells"]["success_rate"] == 1  # blending at the far offsets; cosine's was "fitted"
    assert prereg["fitted_methods"] == ["cosine"]
    report = (tmp_path / "validation.md").read_text()
    assert "## Input gate" in report and "## Accuracy against the human study" in report
    assert "**Not pre-registered**" in report and "drawn from the plan's content" in report
    assert "but cosine's, which the calibration was fitted to" in report
    assert ("**predictions**" in report) == gate["passed"]


def test_a_fit_on_another_study_carries_over_only_the_stand_ins_parameters():
    from saps_mjx.reports.claims_report import fitted_outcomes_markdown

    config = calibration.load_config(CALIBRATIONS / "libero-pro-fit-distance.toml", get_study)
    assert config.study.scene == "pick" and {t.method for t in config.targets} == {"blending", "cosine"}
    assert [p.name for p in config.parameters] == ["policy.near_sight_m"]
    fit = {**calibration_file.read_calibration(FITTED), "targets": [
        {"method": "cosine", "variants": [FAR], "role": "outcome"}], "parameters": [
        {"name": "policy.near_sight_m"}], "values": {"variant_params": {FAR: {"policy_pull": 3.0}},
                                                      "policy_params": {"near_sight_m": 0.2}, "operator_scale": {}}}
    onto = get_study("libero-pro-scripted")
    carried = calibration_file.apply_calibration(onto, calibration_file.carried_over(fit, onto))
    assert carried.policy_params["near_sight_m"] == 0.2
    assert carried.variant_params == onto.variant_params and carried.operator_scale == onto.operator_scale
    text = fitted_outcomes_markdown(calibration_file.carried_over(fit, onto))
    assert "carried over" in text and "cosine" in text and "every cell of it is held out" in text
    # run --calibration takes such a fit onto another scene by itself, and names where it came from.
    assert calibration_file.for_study(fit, onto)["carried_over_from"]["scene"] == "pick"
    assert "carried over from study" in calibration_file.apply_calibration(onto, calibration_file.for_study(fit, onto)).calibration
    assert calibration_file.for_study(fit, get_study("libero-distance")) is fit  # its own scene: as it is
    fit["parameters"] = [{"name": "operator_scale"}]
    with pytest.raises(ValueError, match="only policy.FIELD parameters carry over"):
        calibration_file.carried_over(fit, onto)  # an operator factor belongs to the scene it was fitted on
    with pytest.raises(ValueError, match="only a fit of policy.FIELD parameters alone carries over"):
        calibration_file.for_study(fit, onto)


def test_a_carried_fit_is_gated_again_on_the_study_it_was_fitted_on():
    from saps_mjx.analyses.validate import gate_on_own_study

    config = calibration.load_config(CALIBRATIONS / "libero-pro-fit-distance.toml", get_study, episodes=2)
    fit = {**calibration_file.read_calibration(FITTED), "parameters": [{"name": "policy.near_sight_m"}],
           "values": {"variant_params": {}, "policy_params": {"near_sight_m": 0.183}, "operator_scale": {}}}
    scene = get_scene(config.study.scene)
    far = tuple(v.name for v in scene.select_variants(config.study.variants) if v.distance_m >= 0.15)
    gate = gate_on_own_study(config, fit, CELLS["libero-distance-human"](far), RunSettings(backend="mujoco"), 7)
    assert gate["study"] == "libero-distance" and gate["fitted"] == {"near_sight_m": 0.183}
    assert {c["method"] for c in gate["inputs"]} == {"policy"} and gate["inputs"][0]["n"] == 2 * len(far)


def test_the_goal_choice_leave_one_study_out_protocol_fits_its_steerability_on_the_distance_study():
    from saps_mjx.cli.validate import PROTOCOLS

    protocol = PROTOCOLS["fit-distance"]["libero-pro-human-goal-choice"]
    config = calibration.load_config(CALIBRATIONS / protocol.config, get_study)
    assert config.study.policy == "goal-choice" and config.study.operator_params["release"] == "progress"
    assert config.study.variant_params == get_study("libero-distance").variant_params  # its inputs' fit
    assert [p.name for p in config.parameters] == ["policy.proximity_per_m"]
    assert {(t.method, t.role) for t in config.targets} == {("blending", "outcome"), ("cosine", "outcome")}
    onto = get_study(protocol.base)
    assert (onto.policy, onto.variant_params) == ("goal-choice", get_study("libero-pro-goal-choice").variant_params)
    assert onto.variant_params != get_study("libero-pro-human-goal-choice").variant_params  # inputs applied
    fit = {**calibration_file.read_calibration(FITTED), "parameters": [{"name": "policy.proximity_per_m"}],
           "values": {"variant_params": {}, "policy_params": {"proximity_per_m": 120.0}, "operator_scale": {}}}
    carried = calibration_file.apply_calibration(onto, calibration_file.carried_over(fit, onto))
    assert carried.policy_params["proximity_per_m"] == 120.0 and carried.variant_params == onto.variant_params


def test_g3s_leave_one_study_out_protocol_fits_its_steerability_on_the_distance_study_with_g3s_structures():
    from saps_mjx.cli.validate import PROTOCOLS

    protocol = PROTOCOLS["fit-distance"]["libero-pro-human-goal-choice-3"]
    config = calibration.load_config(CALIBRATIONS / protocol.config, get_study)
    g3 = get_study("libero-pro-human-goal-choice-3")
    assert (config.study.policy, config.study.operator) == (g3.policy, g3.operator) == ("goal-choice-steered",
                                                                                      "human-restoring")
    assert config.study.operator_params["release"] == "progress"
    assert config.study.variant_params == get_study("libero-distance").variant_params  # its inputs' fit
    assert [p.name for p in config.parameters] == ["policy.proximity_per_m"]
    assert {(t.method, t.role) for t in config.targets} == {("blending", "outcome"), ("cosine", "outcome")}
    onto = get_study(protocol.base)
    assert (onto.policy, onto.operator) == (g3.policy, g3.operator)
    assert onto.variant_params != g3.variant_params  # G3's shipped input calibration applied
    fit = {**calibration_file.read_calibration(FITTED), "parameters": [{"name": "policy.proximity_per_m"}],
           "values": {"variant_params": {}, "policy_params": {"proximity_per_m": 80.0}, "operator_scale": {}}}
    carried = calibration_file.apply_calibration(onto, calibration_file.carried_over(fit, onto))
    assert carried.policy_params["proximity_per_m"] == 80.0 and carried.variant_params == onto.variant_params
