"""Arbitration kernels: the SAPS rules for turning a policy action and an operator action into one.

The rules (SAPS paper): the human is active when ||a_human[:6]||_2 > eps; alpha = 1 while inactive;
motion = alpha * a_policy + (1 - alpha) * a_human; gripper = max of the two; takeover alpha = 0,
blending alpha = the given alpha, cosine alpha = sigmoid(k * cos(a_human[:6], a_policy[:6])) while
active, with cos := 0 for a zero-norm motion (never NaN).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from saps_mjx.sim import arbitration as arb

SETTINGS = settings(max_examples=50, deadline=None)
EPS = arb.DEFAULT_EPS

# (name, kernel with its parameters bound) for every kernel.
KERNELS = {
    "policy": arb.policy_only,
    "teleop": arb.teleop_only,
    "takeover": lambda ap, ah: arb.takeover(ap, ah, eps=EPS),
    "blending": lambda ap, ah: arb.blending(ap, ah, alpha=0.5, eps=EPS),
    "cosine": lambda ap, ah: arb.cosine(ap, ah, k=6.0, eps=EPS),
}
GATED = ("takeover", "blending", "cosine")


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def vec(motion, gripper=0.0) -> jnp.ndarray:
    return jnp.asarray(list(motion) + [gripper], jnp.float32)


def np32(x) -> np.ndarray:
    return np.asarray(x, np.float32)


# ---------------------------------------------------------------- strategies

# No subnormals: XLA on the CPU flushes them to zero (a platform property, not an arbitration rule),
# which would make "a_exec == a_policy exactly" fail for inputs like 5e-42.
finite = st.floats(-10.0, 10.0, width=32, allow_nan=False, allow_infinity=False, allow_subnormal=False)
unit = st.floats(0.0, 1.0, width=32, allow_subnormal=False)


@st.composite
def actions(draw, zero_motion=None):
    """A float32 (7,) action: motion in [-10, 10], gripper in [0, 1]; motion zeroed sometimes."""
    motion = draw(hnp.arrays(np.float32, (6,), elements=finite))
    if zero_motion is None:
        zero_motion = draw(st.integers(0, 3)) == 0   # a zero motion one time in four
    if zero_motion:
        motion = np.zeros(6, np.float32)
    return np.concatenate([motion, [draw(unit)]]).astype(np.float32)


@st.composite
def inactive_humans(draw, eps=EPS):
    """A human action whose motion norm is <= eps (exact zero, tiny, or just below eps)."""
    direction = draw(hnp.arrays(np.float32, (6,), elements=st.floats(-1.0, 1.0, width=32, allow_subnormal=False)))
    n = float(np.linalg.norm(direction.astype(np.float64)))
    scale = draw(st.sampled_from([0.0, 1e-9, 1e-6, 0.5, 0.99]))
    motion = np.zeros(6, np.float32) if n == 0.0 else (direction / n * scale * eps).astype(np.float32)
    assume(float(jnp.linalg.norm(jnp.asarray(motion))) <= eps)
    return np.concatenate([motion, [draw(unit)]]).astype(np.float32)


@st.composite
def active_pair(draw, min_norm=1e-2):
    """(a_policy, a_human) with both motions clearly non-zero and the human active."""
    ap = draw(actions(zero_motion=False))
    ah = draw(actions(zero_motion=False))
    assume(np.linalg.norm(ap[:6]) > min_norm and np.linalg.norm(ah[:6]) > min_norm)
    return ap, ah


# ---------------------------------------------------------------- alpha bounds

@SETTINGS
@given(ap=actions(), ah=actions(), k=st.floats(0.0, 1e4), alpha=unit, eps=st.floats(0.0, 1.0))
@example(ap=np.zeros(7, np.float32), ah=np.zeros(7, np.float32), k=6.0, alpha=0.5, eps=1e-3)
@example(ap=np.zeros(7, np.float32), ah=np32([1, 0, 0, 0, 0, 0, 1]), k=6.0, alpha=0.5, eps=1e-3)
@example(ap=np32([1, 0, 0, 0, 0, 0, 0]), ah=np.zeros(7, np.float32), k=6.0, alpha=0.5, eps=0.0)
def test_alpha_in_unit_interval_and_outputs_finite(ap, ah, k, alpha, eps):
    ap, ah = jnp.asarray(ap), jnp.asarray(ah)
    outs = {
        "policy": arb.policy_only(ap, ah),
        "teleop": arb.teleop_only(ap, ah),
        "takeover": arb.takeover(ap, ah, eps=eps),
        "blending": arb.blending(ap, ah, alpha=alpha, eps=eps),
        "cosine": arb.cosine(ap, ah, k=k, eps=eps),
    }
    for name, (a_exec, a) in outs.items():
        a = np.asarray(a)
        assert a.shape == (), name
        assert np.isfinite(a), name
        assert 0.0 <= a <= 1.0, (name, a)
        assert a_exec.shape == (7,), name
        assert np.all(np.isfinite(np.asarray(a_exec))), name


@SETTINGS
@given(a=actions(), b=actions())
@example(a=np.zeros(7, np.float32), b=np.zeros(7, np.float32))
def test_cosine_similarity_bounded_and_zero_for_zero_motion(a, b):
    c = float(arb.cosine_similarity(jnp.asarray(a), jnp.asarray(b)))
    assert math.isfinite(c)
    assert -1.0 - 1e-5 <= c <= 1.0 + 1e-5
    if not a[:6].any() or not b[:6].any():
        assert c == 0.0


# ---------------------------------------------------------------- activity gate

def test_human_active_is_strict_and_ignores_gripper():
    at_eps = vec([EPS, 0, 0, 0, 0, 0])
    assert not bool(arb.human_active(at_eps, EPS))            # ||.|| == eps is inactive (strict >)
    assert bool(arb.human_active(vec([2 * EPS, 0, 0, 0, 0, 0]), EPS))
    assert not bool(arb.human_active(vec([0] * 6, gripper=1.0), EPS))  # gripper does not count
    assert bool(arb.human_active(vec([0, 0, 0, 0, 0, 1e-6]), 0.0))     # eps = 0: any motion counts


@SETTINGS
@given(ap=actions(), ah=inactive_humans())
@example(ap=np32([1, 2, 3, 4, 5, 6, 0]), ah=np.zeros(7, np.float32))
@example(ap=np32([1, 2, 3, 4, 5, 6, 0]), ah=np32([EPS, 0, 0, 0, 0, 0, 1]))
def test_inactive_human_means_policy_motion_exactly(ap, ah):
    for name in GATED:
        a_exec, alpha = KERNELS[name](jnp.asarray(ap), jnp.asarray(ah))
        assert float(alpha) == 1.0, name
        np.testing.assert_array_equal(np.asarray(a_exec)[:6], ap[:6], err_msg=name)
        assert float(a_exec[6]) == max(ap[6], ah[6]), name


def test_inactive_human_with_nonzero_policy_and_opposing_tiny_human():
    # even a (tiny) disagreeing human must not move the cosine alpha while inactive
    ap = vec([1, 0, 0, 0, 0, 0])
    ah = vec([-0.5 * EPS, 0, 0, 0, 0, 0])
    _, alpha = arb.cosine(ap, ah, k=1e4, eps=EPS)
    assert float(alpha) == 1.0


# ---------------------------------------------------------------- takeover / blending

@SETTINGS
@given(pair=active_pair())
def test_takeover_active_human_overrides_motion(pair):
    ap, ah = pair
    a_exec, alpha = arb.takeover(jnp.asarray(ap), jnp.asarray(ah), eps=EPS)
    assert float(alpha) == 0.0
    np.testing.assert_array_equal(np.asarray(a_exec)[:6], ah[:6])


@SETTINGS
@given(pair=active_pair())
def test_blending_half_is_midpoint(pair):
    ap, ah = pair
    a_exec, alpha = arb.blending(jnp.asarray(ap), jnp.asarray(ah), alpha=0.5, eps=EPS)
    assert float(alpha) == 0.5
    np.testing.assert_allclose(np.asarray(a_exec)[:6], 0.5 * (ap[:6] + ah[:6]), rtol=1e-6, atol=1e-6)


def test_blending_uses_given_alpha():
    ap, ah = vec([1, 0, 0, 0, 0, 0]), vec([0, 1, 0, 0, 0, 0])
    a_exec, alpha = arb.blending(ap, ah, alpha=0.25, eps=EPS)
    assert float(alpha) == 0.25
    np.testing.assert_allclose(np.asarray(a_exec)[:6], [0.25, 0.75, 0, 0, 0, 0], rtol=1e-6)


# ---------------------------------------------------------------- cosine

@SETTINGS
@given(ap=actions(zero_motion=False), c=st.floats(0.1, 10.0), k=st.floats(0.0, 20.0))
def test_cosine_aligned_and_opposed(ap, c, k):
    assume(np.linalg.norm(ap[:6]) > 1e-2)
    ap_j = jnp.asarray(ap)
    aligned = ap_j.at[:6].multiply(c)
    opposed = ap_j.at[:6].multiply(-c)
    _, a_al = arb.cosine(ap_j, aligned, k=k, eps=EPS)
    _, a_op = arb.cosine(ap_j, opposed, k=k, eps=EPS)
    assert float(a_al) == pytest.approx(sigmoid(k), abs=1e-5)
    assert float(a_op) == pytest.approx(sigmoid(-k), abs=1e-5)


@pytest.mark.parametrize("i,j", [(0, 1), (2, 5), (3, 4)])
@pytest.mark.parametrize("k", [0.0, 6.0, 1e4])
def test_cosine_orthogonal_is_half(i, j, k):
    ap = jnp.zeros(7, jnp.float32).at[i].set(3.0)
    ah = jnp.zeros(7, jnp.float32).at[j].set(-0.7)
    a_exec, alpha = arb.cosine(ap, ah, k=k, eps=EPS)
    assert float(alpha) == 0.5
    np.testing.assert_allclose(np.asarray(a_exec)[:6], 0.5 * np.asarray(ap + ah)[:6], rtol=1e-6)


def test_cosine_orthogonal_general_direction():
    ap = vec([1, 1, 0, 2, 0, -1])
    ah = vec([1, -1, 3, 0, 5, 0])          # dot = 1 - 1 + 0 + 0 + 0 + 0 = 0
    _, alpha = arb.cosine(ap, ah, k=6.0, eps=EPS)
    assert float(alpha) == pytest.approx(0.5, abs=1e-6)


@SETTINGS
@given(ah=actions(zero_motion=False), pg=unit, k=st.floats(0.0, 1e4))
def test_cosine_zero_policy_motion_is_half_never_nan(ah, pg, k):
    assume(np.linalg.norm(ah[:6]) > EPS)
    ap = jnp.zeros(7, jnp.float32).at[6].set(pg)
    a_exec, alpha = arb.cosine(ap, jnp.asarray(ah), k=k, eps=EPS)
    assert float(alpha) == 0.5
    a_exec = np.asarray(a_exec)
    assert np.all(np.isfinite(a_exec))
    np.testing.assert_allclose(a_exec[:6], 0.5 * ah[:6], rtol=1e-6, atol=1e-7)


def test_cosine_large_k_is_a_hard_switch():
    ap = vec([0.3, -0.2, 0.1, 0.0, 0.5, -0.4])
    aligned = ap.at[:6].multiply(2.0)
    opposed = ap.at[:6].multiply(-2.0)
    a_exec, alpha = arb.cosine(ap, aligned, k=1e4, eps=EPS)
    assert float(alpha) >= 1.0 - 1e-6
    np.testing.assert_allclose(np.asarray(a_exec)[:6], np.asarray(ap)[:6], rtol=1e-5, atol=1e-6)
    a_exec, alpha = arb.cosine(ap, opposed, k=1e4, eps=EPS)
    assert float(alpha) <= 1e-6
    np.testing.assert_allclose(np.asarray(a_exec)[:6], np.asarray(opposed)[:6], rtol=1e-5, atol=1e-6)


@SETTINGS
@given(pair=active_pair())
def test_cosine_k_zero_is_half(pair):
    ap, ah = pair
    _, alpha = arb.cosine(jnp.asarray(ap), jnp.asarray(ah), k=0.0, eps=EPS)
    assert float(alpha) == 0.5


@SETTINGS
@given(pair=active_pair(), k=st.floats(0.0, 50.0))
def test_cosine_alpha_matches_formula(pair, k):
    ap, ah = pair
    a_exec, alpha = arb.cosine(jnp.asarray(ap), jnp.asarray(ah), k=k, eps=EPS)
    ap64, ah64 = ap.astype(np.float64), ah.astype(np.float64)
    cos = ap64[:6] @ ah64[:6] / (np.linalg.norm(ap64[:6]) * np.linalg.norm(ah64[:6]))
    want = sigmoid(k * cos)
    assert float(alpha) == pytest.approx(want, abs=1e-4)
    np.testing.assert_allclose(np.asarray(a_exec)[:6], want * ap64[:6] + (1 - want) * ah64[:6],
                               rtol=1e-3, atol=1e-3)


def test_cosine_gradient_finite_at_zero_policy_motion():
    ap = jnp.zeros(7, jnp.float32).at[6].set(0.3)
    ah = vec([1.0, 2.0, 0.0, -0.5, 0.0, 0.0], gripper=0.7)
    g = jax.grad(lambda a: arb.cosine(a, ah, k=6.0, eps=EPS)[0].sum())(ap)
    assert g.shape == (7,)
    assert np.all(np.isfinite(np.asarray(g))), g


# ---------------------------------------------------------------- gripper

@SETTINGS
@given(ap=actions(), ah=actions())
@example(ap=np32([0, 0, 0, 0, 0, 0, 1]), ah=np.zeros(7, np.float32))
@example(ap=np.zeros(7, np.float32), ah=np32([0, 0, 0, 0, 0, 0, 1]))
def test_gripper_rule(ap, ah):
    ap_j, ah_j = jnp.asarray(ap), jnp.asarray(ah)
    for name in GATED:
        a_exec, _ = KERNELS[name](ap_j, ah_j)
        assert float(a_exec[6]) == max(ap[6], ah[6]), name
    # mix is the shared rule: closing wins whatever alpha is
    for alpha in (0.0, 0.3, 1.0):
        assert float(arb.mix(ap_j, ah_j, jnp.float32(alpha))[6]) == max(ap[6], ah[6])
    # the baselines ignore the other side entirely, gripper included (documented in the code)
    a_exec, alpha = arb.policy_only(ap_j, ah_j)
    assert float(alpha) == 1.0
    assert float(a_exec[6]) == ap[6]
    np.testing.assert_array_equal(np.asarray(a_exec), ap)
    a_exec, alpha = arb.teleop_only(ap_j, ah_j)
    assert float(alpha) == 0.0
    assert float(a_exec[6]) == ah[6]
    np.testing.assert_array_equal(np.asarray(a_exec), ah)


def test_human_can_close_gripper_while_motion_inactive():
    ap = vec([0.1, 0, 0, 0, 0, 0], gripper=0.0)
    ah = vec([0] * 6, gripper=1.0)
    for name in GATED:
        a_exec, alpha = KERNELS[name](ap, ah)
        assert float(alpha) == 1.0, name
        assert float(a_exec[6]) == 1.0, name


# ---------------------------------------------------------------- batch shapes

@pytest.mark.parametrize("name", list(KERNELS))
@pytest.mark.parametrize("batch", [(), (5,), (3, 4)])
def test_batch_shapes(name, batch):
    rng = np.random.default_rng(0)
    ap = rng.normal(size=batch + (7,)).astype(np.float32)
    ah = rng.normal(size=batch + (7,)).astype(np.float32)
    ap[..., 6] = rng.uniform(size=batch)
    ah[..., 6] = rng.uniform(size=batch)
    if batch:                       # mix in inactive humans and zero policy motions
        ah.reshape(-1, 7)[0, :6] = 0.0
        ap.reshape(-1, 7)[1, :6] = 0.0
    a_exec, alpha = KERNELS[name](jnp.asarray(ap), jnp.asarray(ah))
    assert a_exec.shape == batch + (7,)
    assert alpha.shape == batch
    assert np.all(np.isfinite(np.asarray(a_exec)))
    # batched result equals the per-row result
    flat_p, flat_h = ap.reshape(-1, 7), ah.reshape(-1, 7)
    e_flat, a_flat = np.asarray(a_exec).reshape(-1, 7), np.asarray(alpha).reshape(-1)
    for i in range(flat_p.shape[0]):
        e_i, a_i = KERNELS[name](jnp.asarray(flat_p[i]), jnp.asarray(flat_h[i]))
        np.testing.assert_allclose(e_flat[i], np.asarray(e_i), rtol=1e-6, atol=1e-7)
        assert a_flat[i] == pytest.approx(float(a_i), abs=1e-6)
    if batch:
        assert a_flat[0] == 1.0 or name in ("policy", "teleop")
        if name in GATED:
            np.testing.assert_array_equal(e_flat[0, :6], flat_p[0, :6])


# ---------------------------------------------------------------- Method / arbitrate

GRID = [
    ("policy", {}),
    ("teleop", {}),
    ("takeover", {"eps": 1e-3}),
    ("takeover", {"eps": 0.5}),
    ("blending", {"alpha": 0.5}),
    ("blending", {"alpha": 0.2, "eps": 0.1}),
    ("cosine", {"k": 0.0}),
    ("cosine", {"k": 1.0}),
    ("cosine", {"k": 6.0}),
    ("cosine", {"k": 6.0, "eps": 0.5}),
    ("cosine", {"k": 1e4}),
]


def reference(name, params, ap, ah):
    if name == "policy":
        return arb.policy_only(ap, ah)
    if name == "teleop":
        return arb.teleop_only(ap, ah)
    eps = params.get("eps", arb.DEFAULT_EPS)
    if name == "takeover":
        return arb.takeover(ap, ah, eps=eps)
    if name == "blending":
        return arb.blending(ap, ah, alpha=params.get("alpha", arb.DEFAULT_ALPHA), eps=eps)
    return arb.cosine(ap, ah, k=params.get("k", arb.DEFAULT_K), eps=eps)


def test_arbitrate_grid_under_vmap_and_jit_matches_kernels():
    rng = np.random.default_rng(1)
    n = 8
    ap = rng.normal(size=(n, 7)).astype(np.float32)
    ah = rng.normal(size=(n, 7)).astype(np.float32)
    ap[:, 6] = rng.uniform(size=n)
    ah[:, 6] = rng.uniform(size=n)
    ah[0, :6] = 0.0                              # inactive human
    ah[1, :6] = 0.0004                           # tiny, below default eps (norm ~ 1e-3 * 0.98)
    ap[2, :6] = 0.0                              # zero policy motion, active human
    ah[3, :6] = 2.0 * ap[3, :6]                  # aligned
    ah[4, :6] = -0.5 * ap[4, :6]                 # opposed
    ah[5, :6] = 0.1 * ah[5, :6] / np.linalg.norm(ah[5, :6])  # between eps = 1e-3 and eps = 0.5

    methods = arb.stack_methods([arb.make_method(name, **p) for name, p in GRID])
    assert methods.kind.shape == (len(GRID),)

    over_pairs = jax.vmap(arb.arbitrate, in_axes=(None, 0, 0))
    over_grid = jax.jit(jax.vmap(over_pairs, in_axes=(0, None, None)))
    a_exec, alpha = over_grid(methods, jnp.asarray(ap), jnp.asarray(ah))
    assert a_exec.shape == (len(GRID), n, 7)
    assert alpha.shape == (len(GRID), n)

    for g, (name, params) in enumerate(GRID):
        want_exec, want_alpha = reference(name, params, jnp.asarray(ap), jnp.asarray(ah))
        np.testing.assert_allclose(np.asarray(a_exec[g]), np.asarray(want_exec), rtol=1e-5, atol=1e-6,
                                   err_msg=f"{name} {params}")
        np.testing.assert_allclose(np.asarray(alpha[g]), np.asarray(want_alpha), rtol=1e-5, atol=1e-6,
                                   err_msg=f"{name} {params}")

    # spot-check a few rows against the rules themselves, not just against the kernels
    idx = {(name, tuple(sorted(p.items()))): g for g, (name, p) in enumerate(GRID)}
    assert np.all(np.asarray(alpha[idx[("policy", ())]]) == 1.0)
    assert np.all(np.asarray(alpha[idx[("teleop", ())]]) == 0.0)
    assert float(alpha[idx[("takeover", (("eps", 1e-3),))], 5]) == 0.0
    assert float(alpha[idx[("takeover", (("eps", 0.5),))], 5]) == 1.0
    assert float(alpha[idx[("cosine", (("k", 1e4),))], 3]) >= 1.0 - 1e-6
    assert float(alpha[idx[("cosine", (("k", 1e4),))], 4]) <= 1e-6
    assert float(alpha[idx[("cosine", (("k", 6.0),))], 2]) == 0.5
    for g in range(len(GRID)):
        if GRID[g][0] in GATED:
            assert float(alpha[g, 0]) == 1.0 and float(alpha[g, 1]) == 1.0


def test_arbitrate_single_method_single_pair():
    ap, ah = vec([1, 0, 0, 0, 0, 0], 0.0), vec([0, 1, 0, 0, 0, 0], 1.0)
    a_exec, alpha = jax.jit(arb.arbitrate)(arb.make_method("takeover"), ap, ah)
    assert alpha.shape == ()
    assert float(alpha) == 0.0
    np.testing.assert_array_equal(np.asarray(a_exec), np.asarray(ah))


def test_make_method_fields():
    m = arb.make_method("cosine", k=3.0, eps=0.01)
    assert int(m.kind) == arb.method_kind("cosine") == arb.METHODS.names().index("cosine")
    assert float(m.params["k"]) == 3.0
    assert float(m.params["eps"]) == pytest.approx(0.01)
    assert float(m.params["alpha"]) == arb.DEFAULT_ALPHA  # not cosine's: its declared default
    assert [int(arb.make_method(name).kind) for name in arb.METHODS] == list(range(len(arb.METHODS)))
    # boundary values are allowed
    arb.make_method("blending", alpha=0.0, eps=0.0)
    arb.make_method("blending", alpha=1.0)


def test_methods_declare_their_parameters():
    assert arb.method_param_names()[:3] == ("k", "eps", "alpha")
    assert {n: arb.METHODS.get(n).params for n in ("policy", "teleop", "takeover", "blending", "cosine")} == {
        "policy": ("eps",), "teleop": ("eps",), "takeover": ("eps",), "blending": ("eps", "alpha"),
        "cosine": ("eps", "k")}
    assert arb.METHODS.get("policy").ignores_human and not arb.METHODS.get("cosine").ignores_human
    assert arb.METHODS.get("teleop").forces_operator_active
    with pytest.raises(ValueError, match=r"^alpha: method 'cosine' has no parameter 'alpha'"):
        arb.make_method("cosine", alpha=0.3)


def test_method_flags_select_by_kind():
    for name in arb.METHODS:
        ignores, forces = arb.method_flags(arb.make_method(name))
        assert bool(ignores) == (name == "policy") and bool(forces) == (name == "teleop")


@pytest.mark.parametrize("kwargs,field", [
    ({"k": float("nan")}, "k"),
    ({"k": -1.0}, "k"),
    ({"k": float("inf")}, "k"),
    ({"eps": float("nan")}, "eps"),
    ({"eps": -1e-3}, "eps"),
    ({"eps": float("inf")}, "eps"),
    ({"alpha": 1.5}, "alpha"),
    ({"alpha": -0.1}, "alpha"),
    ({"alpha": float("nan")}, "alpha"),
])
def test_make_method_rejects_bad_parameters(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        arb.make_method("blending" if field == "alpha" else "cosine", **kwargs)


@pytest.mark.parametrize("name", ["", "Cosine", "shared", "blend", "policy_only"])
def test_make_method_rejects_unknown_names(name):
    with pytest.raises(ValueError, match=r"^method:"):
        arb.make_method(name)


def test_a_command_beyond_the_arms_controller_is_clipped_per_axis_as_osc_clips_it():
    from saps_mjx.sim.controller import OSC_MAX_ROTATION, OSC_MAX_TRANSLATION, osc_clipped

    dt = 0.05
    within = jnp.array([0.3, -0.5, 0.9, 2.0, -9.0, 0.0, 0.7])  # 0.045 m and 0.45 rad per step at most
    assert jnp.array_equal(osc_clipped(within, dt), within)  # the study's commands: unchanged, bit for bit
    beyond = jnp.array([3.0, -0.1, -4.0, 25.0, 0.0, -11.0, 1.0])
    out = np.asarray(osc_clipped(beyond, dt))
    np.testing.assert_allclose(out * dt, [OSC_MAX_TRANSLATION, -0.005, -OSC_MAX_TRANSLATION, OSC_MAX_ROTATION, 0.0,
                                          -OSC_MAX_ROTATION, 0.05], rtol=1e-6)
