"""The composable operator's building blocks, the assembled operator, and the populations."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from saps_mjx.operators import blocks as m
from saps_mjx.operators import populations as pops
from saps_mjx.operators.composable import (AGENTVIEW_AXIS, CHOICES, ComposableOperator, ComposableParams, canonical, code,
                                  composable_params, validate, with_choice)
from saps_mjx.scenes import get_scene
from tests.operator_helpers import correct_command, first_variant, pick_obs, run_operator

KEYS = jax.random.split(jax.random.PRNGKey(7), 4000)


@pytest.fixture(scope="module")
def scene():
    return get_scene("pick")


@pytest.fixture(scope="module")
def op(scene):
    return ComposableOperator(scene)


@pytest.fixture(scope="module")
def act(op):
    return jax.jit(op.act)


# ------------------------------------------------------------------------------------------ blocks

def test_proportional_intent_is_capped_and_proportional_near_the_goal():
    far = m.proportional_intent(jnp.array([1.0, 0, 0]), jnp.zeros(3), 5.0, 0.2)
    near = m.proportional_intent(jnp.array([0.01, 0, 0]), jnp.zeros(3), 5.0, 0.2)
    assert np.allclose(far, [0.2, 0, 0]) and np.allclose(near, [0.05, 0, 0])


def test_min_jerk_is_bell_shaped_arrives_and_restarts_on_a_jump():
    dt, goal = 0.05, jnp.array([0.3, 0.0, 0.0])
    step = jax.jit(lambda s, pos, g: m.min_jerk_intent(s, g, pos, 5.0, 0.2, 0.02, dt))
    state, pos, speeds = m.min_jerk_init(), jnp.zeros(3), []
    for _ in range(60):
        state, v = step(state, pos, goal)
        pos = pos + v * dt  # the robot follows exactly
        speeds.append(float(jnp.linalg.norm(v)))
    speeds = np.array(speeds)
    peak = int(np.argmax(speeds))
    duration_steps = 1.875 * 0.3 / 0.2 / dt  # about 56 steps
    assert speeds[0] < 0.02 and speeds.max() <= 0.2 + 1e-6  # starts at rest, capped
    assert abs(peak - duration_steps / 2) <= 3  # peak speed mid-movement
    assert np.linalg.norm(pos - goal) < 0.01
    state, _ = step(state, pos, goal + jnp.array([0.0, 0.1, 0.0]))  # the subgoal jumps: a new reach
    assert float(state.elapsed) == pytest.approx(dt) and np.allclose(state.start, pos)


def test_delay_shifts_by_d():
    commands = jnp.arange(1.0, 31.0)[:, None] * jnp.ones(7)
    for d in (0, 3, m.MAX_DELAY - 1):
        state, out = m.delay_init(), []
        for c in commands:
            state, y = m.delay(state, c, d)
            out.append(np.asarray(y))
        out = np.stack(out)
        assert np.all(out[:d] == 0.0) and np.array_equal(out[d:], np.asarray(commands[:len(commands) - d]))


def test_lag_repeats_with_the_right_frequency():
    prev, new = jnp.full(7, 1.0), jnp.full(7, 2.0)
    _, out = jax.vmap(lambda k: m.lag(prev, new, 0.8, k))(KEYS)
    assert set(np.unique(out[:, 0])) == {1.0, 2.0}
    assert np.mean(out[:, 0] == 1.0) == pytest.approx(0.8, abs=0.03)


def test_ou_noise_has_the_stated_stationary_std_and_autocorrelation():
    std, tau, dt = 0.05, 0.5, 0.05

    def chain(key):
        def body(x, k):
            x, _ = m.ou_noise(x, jnp.zeros(3), std, tau, dt, k)
            return x, x
        return jax.lax.scan(body, std * jax.random.normal(key, (3,)), jax.random.split(key, 2000))[1]

    xs = np.asarray(jax.vmap(chain)(KEYS[:32]))  # (32 chains, 2000 steps, 3)
    assert xs.std() == pytest.approx(std, rel=0.05)
    lag1 = np.mean(xs[:, 1:] * xs[:, :-1]) / xs.var()
    lag10 = np.mean(xs[:, 10:] * xs[:, :-10]) / xs.var()
    assert lag1 == pytest.approx(np.exp(-dt / tau), abs=0.02)
    assert lag10 == pytest.approx(np.exp(-10 * dt / tau), abs=0.05)


def test_depth_noise_is_larger_along_the_viewing_axis():
    axis = jnp.asarray(AGENTVIEW_AXIS)
    noise = np.asarray(jax.vmap(lambda k: m.depth_noise(jnp.zeros(3), 0.02, 0.08, axis, k))(KEYS))
    along = noise @ np.asarray(axis)
    across = noise @ np.array([0.0, 1.0, 0.0])  # perpendicular to the axis
    assert along.std() == pytest.approx(np.hypot(0.02, 0.08), rel=0.06)
    assert across.std() == pytest.approx(0.02, rel=0.06)


def test_agentview_axis_is_the_pick_cameras_line_of_sight(scene):
    data = mujoco.MjData(scene.model)
    mujoco.mj_forward(scene.model, data)
    line_of_sight = -data.cam("agentview").xmat.reshape(3, 3)[:, 2]
    assert np.allclose(line_of_sight, AGENTVIEW_AXIS, atol=1e-5)


def test_gaussian_noise_is_isotropic():
    noise = np.asarray(jax.vmap(lambda k: m.gaussian_noise(jnp.zeros(3), 0.03, k))(KEYS))
    assert np.allclose(noise.std(axis=0), 0.03, rtol=0.06)


def test_keyboard_outputs_only_minus_v_zero_plus_v():
    commands = jax.random.uniform(KEYS[0], (500, 7), minval=-0.2, maxval=0.2)
    commands = commands.at[:, 6].set(jax.random.uniform(KEYS[1], (500,)))
    out = np.asarray(jax.vmap(lambda c: m.keyboard(c, 0.1, 0.03))(commands))
    assert np.array_equal(np.unique(out[:, :6]), np.float32([-0.1, 0.0, 0.1]))  # all three occur, nothing else
    assert set(np.unique(out[:, 6])) == {0.0, 1.0}
    pressed = np.abs(np.asarray(commands[:, :6])) > 0.03
    assert np.array_equal(out[:, :6] != 0, pressed)
    assert np.array_equal(np.sign(out[:, :6]), np.where(pressed, np.sign(commands[:, :6]), 0))


def test_gamepad_dead_zone_rescaling_and_saturation():
    pad = jax.jit(lambda c: m.gamepad(c, 0.2, 0.1))
    axis = lambda x: jnp.array([x, -x, 0, 0, 0, 0, 0.7])
    assert np.all(np.asarray(pad(axis(0.019))[:6]) == 0.0)  # 9.5 % deflection: inside the dead zone
    assert np.allclose(pad(axis(0.02 + 1e-4))[:2], [0, 0], atol=1e-3)  # continuous at its edge
    assert np.allclose(pad(axis(0.11))[:2], [0.1, -0.1], atol=1e-6)  # (0.55 - 0.1) / 0.9 = half scale
    assert np.allclose(pad(axis(0.5))[:2], [0.2, -0.2])  # saturated at full scale
    assert float(pad(axis(0.1))[6]) == 1.0 and float(pad(axis(0.1).at[6].set(0.2))[6]) == 0.0


def test_random_corruption_rate_and_commands_within_the_speed_cap():
    command = jnp.full(7, 9.0)
    out = np.asarray(jax.vmap(lambda k: m.random_corruption(command, 0.3, 0.2, k))(KEYS))
    hit = out[:, 0] != 9.0
    assert np.mean(hit) == pytest.approx(0.3, abs=0.03)
    speeds = np.linalg.norm(out[hit, :3], axis=1)
    assert speeds.max() <= 0.2 + 1e-6 and np.median(speeds) > 0.15  # uniform in the ball: mostly near the rim
    assert np.all(out[hit, 3:6] == 0.0) and set(np.unique(out[hit, 6])) == {0.0, 1.0}


def test_markov_corruption_stationary_fraction_and_bursts():
    p_c, p_r = 0.1, 0.3

    def chain(key):
        def body(c, k):
            c, _ = m.markov_corruption(c, jnp.zeros(7), p_c, p_r, 0.2, k)
            return c, c
        return jax.lax.scan(body, m.markov_init(), jax.random.split(key, 2000))[1]

    states = np.asarray(jax.vmap(chain)(KEYS[:32]))
    assert states.mean() == pytest.approx(p_c / (p_c + p_r), abs=0.02)
    # bursty: a corrupt step is followed by another with probability 1 - p_r, far above the mean rate
    stay = (states[:, 1:] & states[:, :-1]).sum() / states[:, :-1].sum()
    assert stay == pytest.approx(1 - p_r, abs=0.03)


def test_evidence_and_hysteresis_blocks():
    u = jnp.array([0.2, 0, 0, 0, 0, 0, 0.0])
    assert float(m.deviation_evidence(u, u, 0.02)) == 0.0
    assert float(m.deviation_evidence(u, -u, 0.02)) == 1.0
    assert float(m.deviation_evidence(u, jnp.zeros(7), 0.02)) == 1.0  # stall
    assert 0.0 < float(m.deviation_evidence(u, jnp.array([0.2, 0.1, 0, 0, 0, 0, 0.0]), 0.02)) < 0.5  # 27 degrees
    assert float(m.deviation_evidence(u, u.at[6].set(1.0), 0.02)) == 0.5  # the gripper alone counts half
    assert float(m.stall_evidence(u, -u, 0.02)) == 0.0 and float(m.stall_evidence(u, jnp.zeros(7), 0.02)) == 1.0
    state, trace = m.trigger_init(), []
    for t in range(40):  # full evidence for 5 steps, then none
        state, active = m.hysteresis(state, 1.0 if t < 5 else 0.0, 0.3, 0.6, 0.2, 15)
        trace.append(bool(active))
    on_at = trace.index(True)
    assert on_at == 2  # EMA 1 - 0.7^3 = 0.66 > 0.6 at the third step
    assert all(trace[on_at:on_at + 15])  # held for min_active_steps although the evidence is gone
    assert not trace[-1]  # and it lets go in the end


# ------------------------------------------------------------------------------ assembled operator

@pytest.mark.parametrize("trigger", ["deviation", "executed"])
def test_trigger_idle_when_right_active_when_wrong(op, act, scene, trigger):
    intent = correct_command(op, scene)
    wrong = intent.at[:3].multiply(-1.0)
    params = composable_params(trigger=trigger, delay_steps=0, noise="gaussian", interface="gamepad")
    watched = {"deviation": lambda a: dict(a_policy=a), "executed": lambda a: dict(a_policy=intent, last_action=a)}
    state, cmds = run_operator(op, act, scene, params, steps=30, **watched[trigger](intent))
    assert not bool(state.trigger.active) and np.all(cmds == 0.0)  # exact zeros while idle
    state, cmds = run_operator(op, act, scene, params, steps=30, **watched[trigger](wrong))
    assert bool(state.trigger.active) and np.linalg.norm(cmds[-1, :3]) > 0.05


def test_watching_the_executed_action_ignores_a_bad_proposal(op, act, scene):
    intent = correct_command(op, scene)
    wrong = intent.at[:3].multiply(-1.0)
    params = composable_params(trigger="executed", delay_steps=0)
    state, cmds = run_operator(op, act, scene, params, a_policy=wrong, last_action=intent, steps=30)
    assert not bool(state.trigger.active) and np.all(cmds == 0.0)


def test_stall_trigger_reacts_to_stalls_not_to_wrong_directions(op, act, scene):
    intent = correct_command(op, scene)
    params = composable_params(trigger="stall", delay_steps=0)
    state, _ = run_operator(op, act, scene, params, intent.at[:3].multiply(-1.0), 30)
    assert not bool(state.trigger.active)
    state, _ = run_operator(op, act, scene, params, jnp.zeros(7), 30)
    assert bool(state.trigger.active)


def test_trigger_hysteresis_holds_then_lets_go(op, act, scene):
    intent = correct_command(op, scene)
    params = composable_params(delay_steps=0, min_active_steps=15)
    state, cmds = run_operator(op, act, scene, params, intent.at[:3].multiply(-1.0), 8)
    first_on = int(np.argmax(np.linalg.norm(cmds[:, :6], axis=1) > 0))
    state, after = run_operator(op, act, scene, params, intent, 40, state=state, seed=100)
    active = np.linalg.norm(after[:, :6], axis=1) > 0
    assert (8 - first_on) + active[:15].sum() >= 15 and not active[-1]


def test_always_trigger_and_teleop_flag_act_from_the_first_step(op, act, scene):
    for params in (composable_params(trigger="always", delay_steps=0), ComposableParams(always_active=True, delay_steps=0)):
        _, cmds = run_operator(op, act, scene, params, correct_command(op, scene), 5)
        assert np.all(np.linalg.norm(cmds[:, :3], axis=1) > 0.05)


def test_keyboard_operator_presses_keys_and_laggy_operator_repeats(op, act, scene):
    params = composable_params(interface="keyboard", key_speed=0.1, trigger="always", delay_steps=0)
    _, cmds = run_operator(op, act, scene, params, jnp.zeros(7), 20)
    assert np.all(np.isin(cmds[:, :6], np.float32([-0.1, 0.0, 0.1]))) and np.any(cmds[:, :3] != 0)
    laggy = composable_params(noise="gaussian", lag_prob=0.8, trigger="always", delay_steps=0)
    _, cmds = run_operator(op, act, scene, laggy, jnp.zeros(7), 60)
    repeats = np.mean(np.all(cmds[1:] == cmds[:-1], axis=1))
    assert 0.6 < repeats < 0.95  # fresh Gaussian noise never repeats by itself


def test_fixed_choices_trace_only_their_blocks_and_act_alike(op, act, scene):
    params = composable_params(intent="min-jerk", noise="ou", corruption="markov", interface="gamepad",
                               trigger="stall", delay_steps=1, lag_prob=0.3)
    fixed = ComposableOperator(scene, {field: CHOICES[field][int(getattr(params, field))] for field in CHOICES})
    stalled = jnp.zeros(7)
    _, ours = run_operator(fixed, jax.jit(fixed.act), scene, params, stalled, 20)
    _, theirs = run_operator(op, act, scene, params, stalled, 20)
    assert np.abs(ours).max() > 0.05 and np.allclose(ours, theirs, atol=1e-6)
    p = canonical(params)
    program = lambda o: jax.jit(o.act).lower(p, o.init(p, None, pick_obs(scene)), pick_obs(scene), stalled, KEYS[0],
                                             first_variant(scene), 0, stalled).as_text()
    assert len(program(fixed)) < 0.85 * len(program(op))  # the blocks not chosen are not compiled


def test_batched_act_compiles_once_and_matches_unbatched_calls(op, scene):
    n = 6
    rows = [composable_params(interface=("continuous", "keyboard", "gamepad")[i % 3],
                              noise=CHOICES["noise"][i % 5], corruption=CHOICES["corruption"][i % 3],
                              intent=CHOICES["intent"][i % 2], trigger=CHOICES["trigger"][i % 4],
                              delay_steps=i % 5, lag_prob=0.3 * (i % 2), corrupt_prob=0.2) for i in range(n)]
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *[canonical(r) for r in rows])
    traces = []

    def step(p, s, key, a_p, last):
        traces.append(1)  # runs only while tracing
        return op.act(p, s, pick_obs(scene), a_p, key, first_variant(scene), 0, last)

    batched = jax.jit(jax.vmap(step))
    single = jax.jit(step)
    wrong = correct_command(op, scene).at[:3].multiply(-1.0)
    a_p, last = jnp.broadcast_to(wrong, (n, 7)), jnp.zeros((n, 7))
    state = jax.vmap(lambda p: op.init(p, None, pick_obs(scene)))(batch)
    singles = [jax.tree.map(lambda x: x[i], batch) for i in range(n)]
    states = [op.init(r, None, pick_obs(scene)) for r in singles]
    for t in range(6):
        keys = jax.random.split(jax.random.PRNGKey(t), n)
        state, out = batched(batch, state, keys, a_p, last)
        for i in range(n):
            states[i], y = single(singles[i], states[i], keys[i], a_p[i], last[i])
            assert np.allclose(out[i], y, atol=1e-6), (t, i)
    assert len(traces) == 2  # one trace for the batch, one for the single element: no recompiles
    assert np.any(np.asarray(out) != 0.0)


# ------------------------------------------------------------------------------------- populations

_DRAWS = {}


def _draw(name, n):
    """``n`` operators of population ``name`` (one compiled sampler per population)."""
    if name not in _DRAWS:
        _DRAWS[name] = jax.jit(jax.vmap(lambda k: pops.sample(name, k)))
    return _DRAWS[name](KEYS[:n])


def test_populations_sample_reproducibly_and_cover_their_types():
    for name in ("literature", "keyboard-mixed"):
        params, types = _draw(name, 600)
        again, types2 = _draw(name, 600)
        assert np.array_equal(types, types2) and np.array_equal(params.delay_steps, again.delay_steps)
        names = pops.type_names(name)
        counts = np.bincount(np.asarray(types), minlength=len(names))
        weights = np.array([t.weight for t in pops.get_population(name).types])
        assert len(counts) == len(names) and np.allclose(counts / 600, weights / weights.sum(), atol=0.06)
        validate(params)
    assert pops.type_names("keyboard-mixed") == ("keyboard-expert", "keyboard-typical", "keyboard-novice")
    assert np.all(params.interface == code["interface"]["keyboard"])
    assert np.all(params.corruption[types == 2] == code["corruption"]["random"])  # novices
    assert np.all(params.corruption[types != 2] == code["corruption"]["none"])
    assert len(np.unique(np.asarray(params.dir_noise))) > 500  # a fresh operator per episode key


def test_population_parameters_stay_in_their_declared_ranges():
    params, _ = _draw("expert", 300)
    assert set(np.unique(params.delay_steps)) == {3, 4}
    assert 0.05 <= params.dir_noise.min() and params.dir_noise.max() <= 0.15
    params, _ = _draw("novice", 300)
    assert set(np.unique(params.delay_steps)) == {6, 7, 8} and params.lag_prob.min() >= 0.1
    for name in pops.POPULATIONS:
        pops.check(name)


def test_interface_can_be_paired_with_a_method_or_held_fixed():
    params, _ = _draw("mixed", 10)
    assert np.all(params.interface == code["interface"]["continuous"])
    pad = with_choice(params, "interface", "gamepad")
    assert np.all(pad.interface == code["interface"]["gamepad"]) and np.array_equal(pad.delay_steps, params.delay_steps)


def test_errors_are_one_line():
    cases = [(lambda: composable_params(lag_prob=1.5), r"^operator\.lag_prob: must be a finite number in \[0, 1\], got 1\.5$"),
             (lambda: composable_params(delay_steps=16), r"^operator\.delay_steps: must be an integer in \[0, 15\]"),
             (lambda: composable_params(interface="mouse"), r"^operator\.interface: unknown choice 'mouse'"),
             (lambda: composable_params(nope=1), r"^operator\.nope: unknown parameter"),
             (lambda: composable_params(trigger=7), r"^operator\.trigger: must be an integer in \[0, 4\]"),
             (lambda: composable_params(on_threshold=0.1), r"^operator\.off_threshold: must be <="),
             (lambda: validate(ComposableParams(dead_zone=jnp.array([0.1, 1.0]))), r"^operator\.dead_zone: must be a finite number in \[0, 1\), got 1$"),
             (lambda: pops.sample("experts", KEYS[0]), r"^population: unknown population 'experts'")]
    for call, pattern in cases:
        with pytest.raises(ValueError, match=pattern) as info:
            call()
        assert "\n" not in str(info.value)


# ------------------------------------------------------------------------------ human-limit blocks

def test_perception_error_is_mostly_along_the_view_axis_and_shrinks_near_the_gripper():
    axis = np.asarray(AGENTVIEW_AXIS)
    bias = np.asarray(m.view_error(KEYS[0], (4000,), 0.03, 0.005, jnp.asarray(axis)))
    along = bias @ axis
    across = bias - along[:, None] * axis
    assert along.std() == pytest.approx(0.03, rel=0.06)
    assert np.sqrt((across**2).sum(axis=1).mean() / 2) == pytest.approx(0.005, rel=0.06)  # per image axis
    objects = jnp.zeros((4000, 3))
    estimate = lambda tcp: np.asarray(m.camera_estimate(objects, jnp.asarray(tcp), jnp.asarray(bias), 0.0,
                                                        jnp.asarray(axis), 0.15, 0.2, KEYS[1]))
    far, near = estimate([0.0, 0.3, 0.3]), estimate([0.0, 0.0, 0.0])
    assert np.allclose(far, bias, atol=1e-7)  # beyond near_sight_m: the whole per-episode bias
    assert np.allclose(near, 0.2 * bias, atol=1e-7)  # gripper at the object: near_error of it
    flicker = np.asarray(m.camera_estimate(objects, jnp.zeros(3), jnp.zeros((4000, 3)), 0.01, jnp.asarray(axis),
                                           0.15, 1.0, KEYS[2]))
    assert np.allclose(flicker - (flicker @ axis)[:, None] * axis, 0.0, atol=1e-7)  # fresh error: depth only
    assert (flicker @ axis).std() == pytest.approx(0.01, rel=0.06)


def test_judged_intent_ignores_offsets_it_cannot_resolve():
    target = jnp.array([0.02, 0.0, 0.0])
    assert np.all(np.asarray(m.judged_intent(target, jnp.zeros(3), 5.0, 0.2, 0.03)) == 0.0)
    assert np.allclose(m.judged_intent(target, jnp.zeros(3), 5.0, 0.2, 0.01), [0.1, 0, 0])


@jax.jit
def _submove_step(state, target, pos, key, throughput, pause_prob, pause_steps):
    return m.submovement_intent(state, target, pos, gain=5.0, speed=0.2, jump=0.02, width=0.015, intercept=0.1,
                                throughput=throughput, pause_prob=pause_prob, pause_steps=pause_steps, restart=False,
                                dt=0.05, key=key)


def _submove(target, steps, *, follow=1.0, pause_prob=0.0, pause_steps=8, throughput=2.4, state=None):
    """``steps`` of a submovement toward ``target``, the robot following ``follow`` of each command."""
    state = m.submovement_init() if state is None else state
    pos, out, states = jnp.zeros(3), [], []
    for t in range(steps):
        state, v = _submove_step(state, target, pos, jax.random.PRNGKey(t), throughput, pause_prob, pause_steps)
        pos = pos + follow * v * 0.05
        out.append(np.asarray(v))
        states.append(state)
    return state, pos, np.stack(out), states


def test_fitts_time_and_submovements_are_slower_near_the_target():
    assert float(m.fitts_time(0.3, 0.015, 0.1, 2.4)) == pytest.approx(0.1 + np.log2(21) / 2.4)
    far, _, _, _ = _submove(jnp.array([0.3, 0.0, 0.0]), 1)
    near, _, _, _ = _submove(jnp.array([0.02, 0.0, 0.0]), 1)
    mean_speed = lambda s, d: d / float(s.duration)
    assert mean_speed(far, 0.3) > 3 * mean_speed(near, 0.02)  # fine alignment is slow
    assert float(near.duration) == pytest.approx(float(m.fitts_time(0.02, 0.015, 0.1, 2.4)))
    slow_keys, _, _, _ = _submove(jnp.array([0.02, 0.0, 0.0]), 1, throughput=1.5)
    assert float(slow_keys.duration) > float(near.duration)  # lower throughput: slower
    _, pos, v, _ = _submove(jnp.array([0.1, 0.0, 0.0]), 60)
    speeds = np.linalg.norm(v, axis=1)
    assert speeds[0] < 0.02 and speeds.max() <= 0.2 + 1e-6  # a bell, capped
    assert np.linalg.norm(np.asarray(pos) - [0.1, 0, 0]) < 0.015 / 2  # it arrives within W / 2


def test_a_submovement_that_ends_off_target_is_corrected_after_a_look():
    target = jnp.array([0.1, 0.0, 0.0])
    state, pos, v, states = _submove(target, 40, follow=0.5, pause_prob=1.0, pause_steps=8)
    pauses = np.array([int(s.pause) for s in states])
    starts = [t for t in range(1, 40) if float(states[t].elapsed) <= 0.05 + 1e-6]
    assert pauses.max() == 8 and np.all(np.linalg.norm(v[pauses > 0], axis=1) == 0.0)  # a still look
    assert starts and starts[0] > int(np.argmax(pauses > 0))  # the correction comes after the look
    corrected = states[starts[0]]
    assert float(corrected.duration) < float(states[0].duration)  # a shorter, corrective movement
    assert np.linalg.norm(np.asarray(corrected.start) - np.asarray(target)) > 0.015 / 2


def test_stop_and_look_pauses_occur_at_the_configured_rate():
    over = m.submovement_init().replace(started=jnp.bool_(True), looked=jnp.bool_(False), elapsed=jnp.float32(2.0),
                                        goal=jnp.zeros(3), duration=jnp.float32(1.0))
    z = jnp.zeros(3)
    pauses = jax.jit(jax.vmap(lambda k: _submove_step(over, z, z, k, 2.4, 0.3, 8)[0].pause))(KEYS)
    assert np.mean(np.asarray(pauses) == 8) == pytest.approx(0.3, abs=0.03)
    looked = over.replace(looked=jnp.bool_(True))  # one look per submovement
    assert int(_submove_step(looked, z, z, KEYS[0], 2.4, 1.0, 8)[0].pause) == 0


def test_signal_dependent_noise_spread_grows_with_speed():
    spread = lambda speed: np.asarray(jax.vmap(lambda k: m.signal_dependent_noise(
        jnp.array([speed, 0.0, 0.0]), 0.1, 0.005, k))(KEYS)).std(axis=0)
    slow, fast = spread(0.02), spread(0.2)
    assert np.allclose(slow, 0.1 * 0.02 + 0.005, rtol=0.06) and np.allclose(fast, 0.1 * 0.2 + 0.005, rtol=0.06)
    assert np.all(np.asarray(m.signal_dependent_noise(jnp.zeros(3), 0.1, 0.005, KEYS[0])) == 0.0)  # hand at rest


def test_keyboard_one_key_at_a_time_and_a_gamepad_pushed_past_its_dead_zone():
    command = jnp.array([0.05, -0.12, 0.08, 0, 0, 0, 1.0])
    assert np.allclose(m.keyboard(command, 0.1, 0.03, 1)[:3], [0, -0.1, 0])  # the axis wanted fastest
    assert np.allclose(m.keyboard(command, 0.1, 0.03, 2)[:3], [0, -0.1, 0.1])
    assert np.array_equal(m.keyboard(command, 0.1, 0.03, 3), m.keyboard(command, 0.1, 0.03))
    small = jnp.array([0.01, -0.005, 0, 0, 0, 0, 0.0])
    assert np.all(np.asarray(m.gamepad(small, 0.2, 0.1)[:6]) == 0.0)  # naive: lost in the dead zone
    assert np.allclose(m.gamepad(small, 0.2, 0.1, 1.0)[:6], small[:6], atol=1e-7)  # skilled: comes out
    assert np.array_equal(m.gamepad(command, 0.2, 0.1, 0.0), m.gamepad(command, 0.2, 0.1))


def test_stall_patience_and_release_between_submovements():
    u, still = jnp.array([0.2, 0, 0, 0, 0, 0, 0.0]), jnp.zeros(7)
    count = jnp.int32(0)
    for _ in range(5):
        count = m.still_steps(count, still, 0.02)
    assert int(count) == 5 and int(m.still_steps(count, u, 0.02)) == 0
    assert float(m.deviation_evidence(u, still, 0.02, count > 20)) == 0.0  # a robot pausing to grasp
    assert float(m.deviation_evidence(u, still, 0.02, count > 3)) == 1.0  # still for longer: stuck
    state, _ = m.hysteresis(m.trigger_init(), 1.0, 1.0, 0.6, 0.2, 0)
    held, active = m.hysteresis(state, 0.0, 1.0, 0.6, 0.2, 0, can_release=False)
    assert bool(active)  # mid-movement: it finishes before letting go
    _, active = m.hysteresis(held, 0.0, 1.0, 0.6, 0.2, 0, can_release=True)
    assert not bool(active)


def test_human_populations_carry_the_human_blocks_and_the_papers_two_pilots():
    params, types = _draw("paper-pilots", 400)
    assert pops.type_names("paper-pilots") == ("pilot-experienced", "pilot-novice")
    assert 0.4 < float(np.mean(np.asarray(types))) < 0.6  # half each
    for field, name in (("intent", "fitts"), ("perception", "camera"), ("trigger", "persistent")):
        assert np.all(np.asarray(getattr(params, field)) == code[field][name])
    novice, expert = np.asarray(types) == 1, np.asarray(types) == 0
    assert set(np.unique(params.delay_steps[novice])) == {5, 6} and set(np.unique(params.delay_steps[expert])) == {4, 5}
    assert params.throughput[expert].min() >= 2.2 and params.throughput[novice].max() <= 2.4
    validate(params)


def test_resistance_is_the_share_of_the_command_the_robot_did_not_carry_out():
    command = jnp.array([0.2, 0.0, 0.0, 0, 0, 0, 0])
    assert float(m.resistance(command, command, 1.0, 0.0)) == pytest.approx(0.0)          # carried out
    half = jnp.array([0.1, 0.05, 0.0, 0, 0, 0, 0])                                         # blended at 0.5
    assert float(m.resistance(command, half, 1.0, 0.0)) == pytest.approx(0.5)
    assert float(m.resistance(command, -command, 1.0, 0.0)) == pytest.approx(1.0)          # pushed back
    assert float(m.resistance(jnp.zeros(7), half, 1.0, 0.3)) == pytest.approx(0.3)         # nothing to judge
    assert float(m.resistance(command, half, 0.1, 0.0)) == pytest.approx(0.05)             # an EMA


def test_compensation_raises_the_gain_up_to_the_devices_saturation_and_only_when_adapting():
    command = jnp.array([0.05, 0.0, 0.0, 0, 0, 0, 1.0])
    assert np.allclose(m.compensate(command, 0.5, 1.0, 0.2)[:3], [0.1, 0, 0])     # half carried out: twice
    assert np.allclose(m.compensate(command, 0.9, 1.0, 0.2)[:3], [0.2, 0, 0])     # saturates at the cap
    assert np.array_equal(np.asarray(m.compensate(command, 0.9, 0.0, 0.2)), np.asarray(command))  # adapt 0
    fast = jnp.array([0.3, 0.0, 0.0, 0, 0, 0, 0])
    assert np.allclose(m.compensate(fast, 0.5, 1.0, 0.2)[:3], [0.3, 0, 0])        # never below what it was
