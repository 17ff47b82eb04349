"""The real column's report: regenerated from its shipped rows, and its expert filter."""

from __future__ import annotations

import pathlib

from saps_mjx.experiments.proxy import real_column

SHIPPED = pathlib.Path(real_column.__file__).resolve().parent / "real_column"


def test_report_regenerates_from_its_shipped_rows(tmp_path):
    import shutil

    for part in ("real", "proxy", "runs.jsonl"):
        src = SHIPPED / part
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tmp_path / part)
    real_column.main(["--report", "--out", str(tmp_path)])
    assert (tmp_path / "report.md").read_text() == (SHIPPED / "report.md").read_text()


def test_expert_tasks_are_those_whose_teleoperation_input_passes():
    gate = {"inputs": [{"task": "a", "method": "teleop", "passed": True},
                       {"task": "b", "method": "teleop", "passed": False},
                       {"task": "c", "method": "policy", "passed": True},
                       {"task": "d", "method": "teleop", "passed": True}]}
    assert real_column.tasks_teleop_can_do(gate) == ["a", "d"]


def test_prediction_study_is_the_fit_distance_protocols_on_either_scene():
    proxy, real = (real_column.prediction_study(s, 25) for s in ("libero-pro", "libero-pro-real"))
    assert proxy.seed == real.seed != 0
    assert proxy.policy_params == real.policy_params and "near_sight_m" in proxy.policy_params
    assert proxy.variant_params == real.variant_params and proxy.variant_params
    assert (proxy.scene, real.scene) == ("libero-pro", "libero-pro-real")
