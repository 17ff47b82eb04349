"""scripts/goal_choice_failures.py: the proximity headroom it reports is the evidence the goal-choice
stand-in itself computes, and each failed episode gets the mechanism its summary shows.

The drawer case is the measured one: task_drwr_cheese's second stage starts with the gripper at the
opened drawer, and the cream cheese lies between it and the memorised bowl, so bringing the gripper
over the cheese adds almost no evidence (no physics: the stand-in's choice on fixed observations)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.policies import policy_params
from saps_mjx.policies.goal_choice import GoalChoicePolicy
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs, load_script

failures = load_script("goal_choice_failures")

CHEESE, BOWL_A = 1, 7  # libero-pro's object indices (scenes/libero_pro.py)
AT_THE_OPENED_DRAWER = np.array([0.443, -0.264, 0.095])  # where stage 1 began in recorded episodes
HOME = np.array([0.40, 0.0, 0.30])                      # the start hand of every task
HOVER = np.array([0.0, 0.0, 0.10])
CONFUSION = 0.614  # task_drwr_cheese's shipped calibration (goal-choice), rounded


def _second_stage_choice(start, draws):
    """(memorised, evidence) per draw after the stage-1 looks at ``start`` and over the cheese."""
    scene = get_scene("libero-pro")
    policy = GoalChoicePolicy(scene)
    params = policy_params("goal-choice", belief_noise_m=0.0)  # the evidence exactly, no perception error
    variant = dict(scene.select_variants(["task_drwr_cheese"])[0].params)
    variant["confusion"] = np.float32(CONFUSION)
    variant = jax.tree.map(jnp.asarray, variant)
    objects = jnp.concatenate([variant["start"], variant["train_objects"][-1:]])
    path = [fake_obs(tcp, objects, n_joints=1) for tcp in (start, np.asarray(objects[CHEESE]) + HOVER)]

    @jax.jit
    @jax.vmap
    def run(draw):
        state = policy.init(params, jax.random.PRNGKey(0), path[0], variant).replace(draw=draw)
        for o in path:
            state = policy.plan(params, state, o, jax.random.PRNGKey(1), variant, jnp.int32(1))
        return state.memorised, state.evidence

    memorised, evidence = run(jnp.asarray(draws, jnp.float32))
    return np.asarray(memorised), np.asarray(evidence), np.asarray(objects)


def test_the_headroom_is_the_stand_ins_own_evidence_over_the_instructed_object():
    memorised, evidence, objects = _second_stage_choice(AT_THE_OPENED_DRAWER, [0.3])
    expected = failures.proximity_headroom(AT_THE_OPENED_DRAWER, objects[CHEESE], objects[BOWL_A], 55.0)
    assert float(evidence[0]) == pytest.approx(expected, abs=1e-3)


def test_from_the_opened_drawer_no_hand_over_the_cheese_flips_a_confused_stand_in():
    draws = np.array([0.05, 0.3, 0.6])  # every one confused at 0.614, the last barely
    memorised, evidence, _ = _second_stage_choice(AT_THE_OPENED_DRAWER, draws)
    assert memorised.all()
    assert np.all(evidence > -0.5)  # the cheese is 13 cm from the bowl; the drawer start was 12.8 cm nearer it
    # Had the stage begun at the start hand, the same hand over the cheese would flip every one of
    # them (about 55/m x 14 cm): where the stage began decides, not where the hand is.
    memorised, evidence, _ = _second_stage_choice(HOME, draws)
    assert not memorised.any()
    assert np.all(evidence < -6.0)


def test_a_flip_needs_the_prior_and_the_hysteresis():
    assert failures.flip_threshold(0.5, 0.5, 1.1) == pytest.approx(-1.1, abs=1e-5)
    assert failures.flip_threshold(0.9, 0.1, 0.0) == pytest.approx(-2 * np.log(9), abs=1e-4)


def _episode(**changes):
    ep = {"success": False, "last_stage": 1, "first_row_checked": True, "first_row_holds_at_end": True,
          "first_object_gripped_later": False, "rows_differ": True, "memorised_throughout": True,
          "memorised_row_done": False, "instructed_lifted": False}
    return {**ep, **changes}


def test_each_failure_gets_the_mechanism_its_summary_shows():
    assert failures.mechanism(_episode(success=True)) == "success"
    assert failures.mechanism(_episode(first_row_holds_at_end=False, first_object_gripped_later=True)) == \
        "stage 0's result undone in stage 1 (its object caught between the pads)"
    assert failures.mechanism(_episode(first_row_holds_at_end=False)).endswith("(pushed)")
    assert failures.mechanism(_episode(memorised_row_done=True)) == \
        "stage 1: memorised binding kept throughout, its own (memorised) row done, instructed object never lifted"
    assert failures.mechanism(_episode(memorised_throughout=False)) == "stage 1: flipped, not finished"
    assert failures.mechanism(_episode(last_stage=0, first_row_holds_at_end=False, rows_differ=False)) == \
        "stage 0 not finished, the two bindings agree there"


def test_bad_arguments_are_refused_in_one_line_before_any_work():
    methods, variants = ["takeover", "cosine"], ["task_mugs"]
    with pytest.raises(SystemExit, match=r"^--episodes: must be an integer >= 1, got 0$"):
        failures.refuse_bad_arguments(0, methods, variants, methods, variants)
    with pytest.raises(SystemExit, match=r"^--methods: 'shared' is not a method of libero-pro-goal-choice \(allowed: takeover, cosine\)$"):
        failures.refuse_bad_arguments(1, ["shared"], variants, methods, variants)
    with pytest.raises(SystemExit, match=r"^--variants: 'task_cups' is not a variant"):
        failures.refuse_bad_arguments(1, methods, ["task_cups"], methods, variants)
    failures.refuse_bad_arguments(1, methods, variants, methods, variants)  # accepted: no exit
