import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.policies import (LearnedPolicy, LearnedPolicyParams, ScriptedPolicy, ScriptedPolicyParams,
                               policy_params)
from saps_mjx.policies.user import function_policy
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs, rates, run, small_study
from tests.policy_helpers import drive, replan_steps


@pytest.mark.slow
def test_policy_success_falls_with_perturbation_distance():
    scene = get_scene("pick")
    rows, _ = run(small_study(methods=("policy",), episodes=12))
    by_variant = rates(rows)
    distance = {v.name: v.distance_m for v in scene.variants}
    near = np.mean([by_variant[n] for n in by_variant if distance[n] < 0.1])
    far = np.mean([by_variant[n] for n in by_variant if distance[n] > 0.2])
    # Qualitative: competent near training, clearly worse far from it. How much worse is a calibration
    # input (pi0.5's autonomous success); since the timer fix the drop is smaller than the paper's
    # (seed 0: 1.00 near, 0.79 far), which calibration is to fix.
    assert near >= 0.85, by_variant
    assert far <= near - 0.15, by_variant
    # and it is never interrupted by a human
    assert all(r["intervention_rate"] == 0.0 and r["mean_alpha"] == 1.0 for r in rows)


def test_belief_is_exact_at_the_memorised_position_and_pulled_elsewhere():
    scene = get_scene("pick")
    policy = ScriptedPolicy(scene)
    params = ScriptedPolicyParams(belief_noise_m=0.0)
    variant = scene.variants[0].params
    state = policy.init(params, jax.random.PRNGKey(3), None, variant)
    state = state.replace(pull=jnp.float32(1.0))
    train = jnp.asarray(variant["train_objects"])
    far_tcp = [0.4, 0.3, 0.3]  # far from the box: the wrist camera does not see it
    o = fake_obs(far_tcp, scene.nominal_obj)
    assert np.allclose(policy.belief(state, o, train, 0.06), scene.nominal_obj[None])
    moved = np.asarray(scene.nominal_obj) + np.array([0.0, -0.2, 0.0])
    b = np.asarray(policy.belief(state, fake_obs(far_tcp, moved), train, 0.06))[0]
    # pulled 20% of the way back toward the memorised spot (pull 1/m x 0.2 m)
    assert b[1] == pytest.approx(-0.2 * 0.8 + scene.nominal_obj[1], abs=1e-6)
    # with the gripper right above the box the wrist camera sees it where it is
    o = fake_obs(moved + np.array([0.02, 0.0, 0.1]), moved)
    assert np.allclose(policy.belief(state, o, train, 0.06)[0], moved, atol=1e-6)


def test_a_confused_policy_brought_to_the_instructed_object_takes_it():
    scene = get_scene("pick")
    policy = ScriptedPolicy(scene)
    params = ScriptedPolicyParams()
    variant = dict(scene.variants[0].params)
    variant["task"] = {"object": np.array([0])}
    variant["policy_task"] = {"object": np.array([1])}   # trained to take another object
    state = policy.init(params, jax.random.PRNGKey(0), None, variant).replace(confused=jnp.bool_(True))
    objects = [[0.45, 0.0, 0.02], [0.45, -0.3, 0.02]]
    over_trained = fake_obs([0.45, -0.3, 0.1], objects)      # over the object it was trained on
    assert bool(policy.steered(params, state, over_trained, variant, 0))   # still confused
    over_instructed = fake_obs([0.46, 0.01, 0.1], objects)   # a human brought it over the instructed one
    assert not bool(policy.steered(params, state, over_instructed, variant, 0))


STAGES = [0] * 7 + [1] * 8  # the task moves on to its next stage at step 7


def _chunk_policy(kind, scene):
    """A policy of each kind with a non-default ``exec_steps`` (and chunk length where it has one)."""
    if kind == "scripted":
        return ScriptedPolicy(scene), ScriptedPolicyParams(chunk_len=6, exec_steps=3)
    if kind == "learned":
        return LearnedPolicy(scene), LearnedPolicyParams(exec_steps=3)
    ramp = lambda x, key: (x[0] + jnp.arange(6.0))[:, None] * jnp.ones(7)  # a chunk that says when it was made
    return function_policy("ramp", ramp, chunk_len=6)(scene), LearnedPolicyParams(exec_steps=3)


@pytest.mark.parametrize("kind", ["scripted", "learned", "function"])
def test_chunks_replan_every_exec_steps_and_at_a_new_stage(kind):
    scene = get_scene("pick")
    policy, params = _chunk_policy(kind, scene)
    variant = scene.variants[0].params
    # the gripper drifts across the table, so every new chunk differs from the last
    observations = [fake_obs([0.30 + 0.01 * t, 0.20 - 0.005 * t, 0.30], scene.nominal_obj) for t in range(len(STAGES))]
    chunks, actions = drive(policy, params, variant, observations, STAGES)
    planned = replan_steps(params.exec_steps, STAGES)
    assert planned == [0, 3, 6, 7, 10, 13]
    start = np.asarray(policy.init(params, jax.random.PRNGKey(0), observations[0], variant).chunk)
    before = np.concatenate([start[None], chunks[:-1]])
    assert [t for t in range(len(STAGES)) if not np.array_equal(chunks[t], before[t])] == planned
    for t in range(len(STAGES)):  # each step executes the next action of the latest chunk
        np.testing.assert_array_equal(actions[t], chunks[t][t - max(p for p in planned if p <= t)])
    if kind != "learned":
        assert chunks.shape[1] == 6


def test_policy_params_take_overrides_and_refuse_unknown_ones():
    assert policy_params("scripted", exec_steps=3, speed=0.1) == ScriptedPolicyParams(exec_steps=3, speed=0.1)
    assert policy_params("learned") == LearnedPolicyParams()
    with pytest.raises(ValueError, match=r"^policy\.bogus: unknown parameter; allowed: .*exec_steps"):
        policy_params("scripted", bogus=1)
    with pytest.raises(ValueError, match=r"^policy: unknown policy 'nope'; choose one of scripted, learned"):
        policy_params("nope")
