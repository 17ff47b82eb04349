"""The hand-over operator and the steerability study: assist until the gripper is at the box, then idle for good."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.experiments import get_study
from saps_mjx.operators import OPERATORS, get_operator, operator_params
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs


def _step(op, params, state, tcp, box, t):
    variant = jax.tree.map(jnp.asarray, get_scene("pick").variants[0].params)
    obs = fake_obs(tcp, [box], tcp_quat=get_scene("pick").down_quat)
    return op.act(params, state, obs, jnp.zeros(7), jax.random.PRNGKey(t), variant, jnp.int32(0), jnp.zeros(7))


def test_handover_operator_drives_to_the_box_then_lets_go_for_good():
    scene = get_scene("pick")
    op = get_operator("handover", scene)
    params = operator_params("handover", delay_steps=0, dir_noise=0.0, mag_noise=0.0)
    box = [0.45, -0.20, 0.02]
    start = fake_obs([0.40, 0.0, 0.30], [box])
    state = op.init(params, jax.random.PRNGKey(0), start, None)
    # far from the box: it intervenes (even where the goal-directed operator's trigger would not), toward it
    state, command = _step(op, params, state, [0.40, 0.0, 0.30], box, 0)
    assert not bool(state.handed_over) and command[1] < -0.1, command
    # 3 cm away: still driving; 1.5 cm away (within handover_m = 2 cm): exact zeros
    state, command = _step(op, params, state, [0.45, -0.17, 0.12], box, 1)
    assert np.linalg.norm(command[:3]) > 0.05
    state, command = _step(op, params, state, [0.45, -0.185, 0.12], box, 2)
    assert bool(state.handed_over) and np.array_equal(np.asarray(command), np.zeros(7))
    # for good: idle even when the policy then takes the gripper far away again
    for t, tcp in enumerate(([0.40, 0.0, 0.30], [0.60, 0.20, 0.20]), start=3):
        state, command = _step(op, params, state, tcp, box, t)
        assert np.array_equal(np.asarray(command), np.zeros(7))
    # a larger hand-over distance lets go earlier
    far = operator_params("handover", delay_steps=0, handover_m=0.05)
    state = op.init(far, jax.random.PRNGKey(0), start, None)
    state, command = _step(op, far, state, [0.45, -0.16, 0.12], box, 0)
    assert bool(state.handed_over) and not np.any(np.asarray(command))


def test_handover_params_are_checked():
    assert "handover" in OPERATORS and operator_params("handover").handover_m == 0.02
    with pytest.raises(ValueError, match=r"^operator\.handover_m: must be a finite number > 0, got -1$"):
        operator_params("handover", handover_m=-1)
    with pytest.raises(ValueError, match=r"^operator\.interface: unknown parameter; allowed: .*handover_m"):
        operator_params("handover", interface="keyboard")
    with pytest.raises(ValueError, match=r"^operator: handover needs a scene whose task rows name an object"):
        get_operator("handover", get_scene("calvin"))


def test_steerability_study_is_registered_on_the_distance_variants():
    study = get_study("steerability").validated()
    assert study.scene == "pick" and study.operator == "handover" and study.variants is None
    assert [m.display for m in study.methods] == ["policy", "handover", "handover_5cm"]
    assert {m.name for m in study.methods[1:]} == {"takeover"}
    assert study.methods[2].operator_params == {"handover_m": 0.05}
