"""Decisions that say what they rest on: the pick per budget along a parameter no input fixes, the
sentence that says where it changes, and the map in a run's report."""

import pytest

from saps_mjx.analyses.decision_map import MapAxis, at, current_value, run_map
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.statistics.decision_map import map_sentence, picks, segments
from saps_mjx.sim.study import MethodSpec, Study


def point(value, success, intervention):
    return {"value": value, "success": success, "intervention": intervention}


def test_the_pick_at_each_point_is_the_best_within_the_budget():
    points = [point(0.0, {"takeover": 0.9, "cosine": 0.95}, {"takeover": 0.2, "cosine": 0.4}),
              point(0.1, {"takeover": 0.9, "cosine": 0.95}, {"takeover": 0.2, "cosine": 0.25})]
    chosen = picks(points, (0.1, 0.3, 0.5), ["takeover", "cosine"])
    assert [c["picks"][0.3] for c in chosen] == ["takeover", "cosine"]
    assert [c["picks"][0.5] for c in chosen] == ["cosine", "cosine"]
    assert [c["picks"][0.1] for c in chosen] == ["none", "none"]


def test_the_sentence_names_where_the_pick_changes_and_this_runs_value():
    assert segments([0, 1, 2, 3], ["a", "a", "b", "b"]) == [("a", 0, 1), ("b", 2, 3)]
    text = map_sentence("policy.x", [0.0, 0.1, 0.2], ["takeover", "takeover", "cosine"], here=0.1)
    assert text == "takeover while policy.x <= 0.1, cosine from 0.2; this run's policy.x = 0.1 (pick there: takeover)"
    assert map_sentence("policy.x", [0.0, 0.1], ["cosine", "cosine"]).startswith("cosine over the whole range")


def test_an_axis_is_a_policy_or_operator_parameter_over_increasing_values():
    with pytest.raises(ValueError, match="policy.FIELD or operator.FIELD"):
        MapAxis("k", (1.0, 2.0), "x")
    with pytest.raises(ValueError, match="two increasing values"):
        MapAxis("policy.near_sight_m", (0.2, 0.1), "x")


def test_a_map_runs_the_shared_autonomy_methods_at_each_value():
    study = Study("tiny", "pick", (MethodSpec("policy"), MethodSpec("takeover"), MethodSpec("cosine")), episodes=2,
                  variants=("nominal",)).validated()
    axis = MapAxis("policy.near_sight_m", (0.0, 0.2), "a choice for the test")
    assert [m.name for m in at(study, axis, 0.2).methods] == ["takeover", "cosine"]
    assert at(study, axis, 0.2).policy_params == {"near_sight_m": 0.2}
    assert current_value(study, axis) == pytest.approx(0.06)
    m = run_map(study, axis, RunSettings(backend="mujoco"), episodes=2, budgets=(0.3,))
    assert [p["value"] for p in m["points"]] == [0.0, 0.2] and m["methods"] == ["takeover", "cosine"]
    assert set(m["points"][0]["success"]) == {"takeover", "cosine"} and m["here"] == pytest.approx(0.06)
    assert m["sentences"][0.3].endswith(f"(pick there: {m['picks'][0]['picks'][0.3]})")


def test_the_default_study_reports_its_map(tmp_path):
    from saps_mjx.cli import main

    out = tmp_path / "r"
    # 5 methods x 3 episodes, and the map's 3 shared-autonomy methods x 5: one batch size, so the study's
    # programs (compiled for a batch) serve the map's points and the second run too.
    assert main(["run", "--episodes", "3", "--map-episodes", "5", "--variants", "nominal", "--out", str(out),
                 "--quiet"]) == 0
    report = (out / "report.md").read_text()
    assert "## What the answer rests on" in report and "policy.near_sight_m" in report
    assert (out / "decision_map.png").stat().st_size > 0 and (out / "decision_map.csv").is_file()
    assert main(["run", "--episodes", "3", "--no-map", "--variants", "nominal", "--out", str(tmp_path / "n"),
                 "--quiet"]) == 0
    assert not (tmp_path / "n" / "decision_map.csv").exists()
