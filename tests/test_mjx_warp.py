"""MJX with MuJoCo Warp's physics (``--backend mjx-warp``) on the CPU (Warp's LLVM path): the slots'
data is what MJX makes, a row's physics depends only on its own state and command (never on its slot
or on the batch), and a study gives the same rows at any batch. Its GPU figures are in
docs/benchmarks.md (``STEPS=mjxwarp bash scripts/gpu_backends.sh``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("warp", reason="the warp extra (warp-lang) is not installed")

from mujoco import mjx  # noqa: E402

from saps_mjx.backends.mjx_warp_backend import MJXWarpBackend  # noqa: E402
from saps_mjx.scenes import get_scene  # noqa: E402
from saps_mjx.scenes.base import Command  # noqa: E402


@pytest.fixture(scope="module")
def pick():
    scene = get_scene("pick")
    return scene, MJXWarpBackend(scene, devices=jax.devices("cpu")[:1])


def starts(scene, n):
    """``n`` start states (the scene's resets, other keys) and distinct commands (a push of the mocap target)."""
    nominal = jax.tree.map(lambda x: x[0], scene.variant_params())
    inits = jax.vmap(lambda k: scene.reset(k, nominal))(jax.random.split(jax.random.PRNGKey(3), n))
    push = jnp.stack([jnp.linspace(-0.05, 0.05, n), jnp.linspace(0.04, -0.04, n), jnp.zeros(n)], -1)
    cmd = Command(mocap_pos=inits.mocap_pos + push[:, None, :], mocap_quat=inits.mocap_quat, ctrl=inits.ctrl)
    return inits, cmd


def test_the_slots_data_is_what_mjx_makes_for_the_batch(pick):
    scene, be = pick
    inits, _ = starts(scene, 3)
    ours = be.blank_batch(inits)
    theirs = jax.vmap(lambda _: mjx.make_data(scene.model, impl="warp", naconmax=3 * be.nconmax, njmax=be.njmax))(
        jnp.arange(3))
    theirs = theirs.replace(qpos=inits.qpos, qvel=inits.qvel, mocap_pos=inits.mocap_pos, mocap_quat=inits.mocap_quat,
                            ctrl=inits.ctrl)
    assert jax.tree.structure(ours) == jax.tree.structure(theirs)  # the pool's sizes too (static fields)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert ours._impl.contact__dist.shape == (3 * be.nconmax,)  # one contact pool for all slots
    assert be.name == "mjx-warp" and be.deterministic and be.n_devices == 1


def test_a_rows_physics_does_not_depend_on_its_slot_or_the_batch(pick):
    scene, be = pick

    @jax.jit
    def control_steps(inits, cmd):
        d = be.forward_batch(be.blank_batch(inits))
        for _ in range(3):
            d = be.physics_steps(d, cmd)
        return d.qpos, d.qvel, d.sensordata, d._impl.overflow

    inits, cmd = starts(scene, 5)
    rows = lambda tree, order: jax.tree.map(lambda x: x[np.asarray(order)], tree)
    three = control_steps(*rows((inits, cmd), [0, 1, 2]))
    five = control_steps(inits, cmd)
    # rows 2, 0, 1 in other slots, with other neighbours; at five's batch, so that it runs on five's program
    moved = control_steps(*rows((inits, cmd), [4, 2, 0, 1, 3]))
    for a, b, c in zip(three, five, moved):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:3])
        np.testing.assert_array_equal(np.asarray(a)[[2, 0, 1]], np.asarray(c)[1:4])
        np.testing.assert_array_equal(np.asarray(b)[[4, 2, 0, 1, 3]], np.asarray(c))  # every row, moved
    qpos0 = np.asarray(inits.qpos)
    assert np.abs(np.asarray(five[0]) - qpos0).max() > 1e-4  # the physics did something to compare
    assert np.isfinite(np.asarray(five[2])).all() and not np.asarray(five[3]).any()  # no overflow


def test_a_study_gives_the_same_rows_at_any_batch():
    from saps_mjx.experiments import get_study
    from saps_mjx.rollout.run import run_study
    from saps_mjx.core.run_settings import RunSettings

    study = get_study("libero-distance-proxy")
    # Warp's CPU path steps slowly: a few episodes of two segments (a tenth of the time limit). Batches of
    # 2 and 3 (each with the backend's 32 never-used tail slots, all stepped): the four episodes are
    # grouped differently in each, and each run refills slots; a batch of 1 would step four rounds of 33
    # slots for the same comparison.
    study = study.replace(episodes=2, variants=("nominal",), methods=study.methods[:2], time_limit_scale=0.1)
    fields = ("success", "steps", "completion_time_s", "intervention_rate", "ee_path_m", "mean_alpha", "stages_done")
    runs = {b: run_study(study, RunSettings(backend="mjx-warp", batch_per_device=b)) for b in (2, 3)}
    (rows2, info2), (rows3, info3) = runs[2], runs[3]
    assert [{f: r[f] for f in fields} for r in rows2] == [{f: r[f] for f in fields} for r in rows3]
    assert len({r["ee_path_m"] for r in rows3}) > 1  # the episodes differ from each other
    assert info3["backend"] == "mjx-warp" and info3["deterministic_kernels"] is True
    assert info3["warp_buffer_overflow_episodes"] == 0 and info3["slots"] > info2["slots"]
