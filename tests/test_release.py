"""The operator who lets go (``release = "progress"``): test releases, release on progress, stepping in
again on renewed trouble; and today's rule (``release = "evidence"``) unchanged when selected."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.core.geometry import clip_norm
from saps_mjx.operators import blocks as m
from saps_mjx.operators import get_operator, operator_params
from saps_mjx.operators.composable import RELEASES, canonical, composable_params
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Obs, Phase, stage_row

# ------------------------------------------------------------------------ a kinematic closed loop
# No physics: the gripper integrates the executed action. The policy is a steerable stand-in of the
# kind the paper describes: it heads for where it believes the box is (the training place) until a
# person brings the gripper within ``rebind`` (horizontally) of the true box, then for the true box
# (by the scene's own expert machine); from step ``wrong_from`` on it heads back to its belief for
# good (it goes wrong again).

START = (0.40, 0.0, 0.30)
POLICY_SPEED = 0.15   # m/s, below the operator's 0.2 (the scripted stand-in's speed)
BOX = (0.45, -0.20, 0.02)
BELIEF = (0.45, 0.0, 0.02)  # the box's training place (the pick scene's nominal)


def closed_loop(scene, op, steps, method="takeover", rebind=0.10):
    """A jitted ``run(params, key, box, belief, wrong_from) -> (commands, active, tcp, bound)``."""
    variant = jax.tree.map(jnp.asarray, scene.variants[0].params)
    row = stage_row(variant["task"], 0)

    def obs_of(tcp, box):
        objects = box[None]
        return Obs(tcp_pos=tcp, tcp_quat=jnp.asarray(scene.down_quat, jnp.float32), fingers=jnp.full(2, 0.04),
                   objects=objects, object_vels=jnp.zeros_like(objects), joints=jnp.zeros(0), finite=jnp.bool_(True))

    def run(params, key, box, belief, wrong_from):
        start = jnp.asarray(START, jnp.float32)

        def step(carry, t):
            st, phase, bound, tcp, last = carry
            obs = obs_of(tcp, box)
            bound = (bound | (jnp.linalg.norm((tcp - box)[:2]) < rebind)) & (t < wrong_from)
            phase, target, grip = scene.expert(phase.follow(0), obs, jnp.where(bound, box, belief)[None], row)
            a_p = jnp.concatenate([clip_norm(5.0 * (target - tcp), POLICY_SPEED), jnp.zeros(3), grip[None]])
            st, a_h = op.act(params, st, obs, a_p, jax.random.fold_in(key, t), variant, 0, last)
            on = jnp.linalg.norm(a_h[:6]) > 1e-3  # the paper's activity test, eps = 1e-3
            if method == "takeover":
                a = jnp.where(on, a_h, a_p)
            else:  # blending, alpha 0.5
                a = jnp.where(on, 0.5 * a_p + 0.5 * a_h, a_p).at[6].set(jnp.maximum(a_p[6], a_h[6]))
            tcp = tcp + a[:3] * scene.ctrl_dt
            return (st, phase, bound, tcp, a), (a_h, on, tcp, bound)

        carry = (op.init(params, key, obs_of(start, box), variant), Phase.start(), jnp.bool_(False), start,
                 jnp.zeros(7))
        return jax.lax.scan(step, carry, jnp.arange(steps))[1]

    return jax.jit(run)


@pytest.fixture(scope="module")
def pick():
    return get_scene("pick")


@functools.cache
def loop_program(scene, name, steps, method, rebind):
    """One compiled closed loop per operator preset and set-up, shared by every test that runs it: the
    release rule, the seed and ``wrong_from`` are its arguments, so they need no program of their own."""
    return closed_loop(scene, get_operator(name, scene), steps, method, rebind)


def run_loop(pick, name, release, seed, wrong_from=10**6, method="takeover", rebind=0.10, steps=300, **over):
    params = canonical(operator_params(name, **({"release": release} if release else {}), **over))
    out = loop_program(pick, name, steps, method, rebind)(params, jax.random.PRNGKey(seed), jnp.asarray(BOX),
                                                          jnp.asarray(BELIEF), wrong_from)
    return jax.device_get(out)


def share_after_first_onset(on):
    first = int(np.argmax(on))
    assert on[first], "the operator never stepped in"
    return float(on[first:].mean()), first


# ------------------------------------------------------------------------ (a) it lets go

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_releasing_operator_lets_go_once_the_nudged_policy_heads_right(pick, seed):
    commands, on, tcp, bound = run_loop(pick, "human", "progress", seed)
    share, first = share_after_first_onset(on)
    assert bound.any() and first < int(np.argmax(bound))  # it stepped in, and its nudge rebound the policy
    assert share < 0.25  # people: 11-14% of all steps; today's rule on CALVIN chains: 77-82% after the first onset
    last_on = int(np.flatnonzero(on)[-1])
    assert last_on < 120 and not np.abs(commands[last_on + 1:]).any()  # zero, exactly, for the rest
    assert np.linalg.norm(tcp[-1] - np.asarray(BOX)) < 0.03  # the policy finished the reach alone


def test_a_test_release_watches_and_lets_go_only_on_progress():
    """The block itself: no test before min_active_steps; a test issues nothing for the settle and
    watch steps; progress at its end releases, none resumes (and blocks the next test until the
    subgoal moves on); renewed trouble ends a test at once; teleoperation never tests."""
    kw = dict(rate=0.5, on_threshold=0.6, min_active_steps=3, test_steps=4, release_speed=0.02, region_m=0.04,
              tolerance=0.0, dt=0.05, settle_steps=2)
    target = jnp.asarray([0.0, 0.0, 0.0])

    def run(evidences, positions, can_test=True, moved_on=False, force=False, state=None):
        state = state or m.trigger_init()
        out = []
        for e, pos in zip(evidences, positions):
            state, active, testing = m.progress_hysteresis(state, e, target=target, pos=jnp.asarray(pos), force=force,
                                                           can_test=can_test, moved_on=moved_on, **kw)
            out.append((bool(active), bool(testing)))
        return state, out

    far = [0.5, 0.0, 0.0]
    state, out = run([1.0, 1.0] + [0.0] * 3, [far] * 5)  # onset at the second step
    assert [a for a, _ in out] == [False, True, True, True, True] and not any(t for _, t in out[:4]) and out[4][1]
    # the robot closes on the subgoal at 0.1 m/s while the hand is off: 6 steps off in all (2 settle
    # steps, then 4 watched; the first was the step above), then it lets go
    closing = [[0.5 - 0.005 * k, 0.0, 0.0] for k in range(1, 8)]
    released, out = run([0.0] * 7, closing, state=state)
    assert out == [(True, True)] * 5 + [(False, False)] * 2
    # the same test with the robot standing still, far from the subgoal: it steps back in, and does
    # not test again until its subgoal moves on
    held, out = run([0.0] * 7, [far] * 7, state=state)
    assert out == [(True, True)] * 5 + [(True, False)] * 2 and bool(held.test_failed)
    held, out = run([0.0] * 6, [far] * 6, state=held)
    assert not any(t for _, t in out)
    _, out = run([0.0] * 6, [far] * 6, state=held, moved_on=True)
    assert out[0][1]  # a new subgoal: it tests again
    # standing still inside the hand-off region is progress too
    _, out = run([0.0] * 7, [[0.03, 0.0, 0.0]] * 7, state=state)
    assert out[-1] == (False, False)
    # renewed trouble during a test ends it at once, the operator back in
    _, out = run([0.0, 0.0, 1.0, 1.0], [far] * 4, state=state)
    assert [t for _, t in out[:2]] == [True, True] and out[3] == (True, False)
    # teleoperation (force): always in, never a test
    _, out = run([0.0] * 8, [far] * 8, force=True)
    assert all(a and not t for a, t in out)


# ------------------------------------------------------------------------ (b) it steps in again

@pytest.mark.parametrize("seed", [0, 1])
def test_it_steps_in_again_when_the_policy_goes_wrong_again(pick, seed):
    wrong_from = 150
    commands, on, tcp, _ = run_loop(pick, "human", "progress", seed, wrong_from=wrong_from)
    assert not on[120:wrong_from].any()  # let go before the policy went wrong
    back = int(np.argmax(on[wrong_from:]))
    assert on[wrong_from + back] and back < 30  # in again within 1.5 s (evidence, then a 250 ms reaction)
    # it holds the robot against the policy as long as today's rule does (its stop-and-look pauses,
    # which let the policy drive, aside), and the gripper stays nearer the box than the policy's belief
    _, today, _, _ = run_loop(pick, "human", "evidence", seed, wrong_from=wrong_from)
    assert on[wrong_from:].mean() > max(0.5, today[wrong_from:].mean() - 0.05)
    assert np.linalg.norm((tcp[-1] - np.asarray(BOX))[:2]) < 0.1


def test_it_judges_the_robot_against_its_own_subgoal_and_perception(pick):
    """Under blending a policy that stays wrong never shows progress: the operator keeps stepping back in."""
    commands, on, tcp, bound = run_loop(pick, "human", "progress", 0, method="blending")
    assert not bound.any() and share_after_first_onset(on)[0] > 0.8


# ------------------------------------------------------------------------ pure JAX, a choice as data

def test_the_release_rule_is_data_that_vmaps(pick):
    run = loop_program(pick, "human", 200, "takeover", 0.10)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), canonical(operator_params("human", release="evidence")),
                        canonical(operator_params("human", release="progress")))
    batched = jax.device_get(jax.vmap(lambda p: run(p, jax.random.PRNGKey(0), jnp.asarray(BOX), jnp.asarray(BELIEF),
                                                   10**6))(both))
    for i, release in enumerate(RELEASES):
        alone = run_loop(pick, "human", release, 0, steps=200)
        np.testing.assert_allclose(batched[0][i], alone[0], atol=1e-6)
        assert np.array_equal(batched[1][i], alone[1])


def test_the_new_parameters_are_checked_in_one_line():
    assert int(operator_params("human").release) == 0 and RELEASES == ("evidence", "progress")
    assert int(operator_params("human", release="progress").release) == 1
    for field, value, message in (
            ("release", "sometimes", r"^operator\.release: unknown choice 'sometimes'; choose one of evidence, progress$"),
            ("release_speed", -0.01, r"^operator\.release_speed: must be a finite number >= 0, got -0.01$"),
            ("release_region_m", float("nan"), r"^operator\.release_region_m: must be a finite number >= 0, got nan$"),
            ("test_release_steps", 0, r"^operator\.test_release_steps: must be an integer in \[1, 10000\], got 0$")):
        with pytest.raises(ValueError, match=message):
            composable_params(**{field: value})
    with pytest.raises(ValueError, match=r"^operator\.release: unknown parameter"):
        operator_params("goal-directed", release="progress")  # the reference preset keeps today's rule


# ------------------------------------------------------------------------ (d) today's rule unchanged

# Measured with the code before the progress release existed (the same loop, rebind 5 cm, 300 steps):
# (active steps, first active step, step the policy rebound, final gripper position).
BEFORE = {
    ("human", "takeover", 0, 10**6): (36, 25, 49, (0.45, -0.2, 0.02255)),
    ("human", "takeover", 0, 150): (127, 25, 49, (0.44963, -0.07973, 0.06695)),
    ("human", "takeover", 1, 10**6): (38, 23, 49, (0.45, -0.2, 0.02453)),
    ("human", "takeover", 1, 150): (129, 23, 49, (0.45604, -0.07974, 0.08909)),
    ("human", "blending", 0, 10**6): (251, 25, -1, (0.44811, -0.02045, 0.02331)),
    ("human", "blending", 1, 10**6): (260, 23, -1, (0.45502, -0.08174, 0.10324)),
    ("goal-directed", "takeover", 0, 10**6): (34, 23, 41, (0.45, -0.2, 0.0206)),
    ("goal-directed", "takeover", 0, 150): (172, 23, 41, (0.45031, -0.20594, 0.0267)),
    ("goal-directed", "takeover", 1, 150): (174, 23, 40, (0.44847, -0.20032, -0.00114)),
    ("goal-directed", "blending", 0, 10**6): (169, 23, 174, (0.45, -0.2, 0.02805)),
    ("goal-directed", "blending", 1, 150): (277, 23, -1, (0.44839, -0.1705, 0.05229)),
}


@pytest.mark.parametrize("name, method, seed, wrong_from", list(BEFORE))
def test_today_s_rule_is_unchanged_when_selected(pick, name, method, seed, wrong_from):
    active, first, rebound, end = BEFORE[name, method, seed, wrong_from]
    for release in ((None, "evidence") if name == "human" else (None,)):  # its default, and by name
        commands, on, tcp, bound = run_loop(pick, name, release, seed, wrong_from, method, rebind=0.05)
        assert (int(on.sum()), int(np.argmax(on)), int(np.argmax(bound)) if bound.any() else -1) == (active, first, rebound)
        np.testing.assert_allclose(tcp[-1], end, atol=2e-5)


# Measured with the code before the progress release existed: saps_mjx.rollout.run of the pick scene's two far
# variants, takeover, blending and cosine, the human operator, 2 episodes, seed 0, C engine.
ENGINE_BEFORE = [
    ("takeover", "d0.29_dx-0.08_dy-0.28", 0, True, 0.0, 9.15000057220459),
    ("takeover", "d0.29_dx-0.08_dy-0.28", 1, True, 0.0, 8.65000057220459),
    ("blending", "d0.29_dx-0.08_dy-0.28", 0, True, 0.0, 9.15000057220459),
    ("blending", "d0.29_dx-0.08_dy-0.28", 1, True, 0.0, 8.65000057220459),
    ("cosine", "d0.29_dx-0.08_dy-0.28", 0, True, 0.0, 9.15000057220459),
    ("cosine", "d0.29_dx-0.08_dy-0.28", 1, True, 0.0, 8.65000057220459),
    ("takeover", "d0.23_dx+0.06_dy-0.23", 0, True, 0.7423580884933472, 11.449999809265137),
    ("takeover", "d0.23_dx+0.06_dy-0.23", 1, False, 0.28333333134651184, 12.0),
    ("blending", "d0.23_dx+0.06_dy-0.23", 0, True, 0.12921348214149475, 8.90000057220459),
    ("blending", "d0.23_dx+0.06_dy-0.23", 1, True, 0.274678111076355, 11.65000057220459),
    ("cosine", "d0.23_dx+0.06_dy-0.23", 0, True, 0.21596243977546692, 10.65000057220459),
    ("cosine", "d0.23_dx+0.06_dy-0.23", 1, True, 0.20187793672084808, 10.65000057220459),
]


def test_today_s_rule_gives_the_same_numbers_on_a_small_fixed_run():
    from tests.helpers import run, small_study

    study = small_study(methods=("takeover", "blending", "cosine"),
                        variants=("d0.29_dx-0.08_dy-0.28", "d0.23_dx+0.06_dy-0.23"), episodes=2, operator="human")
    rows, _ = run(study)
    got = [(r["method"], r["variant"], r["episode"], bool(r["success"]), r["intervention_rate"], r["completion_time_s"])
           for r in rows]
    assert [g[:4] for g in sorted(got)] == [e[:4] for e in sorted(ENGINE_BEFORE)]
    np.testing.assert_allclose([g[4:] for g in sorted(got)], [e[4:] for e in sorted(ENGINE_BEFORE)], atol=1e-6)


# ------------------------------------------------------------------------ on a CALVIN chain

@pytest.mark.slow
def test_on_a_calvin_chain_the_releasing_operator_lets_go_where_today_s_holds_on():
    """Why today's operator never lets go, on the real chain (C engine, scripted stand-in, cosine, one
    episode): today's rule holds on after the first onset (the hand is seldom at rest while it
    chases a moving subgoal, and it releases only at rest); the progress rule tests at the end of a
    movement and lets go."""
    from saps_mjx.traces import step_records
    from saps_mjx.experiments import get_study

    base = get_study("calvin-chains-release")  # C1's set-up: the scripted stand-in, release the only change
    shares = {}
    for release in RELEASES:
        study = base.replace(variants=("chain_00",), methods=tuple(x for x in base.methods if x.name == "cosine"),
                             episodes=1, operator_params={**base.operator_params, "release": release})
        (rows,) = step_records.recorded_rows(study, [study], range(1), variants=("chain_00",))
        columns = rows[0]["_columns"]
        done = np.asarray(columns["done"], bool)
        shares[release] = share_after_first_onset(np.asarray(columns["active"], bool)[:int(np.argmax(done))])[0]
    assert shares["evidence"] > 0.75 and shares["progress"] < 0.5, shares
