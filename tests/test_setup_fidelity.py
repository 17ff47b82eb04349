"""The paper's set-up, copied as data: the human operator's devices, the operator of each benchmark, and
the trustworthy set-up under the plain study names."""

import pytest

from saps_mjx.cli import main
from saps_mjx.experiments import STUDIES, get_study
from saps_mjx.operators import operator_params
from saps_mjx.core.paper_data import paper_setup, provenance


def test_the_human_operator_moves_at_the_papers_speed_cap_on_either_device():
    human = operator_params("human")
    cap = paper_setup("teleop_speed_cap")
    assert cap == pytest.approx(0.2)  # Appendix A3: about 0.2 m/s
    assert human.key_speed == pytest.approx(cap) and human.full_scale == pytest.approx(cap)
    assert human.keys_at_once == paper_setup("keyboard_keys_at_once")


def test_each_human_study_runs_the_papers_operator_for_its_benchmark():
    experience = paper_setup("operator_experience")
    assert experience == {"pick": "novice", "libero-pro": "novice", "calvin": "expert"}
    for name in ("libero-distance", "libero-distance-human", "libero-pro", "libero-pro-human", "calvin",
                 "calvin-chains", "rules", "rules-libero-pro"):
        study = get_study(name)
        # the paper's operator; "human-restoring" is the same person, who also puts back a stage the robot undid
        assert study.operator in ("human", "human-restoring") and study.population == f"human-{experience[study.scene]}", name


def test_the_plain_names_are_the_trustworthy_set_up_and_the_proxies_are_named():
    for name in ("libero-distance", "libero-pro"):
        study = get_study(name)
        uncalibrated = get_study(f"{name}-human")
        assert study.calibration.startswith("calibration.json (") and uncalibrated.calibration == "", name
        assert (study.variant_params, study.policy_params) != (uncalibrated.variant_params,
                                                               uncalibrated.policy_params)  # the fitted values
    for name in ("libero-distance-proxy", "libero-pro-proxy", "calvin-proxy", "calvin-chains-proxy"):
        assert get_study(name).operator == "goal-directed", name
    assert set(STUDIES) >= {"libero-distance", "libero-distance-proxy", "libero-pro-proxy"}


def test_where_the_simulation_departs_the_reports_say_so():
    entries = {e.name: e for e in provenance("libero-pro")}
    assert "the simulation:" in entries["setup.intervention_definition"].source
    assert entries["setup.time_limits"].kind == "setup-not-stated"


def test_a_calibrated_study_is_refused_on_the_real_tasks(tmp_path, capsys):
    assert main(["run", "libero-pro", "--backend", "libero", "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "carries a calibration" in err and "libero-pro-proxy" in err
