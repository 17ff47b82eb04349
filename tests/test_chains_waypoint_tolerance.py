"""The steering operator whose plan counts a waypoint reached with the robot within the offset it
cannot resolve (``accepts_offset_while_steering``): engaged at its hover point, its plan goes on to
the descent; with the field off, outside the tolerance, where the plan would not go on (fingers still
open above a handle), while it only watches, or under teleoperation, nothing changes. Kinematic: one
observation, no physics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.operators import get_operator, operator_params
from saps_mjx.operators.composable import canonical
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Phase, stage_row
from saps_mjx.scenes.calvin import APPROACH, DESCEND
from tests.helpers import fake_obs

CHAIN = "chain_04"  # its second stage opens the closed drawer: the handle is the drawer's reference site
STAGE = 1
BIAS_M = 0.02       # the operator's camera error on every object, along x (about its depth bias)
STILL = jnp.zeros(7).at[6].set(1.0)  # the robot executed nothing last step: no watching rule can fire


def _at_hover(steering=True, field=True, bias=BIAS_M, fingers_closed=True, teleop=False, steps=1, **others):
    """The human operator, engaged (``steering``) or watching, with the gripper at the true hover above
    the drawer handle's pre-contact point and still, its camera estimate ``bias`` off along x and no
    perception noise: (its phase after each step, its alignment, its commands)."""
    scene = get_scene("calvin")
    op = get_operator("human", scene)
    params = canonical(operator_params("human", release="progress", percept_noise_m=0.0, always_active=teleop,
                                       accepts_offset_while_steering=field, **others))
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants([CHAIN])[0].params))
    objects = jnp.concatenate([variant["blocks"], variant["train_objects"][3:] + variant["offset"]])
    row = stage_row(variant["task"], STAGE)
    tcp = jnp.asarray([0.3, 0.0, 0.3])
    for _ in range(3):  # the expert's approach waypoint for a gripper already there (no climb)
        _, tcp, _ = scene.expert(Phase.start().follow(STAGE), fake_obs(tcp, objects, n_joints=4), objects, row)
    obs = fake_obs(tcp, objects, n_joints=4).replace(fingers=jnp.zeros(2) if fingers_closed else jnp.full(2, 0.04))
    state = op.init(params, jax.random.PRNGKey(0), obs, variant)
    trigger = state.trigger.replace(active=jnp.bool_(steering), active_steps=jnp.int32(40 if steering else 0))
    state = state.replace(percept_bias=jnp.zeros_like(state.percept_bias).at[:, 0].set(bias),
                          phase=Phase.start().follow(STAGE), trigger=trigger)
    act = jax.jit(op.act)
    phases, commands = [], []
    for t in range(steps):
        state, a_h = act(params, state, obs, STILL, jax.random.PRNGKey(t), variant, jnp.int32(STAGE), STILL)
        phases.append(int(state.phase.phase))
        commands.append(np.asarray(a_h))
    return phases, np.asarray(state.alignment), np.stack(commands)


def test_a_steering_operator_with_the_robot_within_its_tolerance_moves_its_plan_on():
    phases, alignment, _ = _at_hover()
    assert phases[0] == DESCEND
    # the offset it took is its own error at that range, opposite to the bias, within its tolerance
    assert -BIAS_M < alignment[0] < -0.005 and np.abs(alignment[1:]).max() < 1e-6


def test_without_it_the_steering_operator_waits_at_its_own_waypoint():
    phases, alignment, _ = _at_hover(field=False)
    assert phases[0] == APPROACH and np.all(alignment == 0)
    # C3's and C4's rules act only while it watches: on, they leave the steering operator waiting too
    phases, alignment, _ = _at_hover(field=False, accepts_unresolved_offset=True, accepts_offset_in_passing=True)
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_a_robot_outside_the_unresolved_offset_is_not_taken():
    phases, alignment, _ = _at_hover(bias=0.08)  # beyond judge_sigmas x its error at hover range
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_where_the_plan_would_not_go_on_its_waypoint_is_not_moved_onto_the_robot():
    """A push starts with closed fingers: open ones keep the plan in approach even at the waypoint,
    so taking the offset would only put the operator's target on the robot and stop its hand."""
    phases, alignment, commands = _at_hover(fingers_closed=False, steps=5)
    assert phases == [APPROACH] * 5 and np.all(alignment == 0)


def test_the_watching_operator_is_left_to_the_watching_rules():
    phases, alignment, _ = _at_hover(steering=False)
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_teleoperation_is_unchanged_by_it():
    on = _at_hover(teleop=True, steps=15)
    off = _at_hover(teleop=True, field=False, steps=15)
    assert on[0] == off[0] and np.all(on[1] == 0)
    np.testing.assert_array_equal(on[2], off[2])
    assert np.abs(on[2][:, :3]).max() > 0  # it steers: the comparison is not of two idle operators


def test_it_is_refused_as_anything_but_a_bool():
    with pytest.raises(ValueError, match=r"^operator\.accepts_offset_while_steering: "):
        operator_params("human", accepts_offset_while_steering=0.5)


# ---- the study, its pre-registration and its held-out run (experiments/revision-log.md, C5) ----
import csv  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402

from saps_mjx.experiments import get_study  # noqa: E402
from tests.chain_helpers import (  # noqa: E402
    assert_one_operator_field_more_and_pre_registered, assert_the_chain_table_carries_the_run)

ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDY, COMPARISON = "calvin-chains-offset-while-steering", "calvin-chains-offset-in-passing"
KEPT = ROOT / "experiments" / "chains" / STUDY


def _without(study, *fields):
    return {k: v for k, v in study.to_dict().items() if k not in fields}


def test_the_study_is_c4s_with_the_new_operator_field_and_its_protocol_is_pre_registered_as_planned():
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    assert_one_operator_field_more_and_pre_registered(STUDY, COMPARISON, "accepts_offset_while_steering", COMPARISON)
    assert CHAIN_PROTOCOLS[STUDY]["comparison"] == COMPARISON

def test_the_kept_run_held_its_registration_and_calvin_chains_runs_what_its_rule_picked():
    recorded = json.loads((KEPT / "chains.json").read_text())
    assert recorded["preregistration"]["held"] and recorded["preregistration"]["seed"] == 258480253
    assert recorded["preregistration"]["binding"]["changed_since"] == []
    assert recorded["decision"]["default"] == STUDY
    plain, steering = get_study("calvin-chains").validated(), get_study(STUDY).validated()
    # calvin-chains ran C5 until C6's rule picked C6 (revision log, C6): C5's set-up with trouble_once_off
    assert _without(plain, "name", "description", "operator_params") == _without(steering, "name", "description",
                                                                                  "operator_params")
    assert plain.operator_params == {**steering.operator_params, "trouble_once_off": True}
    # the revision log's chain table carries the run's numbers, and C4's on the same seed
    assert_the_chain_table_carries_the_run(recorded, (("C5", STUDY), ("C4 on C5's seed", COMPARISON)))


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
    assert sum(ours[k]["stages_done"] != theirs[k]["stages_done"] for k in ours if k[0] == "cosine") == 2


def test_the_replication_ran_its_own_plan_and_rule_on_a_second_seed():
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    name = f"{STUDY}-replication"
    again = json.loads((ROOT / "experiments" / "chains" / name / "chains.json").read_text())
    first = json.loads((KEPT / "chains.json").read_text())
    plan = again["preregistration"]
    assert plan["held"] and plan["binding"]["changed_since"] == [] and plan["name"] == name
    assert plan["decides"] == CHAIN_PROTOCOLS[STUDY]["replications"][name] != CHAIN_PROTOCOLS[STUDY]["decides"]
    assert plan["seed"] == 2058447339 != first["preregistration"]["seed"]
    assert plan["config_sha256"] == first["preregistration"]["config_sha256"]  # the same model, another seed
    assert all(again["scores"][s]["input_gate"]["passed"] for s in (STUDY, COMPARISON))
