"""The behaviour-cloned chunk policy: shipped weights work in the training layout, fail outside it."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx import training
from saps_mjx.policies import POLICIES, get_policy, load_bundle, register_policy, save_bundle, weights_path
from scenes import get_scene
from tests.helpers import rates, run, small_study


@pytest.mark.slow
def test_shipped_weights_succeed_near_training_layout_and_fail_far():
    rows, _ = run(small_study(methods=("policy",), episodes=6, policy="learned",
                              variants=("nominal", "d0.08_dx+0.00_dy-0.08", "d0.23_dx+0.06_dy-0.23",
                                        "d0.29_dx-0.08_dy-0.28")))
    r = rates(rows)
    assert r["nominal"] >= 0.8, r
    # its brittleness comes from the data: demos only start within 4 cm of the nominal box
    assert max(r["d0.23_dx+0.06_dy-0.23"], r["d0.29_dx-0.08_dy-0.28"]) <= r["nominal"] - 0.5, r


def test_every_scene_ships_weights():
    for scene in ("pick", "libero-pro", "calvin"):
        assert os.path.isfile(weights_path(scene)), weights_path(scene)
    assert weights_path("pick").endswith(os.path.join("saps_mjx", "weights", "pick_bc.msgpack"))


@pytest.mark.slow
def test_training_is_reproducible(tmp_path):
    cfg = training.TrainConfig(demos=6, steps=30, hidden=32)
    a, b = training.train(cfg, log=lambda m: None), training.train(cfg, log=lambda m: None)
    for x, y in zip(jax.tree.leaves(a["params"]), jax.tree.leaves(b["params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    path = tmp_path / "w.msgpack"
    save_bundle(str(path), a)
    back = load_bundle(str(path))
    assert back["hidden"] == 32 and back["chunk_len"] == cfg.chunk_len
    np.testing.assert_array_equal(np.asarray(back["obs_mean"]), a["obs_mean"])
    for x, y in zip(jax.tree.leaves(back["params"]), jax.tree.leaves(a["params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_bad_weights_file_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"not msgpack at all \x00\x01")
    with pytest.raises(ValueError) as err:
        load_bundle(str(bad))
    assert str(bad) in str(err.value) and "\n" not in str(err.value)
    partial = tmp_path / "partial.msgpack"
    save_bundle(str(partial), {"params": {}, "obs_mean": np.zeros(3), "obs_std": np.ones(3), "hidden": 8})
    with pytest.raises(ValueError, match="missing 'chunk_len'"):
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
