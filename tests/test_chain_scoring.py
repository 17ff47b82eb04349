"""The CALVIN chains scored against the paper's Table 1 with null models, on made-up rows whose
errors and skills are worked out by hand; the pre-entered rule for the chains' default; the chain
protocol's studies and its pre-registration file."""

import json
import pathlib

import pytest

from saps_mjx.core.errors import UserError
from saps_mjx.statistics import chains

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _paper_row(method, st_sr, st_k, mean, human, attempted, n=10):
    return {"method": method, "chains": n, "st_sr": st_sr, "mean_completed": mean, "human_pct": human,
            "attempted": attempted, **{f"st_{k}": v for k, v in enumerate(st_k, start=1)}}


# A made-up Table 1 of 10 chains per method (attempted = completed / ST-SR).
PAPER = {"policy": _paper_row("policy", 0.5, [0.6, 0.5, 0.4, 0.3, 0.2], 2.0, 0.0, 40),
         "teleop": _paper_row("teleop", 0.25, [0.3, 0.1, 0.1, 0.0, 0.0], 0.5, 100.0, 20),
         "teleop_3x": _paper_row("teleop_3x", 0.5, [0.5, 0.4, 0.3, 0.2, 0.1], 1.5, 100.0, 30),
         "cosine": _paper_row("cosine", 0.875, [0.9, 0.8, 0.7, 0.6, 0.5], 3.5, 20.0, 40)}


def _rows(method, dones, human=0.0, variant="chain_00"):
    humans = human if isinstance(human, list) else [human] * len(dones)
    return [{"method": method, "variant": variant, "episode": e, "stages_done": d, "n_stages": 5, "steps": 100,
             "ee_path_m": 1.0, "intervention_rate": h} for e, (d, h) in enumerate(zip(dones, humans))]


# Cosine: done 5, 5, 3, 1 -> attempted 5 + 5 + 4 + 2 = 16, ST-SR 14/16 = 87.5%, Mean/5 3.5,
# ST-1..5 = 100, 75, 75, 50, 50%, human share (10 + 20 + 30 + 40) / 4 = 25%.
COSINE = _rows("cosine", [5, 5, 3, 1], [0.1, 0.2, 0.3, 0.4])


def test_the_papers_table_1_and_the_subtasks_its_st_sr_is_over():
    from saps_mjx.core.paper_data import paper_results

    paper = chains.paper_chains(paper_results())
    # ST-SR = completed / attempted: 115/126 = 91.27%, 27/57 = 47.37%, 105/121 = 86.78%, 129/136 = 94.85%
    assert {m: paper[m]["attempted"] for m in ("policy", "teleop", "teleop_3x", "cosine")} == \
        {"policy": 126, "teleop": 57, "teleop_3x": 121, "cosine": 136}
    assert paper["cosine"]["st_5"] == pytest.approx(0.7667) and paper["cosine"]["human_pct"] == 13.73


def test_cosines_cells_against_each_null_worked_by_hand():
    cells = chains.chain_cells(chains.chain_table(COSINE), PAPER)
    assert [c["metric"] for c in cells] == list(chains.METRICS)
    by = {c["metric"]: c for c in cells}
    assert by["st_sr"]["predicted"] == pytest.approx(87.5) and by["st_sr"]["n_predicted"] == 16
    assert by["st_sr"]["n_study"] == 40 and by["st_1"]["n_study"] == 10 and by["st_1"]["null_n"]["as_teleop"] == 10
    assert by["st_sr"]["null_n"] == {"as_policy": 40, "as_teleop": 20, "as_teleop_3x": 30}
    assert [by[f"st_{k}"]["abs_error"] for k in range(1, 6)] == pytest.approx([10, 5, 5, 10, 0])
    assert by["human_pct"]["nulls"] == {"as_policy": 0.0, "as_teleop": 100.0, "as_teleop_3x": 100.0}
    skill = chains.group_skill(cells)
    success = skill["success"]["mae"]
    # model: (0 + 10 + 5 + 5 + 10 + 0) / 6 = 5; as_policy: (37.5 + 30 * 5) / 6 = 31.25;
    # as_teleop: (62.5 + 60 + 70 + 60 + 60 + 50) / 6; as_teleop_3x: (37.5 + 40 * 5) / 6
    assert success["model"] == pytest.approx(5.0)
    assert success["nulls"] == pytest.approx({"as_policy": 31.25, "as_teleop": 362.5 / 6, "as_teleop_3x": 237.5 / 6})
    assert success["best_null"] == "as_policy" and success["skill"] == pytest.approx(1 - 5 / 31.25)
    # Mean/5 exact (3.5), the policy's 2.0 the nearest null: skill 1
    assert skill["mean_of_5"]["mae"]["model"] == 0 and skill["mean_of_5"]["mae"]["skill"] == pytest.approx(1.0)
    # human share 25% against 20%: 5 points; 0% (as the policy) misses by 20: skill 1 - 5/20
    human = skill["human"]["mae"]
    assert human["best_null"] == "as_policy" and human["skill"] == pytest.approx(0.75)
    assert skill["success"]["log_score"]["best_null"] == "as_policy"
    assert skill["success"]["log_score"]["skill"] > 0  # near the study's counts, where every null is far


def test_a_model_that_is_the_policy_alone_has_no_skill_and_one_that_is_worse_has_less():
    # a prediction equal to the made-up policy row is the as_policy null itself
    same = chains.chain_cells([{**PAPER["policy"], "method": "cosine"}], PAPER)
    s = chains.group_skill(same)
    assert s["success"]["mae"]["skill"] == pytest.approx(0.0) and s["mean_of_5"]["mae"]["skill"] == pytest.approx(0.0)
    worse = chains.group_skill(chains.chain_cells(chains.chain_table(_rows("cosine", [0, 0, 0, 0], 0.5)), PAPER))
    # ST-SR 0 (attempted 4), every ST-k 0: errors 87.5, 90, 80, 70, 60, 50 -> 437.5 / 6 against 31.25
    assert worse["success"]["mae"]["model"] == pytest.approx(437.5 / 6)
    assert worse["success"]["mae"]["skill"] == pytest.approx(1 - (437.5 / 6) / 31.25)
    assert worse["human"]["mae"]["skill"] == pytest.approx(1 - 30 / 20)


def test_the_input_gate_fails_an_input_only_when_significant_and_past_the_margin():
    # the simulated inputs as the made-up paper's rows themselves: no difference anywhere
    matched = [{**PAPER["policy"]}, {**PAPER["teleop"]}]
    gate = chains.input_gate(matched, PAPER, 0.10)
    assert gate["passed"] and len(gate["inputs"]) == 12 and all(r["difference"] == 0 for r in gate["inputs"])
    far = [{**PAPER["policy"], "st_1": 1.0, "st_2": 0.55}, {**PAPER["teleop"]}]
    gate = chains.input_gate(far, PAPER, 0.10)
    # 100% of 10 against 60% of 10: p = 0.025 alone, not significant after Holm over 12 inputs
    assert gate["passed"]
    many = [{**PAPER["policy"], "chains": 1000, "attempted": 4000, "st_1": 1.0, "st_2": 0.55},
            {**PAPER["teleop"], "chains": 1000, "attempted": 2000}]
    gate = chains.input_gate(many, {**PAPER, "policy": {**PAPER["policy"], "chains": 1000, "attempted": 4000},
                                    "teleop": {**PAPER["teleop"], "chains": 1000, "attempted": 2000}}, 0.10)
    assert gate["failed"] == ["policy/st_1"]  # st_2 is 5 points off, inside the margin


def test_paired_chains_count_what_cosine_breaks():
    rows = (_rows("policy", [5, 5, 2]) + _rows("cosine", [3, 5, 4]) + _rows("policy", [1], variant="chain_01")
            + _rows("cosine", [0], variant="chain_01"))
    paired = chains.paired_breaks(rows)
    assert (paired["pairs"], paired["method_fewer"], paired["method_more"], paired["same"]) == (4, 2, 1, 1)
    assert paired["per_chain"]["chain_00"] == pytest.approx({"policy": 4.0, "cosine": 4.0})
    assert paired["per_chain"]["chain_01"] == {"policy": 1.0, "cosine": 0.0}


def _skills(success, human):
    return {"success": {"mae": {"skill": success}}, "human": {"mae": {"skill": human}}}


def test_the_pre_entered_rule_for_the_default():
    rule = chains.chain_default
    ahead = rule({"evidence": _skills(-2.0, -3.0), "release": _skills(-1.9, -4.0)}, incumbent="evidence")
    assert ahead["default"] == "release" and ahead["by"] == "success skill"  # 0.10 ahead, past the 0.05 tie
    behind = rule({"evidence": _skills(-2.0, -3.0), "release": _skills(-2.5, 0.5)}, incumbent="evidence")
    assert behind["default"] == "evidence" and behind["by"] == "success skill"
    tied = rule({"evidence": _skills(-2.0, -3.0), "release": _skills(-2.04, -1.0)}, incumbent="evidence")
    assert tied["default"] == "release" and tied["by"].startswith("human-share skill")
    tied = rule({"evidence": _skills(-2.0, -1.0), "release": _skills(-1.96, -3.0)}, incumbent="evidence")
    assert tied["default"] == "evidence" and tied["by"].startswith("human-share skill")
    level = rule({"evidence": _skills(-2.0, -1.0), "release": _skills(-2.0, -1.0)}, incumbent="evidence")
    assert level["default"] == "evidence" and level["by"].startswith("the incumbent")
    with pytest.raises(UserError, match="incumbent 'evidence'"):
        rule({"release": _skills(0, 0)}, incumbent="evidence")


def test_the_chain_protocols_studies_are_registered_and_differ_only_in_the_release():
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS, RELEASE_FIELDS
    from saps_mjx.operators.composable import ComposableParams, RELEASES

    release, evidence = (get_study(n).validated() for n in ("calvin-chains-release", "calvin-chains-evidence"))
    assert release.operator_params["release"] == "progress" and "progress" in RELEASES
    assert {f: release.operator_params[f] for f in RELEASE_FIELDS} == \
        {f: getattr(ComposableParams(), f) for f in RELEASE_FIELDS}  # the declared defaults, none fitted
    assert evidence.operator_params == {} and evidence.operator == release.operator == "human"
    strip = lambda s: {k: v for k, v in s.to_dict().items() if k not in ("name", "description", "operator_params")}
    assert strip(release) == strip(evidence)
    assert CHAIN_PROTOCOLS["calvin-chains-release"]["comparison"] == "calvin-chains-evidence"


def test_the_chain_pre_registration_is_committed_as_planned():
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS, PAPER_CHAIN_EPISODES
    from saps_mjx.analyses.preregistration import seed_of, with_seed
    from saps_mjx.analyses.validate import study_sha256

    found = json.loads((ROOT / "experiments" / "preregistrations" / "calvin-chains-release.json").read_text())
    assert with_seed({k: v for k, v in found.items() if k not in ("seed", "sha256", "format")}) == found
    assert found["seed"] == seed_of(found)
    assert found["episodes_per_cell"] == PAPER_CHAIN_EPISODES == 3  # 30 chains per method, the paper's n
    protocol = CHAIN_PROTOCOLS["calvin-chains-release"]
    assert found["decides"] == protocol["decides"] and found["comparison"]["study"] == protocol["comparison"]
    for name, sha in ((found["study"], found["config_sha256"]),
                      (found["comparison"]["study"], found["comparison"]["config_sha256"])):
        assert study_sha256(get_study(name).replace(episodes=3).validated()) == sha, f"{name} changed since"
    assert set(found["nulls"]) == set(chains.NULLS)


def test_the_chain_protocol_refuses_what_it_does_not_use_and_an_unregistered_plan(tmp_path, capsys):
    from saps_mjx.cli import main

    assert main(["validate", "calvin-chains-release", "--seed", "5", "--out", str(tmp_path / "v")]) == 2
    assert "--seed: not used by the chain protocol" in capsys.readouterr().err
    assert main(["validate", "calvin-chains-release", "--name", "never-registered-chains", "--out",
                 str(tmp_path / "v")]) == 2
    assert "no pre-registration at experiments/preregistrations/never-registered-chains.json" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()


def test_a_run_that_differs_from_its_registration_is_refused_before_it_runs(tmp_path):
    from saps_mjx.experiments import get_study
    from saps_mjx.analyses.validate import validate_chains

    study = get_study("calvin-chains-release").replace(episodes=3)
    with pytest.raises(UserError, match="differs from its pre-registration"):
        validate_chains(study, get_study("calvin-chains-evidence").replace(episodes=3), tmp_path, decides="x",
                        registered={"sha256": "0" * 64, "commit": "", "run_commit": "", "changed_since": []})
    assert not (tmp_path / "preregistration.json").exists()


def test_calvin_chains_runs_the_version_the_pre_entered_rule_picked():
    """C1 (experiments/revision-log.md): the releasing operator's success skill was ahead by more
    than the tie, so it replaced the evidence release; the single subtasks keep theirs. The plain study
    has since moved on by C3's rule (tests/test_accepts_offset.py)."""
    from saps_mjx.experiments import get_study

    release = get_study("calvin-chains-release").validated()
    assert release.operator_params["release"] == "progress" and release.policy == "scripted"
    recorded = json.loads((ROOT / "experiments" / "chains" / "calvin-chains-release" / "chains.json").read_text())
    assert recorded["decision"]["default"] == "calvin-chains-release"
    assert recorded["preregistration"]["held"] and recorded["preregistration"]["seed"] == 298242218
    assert get_study("calvin").operator_params == {}
