"""The watching operator who takes a robot stopped within the offset it cannot resolve as at its waypoint
(``accepts_unresolved_offset``): its plan moves on where the robot's does; off, or while it steers or
teleoperates, nothing changes."""

import numpy as np
import pytest

from saps_mjx.operators import operator_params
from saps_mjx.scenes.calvin import APPROACH, DESCEND
from tests.operator_helpers import watch_at_drawer_hover

CHAIN = "chain_04"  # its second stage opens the closed drawer: the handle is the drawer's reference site
STAGE = 1
BIAS_M = 0.02       # the operator's camera error on every object, along x (about its depth bias)


def _watch(accepts=True, moving=0.0, teleop=False, steps=1):
    """The operator watching a gripper stopped (or moving at ``moving`` m/s) at the true hover above the
    open-drawer's pre-contact point, fingers closed, with its camera estimate ``BIAS_M`` off:
    (its phase after each step, its alignment, its commands)."""
    return watch_at_drawer_hover(dict(accepts_unresolved_offset=accepts, always_active=teleop),
                                 [0.0, 0.0, -moving, 0, 0, 0, 1.0], BIAS_M, steps, CHAIN, STAGE)


def test_a_stopped_robot_within_the_unresolved_offset_moves_the_watching_operators_plan_on():
    phases, alignment, _ = _watch(accepts=True)
    assert phases[0] == DESCEND
    # the offset it took is its own error at that range, opposite to the bias, within its tolerance
    assert -BIAS_M < alignment[0] < -0.005 and np.abs(alignment[1:]).max() < 1e-6


def test_without_it_the_operator_waits_at_its_own_waypoint():
    phases, alignment, _ = _watch(accepts=False)
    assert phases[0] == APPROACH
    assert np.all(alignment == 0)


def test_a_robot_still_moving_is_not_taken_as_arrived():
    phases, alignment, _ = _watch(accepts=True, moving=0.1)
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_teleoperation_is_unchanged_by_it():
    on = _watch(accepts=True, teleop=True, steps=15)
    off = _watch(accepts=False, teleop=True, steps=15)
    assert on[0] == off[0] and np.all(on[1] == 0)
    np.testing.assert_array_equal(on[2], off[2])
    assert np.abs(on[2][:, :3]).max() > 0  # it steers: the comparison is not of two idle operators


def test_it_is_refused_as_anything_but_a_bool():
    with pytest.raises(ValueError, match=r"^operator\.accepts_unresolved_offset: "):
        operator_params("human", accepts_unresolved_offset=0.5)


# ---- the study, its held-out run and the blend state behind it (experiments/revision-log.md, C3) ----
import json  # noqa: E402
import pathlib  # noqa: E402

from saps_mjx.experiments import get_study  # noqa: E402
from tests.chain_helpers import assert_one_operator_field_more_and_pre_registered  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHAINS = ROOT / "experiments" / "chains"


def test_the_study_is_c2s_with_the_new_operator_field_and_its_protocol_is_pre_registered_as_planned():
    assert_one_operator_field_more_and_pre_registered("calvin-chains-accepts-offset", "calvin-chains-goal-choice",
                                                      "accepts_unresolved_offset", "calvin-chains-release")

def test_the_kept_run_held_its_registration_and_its_rule_picked_it():
    """calvin-chains ran C3's pick until C4's rule moved it on (tests/test_offset_in_passing.py); what
    calvin-chains runs keeps C3's field on."""
    recorded = json.loads((CHAINS / "calvin-chains-accepts-offset" / "chains.json").read_text())
    assert recorded["preregistration"]["held"] and recorded["preregistration"]["seed"] == 1732223093
    assert recorded["decision"]["default"] == "calvin-chains-accepts-offset"
    assert get_study("calvin-chains").validated().operator_params["accepts_unresolved_offset"] is True
    # the revision log's chain table carries the run's numbers, and C1's on the same seed
    log = (ROOT / "experiments" / "revision-log.md").read_text().splitlines()
    for version, study in (("| C3 | ", "calvin-chains-accepts-offset"), ("| C1 on C3's seed | ", "calvin-chains-release")):
        row = next(ln for ln in log if ln.startswith(version) and "| 2026-12-24 |" in ln)
        scored = recorded["scores"][study]
        cosine = next(t for t in scored["table"] if t["method"] == "cosine")
        assert f"{100 * cosine['st_sr']:.2f}% / {cosine['mean_completed']:.3f}" in row
        assert f"| {scored['skill']['success']['mae']['skill']:+.2f} |" in row
        assert scored["input_gate"]["passed"] and row.rstrip(" |").endswith("passes")


def test_the_kept_blend_state_says_what_the_diagnosis_reads_from_it():
    """scripts/chain_blend_state.py on C2's run: in every broken chain the operator's plan sat at its
    first waypoint on most of the stopping stage, and no drawer moved a tenth of the way."""
    kept = json.loads((CHAINS / "calvin-chains-goal-choice" / "blend_state.json").read_text())
    recorded = json.loads((CHAINS / "calvin-chains-goal-choice" / "chains.json").read_text())
    assert kept["seed"] == recorded["preregistration"]["seed"]
    broken = kept["broken"]
    assert len(broken) == recorded["scores"]["calvin-chains-goal-choice"]["paired"]["method_fewer"] == 11
    assert all(e["operator_phases"].get("approach", 0) / e["steps"] > 0.6 for e in broken)
    assert all(e["same_phase_share"] < 0.55 for e in broken)
    assert all(abs(e["joint_moved"]) < 0.012 for e in broken if e["joint_moved"] is not None)
    assert sum(o == "approach/descend" for e in broken for o in e["onsets"]) == 10


def test_the_kept_blend_state_of_c3_says_the_rule_never_fired_where_its_chains_break():
    """After C3's run: in its broken chains' stopping stages no offset was taken, and the watched robot
    that came near the operator's subgoal never went slower than the rule's 'stopped' (stall_speed)."""
    kept = json.loads((CHAINS / "calvin-chains-accepts-offset" / "blend_state.json").read_text())
    recorded = json.loads((CHAINS / "calvin-chains-accepts-offset" / "chains.json").read_text())
    assert kept["seed"] == recorded["preregistration"]["seed"] and kept["study"] == "calvin-chains-accepts-offset"
    broken = kept["broken"]
    assert len(broken) == recorded["scores"]["calvin-chains-accepts-offset"]["paired"]["method_fewer"] == 11
    assert all(e["steps_with_an_alignment_taken"] == 0 for e in broken)
    near = [e["min_executed_speed_watching_within_4cm"] for e in broken if e["watching_within_4cm_steps"]]
    assert len(near) == 7 and min(near) >= operator_params("human").stall_speed - 1e-3
