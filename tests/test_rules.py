"""Arbitration rules beyond the paper: cosine-magnitude, cosine-smoothed, chunk-agreement.

The paper's invariants hold for each (an idle human leaves the policy's motion exactly, the gripper is
the max, alpha in [0, 1]), each keeps what it promises (monotone in its evidence, the paper's cosine
at its neutral parameter value), and the stateful ones get their state through the controller.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from saps_mjx.sim import arbitration as arb
from saps_mjx.policies import ScriptedPolicy, ScriptedPolicyParams, policy_params
from saps_mjx.policies.base import chunk_agreement
from saps_mjx.core.paper_data import paper_setup, provenance
from saps_mjx.policies import declared_assumptions
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs, run, small_study
from tests.test_arbitration import actions, active_pair, inactive_humans, unit

SETTINGS = settings(max_examples=30, deadline=None)

EPS = arb.DEFAULT_EPS
NEW = ("cosine-magnitude", "cosine-smoothed", "chunk-agreement")


def context(alpha=1.0, agreement=0.0, dt=arb.DEFAULT_DT) -> arb.ArbitrationContext:
    return arb.ArbitrationContext(alpha=jnp.float32(alpha), agreement=jnp.float32(agreement), dt=jnp.float32(dt))


def rule(name, ap, ah, ctx=None, **params):
    """The registered rule ``name`` on one pair, with its declared defaults unless given."""
    d = arb.METHODS.get(name)
    values = {p: params.get(p, arb.PARAMS.get(p).default) for p in d.params}
    extra = {"context": ctx if ctx is not None else arb.ArbitrationContext.start()} if d.uses_context else {}
    return d.rule(jnp.asarray(ap), jnp.asarray(ah), **extra, **values)


gains = st.floats(0.0, 50.0, width=32)
agreements = st.floats(-1.0, 1.0, width=32)


# ---------------------------------------------------------------- the paper's invariants hold

@SETTINGS
@given(ap=actions(), ah=actions(), k=st.floats(0.0, 1e3), gain=gains, tau=st.floats(0.0, 10.0),
       prev=unit, agreement=agreements, c0=agreements)
def test_alpha_in_unit_interval_outputs_finite_gripper_max(ap, ah, k, gain, tau, prev, agreement, c0):
    ctx = context(prev, agreement)
    outs = [rule("cosine-magnitude", ap, ah, k=k, magnitude_gain=gain),
            rule("cosine-smoothed", ap, ah, ctx, k=k, tau=tau), rule("chunk-agreement", ap, ah, ctx, k_c=k, c0=c0)]
    for a_exec, alpha in outs:
        assert alpha.shape == () and 0.0 <= float(alpha) <= 1.0
        assert np.all(np.isfinite(np.asarray(a_exec)))
        assert float(a_exec[6]) == max(ap[6], ah[6])


@SETTINGS
@given(ap=actions(), ah=inactive_humans(), agreement=agreements, tau=st.floats(0.0, 10.0))
def test_idle_human_means_policy_motion_exactly(ap, ah, agreement, tau):
    # the smoothed rule from where an idle human leaves it (alpha 1): it stays there
    for name in NEW:
        a_exec, alpha = rule(name, ap, ah, context(1.0, agreement), tau=tau)
        assert float(alpha) == 1.0, name
        np.testing.assert_array_equal(np.asarray(a_exec)[:6], ap[:6], err_msg=name)


@SETTINGS
@given(ap=actions(), ah=actions(), k=st.floats(0.0, 50.0), prev=unit)
def test_magnitude_gain_zero_and_tau_zero_are_cosine_exactly(ap, ah, k, prev):
    want = arb.cosine(jnp.asarray(ap), jnp.asarray(ah), k=k)
    for got in (rule("cosine-magnitude", ap, ah, k=k, magnitude_gain=0.0),
                rule("cosine-smoothed", ap, ah, context(prev), k=k, tau=0.0)):
        for g, w in zip(got, want):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


# ---------------------------------------------------------------- cosine-magnitude

@SETTINGS
@given(pair=active_pair(), gain=gains, low=st.floats(0.0, 1.0), high=st.floats(0.0, 1.0))
def test_a_firmer_push_lowers_alpha_up_to_full_scale(pair, gain, low, high):
    ap, ah = pair
    direction = ah[:6] / np.linalg.norm(ah[:6])
    low, high = sorted((low, high))

    def alpha_at(speed):  # the same direction at ``speed`` m/s (the cosine does not change)
        human = np.concatenate([direction * speed, ah[6:]]).astype(np.float32)
        return float(rule("cosine-magnitude", ap, human, magnitude_gain=gain, eps=0.0)[1])

    full = arb.FULL_SCALE_SPEED
    assert alpha_at(high * full) <= alpha_at(low * full) + 1e-6
    assert alpha_at(3 * full) == pytest.approx(alpha_at(full), abs=1e-6)   # m is clipped at full scale
    # a harder gain lowers it too
    assert float(rule("cosine-magnitude", ap, ah, magnitude_gain=gain + 1.0)[1]) <= \
        float(rule("cosine-magnitude", ap, ah, magnitude_gain=gain)[1]) + 1e-6


def test_full_scale_is_the_operators_speed_cap():
    from saps_mjx.operators.composable import ComposableParams

    assert arb.FULL_SCALE_SPEED == paper_setup("teleop_speed_cap") == ComposableParams().speed
    assert arb.DEFAULT_DT == pytest.approx(1 / paper_setup("control_rate"))
    # an agreeing push at full scale shares control equally (the default gain is k)
    ap, ah = np.float32([0.1, 0, 0, 0, 0, 0, 0]), np.float32([arb.FULL_SCALE_SPEED, 0, 0, 0, 0, 0, 0])
    assert float(rule("cosine-magnitude", ap, ah)[1]) == pytest.approx(0.5)


# ---------------------------------------------------------------- cosine-smoothed

@SETTINGS
@given(pair=active_pair(), prev=unit, tau=st.floats(0.0, 5.0), more=st.floats(0.0, 5.0))
def test_smoothing_moves_alpha_toward_cosines_less_for_a_longer_tau(pair, prev, tau, more):
    ap, ah = pair
    target = float(arb.cosine(jnp.asarray(ap), jnp.asarray(ah))[1])
    short = float(rule("cosine-smoothed", ap, ah, context(prev), tau=tau)[1])
    long = float(rule("cosine-smoothed", ap, ah, context(prev), tau=tau + more)[1])
    lo, hi = min(prev, target) - 1e-6, max(prev, target) + 1e-6
    assert lo <= long <= hi and lo <= short <= hi
    assert abs(long - prev) <= abs(short - prev) + 1e-6
    # the brief's form: alpha_t = alpha_{t-1} + dt / (tau + dt) (target - alpha_{t-1})
    dt = arb.DEFAULT_DT
    assert short == pytest.approx(prev + dt / (tau + dt) * (target - prev), abs=1e-6)


def test_smoothed_alpha_is_a_first_order_step_response():
    # the human starts pushing against the policy: alpha falls from 1 with time constant tau
    ap, ah = np.float32([0.1, 0, 0, 0, 0, 0, 0]), np.float32([-0.1, 0, 0, 0, 0, 0, 0])
    target = float(arb.cosine(jnp.asarray(ap), jnp.asarray(ah))[1])
    tau, dt, alpha = 0.2, 0.05, 1.0
    for _ in range(40):
        alpha = float(rule("cosine-smoothed", ap, ah, context(alpha, dt=dt), tau=tau)[1])
    assert alpha == pytest.approx(target + (1 - target) * (tau / (tau + dt)) ** 40, abs=1e-5)
    assert alpha - target < 1e-3   # 2 s = 10 tau: settled


# ---------------------------------------------------------------- chunk-agreement

@SETTINGS
@given(pair=active_pair(), c=agreements, d=agreements, k_c=st.floats(0.0, 50.0), c0=agreements)
def test_chunk_agreement_alpha_rises_with_agreement(pair, c, d, k_c, c0):
    ap, ah = pair
    low, high = sorted((c, d))
    a_low = float(rule("chunk-agreement", ap, ah, context(agreement=low), k_c=k_c, c0=c0)[1])
    a_high = float(rule("chunk-agreement", ap, ah, context(agreement=high), k_c=k_c, c0=c0)[1])
    assert a_low <= a_high
    assert float(rule("chunk-agreement", ap, ah, context(agreement=c0), k_c=k_c, c0=c0)[1]) == pytest.approx(0.5)
    assert float(rule("chunk-agreement", ap, ah, context(agreement=c), k_c=0.0, c0=c0)[1]) == 0.5


def test_chunk_agreement_compares_only_the_overlapping_steps():
    rng = np.random.default_rng(0)
    old = jnp.asarray(rng.normal(size=(10, 7)), jnp.float32)
    shifted = jnp.concatenate([old[5:], jnp.asarray(rng.normal(size=(5, 7)), jnp.float32)])
    assert float(chunk_agreement(old, 5, shifted)) == pytest.approx(1.0)      # same plan for the same steps
    assert float(chunk_agreement(old, 5, -shifted)) == pytest.approx(-1.0)    # the opposite plan
    changed_tail = shifted.at[5:].set(7.0)                                     # steps the old chunk never planned
    assert float(chunk_agreement(old, 5, changed_tail)) == pytest.approx(1.0)
    early = jnp.concatenate([old[2:], -old[:2]])                              # an early replan: 8 steps overlap
    assert float(chunk_agreement(old, 2, early)) == pytest.approx(1.0)
    assert float(chunk_agreement(old, 10, shifted)) == 0.0                     # no overlap: no evidence
    assert float(chunk_agreement(jnp.zeros((10, 7)), 5, shifted)) == 0.0       # before the first chunk


def test_the_stand_ins_confidence_redraws_its_belief_more_the_farther_it_is_from_training():
    scene = get_scene("pick")
    policy, variant = ScriptedPolicy(scene), scene.variants[0].params
    state = policy.init(ScriptedPolicyParams(), jax.random.PRNGKey(0), None, variant)
    train = jnp.asarray(variant["train_objects"])
    far_tcp = [0.30, 0.20, 0.30]

    def error(shift, spread, key=1):  # belief error from the redraw alone, at an object moved by ``shift``
        objects = np.asarray(scene.nominal_obj) + np.array([0.0, shift, 0.0])
        obs = fake_obs(far_tcp, objects)
        with_spread = policy.belief(state, obs, train, 0.06, spread, jax.random.PRNGKey(key))
        return np.asarray(with_spread - policy.belief(state, obs, train, 0.06))[0]

    assert not error(-0.2, 0.0).any()                  # the default: confidently wrong, nothing redrawn
    assert not error(0.0, 2.0).any()                   # at its training spot it is sure
    near, far = np.abs(error(-0.05, 2.0)), np.abs(error(-0.2, 2.0))
    assert far[2] == 0.0 and np.allclose(far, 4 * near)   # horizontal only, proportional to the distance
    assert not np.array_equal(error(-0.2, 2.0, key=1), error(-0.2, 2.0, key=2))   # fresh at each replan


# ---------------------------------------------------------------- registry, grid, controller

def test_new_rules_are_registered_with_their_parameters():
    assert {n: arb.METHODS.get(n).params for n in NEW} == {
        "cosine-magnitude": ("eps", "k", "magnitude_gain", "full_scale"), "cosine-smoothed": ("eps", "k", "tau"),
        "chunk-agreement": ("eps", "k_c", "c0")}
    assert [n for n in arb.METHODS if arb.METHODS.get(n).uses_context] == ["cosine-smoothed", "chunk-agreement"]
    for name in ("magnitude_gain", "full_scale", "tau", "k_c", "c0"):
        assert "choice" in arb.PARAMS.get(name).doc or "paper" in arb.PARAMS.get(name).doc
    with pytest.raises(ValueError, match=r"^full_scale:"):
        arb.make_method("cosine-magnitude", full_scale=0.0)
    with pytest.raises(ValueError, match=r"^c0:"):
        arb.make_method("chunk-agreement", c0=1.5)


def test_arbitrate_grid_with_context_matches_the_rules():
    grid = [("cosine-magnitude", {"magnitude_gain": 3.0}), ("cosine-smoothed", {"tau": 0.5}),
            ("chunk-agreement", {"c0": 0.3}), ("cosine", {})]
    methods = arb.stack_methods([arb.make_method(n, **p) for n, p in grid])
    rng = np.random.default_rng(2)
    ap, ah = (jnp.asarray(rng.normal(size=(6, 7)) * 0.1, jnp.float32) for _ in range(2))
    ctx = jax.vmap(context)(jnp.linspace(0, 1, 6), jnp.linspace(-1, 1, 6))
    over_pairs = jax.vmap(arb.arbitrate, in_axes=(None, 0, 0, 0))
    a_exec, alpha = jax.jit(jax.vmap(over_pairs, in_axes=(0, None, None, None)))(methods, ap, ah, ctx)
    for g, (name, params) in enumerate(grid):
        for i in range(6):
            one = jax.tree.map(lambda x: x[i], ctx)
            want_exec, want_alpha = rule(name, ap[i], ah[i], one, **params)
            np.testing.assert_allclose(np.asarray(a_exec[g, i]), np.asarray(want_exec), rtol=1e-5, atol=1e-6)
            assert float(alpha[g, i]) == pytest.approx(float(want_alpha), abs=1e-6)


@pytest.mark.slow
def test_the_controller_carries_alpha_and_the_policys_agreement():
    from saps_mjx.sim.study import MethodSpec

    methods = (MethodSpec("cosine"), MethodSpec("cosine-smoothed", tau=0.0, label="smoothed0"),
               MethodSpec("cosine-smoothed", tau=1.0, label="smoothed1"), MethodSpec("blending"),
               MethodSpec("chunk-agreement", k_c=0.0, label="agreement0"), MethodSpec("chunk-agreement"))
    study = small_study(variants=("nominal",), episodes=1, operator_params={"always_active": True},
                        time_limit_scale=0.1)  # 1.5 s: enough steps to tell the rules apart
    rows, _ = run(study.replace(methods=methods))
    by = {r["method"]: r for r in rows}
    outcome = ("success", "steps", "intervention_rate", "ee_path_m", "mean_alpha")
    assert [by["smoothed0"][c] for c in outcome] == [by["cosine"][c] for c in outcome]   # tau = 0 is cosine
    assert by["smoothed1"]["mean_alpha"] != by["cosine"]["mean_alpha"] and by["smoothed1"]["tau"] == 1.0
    assert [by["agreement0"][c] for c in outcome] == [by["blending"][c] for c in outcome]  # k_c = 0: alpha 0.5
    # the policy's agreement arrives: the scripted stand-in's chunks agree (confidently), so alpha is high
    assert by["chunk-agreement"]["mean_alpha"] > by["blending"]["mean_alpha"]


# ---------------------------------------------------------------- the stand-in's assumptions

def test_every_scripted_assumption_says_what_it_is_and_its_source():
    listed = {e.name.split(".")[-1]: e for e in declared_assumptions("scripted")}
    assert set(listed) == {f for f in ScriptedPolicyParams.__dataclass_fields__}
    for name in ("near_sight_m", "rebind_m", "speed", "replan_spread_per_m"):
        e = listed[name]
        assert e.value == getattr(ScriptedPolicyParams(), name) and e.what and e.source and e.kind == "choice"
    study_set = {e.name: e for e in provenance("pick", assumptions=declared_assumptions("scripted", {"speed": 0.1}))}
    speed = study_set["policy.scripted.speed"]
    assert speed.value == 0.1 and speed.source.startswith("set by the study's policy_params (default 0.15")
    from saps_mjx.policies.learned import DEFAULT_SIGHT
    learned = declared_assumptions("learned")
    assert [e.name for e in learned] == ["policy.learned.exec_steps"] + [f"policy.learned.sight.{k}" for k in DEFAULT_SIGHT]
    assert all(e.source and e.what for e in learned)
    assert declared_assumptions("not-registered") == [] and provenance("pick") == provenance("pick", assumptions=[])
    assert policy_params("scripted", replan_spread_per_m=0.5).replan_spread_per_m == 0.5
    with pytest.raises(ValueError, match=r"^policy\.replan_spread_per_m: must be a finite number >= 0"):
        policy_params("scripted", replan_spread_per_m=-1.0)
