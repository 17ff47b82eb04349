"""The operator registry, the listings for ``saps-mjx list``, and the goal-directed preset."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.operators import (OPERATORS, ComposableOperator, composable_params, get_operator, operator_blocks,
                       operator_params, population_names)
from saps_mjx.operators.composable import CHOICES, GOAL_DIRECTED_FIELDS, ComposableParams
from saps_mjx.operators.populations import get_population
from saps_mjx.core.geometry import clip_norm, toward, unit
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Phase, stage_row
from tests.helpers import fake_obs, oracle_operator_params
from tests.operator_helpers import correct_command, first_variant, pick_obs, run_operator

MAX_DELAY = 16


@pytest.fixture(scope="module")
def preset():
    """The goal-directed operator on the pick scene, and its jitted step."""
    scene = get_scene("pick")
    op = get_operator("goal-directed", scene)
    return scene, op, jax.jit(op.act)


# --------------------------------------------------------------------------- registry and listings

def test_registry_names_and_one_line_errors(preset):
    scene, _, _ = preset
    assert OPERATORS.names() == ("goal-directed", "composable", "human", "human-restoring", "handover")
    assert isinstance(get_operator("composable", scene), ComposableOperator)
    for call in (lambda: get_operator("robot", scene), lambda: operator_params("robot")):
        with pytest.raises(ValueError, match=r"^operator: unknown operator 'robot'; choose one of goal-directed, "
                                             r"composable, human, human-restoring, handover$"):
            call()


def test_listings_come_from_the_tables_the_code_uses():
    blocks = operator_blocks()
    assert blocks["intent"] == ("proportional", "min-jerk", "fitts") and "markov" in blocks["corruption"]
    assert blocks == CHOICES
    for kind, names in blocks.items():  # every listed block is a valid choice
        for name in names:
            composable_params(**{kind: name})
    names = population_names()
    assert {"expert", "typical", "novice", "mixed", "literature", "keyboard-mixed", "gamepad-mixed"} <= set(names)
    assert all(get_population(n).name == n for n in names)


# ---------------------------------------------------------------------------- goal-directed preset

def _same(a, b) -> bool:
    return jax.tree.structure(a) == jax.tree.structure(b) and all(
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_preset_is_the_composable_defaults_with_only_its_own_fields_open():
    assert _same(operator_params(), ComposableParams()) and _same(operator_params("goal-directed"), ComposableParams())
    p = operator_params("goal-directed", dir_noise=0.1, delay_steps=2, always_active=True)
    assert (p.dir_noise, p.delay_steps, p.always_active, p.noise, p.trigger) == (0.1, 2, True, 1, 1)
    for field in GOAL_DIRECTED_FIELDS:
        operator_params("goal-directed", **{field: getattr(ComposableParams(), field)})
    for bad in ("lag_prob", "interface", "noise"):  # the preset keeps its structure
        with pytest.raises(ValueError, match=rf"^operator\.{bad}: unknown parameter; allowed: always_active, "):
            operator_params("goal-directed", **{bad: 0})
    with pytest.raises(ValueError, match=r"^operator\.delay_steps: must be an integer in \[0, 15\], got 99$"):
        operator_params(delay_steps=99)


def _reference_step(scene, p, state, obs, a_policy, key, variant, stage):
    """One step of the fixed-structure goal-directed operator that the preset replaced (its code as
    it was), the reference the preset must reproduce bit for bit."""
    phase, evidence, active, active_steps, buffer = state
    phase, target, grip = scene.expert(phase.follow(stage), obs, obs.objects, stage_row(variant["task"], stage))
    intent = jnp.concatenate([toward(target, obs.tcp_pos, p.gain, p.speed), jnp.zeros(3), grip[None]])
    u, a = intent[:3], a_policy[:3]
    wants_motion = jnp.linalg.norm(u) > 0.05
    cos = jnp.sum(unit(u) * unit(a))
    direction = jnp.where(wants_motion & (jnp.linalg.norm(a) > p.stall_speed), jnp.clip(1.0 - cos, 0.0, 1.0), 0.0)
    stall = (wants_motion & (jnp.linalg.norm(a) <= p.stall_speed)).astype(jnp.float32)
    gripper = 0.5 * (jnp.abs(intent[6] - a_policy[6]) > 0.5).astype(jnp.float32)
    evidence = evidence + p.evidence_rate * (jnp.maximum(jnp.maximum(direction, stall), gripper) - evidence)
    stay = (evidence > p.off_threshold) | (active_steps < p.min_active_steps)
    active = jnp.where(active, stay, evidence > p.on_threshold) | p.always_active
    k_dir, k_mag = jax.random.split(key)
    speed = jnp.linalg.norm(u)
    aim = unit(unit(u) + p.dir_noise * jax.random.normal(k_dir, (3,)))
    v = clip_norm(aim * speed * jnp.exp(p.mag_noise * jax.random.normal(k_mag)), p.speed)
    command = jnp.where(active, intent.at[:3].set(jnp.where(speed > 0, v, 0.0)), 0.0)
    buffer = jnp.roll(buffer, 1, axis=0).at[0].set(command)
    steps = jnp.where(active, active_steps + 1, 0).astype(jnp.int32)
    return (phase, evidence, active, steps, buffer), buffer[jnp.clip(p.delay_steps, 0, MAX_DELAY - 1)]


def test_preset_reproduces_the_fixed_structure_operator_bit_for_bit(preset):
    scene, op, act = preset
    reference = jax.jit(lambda p, s, a, k: _reference_step(scene, p, s, pick_obs(scene), a, k, first_variant(scene), 0))
    intent = correct_command(op, scene)
    wrong = intent.at[:3].multiply(-1.0)
    cases = ((operator_params(), wrong), (operator_params(), intent),
             (operator_params(always_active=True, delay_steps=2, dir_noise=0.4), intent),
             (operator_params(min_active_steps=3, evidence_rate=0.3), wrong.at[6].set(1.0)))
    for params, a_policy in cases:
        _, ours = run_operator(op, act, scene, params, a_policy, 25)
        state = (Phase.start(), jnp.float32(0.0), jnp.bool_(False), jnp.int32(0), jnp.zeros((MAX_DELAY, 7)))
        theirs = []
        for t in range(25):
            state, a_h = reference(params, state, a_policy, jax.random.PRNGKey(t))
            theirs.append(np.asarray(a_h))
        assert np.array_equal(ours, np.stack(theirs))
    assert np.abs(ours).max() > 0.05  # the cases do move the operator


def test_idle_while_the_policy_is_right_capped_while_it_is_wrong(preset):
    scene, op, act = preset
    intent = correct_command(op, scene)
    state, cmds = run_operator(op, act, scene, operator_params(), intent, 30)
    assert not bool(state.trigger.active) and np.all(cmds == 0.0)  # exact zeros: an idle human
    params = operator_params(delay_steps=0)
    state, cmds = run_operator(op, act, scene, params, intent.at[:3].multiply(-1.0), 30)
    speeds = np.linalg.norm(cmds[:, :3], axis=1)
    assert bool(state.trigger.active) and speeds.max() <= params.speed + 1e-6 and speeds[-1] > 0.05


def test_reaction_delay_shifts_the_oracle_commands(preset):
    scene, op, act = preset
    now = oracle_operator_params()
    _, prompt = run_operator(op, act, scene, now, jnp.zeros(7), 10)
    _, late = run_operator(op, act, scene, now.replace(delay_steps=4), jnp.zeros(7), 10)
    assert np.all(late[:4] == 0.0) and np.array_equal(late[4:], prompt[:6])
    assert np.allclose(prompt, np.broadcast_to(np.asarray(correct_command(op, scene)), prompt.shape), atol=1e-6)


# ---------------------------------------------------------------------------------- human preset

@pytest.fixture(scope="module")
def human():
    scene = get_scene("pick")
    op = get_operator("human", scene)
    return scene, op, jax.jit(op.act)


def test_human_preset_keeps_its_structure_and_leaves_the_interface_open():
    p = operator_params("human")
    assert (int(p.intent), int(p.perception), int(p.trigger), int(p.interface)) == (2, 1, 4, 2)  # fitts, camera, persistent, gamepad
    assert int(operator_params("human", interface="keyboard").interface) == 1
    assert [OPERATORS.get(n).takes_populations for n in OPERATORS.names()] == [False, True, True, True, False]
    for bad in ("intent", "perception", "trigger", "lag_prob"):
        with pytest.raises(ValueError, match=rf"^operator\.{bad}: unknown parameter; allowed: "):
            operator_params("human", **{bad: 0})


def test_human_preset_is_deterministic_per_key_and_draws_its_bias_per_episode(human):
    scene, op, act = human
    params = operator_params("human", delay_steps=0)
    wrong = correct_command(get_operator("goal-directed", scene), scene).at[:3].multiply(-1.0)
    _, a = run_operator(op, act, scene, params, wrong, 30, last_action=wrong, seed=3)
    _, b = run_operator(op, act, scene, params, wrong, 30, last_action=wrong, seed=3)
    _, c = run_operator(op, act, scene, params, wrong, 30, last_action=wrong, seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c) and np.abs(a).max() > 0.05
    biases = [np.asarray(op.init(params, jax.random.PRNGKey(k), pick_obs(scene)).percept_bias) for k in range(3)]
    assert biases[0].shape == (1, 3) and not np.allclose(biases[0], biases[1])


def test_human_steps_in_when_the_robot_goes_wrong_and_lets_go_once_it_follows(human):
    scene, op, act = human
    params = operator_params("human", delay_steps=0, judge_sigmas=0.0)
    right = correct_command(get_operator("goal-directed", scene), scene)  # toward the true first subgoal
    state, cmds = run_operator(op, act, scene, params, right, 30, last_action=right)
    assert not bool(state.trigger.active) and np.all(cmds == 0.0)  # a competent robot: no intervention
    wrong = right.at[:3].multiply(-1.0)
    state, cmds = run_operator(op, act, scene, params, wrong, 20, last_action=wrong)
    assert bool(state.trigger.active) and np.abs(cmds[:, :3]).max() > 0.02  # it pushes
    state, cmds = run_operator(op, act, scene, params, wrong, 20, last_action=wrong, state=state, seed=50)
    assert bool(state.trigger.active)  # persists while the robot does not follow
    state, cmds = run_operator(op, act, scene, params, right, 80, last_action=right, state=state, seed=100)
    assert not bool(state.trigger.active) and np.all(cmds[-5:] == 0.0)  # the robot heads its way: let go


@pytest.mark.parametrize("name", OPERATORS.names())
def test_every_registered_operator_takes_a_step_as_the_controller_calls_it(name):
    """The controller passes the last executed action on; a subclass that overrides a step of the
    operator must take what the base passes, or every study that names it fails at its first step."""
    scene = get_scene("libero-pro")
    op, params = get_operator(name, scene), operator_params(name)
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants(["task_mugs"])[0].params))
    objects = jnp.concatenate([variant["start"], variant["train_objects"][-1:]])
    obs = fake_obs(jnp.array([0.40, 0.0, 0.30]), objects, n_joints=1)
    key = jax.random.PRNGKey(0)
    state = op.init(params, key, obs, variant)
    state, command = jax.jit(lambda s: op.act(params, s, obs, jnp.zeros(7), key, variant, jnp.int32(1),
                                              jnp.zeros(7)))(state)
    assert command.shape == (7,) and bool(jnp.all(jnp.isfinite(command)))
