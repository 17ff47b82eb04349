"""The behaviour-cloned chunk policy: shipped weights work in the training layout, fail outside it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx import learned
from saps_mjx.policies import POLICIES, get_policy, register_policy
from tests.helpers import rates, run, small_study


def test_shipped_weights_succeed_near_training_layout_and_fail_far():
    rows, _ = run(small_study(methods=("policy",), episodes=6, policy="learned",
                              variants=("nominal", "d0.08_dx+0.00_dy-0.08", "d0.23_dx+0.06_dy-0.23",
                                        "d0.29_dx-0.08_dy-0.28")))
    r = rates(rows)
    assert r["nominal"] >= 0.8, r
    # its brittleness comes from the data: demos only start within 4 cm of the nominal box
    assert max(r["d0.23_dx+0.06_dy-0.23"], r["d0.29_dx-0.08_dy-0.28"]) <= r["nominal"] - 0.5, r


def test_training_is_reproducible(tmp_path):
    cfg = learned.TrainConfig(demos=6, steps=30, hidden=32)
    a, b = learned.train(cfg, log=lambda m: None), learned.train(cfg, log=lambda m: None)
    for x, y in zip(jax.tree.leaves(a["params"]), jax.tree.leaves(b["params"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    path = tmp_path / "w.msgpack"
    learned.save_bundle(str(path), a)
    back = learned.load_bundle(str(path))
    assert back["hidden"] == 32 and back["chunk_len"] == cfg.chunk_len
    np.testing.assert_allclose(np.asarray(back["obs_mean"]), a["obs_mean"])


def test_bad_weights_file_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"not msgpack at all \x00\x01")
    with pytest.raises(ValueError) as err:
        learned.load_bundle(str(bad))
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_a_user_policy_registers_in_a_few_lines():
    def go_down(observation, key):  # (vx, vy, vz, wx, wy, wz, gripper) x 10
        return jnp.tile(jnp.array([0.0, 0.0, -0.1, 0, 0, 0, 0.0]), (10, 1))

    register_policy("down", go_down)
    try:
        rows, _ = run(small_study(methods=("policy",), episodes=2, policy="down", variants=("nominal",)))
        assert not any(r["success"] for r in rows) and all(r["ee_path_m"] > 0.05 for r in rows)
        with pytest.raises(ValueError, match="must be callable"):
            register_policy("bad", 3)
    finally:
        POLICIES.pop("down", None)
