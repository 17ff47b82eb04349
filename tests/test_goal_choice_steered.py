"""The steered goal-choice stand-in: evidence only from the hand's motion its own chunk does not explain.

Kinematic checks, no physics: a stage of LIBERO-PRO's task_choco (the chocolate pudding instructed,
the orange juice memorised) replanned along given hand positions, where "the policy moved it" means the
hand is where the last chunk predicted and "the person moved it" means it is somewhere else.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.core.parameters import declared
from saps_mjx.policies import POLICIES, get_policy, policy_params
from saps_mjx.policies.goal_choice import GoalChoicePolicy
from saps_mjx.policies.goal_choice_steered import SteeredGoalChoicePolicy, outside_evidence, shrink
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs

VARIANT = "task_choco"
CHOCO, JUICE = 3, 4  # libero-pro's object indices (scenes/libero_pro.py)
REPLANS = 8  # replans of one stage: 2 s of a 5-step chunking policy at 20 Hz
CONFUSED = np.array([0.05, 0.3, 0.6, 0.71])  # draws below the confusion 0.72: the memorised binding first


def _variant(confusion=0.72):
    params = dict(get_scene("libero-pro").select_variants([VARIANT])[0].params)
    params["confusion"] = np.float32(confusion)
    return jax.tree.map(jnp.asarray, params)


def _obs(variant, tcp):
    return fake_obs(tcp, jnp.concatenate([variant["start"], variant["train_objects"][-1:]]), n_joints=1)


def _replans(policy_cls, name, draws, hand, proximity=55.0):
    """Per draw, (memorised, evidence) after each replan of one stage; ``hand(i, expected)`` is where the
    hand is at replan i given where the last chunk would have taken it."""
    params = policy_params(name, proximity_per_m=proximity)
    memorised, evidence = _program(policy_cls, hand)(params, jnp.asarray(draws, jnp.float32))
    return [(np.asarray(m), np.asarray(e)) for m, e in zip(memorised, evidence)]


@functools.cache
def _program(policy_cls, hand):
    """One compiled program per stand-in and hand: the parameters are its input (a case at another
    proximity runs on it), and the replans are one scanned step, not unrolled, so that XLA compiles the
    policy's replan once a program, not once a replan."""
    policy = policy_cls(get_scene("libero-pro"))
    variant = _variant()
    start = jnp.array([0.40, 0.0, 0.30])

    @jax.jit
    def run(params, draws):
        @jax.vmap
        def one(draw):
            obs = _obs(variant, start)
            state = policy.init(params, jax.random.PRNGKey(0), obs, variant).replace(draw=draw)

            def replan(carry, i):
                state, expected = carry
                obs = _obs(variant, hand(i, expected))
                state = policy.plan(params, state, obs, jax.random.PRNGKey(1), variant, jnp.int32(0))
                expected = obs.tcp_pos + jnp.sum(state.chunk[:params.exec_steps, :3], axis=0) * policy.scene.ctrl_dt
                return (state, expected), (state.memorised, state.evidence)

            return jax.lax.scan(replan, (state, start), jnp.arange(REPLANS))[1]

        return tuple(x.swapaxes(0, 1) for x in one(draws))  # (replan, draw) each

    return run


def test_registered_beside_goal_choice_with_its_tolerance_sourced():
    assert isinstance(get_policy("goal-choice-steered", get_scene("pick")), SteeredGoalChoicePolicy)
    assert POLICIES.get("goal-choice") is GoalChoicePolicy  # G1's stand-in kept as it was
    fields = {f.name for f in dataclasses.fields(POLICIES.get("goal-choice").Params)}
    assert "own_motion_tolerance_m" not in fields
    assert all(p.source and p.what for p in declared(SteeredGoalChoicePolicy.Params).values())
    with pytest.raises(ValueError, match=r"^policy\.own_motion_tolerance_m: must be a finite number >= 0"):
        policy_params("goal-choice-steered", own_motion_tolerance_m=-0.01)


def test_shrink_keeps_only_the_part_beyond_the_tolerance():
    assert np.allclose(shrink(jnp.array([0.0, 0.003, 0.0]), 0.005), 0.0)
    assert np.allclose(shrink(jnp.array([0.0, 0.03, 0.0]), 0.01), [0.0, 0.02, 0.0], atol=1e-7)


def test_outside_evidence_is_zero_where_the_hand_went_where_the_chunk_sent_it():
    tcp = jnp.array([0.45, 0.05, 0.25])
    points = (jnp.array([0.5, 0.1, 0.05]), jnp.array([0.5, -0.1, 0.05]))
    assert float(outside_evidence(tcp, tcp, points, 55.0, 0.0)) == 0.0
    # 2 cm pushed toward the instructed point, 1 cm of it beyond the tolerance: evidence against the memorised
    pushed = tcp + jnp.array([0.0, 0.02, 0.0])
    assert float(outside_evidence(pushed, tcp, points, 55.0, 0.01)) < -0.5


def test_the_policy_moving_the_hand_on_its_own_gives_no_evidence():
    # the hand lands where each chunk sent it (heading for the memorised juice): no flip, no evidence
    steps = _replans(SteeredGoalChoicePolicy, "goal-choice-steered", CONFUSED, lambda i, expected: expected)
    for memorised, evidence in steps:
        assert memorised.all()
        np.testing.assert_allclose(evidence, 0.0, atol=1e-6)
    # and within the tolerance of it (the forward model's error), the same
    off = jnp.array([0.001, -0.001, 0.0])  # 1.4 mm, under the measured tolerance 2 mm
    steps = _replans(SteeredGoalChoicePolicy, "goal-choice-steered", CONFUSED, lambda i, expected: expected + off)
    assert all(m.all() and np.allclose(e, 0.0, atol=1e-6) for m, e in steps)


def test_a_person_holding_the_hand_back_flips_it_where_the_hand_position_alone_cannot():
    # Every replan the policy sends the hand toward the juice and the person holds it at the start:
    # the hand never moves, so goal-choice (evidence from the hand's place since the first look) stays
    # confused; the steered stand-in sees its hand not going where it sent it, again and again.
    start = jnp.array([0.40, 0.0, 0.30])
    hold = lambda i, expected: start
    held = _replans(SteeredGoalChoicePolicy, "goal-choice-steered", CONFUSED, hold)
    assert held[0][0].all() and not held[-1][0].any()
    plain = _replans(GoalChoicePolicy, "goal-choice", CONFUSED, hold)
    assert plain[-1][0].all()
    # unsteerable at proximity 0
    rigid = _replans(SteeredGoalChoicePolicy, "goal-choice-steered", CONFUSED, hold, 0.0)
    assert rigid[-1][0].all()


def test_a_person_pushing_the_hand_toward_the_memorised_object_strengthens_the_memory():
    variant = _variant()
    juice = variant["start"][JUICE].at[2].set(0.30)
    toward_juice = lambda i, expected: expected + 0.02 * (juice - expected) / jnp.linalg.norm(juice - expected)
    steps = _replans(SteeredGoalChoicePolicy, "goal-choice-steered", CONFUSED, toward_juice)
    assert all(m.all() for m, _ in steps) and (steps[-1][1] > 1.0).all()
