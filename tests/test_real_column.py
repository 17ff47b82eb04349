"""The real column's report: regenerated from its shipped rows, and its expert filter."""

from __future__ import annotations

import json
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


G3 = SHIPPED.parent / "real_column_g3"
G3_FITTED = real_column.FITTED_ROOT / "libero-pro-human-goal-choice-3"


def test_g3_prediction_study_is_the_inputs_protocols_with_g3s_shipped_calibration():
    from saps_mjx.experiments import get_study

    proxy, real = (real_column.prediction_study(s, 25, "inputs-g3") for s in ("libero-pro", "libero-pro-real"))
    default = get_study("libero-pro-goal-choice-3")  # G3 with its shipped calibration, under its own name
    assert proxy.seed == real.seed == 1283557711
    assert (proxy.policy, proxy.operator) == (real.policy, real.operator) == ("goal-choice-steered", "human-restoring")
    assert proxy.variant_params == real.variant_params == default.variant_params and proxy.variant_params
    assert proxy.policy_params == real.policy_params == default.policy_params
    assert proxy.operator_params == default.operator_params and proxy.population == default.population
    assert (proxy.scene, real.scene) == ("libero-pro", "libero-pro-real")


def test_g5_prediction_study_is_its_pre_registered_run_on_g3s_calibration():
    from saps_mjx.experiments import get_study

    assert real_column.PROTOCOLS["inputs-g5"].calibration_file() == \
        real_column.PROTOCOLS["inputs-g3"].calibration_file()  # the plan names G3's file; G3's own plan names none
    proxy, real = (real_column.prediction_study(s, 25, "inputs-g5") for s in ("libero-pro", "libero-pro-real"))
    default = get_study("libero-pro-goal-choice-5")  # G5 with G3's shipped calibration, under its own name
    assert proxy.seed == real.seed == 1793376519
    assert (proxy.policy, proxy.operator) == (real.policy, real.operator) == ("goal-choice-carried", "human-restoring")
    assert proxy.variant_params == real.variant_params == default.variant_params and proxy.variant_params
    assert proxy.operator_params == default.operator_params and proxy.operator_params.get("authority_hold")


def test_g3_report_regenerates_from_its_kept_rows(tmp_path):
    import shutil

    for part in ("real", "proxy", "runs.jsonl"):
        src = G3 / part
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tmp_path / part)
    real_column.main(["--protocol", "inputs-g3", "--report", "--out", str(tmp_path)])
    text = (tmp_path / "report.md").read_text()
    assert text == (G3 / "report.md").read_text()
    assert "| null teleop_task |" in text and "skill against the best null (" in text


def test_g3_proxy_rows_are_validates_prediction_episodes():
    """The kept proxy rows give validate's value of every cell and input of their tasks: the same
    study, calibration and seed, so the same episodes (and the real side's keys are theirs)."""
    import csv

    rows = [r for p in sorted((G3 / "proxy").glob("*.csv")) for r in real_column.read_rows(str(p))]
    checked = real_column.side_accuracy(rows, "inputs-g3")
    ours = {(c["task"], c["method"], c["metric"]): c["predicted"] for c in checked["accuracy"]["cells"]}
    ours.update({(c["task"], c["method"], c["metric"]): c["simulated"] for c in checked["gate"]["inputs"]})
    shipped = {}
    for name, column in (("cells.csv", "predicted"), ("inputs.csv", "simulated")):
        with open(G3_FITTED / name) as f:
            shipped.update({(c["task"], c["method"], c["metric"]): float(c[column]) for c in csv.DictReader(f)})
    assert len(ours) >= 8 * len({k[0] for k in ours}) and set(ours) <= set(shipped)
    assert all(abs(v - shipped[k]) < 1e-9 for k, v in ours.items()), ours


def test_g3_real_side_ran_the_protocols_seed_and_first_episodes_on_every_kept_task():
    runs = [json.loads(line) for line in (G3 / "runs.jsonl").read_text().splitlines()]
    real = {r["variants"][0]: r for r in runs if r["side"] == "real"}
    assert set(real) == {p.stem for p in (G3 / "real").glob("*.csv")} and "task_drwr_cheese" not in real
    assert {r["seed"] for r in runs} == {1283557711}
    for task, run in real.items():
        rows = real_column.read_rows(str(G3 / "real" / f"{task}.csv"))
        assert len(rows) == run["episodes"] and {r["variant"] for r in rows} == {task}
        per_method = {}
        for r in rows:
            per_method.setdefault(r["method_name"], []).append(int(float(r["episode"])))
        n = len(rows) // 5
        assert len(per_method) == 5 and all(sorted(e) == list(range(n)) for e in per_method.values())


def test_a_part_of_some_methods_is_checked_first_and_named_by_them(tmp_path):
    import pytest

    whole = real_column.prediction_study("libero-pro", 25, "inputs-g3")
    part = real_column.part_of(whole, ("task_bowl",), ("takeover", "cosine"))
    assert part.variants == ("task_bowl",) and [m.display for m in part.methods] == ["takeover", "cosine"]
    assert real_column.part_name("task_bowl", whole, ("takeover", "cosine")) == "task_bowl--takeover-cosine"
    assert real_column.part_name("task_bowl", whole, ()) == "task_bowl"
    assert real_column.part_name("task_bowl", whole, tuple(m.display for m in whole.methods)) == "task_bowl"
    for option, args in (("--methods", ["--methods", "takover"]), ("--variants", ["--variants", "task_bowel"])):
        with pytest.raises(SystemExit, match=f"^{option}: unknown"):
            real_column.main(["--protocol", "inputs-g3", "--side", "proxy", "--out", str(tmp_path / "o"), *args])
    assert not (tmp_path / "o").exists()  # nothing written before the names are checked


def test_a_part_of_some_methods_runs_the_whole_runs_episodes(tmp_path):
    """A method part's episodes are the whole run's (the key is seed, task and episode): its rows are
    the kept proxy rows of those methods, first episodes."""
    done, run = real_column.run_side("proxy", ("swap_cheese_butter",), 2, 0, "inputs-g3",
                                     methods=("takeover", "cosine"))
    real_column.write_rows(str(tmp_path / "part.csv"), done)  # as kept, so compared as kept
    rows = real_column.read_rows(str(tmp_path / "part.csv"))
    kept = [r for r in real_column.read_rows(str(G3 / "proxy" / "swap_cheese_butter.csv"))
            if r["method_name"] in ("takeover", "cosine") and int(float(r["episode"])) < 2]
    assert len(rows) == 4 and run["methods"] == ["takeover", "cosine"]
    assert sorted(rows, key=lambda r: (r["method_name"], r["episode"])) == \
        sorted(kept, key=lambda r: (r["method_name"], r["episode"]))


def test_time_spent_says_how_busy_the_slots_were():
    rows = [{"steps": "300"}, {"steps": "100.0"}]
    info = {"wall_s": 10.0, "physics_s": 6.5, "host_control_steps": 250}
    spent = real_column.time_spent(rows, info, workers=2)
    assert spent == {"rollout_s": 10.0, "env_wait_s": 6.5, "control_steps": 250, "slots_busy": 0.8}
    assert real_column.time_spent(rows, {"wall_s": 1.0}, workers=2)["slots_busy"] is None


def test_a_report_of_parts_without_a_tasks_gate_inputs_is_refused_in_one_line(tmp_path):
    study = real_column.prediction_study("libero-pro", 25, "inputs-g5")
    row = lambda task, method: {"variant": task, "method_name": method}
    whole = {"proxy": [row("swap_mugs", m) for m in ("policy", "teleop", "takeover", "blending", "cosine")]}
    assert real_column.methods_missing(whole, study) == ""
    part = {**whole, "real": [row("swap_mugs", m) for m in ("takeover", "blending", "cosine")]}
    assert real_column.methods_missing(part, study) == "real side, task swap_mugs: no policy, teleop episodes"
