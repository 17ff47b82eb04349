"""The watching operator who takes a robot passing within the offset it cannot resolve, and going on
along its plan's next leg, as having been at its waypoint (``accepts_offset_in_passing``): its plan
moves on where the robot's does; a robot passing and going elsewhere, the field off, or an operator
who steers or is left out (teleoperation, the policy alone), and nothing changes. Kinematic: one
observation, no physics."""

import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.operators import operator_params
from saps_mjx.operators.composable import moves_along
from saps_mjx.scenes.calvin import APPROACH, DESCEND
from saps_mjx.sim.arbitration import ArbitrationContext, arbitrate, make_method, method_flags
from tests.operator_helpers import watch_at_drawer_hover

CHAIN = "chain_04"  # its second stage opens the closed drawer: the handle is the drawer's reference site
STAGE = 1
BIAS_M = 0.02       # the operator's camera error on every object, along x (about its depth bias)
PASSING_MS = 0.05   # m/s: inside the 0.02-0.06 m/s at which the stand-in passes its own hover point
DOWN, SIDEWAYS, UP = (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _watch(passing=True, stopped_rule=False, velocity=DOWN, speed=PASSING_MS, bias=BIAS_M, teleop=False,
           steps=1):
    """The operator watching a gripper at the true hover above the open-drawer's pre-contact point,
    fingers closed, moving at ``speed`` m/s along ``velocity``, with its camera estimate ``bias`` off
    along x: (its phase after each step, its alignment, its commands)."""
    last = jnp.concatenate([speed * jnp.asarray(velocity), jnp.asarray([0.0, 0.0, 0.0, 1.0])])
    return watch_at_drawer_hover(dict(accepts_offset_in_passing=passing, accepts_unresolved_offset=stopped_rule,
                                      always_active=teleop), last, bias, steps, CHAIN, STAGE)


def test_a_robot_passing_its_waypoint_and_going_down_moves_the_watching_operators_plan_on():
    phases, alignment, _ = _watch()
    assert phases[0] == DESCEND
    # the offset it took is its own error at that range, opposite to the bias, within its tolerance
    assert -BIAS_M < alignment[0] < -0.005 and np.abs(alignment[1:]).max() < 1e-6


def test_without_it_the_operator_waits_at_its_own_waypoint_for_the_same_robot():
    phases, alignment, _ = _watch(passing=False)
    assert phases[0] == APPROACH and np.all(alignment == 0)
    # C3's rule alone does not take a robot that is still moving
    phases, alignment, _ = _watch(passing=False, stopped_rule=True)
    assert phases[0] == APPROACH and np.all(alignment == 0)


@pytest.mark.parametrize("velocity", [SIDEWAYS, UP], ids=["sideways", "up"])
def test_a_robot_passing_and_going_elsewhere_is_not_taken_as_having_been_there(velocity):
    phases, alignment, _ = _watch(velocity=velocity)
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_a_robot_going_on_too_slowly_to_be_seen_going_on_is_left_to_the_stopped_rule():
    stall = float(operator_params("human").stall_speed)
    phases, alignment, _ = _watch(speed=0.75 * stall)
    assert phases[0] == APPROACH and np.all(alignment == 0)
    phases, alignment, _ = _watch(speed=0.75 * stall, stopped_rule=True)  # C3's: stopped there
    assert phases[0] == DESCEND and alignment[0] < 0


def test_a_robot_going_down_outside_the_unresolved_offset_is_not_taken():
    phases, alignment, _ = _watch(bias=0.08)  # beyond judge_sigmas x its error at hover range
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_moves_along_counts_only_the_component_on_the_leg_and_never_a_zero_leg():
    leg = jnp.asarray([0.0, 0.0, -0.08])
    assert bool(moves_along(jnp.asarray([0.04, 0.0, -0.03]), leg, 0.02))
    assert not bool(moves_along(jnp.asarray([0.1, 0.0, -0.015]), leg, 0.02))  # fast, but mostly elsewhere
    assert not bool(moves_along(jnp.asarray([0.0, 0.0, -0.1]), jnp.zeros(3), 0.02))


def test_teleoperation_is_unchanged_by_it():
    on = _watch(passing=True, teleop=True, steps=15)
    off = _watch(passing=False, teleop=True, steps=15)
    assert on[0] == off[0] and np.all(on[1] == 0)
    np.testing.assert_array_equal(on[2], off[2])
    assert np.abs(on[2][:, :3]).max() > 0  # it steers: the comparison is not of two idle operators


def test_the_policy_alone_executes_the_policy_whatever_the_operator_would_do():
    """The policy-alone method discards the operator's command (the controller zeroes it on
    ``ignores_human``), so a rule that changes what the operator would do cannot reach it."""
    on, off = _watch(passing=True, steps=15), _watch(passing=False, steps=15)
    assert on[0] != off[0]  # the rule changes the operator: the comparison is not of two equal ones
    steering = _watch(passing=True, teleop=True, steps=15)[2]
    assert np.abs(steering[:, :3]).max() > 0  # and commands that are not zero are discarded too
    policy = make_method("policy")
    ignores_human, forces_active = method_flags(policy)
    assert bool(ignores_human) and not bool(forces_active)
    a_policy = jnp.asarray([0.05, -0.02, -0.04, 0.0, 0.0, 0.0, 1.0])
    context = ArbitrationContext.start()
    for commands in (on[2], off[2], steering):
        for a_h in commands:
            a_exec, alpha = arbitrate(policy, a_policy, jnp.where(ignores_human, 0.0, jnp.asarray(a_h)), context)
            np.testing.assert_array_equal(np.asarray(a_exec), np.asarray(a_policy))
            assert float(alpha) == 1.0


def test_it_is_refused_as_anything_but_a_bool():
    with pytest.raises(ValueError, match=r"^operator\.accepts_offset_in_passing: "):
        operator_params("human", accepts_offset_in_passing=0.5)


# ---- the study, its held-out run and the blend state behind it (experiments/revision-log.md, C4) ----
import csv  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402

from saps_mjx.experiments import get_study  # noqa: E402
from tests.chain_helpers import (  # noqa: E402
    assert_one_operator_field_more_and_pre_registered, assert_the_chain_table_carries_the_run)

ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDY, COMPARISON = "calvin-chains-offset-in-passing", "calvin-chains-accepts-offset"
KEPT = ROOT / "experiments" / "chains" / STUDY


def _without(study, *fields):
    return {k: v for k, v in study.to_dict().items() if k not in fields}


def test_the_study_is_c3s_with_the_new_operator_field_and_its_protocol_is_pre_registered_as_planned():
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    assert_one_operator_field_more_and_pre_registered(STUDY, COMPARISON, "accepts_offset_in_passing", COMPARISON)
    assert CHAIN_PROTOCOLS[STUDY]["comparison"] == COMPARISON

def test_the_kept_run_held_its_registration_and_its_rule_picked_it():
    """calvin-chains ran C4's pick until C5's rule moved it on (tests/test_chains_waypoint_tolerance.py);
    what calvin-chains runs keeps C4's field on."""
    recorded = json.loads((KEPT / "chains.json").read_text())
    assert recorded["preregistration"]["held"] and recorded["preregistration"]["seed"] == 1919863988
    assert recorded["preregistration"]["binding"]["changed_since"] == []
    assert recorded["decision"]["default"] == STUDY
    assert get_study("calvin-chains").validated().operator_params["accepts_offset_in_passing"] is True
    # the revision log's chain table carries the run's numbers, and C3's on the same seed
    assert_the_chain_table_carries_the_run(recorded, (("C4", STUDY), ("C3 on C4's seed", COMPARISON)))


def test_the_kept_run_has_the_policy_alone_and_teleoperation_the_same_in_both_versions():
    """The structure reaches only shared-autonomy episodes: on one seed the two versions' policy-alone
    and teleoperation episodes agree to the byte, while Cosine's do not."""
    def episodes(study):
        with open(KEPT / study / "episodes.csv", newline="") as f:
            return {(r["method"], r["variant"], r["episode"]): r for r in csv.DictReader(f)}

    ours, theirs = episodes(STUDY), episodes(COMPARISON)
    assert ours.keys() == theirs.keys() and len(ours) == 90
    numbers = ("success", "stages_done", "intervention_rate", "ee_path_m", "mean_alpha", "steps", "completion_time_s")
    for key, row in ours.items():
        same = all(row[f] == theirs[key][f] for f in numbers)
        assert same if key[0] in ("policy", "teleop") else True, key
    assert sum(ours[k]["stages_done"] != theirs[k]["stages_done"] for k in ours if k[0] == "cosine") == 6


def test_the_kept_blend_state_of_c4_says_the_rule_never_fired_where_its_chains_break():
    """After C4's run: in its broken chains' stopping stages no offset was taken, and in four of them the
    operator steered on every step (carried over from the stage before), where a rule of the watching
    operator cannot act."""
    kept = json.loads((KEPT / "blend_state.json").read_text())
    recorded = json.loads((KEPT / "chains.json").read_text())
    assert kept["seed"] == recorded["preregistration"]["seed"] and kept["study"] == STUDY
    broken = kept["broken"]
    assert len(broken) == recorded["scores"][STUDY]["paired"]["method_fewer"] == 6
    assert all(e["steps_with_an_alignment_taken"] == 0 for e in broken)
    steering = [e for e in broken if e["engaged_share"] == 1.0]
    assert len(steering) == 4 and all(e["watching_within_4cm_steps"] == 0 for e in steering)
    assert all(e["operator_phases"].get("approach", 0) / e["steps"] > 0.6 for e in steering)
