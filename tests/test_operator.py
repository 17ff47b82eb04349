import jax
import jax.numpy as jnp
import numpy as np
import pytest

from operators import GoalDirectedOperator, OperatorParams, operator_params
from operators.goal_directed import trouble
from scenes import get_scene
from scenes.base import Obs


@pytest.fixture(scope="module")
def scene():
    return get_scene("pick")


def _obs(scene):
    return Obs(tcp_pos=jnp.array([0.40, 0.0, 0.30]), tcp_quat=jnp.array(scene.down_quat),
               fingers=jnp.array([0.04, 0.04]), objects=jnp.asarray(scene.nominal_obj)[None],
               object_vels=jnp.zeros((1, 3)), joints=jnp.zeros((0,)), finite=jnp.bool_(True))


def _variant(scene):
    return jax.tree.map(lambda x: jnp.asarray(x), scene.variants[0].params)


def _run(scene, params, a_policy, steps):
    op = GoalDirectedOperator(scene)
    state = op.init(params, jax.random.PRNGKey(0), None)
    act = jax.jit(op.act)
    out = []
    for t in range(steps):
        state, a_h = act(params, state, _obs(scene), a_policy, jax.random.PRNGKey(t), _variant(scene), 0)
        out.append(np.asarray(a_h))
    return state, np.stack(out)


def test_idle_while_the_policy_heads_for_the_true_goal(scene):
    op = GoalDirectedOperator(scene)
    params = OperatorParams()
    _, intent = op.intent(params, op.init(params, jax.random.PRNGKey(0), None), _obs(scene), _variant(scene), 0)
    state, cmds = _run(scene, params, intent, 30)
    assert not bool(state.active)
    assert np.all(cmds == 0.0)  # exact zeros, so every arbitration rule sees an idle human


def test_intervenes_when_the_policy_goes_the_wrong_way(scene):
    op = GoalDirectedOperator(scene)
    params = OperatorParams(delay_steps=0)
    _, intent = op.intent(params, op.init(params, jax.random.PRNGKey(0), None), _obs(scene), _variant(scene), 0)
    wrong = intent.at[:3].set(-intent[:3])
    state, cmds = _run(scene, params, wrong, 30)
    assert bool(state.active)
    speeds = np.linalg.norm(cmds[:, :3], axis=1)
    assert speeds.max() <= params.speed + 1e-6 and speeds[-1] > 0.05


def test_hysteresis_keeps_it_active_for_min_steps(scene):
    params = OperatorParams(delay_steps=0, min_active_steps=15)
    op = GoalDirectedOperator(scene)
    _, intent = op.intent(params, op.init(params, jax.random.PRNGKey(0), None), _obs(scene), _variant(scene), 0)
    wrong = intent.at[:3].set(-intent[:3])
    state, cmds = _run(scene, params, wrong, 8)
    first_on = int(np.argmax(np.linalg.norm(cmds[:, :6], axis=1) > 0))
    # then the policy behaves: the operator must not drop out before min_active_steps
    act = jax.jit(op.act)
    active_after = []
    for t in range(30):
        state, a_h = act(params, state, _obs(scene), intent, jax.random.PRNGKey(100 + t), _variant(scene), 0)
        active_after.append(bool(state.active))
    n_active_total = (8 - first_on) + sum(active_after[:15])
    assert n_active_total >= 15
    assert not active_after[-1]  # and it does let go eventually


def test_reaction_delay_shifts_commands(scene):
    base = OperatorParams(always_active=True, dir_noise=0.0, mag_noise=0.0, delay_steps=0)
    delayed = base.replace(delay_steps=4)
    a_p = jnp.zeros(7)
    _, now = _run(scene, base, a_p, 10)
    _, late = _run(scene, delayed, a_p, 10)
    assert np.all(late[:4] == 0.0)
    assert np.allclose(late[4:], now[:6], atol=1e-6)


def test_teleop_operator_is_always_active_and_capped(scene):
    params = OperatorParams(always_active=True, delay_steps=0)
    _, cmds = _run(scene, params, jnp.zeros(7), 10)
    speeds = np.linalg.norm(cmds[:, :3], axis=1)
    assert np.all(speeds > 0) and np.all(speeds <= params.speed + 1e-6)


def test_trouble_signal():
    u = jnp.array([0.2, 0, 0, 0, 0, 0, 0.0])
    assert float(trouble(u, u, 0.02)) == 0.0
    assert float(trouble(u, -u, 0.02)) == 1.0
    assert float(trouble(u, jnp.zeros(7), 0.02)) == 1.0  # stall
    assert 0.0 < float(trouble(u, jnp.array([0.2, 0.1, 0, 0, 0, 0, 0.0]), 0.02)) < 0.5


def test_parameters_are_validated():
    with pytest.raises(ValueError, match=r"^operator\.delay_steps"):
        operator_params(delay_steps=99)
    with pytest.raises(ValueError, match=r"^operator\.nope: unknown parameter"):
        operator_params(nope=1)
