"""The watching operator who takes a robot stopped within the offset it cannot resolve as at its waypoint
(``accepts_unresolved_offset``): its plan moves on where the robot's does; off, or while it steers or
teleoperates, nothing changes."""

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


def _watch(accepts=True, moving=0.0, teleop=False, steps=1):
    """The operator watching a gripper stopped (or moving at ``moving`` m/s) at the true hover above the
    open-drawer's pre-contact point, fingers closed, with its camera estimate ``BIAS_M`` off:
    (its phase after each step, its alignment, its commands)."""
    scene = get_scene("calvin")
    op = get_operator("human", scene)
    params = canonical(operator_params("human", release="progress", accepts_unresolved_offset=accepts,
                                       percept_noise_m=0.0, always_active=teleop))
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants([CHAIN])[0].params))
    objects = jnp.concatenate([variant["blocks"], variant["train_objects"][3:] + variant["offset"]])
    row = stage_row(variant["task"], STAGE)
    tcp = jnp.asarray([0.3, 0.0, 0.3])
    for _ in range(3):  # the expert's approach waypoint for a gripper already there (no climb)
        _, tcp, _ = scene.expert(Phase.start().follow(STAGE), fake_obs(tcp, objects, n_joints=4), objects, row)
    obs = fake_obs(tcp, objects, n_joints=4).replace(fingers=jnp.zeros(2))
    state = op.init(params, jax.random.PRNGKey(0), obs, variant)
    state = state.replace(percept_bias=jnp.zeros_like(state.percept_bias).at[:, 0].set(BIAS_M),
                          phase=Phase.start().follow(STAGE))
    last = jnp.asarray([0.0, 0.0, -moving, 0, 0, 0, 1.0])
    act = jax.jit(op.act)
    phases, commands = [], []
    for t in range(steps):
        state, a_h = act(params, state, obs, last, jax.random.PRNGKey(t), variant, jnp.int32(STAGE), last)
        phases.append(int(state.phase.phase))
        commands.append(np.asarray(a_h))
    return phases, np.asarray(state.alignment), np.stack(commands)


def test_a_stopped_robot_within_the_unresolved_offset_moves_the_watching_operators_plan_on():
    phases, alignment, _ = _watch(accepts=True)
    assert phases[0] == DESCEND
    # the offset it took is its own error at that range, opposite to the bias, within its tolerance
    assert -BIAS_M < alignment[0] < -0.005 and np.abs(alignment[1:]).max() < 1e-6


def test_without_it_the_operator_waits_at_its_own_waypoint():
    phases, alignment, _ = _watch(accepts=False)
    assert phases[0] == APPROACH
    assert np.all(alignment == 0)


def test_a_robot_still_moving_is_not_taken_as_arrived():
    phases, alignment, _ = _watch(accepts=True, moving=0.1)
    assert phases[0] == APPROACH and np.all(alignment == 0)


def test_teleoperation_is_unchanged_by_it():
    on = _watch(accepts=True, teleop=True, steps=15)
    off = _watch(accepts=False, teleop=True, steps=15)
    assert on[0] == off[0] and np.all(on[1] == 0)
    np.testing.assert_array_equal(on[2], off[2])
    assert np.abs(on[2][:, :3]).max() > 0  # it steers: the comparison is not of two idle operators


def test_it_is_refused_as_anything_but_a_bool():
    with pytest.raises(ValueError, match=r"^operator\.accepts_unresolved_offset: "):
        operator_params("human", accepts_unresolved_offset=0.5)
