"""The operator whose hold before a test release depends on the authority its command has
(``authority_hold``, G5), without physics and without any shared-autonomy episode: the share is read off
the arbitration's own blend, full authority leaves the hold exactly as it was (Takeover while it steers),
teleoperation never tests whatever the hold, and the study is G4's with that one field more."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.experiments import get_study
from saps_mjx.operators import OPERATORS, human_params
from saps_mjx.operators import blocks as m
from saps_mjx.operators.composable import ComposableParams
from saps_mjx.scenes import get_scene
from saps_mjx.sim.arbitration import blending, cosine, takeover
from tests.helpers import fake_obs

RATE = ComposableParams().resist_rate


def _share_after(rule, steps=60, seed=0):
    """The estimated authority after ``steps`` steps of random policy proposals and commands under ``rule``."""
    rng = np.random.default_rng(seed)
    share = jnp.zeros(2)
    for _ in range(steps):
        p = jnp.asarray(np.r_[rng.normal(0, 0.1, 3), np.zeros(4)], jnp.float32)
        u = jnp.asarray(np.r_[rng.normal(0, 0.1, 3), np.zeros(4)], jnp.float32)
        executed, _ = rule(p, u)
        share = m.blend_weight_evidence(share, u, executed, p, RATE)
    return m.command_authority(share)


@pytest.mark.parametrize("alpha", [0.0, 0.25, 0.5, 0.9])
def test_the_share_is_the_blend_weight_its_command_got(alpha):
    rule = lambda p, u: blending(p, u, alpha=alpha)
    assert float(_share_after(rule)) == pytest.approx(1.0 - alpha, abs=1e-5)


def test_under_cosine_agreement_its_command_has_little_authority():
    """Commands that agree with the proposal (cos near 1) get alpha = sigmoid(6 cos) > 0.95."""
    rng, share = np.random.default_rng(1), jnp.zeros(2)
    for _ in range(60):
        p = jnp.asarray(np.r_[rng.normal(0, 0.1, 3), np.zeros(4)], jnp.float32)
        u = (0.5 * p).at[:3].add(jnp.asarray(rng.normal(0, 0.005, 3), jnp.float32))  # slower, the same way
        share = m.blend_weight_evidence(share, u, cosine(p, u)[0], p, RATE)
    assert float(m.command_authority(share)) < 0.06


def test_full_authority_keeps_the_hold_exactly():
    """Takeover while it steers executes its command as it is: the share is exactly 1 and the hold is
    min_active_steps itself, the same integer."""
    authority = _share_after(takeover)
    assert float(authority) == 1.0
    for hold in (0, 1, 10, 37):
        steps = m.authority_hold_steps(jnp.int32(hold), authority)
        assert steps.dtype == jnp.int32 and int(steps) == hold


def test_no_evidence_is_full_authority_and_nothing_issued_changes_nothing():
    assert float(m.command_authority(jnp.zeros(2))) == 1.0
    share = jnp.array([0.3, 0.5])
    p = jnp.array([0.1, 0.0, 0.0, 0, 0, 0, 0])
    out = m.blend_weight_evidence(share, jnp.zeros(7), p, p, RATE)  # the policy alone moved the robot
    np.testing.assert_array_equal(np.asarray(out), np.asarray(share))


@pytest.mark.parametrize("authority, steps", [(1.0, 10), (0.5, 20), (0.3, 34), (0.1, 100), (0.01, 100), (0.0, 100)])
def test_the_hold_grows_as_its_command_is_discounted_up_to_tenfold(authority, steps):
    assert int(m.authority_hold_steps(jnp.int32(10), jnp.float32(authority))) == steps


def test_teleoperation_never_tests_a_release_whatever_the_hold():
    """Under teleoperation (force) the progress release never tests, so a longer hold changes nothing."""
    rng = np.random.default_rng(2)
    outs = []
    for hold in (10, 100):
        state, seen = m.trigger_init(), []
        for t in range(120):
            state, active, testing = m.progress_hysteresis(
                state, jnp.float32(rng.uniform()), 0.15, 0.6, jnp.int32(hold), 10, 0.02, 0.04,
                jnp.zeros(3), jnp.asarray(rng.normal(0, 0.05, 3), jnp.float32), 0.0, 0.05, 5, force=True,
                can_test=True, moved_on=bool(t % 7 == 0))
            seen.append((bool(active), bool(testing)))
        outs.append(seen)
        rng = np.random.default_rng(2)
    assert outs[0] == outs[1] and all(a and not t for a, t in outs[0])


def _act_sequence(params, rule, steps=120):
    """The restoring human operator over ``steps`` steps before a still scene, the robot executing ``rule``
    of the policy's proposal and the operator's command: (commands, testing flags)."""
    scene = get_scene("libero-pro")
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants(["task_choco"])[0].params))
    objects = jnp.concatenate([variant["start"], variant["train_objects"][-1:]])
    obs = fake_obs(jnp.array([0.40, 0.0, 0.30]), objects, n_joints=1)
    op = OPERATORS.get("human-restoring").make(scene)
    act = jax.jit(lambda s, a, k, last: op.act(params, s, obs, a, k, variant, jnp.int32(0), last))
    state = op.init(params, jax.random.PRNGKey(1), obs, variant)
    a_policy, last, commands, tests = jnp.array([0.0, 0.05, 0.0, 0, 0, 0, 0]), jnp.zeros(7), [], []
    for t in range(steps):
        state, command = act(state, a_policy, jax.random.fold_in(jax.random.PRNGKey(3), t), last)
        last = rule(a_policy, command)[0]
        commands.append(np.asarray(command))
        tests.append(int(state.trigger.test_steps))
    return np.stack(commands), np.asarray(tests)


def test_under_takeover_the_operator_acts_as_g4s():
    """The whole operator step, over a sequence in which it steps in and tests a release: with the robot
    executing Takeover, authority_hold on and off issue the same commands."""
    base = human_params(release="progress")
    on, tests_on = _act_sequence(base.replace(authority_hold=jnp.bool_(True)), takeover)
    off, tests_off = _act_sequence(base, takeover)
    assert np.any(np.linalg.norm(off[:, :3], axis=1) > 0) and np.any(tests_off > 0)  # it steered and tested
    np.testing.assert_array_equal(on, off)
    np.testing.assert_array_equal(tests_on, tests_off)


def test_a_discounted_command_holds_on_past_g4s_first_test():
    """With the robot executing a blend that gives its command a tenth (alpha 0.9), the operator without
    the rule tests at the end of its first movement; with it, not before ten times min_active_steps."""
    base, rule = human_params(release="progress"), lambda p, u: blending(p, u, alpha=0.9)
    _, tests_on = _act_sequence(base.replace(authority_hold=jnp.bool_(True)), rule, steps=160)
    _, tests_off = _act_sequence(base, rule, steps=160)
    first = lambda tests: int(np.argmax(tests > 0)) if np.any(tests > 0) else len(tests)
    assert first(tests_off) < 10 * int(base.min_active_steps) <= first(tests_on) < len(tests_on)


def test_g5_is_g4_with_the_operator_field_and_g4s_input_calibration():
    g4, g5 = get_study("libero-pro-human-goal-choice-4"), get_study("libero-pro-human-goal-choice-5")
    assert g5.operator_params == {**g4.operator_params, "authority_hold": True}
    assert g5.replace(name=g4.name, description=g4.description, operator_params=g4.operator_params) == g4
    shipped4, shipped5 = get_study("libero-pro-goal-choice-4"), get_study("libero-pro-goal-choice-5")
    assert shipped5.calibration == shipped4.calibration and shipped5.operator_params == g5.operator_params
    assert "authority_hold" not in g4.operator_params and not ComposableParams().authority_hold  # default off


def test_authority_hold_refuses_a_non_boolean():
    with pytest.raises(Exception, match="authority_hold"):
        human_params(authority_hold=3)
