import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.policies import ScriptedPolicy, ScriptedPolicyParams, policy_params
from scenes import get_scene
from tests.helpers import rates, run, small_study


def test_policy_success_falls_with_perturbation_distance():
    scene = get_scene("pick")
    rows, _ = run(small_study(methods=("policy",), episodes=12))
    by_variant = rates(rows)
    distance = {v.name: v.distance_m for v in scene.variants}
    near = np.mean([by_variant[n] for n in by_variant if distance[n] < 0.1])
    far = np.mean([by_variant[n] for n in by_variant if distance[n] > 0.2])
    assert near >= 0.85, by_variant
    assert far <= near - 0.4, by_variant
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

    class O:  # minimal observation: the belief only reads the object positions
        pass
    o = O()
    o.tcp_pos = jnp.array([0.4, 0.3, 0.3])  # far from the box: the wrist camera does not see it
    o.objects = jnp.asarray(scene.nominal_obj)[None]
    assert np.allclose(policy.belief(state, o, train, 0.06), scene.nominal_obj[None])
    o.objects = (jnp.asarray(scene.nominal_obj) + jnp.array([0.0, -0.2, 0.0]))[None]
    b = np.asarray(policy.belief(state, o, train, 0.06))[0]
    # pulled 20% of the way back toward the memorised spot (pull 1/m x 0.2 m)
    assert b[1] == pytest.approx(-0.2 * 0.8 + scene.nominal_obj[1], abs=1e-6)
    # with the gripper right above the box the wrist camera sees it where it is
    o.tcp_pos = o.objects[0] + jnp.array([0.02, 0.0, 0.1])
    assert np.allclose(policy.belief(state, o, train, 0.06)[0], o.objects[0], atol=1e-6)


def test_a_confused_policy_brought_to_the_instructed_object_takes_it():
    scene = get_scene("pick")
    policy = ScriptedPolicy(scene)
    params = ScriptedPolicyParams()
    variant = dict(scene.variants[0].params)
    variant["task"] = {"object": np.array([0])}
    variant["policy_task"] = {"object": np.array([1])}   # trained to take another object
    state = policy.init(params, jax.random.PRNGKey(0), None, variant).replace(confused=jnp.bool_(True))

    class O:
        pass
    o = O()
    o.objects = jnp.array([[0.45, 0.0, 0.02], [0.45, -0.3, 0.02]])
    o.tcp_pos = jnp.array([0.45, -0.3, 0.1])           # over the object it was trained on
    assert bool(policy.steered(params, state, o, variant, 0))
    o.tcp_pos = jnp.array([0.46, 0.01, 0.1])           # a human brought it over the instructed one
    assert not bool(policy.steered(params, state, o, variant, 0))


def test_chunks_replan_every_exec_steps():
    scene = get_scene("pick")
    policy = ScriptedPolicy(scene)
    params = ScriptedPolicyParams(chunk_len=10, exec_steps=5)
    rows, _ = run(small_study(methods=("policy",), variants=("nominal",), episodes=2))
    assert all(r["success"] for r in rows)
    state = policy.init(params, jax.random.PRNGKey(0), None, scene.variants[0].params)
    assert int(state.index) == params.exec_steps  # first act() replans
    assert state.chunk.shape == (10, 7)


def test_unknown_policy_parameter_is_refused():
    with pytest.raises(ValueError, match=r"^policy\.bogus: unknown parameter"):
        policy_params("scripted", bogus=1)
    with pytest.raises(ValueError, match=r"^policy: unknown policy"):
        policy_params("nope")
