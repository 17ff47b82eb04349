"""The behaviour-cloned chunk policy (v2): shipped weights work in the training layout, fail outside it;
its features, DART labels, reproducible training and weights format."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.analyses import training
from saps_mjx.policies import (POLICIES, LearnedPolicy, LearnedPolicyParams, get_policy, learned, load_bundle,
                               register_policy, save_bundle, weights_path)
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.arm import TCP_OFFSET
from tests.helpers import fake_obs, rates, run, small_study

# v2 succeeds at the nominal box in about 55-70% of episodes (measured: 22/40 in the steerability
# study, 14/20 in libero-distance, seed 0; v1, which saw the true state, 100%), so this bound is loose.
NOMINAL_AT_LEAST = 0.5


@pytest.mark.slow
def test_shipped_weights_succeed_near_training_layout_and_fail_far():
    rows, _ = run(small_study(methods=("policy",), episodes=6, policy="learned",
                              variants=("nominal", "d0.08_dx+0.00_dy-0.08", "d0.23_dx+0.06_dy-0.23",
                                        "d0.29_dx-0.08_dy-0.28")))
    r = rates(rows)
    assert r["nominal"] >= NOMINAL_AT_LEAST, r
    # its brittleness comes from the data: demos only start within 4 cm of the nominal box
    assert max(r["d0.23_dx+0.06_dy-0.23"], r["d0.29_dx-0.08_dy-0.28"]) <= r["nominal"] - 0.5, r


def test_every_scene_ships_v2_weights_that_its_default_config_retrains():
    for scene in ("pick", "libero-pro", "calvin"):
        assert os.path.isfile(weights_path(scene)), weights_path(scene)
        bundle = load_bundle(weights_path(scene), scene)
        assert bundle["format"] == learned.FORMAT and bundle["sight"] == learned.DEFAULT_SIGHT, scene
        # `saps-mjx train-policy --scene S` with its defaults trains exactly this config
        assert bundle["config"] == dataclasses.asdict(training.default_config(scene)), scene
    assert weights_path("pick").endswith(os.path.join("saps_mjx", "weights", "pick_bc.msgpack"))
    assert training.default_config("calvin", demos=None, steps=7).steps == 7
    assert training.default_config("calvin").demos == 440 != training.TrainConfig().demos


@pytest.mark.slow  # tiny (2 demos, 4 steps), but two demo rollouts and fits to compile: ~25 s of CPU
def test_training_is_reproducible(tmp_path):
    cfg = training.TrainConfig(demos=2, steps=4, hidden=8, batch=16)
    a, b = training.train(cfg, log=lambda m: None), training.train(cfg, log=lambda m: None)
    for x, y in zip(jax.tree.leaves(a["params"]), jax.tree.leaves(b["params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(a["obs_mean"], b["obs_mean"])
    path = tmp_path / "w.msgpack"
    save_bundle(str(path), a)
    back = load_bundle(str(path))
    assert back["hidden"] == 8 and back["chunk_len"] == cfg.chunk_len and back["config"] == dataclasses.asdict(cfg)
    np.testing.assert_array_equal(np.asarray(back["obs_mean"]), a["obs_mean"])
    for x, y in zip(jax.tree.leaves(back["params"]), jax.tree.leaves(a["params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_dart_labels_are_the_clean_expert_commands():
    """Without noise the replayed expert gives exactly what the demonstrator executed; with DART noise
    the executed commands differ from the labels, which stay the expert's clean (speed-capped) ones."""
    for noise, same in ((0.0, True), (0.05, False)):
        cfg = training.TrainConfig(demos=2, dart_noise_std=noise)
        scene, specs, sensors, executed, done, stages, ok = training.record_demos(cfg)
        op = training.demonstrator_params(cfg)
        labels = np.asarray(jax.vmap(lambda s, st, v: training.clean_actions(scene, s, st, v, op))(
            jnp.asarray(sensors), jnp.asarray(stages), specs.variant))
        live = int(np.argmax(done[0]))
        assert live > 20 and ok.all()
        gap = np.abs(labels[0, :live] - executed[0, :live]).max()
        assert (gap < 1e-6) if same else (gap > 0.01), (noise, gap)
        assert np.linalg.norm(labels[0, :live, :3], axis=-1).max() <= op.speed + 1e-6


def test_features_see_through_two_cameras():
    sight = learned.DEFAULT_SIGHT
    scene = get_scene("pick")
    below = fake_obs([0.45, 0.0, 0.12], [[0.45, 0.0, 0.02], [0.45, 0.45, 0.02], [0.45, 0.0, 0.40]])
    wrist = np.asarray(learned.wrist_view(below, sight))
    # straight below the fingers: seen, 10 cm below the tcp plus the camera's 10 cm behind it
    np.testing.assert_allclose(wrist[0], [1.0, 0.0, 0.0, 0.1 + TCP_OFFSET], atol=1e-6)
    np.testing.assert_array_equal(wrist[1:], 0.0)  # out of the cone (45 cm aside) and behind the camera
    # the agent view: a per-episode bias from the episode key plus a fresh error per step
    policy = LearnedPolicy(scene)
    variant = jax.tree.map(jnp.asarray, scene.variants[0].params)
    s1, s2 = (policy.init(LearnedPolicyParams(), jax.random.PRNGKey(k), below, variant) for k in (1, 1))
    s3 = policy.init(LearnedPolicyParams(), jax.random.PRNGKey(2), below, variant)
    np.testing.assert_array_equal(s1.view_bias, s2.view_bias)
    assert not np.array_equal(s1.view_bias, s3.view_bias)
    err = [np.asarray(learned.view_error(s1.view_bias, jax.random.PRNGKey(k), sight)) for k in (5, 5, 6)]
    np.testing.assert_array_equal(err[0], err[1])
    assert not np.array_equal(err[0], err[2])
    row = {"object": jnp.int32(0)}
    x = np.asarray(learned.sighted_features(below, row, jnp.full((3, 3), 0.01), sight))
    assert x.shape == (3 + 4 + 2 + 9 + 0 + 12 + 1,)
    np.testing.assert_allclose(x[9:12], [0.46, 0.01, 0.03], atol=1e-6)  # the box as the agent view sees it


def test_an_old_bundle_is_refused_with_what_to_do(tmp_path):
    old = tmp_path / "pick_bc.msgpack"
    save_bundle(str(old), {"params": {}, "obs_mean": np.zeros(3), "obs_std": np.ones(3), "hidden": 8,
                           "chunk_len": 10})
    with pytest.raises(ValueError) as err:
        load_bundle(str(old), "pick")
    msg = str(err.value)
    assert "\n" not in msg and "format 1" in msg and "saps-mjx train-policy --scene pick" in msg, msg


def test_bad_weights_file_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"not msgpack at all \x00\x01")
    with pytest.raises(ValueError) as err:
        load_bundle(str(bad))
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
    partial = tmp_path / "partial.msgpack"
    save_bundle(str(partial), {"format": learned.FORMAT, "params": {}, "obs_mean": np.zeros(3),
                               "obs_std": np.ones(3), "hidden": 8, "sight": learned.DEFAULT_SIGHT})
    with pytest.raises(ValueError, match="missing 'chunk_len'"):
        load_bundle(str(partial))
    save_bundle(str(partial), {"format": learned.FORMAT, "params": {}, "obs_mean": np.zeros(3), "obs_std": np.ones(3),
                               "hidden": 8, "chunk_len": 10, "sight": {"view_noise_m": 0.004}})
    with pytest.raises(ValueError, match="sight.view_bias_m"):
        load_bundle(str(partial))


@pytest.fixture
def policy_registry():
    """The policy registry, with what the test added taken out again."""
    before = set(POLICIES)
    yield POLICIES
    for name in set(POLICIES) - before:
        POLICIES.remove(name)


def test_a_user_policy_registers_in_a_few_lines(policy_registry):
    def go_down(observation, key):  # (vx, vy, vz, wx, wy, wz, gripper) x 10
        return jnp.tile(jnp.array([0.0, 0.0, -0.1, 0, 0, 0, 0.0]), (10, 1))

    register_policy("down", go_down)
    assert "down" in policy_registry and get_policy("down", get_scene("pick")).name == "down"
    rows, _ = run(small_study(methods=("policy",), episodes=2, policy="down", variants=("nominal",)))
    assert not any(r["success"] for r in rows) and all(r["ee_path_m"] > 0.05 for r in rows)
    with pytest.raises(ValueError, match="must be callable"):
        register_policy("bad", 3)
    assert "bad" not in policy_registry
