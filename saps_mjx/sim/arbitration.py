"""Arbitration kernels: how the policy's and the operator's 7-D actions become one.

All functions are pure ``jnp`` code on arrays shaped ``(..., 7)``: dims 0-5 are end-effector motion
(translation and rotation velocity), dim 6 is the gripper (0 = open / no request, 1 = close).
They follow the SAPS paper exactly:

- the human is *active* when ``||a_human[:6]||_2 > eps``; while inactive, alpha = 1 (policy only);
- motion is blended ``alpha * a_policy + (1 - alpha) * a_human``;
- the gripper is ``max(a_policy[6], a_human[6])``: either side may close, closing wins.

Each kernel returns ``(a_exec, alpha)`` with ``alpha`` shaped ``(...)``.

Beyond the paper, three rules take other evidence: ``cosine-magnitude`` (a full
deflection of the human's input also lowers alpha), ``cosine-smoothed`` (a first-order low-pass on
cosine's alpha, so control does not jump when the human starts or stops) and ``chunk-agreement``
(alpha from how well the policy's successive action chunks agree, in place of cos). The stateful
ones read an :class:`ArbitrationContext` (the previous alpha, the policy's chunk agreement, the
control period) that the controller passes; stateless rules never see it.

Methods are registered entries (:data:`METHODS`, :func:`register_method`) that declare the
parameters they take (:data:`PARAMS`: name, default, range, declared once) and how the controller
treats the human (ignored, or forced active); everything else (studies, sweeps, result columns,
statistics, the CLI) reads the parameter list from here. A method with its parameter values is a
:class:`Method` pytree, so a grid of methods and values is one array-valued ``Method`` that
``jax.vmap`` maps over in one compiled program (see :func:`arbitrate`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.parameters import Allowed, Param
from saps_mjx.core.registry import Registry
from saps_mjx.core.errors import UserError

MOTION = slice(0, 6)
GRIPPER = 6

# Paper defaults (SAPS: eps = 1e-3, blending alpha = 0.5, cosine k = 6).
DEFAULT_EPS = 1e-3
DEFAULT_ALPHA = 0.5
DEFAULT_K = 6.0
DEFAULT_DT = 0.05  # s: the paper's 20 Hz control rate (saps_paper_results.toml, setup.control_rate)
# m/s: the operator's full-scale speed, the paper's teleoperation speed cap (setup.teleop_speed_cap)
FULL_SCALE_SPEED = 0.2
# The new rules' defaults, all choices: a full-scale push weighs as much as cosine's k (an agreeing
# push at full scale shares control equally); tau about a simple visual reaction time (190 ms,
# validity.md's human-factors table); chunk agreement with the paper's cosine form sigmoid(k c).
DEFAULT_MAGNITUDE_GAIN = DEFAULT_K
DEFAULT_TAU = 0.2
DEFAULT_K_C = DEFAULT_K
DEFAULT_C0 = 0.0


def human_active(a_human: jax.Array, eps: float | jax.Array) -> jax.Array:
    """The paper's activity test: ``||a_human[:6]||_2 > eps``."""
    return jnp.linalg.norm(a_human[..., MOTION], axis=-1) > eps


def mix(a_policy: jax.Array, a_human: jax.Array, alpha: jax.Array) -> jax.Array:
    """Blend motion with ``alpha`` (shape ``(...)``); gripper = max of the two."""
    alpha = jnp.asarray(alpha, a_policy.dtype)[..., None]
    motion = alpha * a_policy[..., MOTION] + (1.0 - alpha) * a_human[..., MOTION]
    gripper = jnp.maximum(a_policy[..., GRIPPER:], a_human[..., GRIPPER:])
    return jnp.concatenate([motion, gripper], axis=-1)


def _gated(a_policy, a_human, eps, alpha_when_active):
    """alpha = ``alpha_when_active`` if the human is active, else 1."""
    active = human_active(a_human, eps)
    alpha = jnp.where(active, alpha_when_active, 1.0).astype(a_policy.dtype)
    return mix(a_policy, a_human, alpha), alpha


def takeover(a_policy, a_human, *, eps=DEFAULT_EPS):
    """Hard switch: the human overrides the policy whenever active (alpha = 0)."""
    return _gated(a_policy, a_human, eps, 0.0)


def blending(a_policy, a_human, *, alpha=DEFAULT_ALPHA, eps=DEFAULT_EPS):
    """Fixed blend while the human is active (paper: alpha = 0.5)."""
    return _gated(a_policy, a_human, eps, alpha)


def _safe_norm(x: jax.Array) -> jax.Array:
    """Euclidean norm whose gradient is 0 (not NaN) at the origin."""
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def vector_cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cosine of the angle between ``a`` and ``b`` along their last axis; 0 when either is zero."""
    na, nb = _safe_norm(a), _safe_norm(b)
    denom = na * nb
    safe = denom > 0
    dot = jnp.sum(a * b, axis=-1)
    return jnp.where(safe, dot / jnp.where(safe, denom, 1.0), 0.0)


def cosine_similarity(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cosine of the angle between the motion parts of ``a`` and ``b``.

    Defined as 0 (no evidence of agreement or disagreement) when either motion has zero norm,
    so the result is never NaN; gradients are finite too (the norm is guarded before division).
    """
    return vector_cosine(a[..., MOTION], b[..., MOTION])


def cosine(a_policy, a_human, *, k=DEFAULT_K, eps=DEFAULT_EPS):
    """Confidence blend: alpha = sigmoid(k * cos(a_human[:6], a_policy[:6])) while active.

    With a zero-norm policy motion the cosine is defined as 0, so alpha = sigmoid(0) = 0.5.
    """
    c = cosine_similarity(a_human, a_policy)
    return _gated(a_policy, a_human, eps, jax.nn.sigmoid(k * c))


# ---------------------------------------------------------------- rules beyond the paper


@struct.dataclass
class ArbitrationContext:
    """What a stateful rule sees beside the two actions (the controller builds it every step).

    ``alpha``: the previous step's alpha (1 before the first step: the policy alone);
    ``agreement``: the policy's latest chunk agreement in [-1, 1], 0 meaning no evidence
    (:func:`saps_mjx.policies.base.chunk_agreement`); ``dt``: the control period, s.
    """

    alpha: jax.Array
    agreement: jax.Array
    dt: jax.Array

    @classmethod
    def start(cls, dt: float = DEFAULT_DT) -> "ArbitrationContext":
        """Before the first step: alpha 1, no agreement evidence."""
        return cls(alpha=jnp.float32(1.0), agreement=jnp.float32(0.0), dt=jnp.float32(dt))


def input_magnitude(a_human: jax.Array, full_scale: float | jax.Array) -> jax.Array:
    """The human's motion norm as a fraction of the full-scale speed, clipped to [0, 1]."""
    return jnp.clip(_safe_norm(a_human[..., MOTION]) / full_scale, 0.0, 1.0)


def cosine_magnitude(a_policy, a_human, *, k=DEFAULT_K, magnitude_gain=DEFAULT_MAGNITUDE_GAIN,
                     full_scale=FULL_SCALE_SPEED, eps=DEFAULT_EPS):
    """Cosine that also yields to a firm push: alpha = sigmoid(k cos - magnitude_gain * m) while
    active, with m the human's motion norm over ``full_scale`` (clipped to [0, 1]); gain 0 is cosine."""
    c = cosine_similarity(a_human, a_policy)
    m = input_magnitude(a_human, full_scale)
    return _gated(a_policy, a_human, eps, jax.nn.sigmoid(k * c - magnitude_gain * m))


def low_pass(target: jax.Array, previous: jax.Array, tau, dt) -> jax.Array:
    """One step of a first-order filter with time constant ``tau`` (s) at period ``dt`` (s):
    ``previous + dt / (tau + dt) * (target - previous)``, written so that tau = 0 gives ``target``
    exactly and an unchanged target stays exactly where it is."""
    keep = tau / (tau + dt)
    return jnp.clip(target + keep * (previous - target), 0.0, 1.0)


def cosine_smoothed(a_policy, a_human, *, context: ArbitrationContext, k=DEFAULT_K, tau=DEFAULT_TAU,
                    eps=DEFAULT_EPS):
    """Cosine's alpha (1 while the human is idle) through a first-order low-pass with time
    constant ``tau``, so control fades over ~tau when the human starts or stops; tau = 0 is cosine."""
    _, target = cosine(a_policy, a_human, k=k, eps=eps)
    alpha = low_pass(target, context.alpha, tau, context.dt).astype(a_policy.dtype)
    return mix(a_policy, a_human, alpha), alpha


def chunk_agreement_rule(a_policy, a_human, *, context: ArbitrationContext, k_c=DEFAULT_K_C, c0=DEFAULT_C0,
                         eps=DEFAULT_EPS):
    """Confidence from the policy itself: alpha = sigmoid(k_c (c - c0)) while active, with c the
    agreement of its last two action chunks over their overlapping steps (the paper's form with c in
    place of cos(a_human, a_policy))."""
    return _gated(a_policy, a_human, eps, jax.nn.sigmoid(k_c * (context.agreement - c0)))


def policy_only(a_policy, a_human, **_):
    """The autonomous baseline: alpha = 1 always (the human is ignored)."""
    alpha = jnp.ones(a_policy.shape[:-1], a_policy.dtype)
    return mix(a_policy, jnp.zeros_like(a_human), alpha), alpha


def teleop_only(a_policy, a_human, **_):
    """The teleoperation baseline: alpha = 0 always (the policy is ignored, gripper included)."""
    alpha = jnp.zeros(a_policy.shape[:-1], a_policy.dtype)
    return mix(jnp.zeros_like(a_policy), a_human, alpha), alpha


# ---------------------------------------------------------------- the method registry


@dataclasses.dataclass(frozen=True)
class MethodDef:
    """An arbitration method: ``rule(a_policy, a_human, **params) -> (a_exec, alpha)`` on arrays
    shaped ``(..., 7)``, the parameters it takes, and how the controller treats the human."""

    name: str
    rule: Callable
    params: tuple[str, ...]
    ignores_human: bool = False           # the human's command is zeroed (policy-only baseline)
    forces_operator_active: bool = False  # the operator never idles (teleoperation baseline)
    description: str = ""
    uses_context: bool = False            # the rule takes ``context=`` (an ArbitrationContext)


PARAMS: Registry[Param] = Registry("method parameter")
METHODS: Registry[MethodDef] = Registry("method")
ACTIVITY_PARAM = "eps"  # every method has it: the controller's activity test and the intervention metric


def register_param(param: Param) -> Param:
    """Declare a method parameter (name, default, what it may be) for methods to take."""
    param.check(param.default, f"{param.name} (default)")
    return PARAMS.register(param.name, param)


def register_method(name: str, rule: Callable, params=(), *, ignores_human: bool = False,
                    forces_operator_active: bool = False, description: str = "",
                    uses_context: bool = False) -> MethodDef:
    """Make ``rule`` an arbitration method: runnable in studies and sweepable over its parameters.

    ``params`` are parameter names already declared, or :class:`~saps_mjx.core.parameters.Param` objects declared here;
    every method also takes ``eps`` (the activity threshold). ``rule`` gets its parameters as
    keyword arguments (scalars under vmap) and must be pure ``jnp`` code; with ``uses_context`` it
    also gets ``context=``, an :class:`ArbitrationContext` (the previous alpha, the policy's chunk
    agreement, the control period).
    """
    if not callable(rule):
        raise UserError(f"method {name!r}: rule must be callable, got {type(rule).__name__}")
    names = [ACTIVITY_PARAM]
    for p in params:
        if isinstance(p, Param):
            if p.name not in PARAMS:
                register_param(p)
            elif PARAMS.get(p.name) != p:
                raise UserError(f"method {name!r}: parameter {p.name!r} is already declared differently")
            p = p.name
        PARAMS.check(p)
        if p not in names:
            names.append(p)
    return METHODS.register(name, MethodDef(name, rule, tuple(names), ignores_human, forces_operator_active,
                                            description, uses_context))


def method_param_names() -> tuple[str, ...]:
    """Every declared method parameter, in declaration order (the column order of result rows)."""
    return PARAMS.names()


def method_kind(name: str) -> int:
    """A method's index in the registry: the branch :func:`arbitrate` selects."""
    return METHODS.names().index(METHODS.check(name))


def check_method_params(name: str, values: dict, where: str = "") -> dict:
    """``values`` restricted to what method ``name`` takes, range-checked; unknown names refused."""
    method = METHODS.get(name)
    for p, v in values.items():
        if p not in method.params:
            raise UserError(f"{where}{p}: method {name!r} has no parameter {p!r}; "
                            f"its parameters: {', '.join(method.params)}")
        PARAMS.get(p).check(v, f"{where}{p}")
    return values


register_param(Param("k", DEFAULT_K, Allowed(0), what="cosine's sigmoid steepness (paper: 6)"))
register_param(Param(ACTIVITY_PARAM, DEFAULT_EPS, Allowed(0),
                     what="activity threshold on ||a_human[:6]|| (paper: 1e-3)"))
register_param(Param("alpha", DEFAULT_ALPHA, Allowed(0, 1), what="blending's policy weight while active (paper: 0.5)"))
register_method("policy", policy_only, ignores_human=True, description="the policy alone (alpha = 1)")
register_method("teleop", teleop_only, forces_operator_active=True, description="the operator alone (alpha = 0)")
register_method("takeover", takeover, description="alpha = 0 while the human is active")
register_method("blending", blending, ("alpha",), description="alpha fixed while the human is active")
register_method("cosine", cosine, ("k",), description="alpha = sigmoid(k cos(a_human, a_policy)) while active")
# Beyond the paper; the defaults' sources are at the top of this module.
register_param(Param("magnitude_gain", DEFAULT_MAGNITUDE_GAIN, Allowed(0), what="cosine-magnitude: how far a "
                     "full-scale push lowers the sigmoid's argument (default k's 6, a choice)"))
register_param(Param("full_scale", FULL_SCALE_SPEED, Allowed(1e-3), what="cosine-magnitude: the human's "
                     "full-scale motion norm, m/s (the paper's 0.2 m/s teleoperation cap)"))
register_param(Param("tau", DEFAULT_TAU, Allowed(0, 10.0), what="cosine-smoothed: the low-pass time constant on "
                     "alpha, s (default about a reaction time, a choice; 0 = cosine)"))
register_param(Param("k_c", DEFAULT_K_C, Allowed(0), what="chunk-agreement: sigmoid steepness on the chunks' "
                     "agreement (default the paper's cosine k, a choice)"))
register_param(Param("c0", DEFAULT_C0, Allowed(-1.0, 1.0), what="chunk-agreement: the agreement at which "
                     "alpha = 0.5 (default 0, the paper's sigmoid(k cos), a choice)"))
register_method("cosine-magnitude", cosine_magnitude, ("k", "magnitude_gain", "full_scale"),
                description="alpha = sigmoid(k cos - magnitude_gain |a_human| / full_scale) while active")
register_method("cosine-smoothed", cosine_smoothed, ("k", "tau"), uses_context=True,
                description="cosine's alpha through a first-order low-pass with time constant tau")
register_method("chunk-agreement", chunk_agreement_rule, ("k_c", "c0"), uses_context=True,
                description="alpha = sigmoid(k_c (c - c0)) while active, c = the policy's chunk agreement")


@struct.dataclass
class Method:
    """A method and every declared parameter as arrays: stack several for a grid that vmap maps over.

    ``kind`` is the method's index in :data:`METHODS`; parameters a method does not take are ignored.
    """

    kind: jax.Array
    params: dict


def make_method(name: str, **values) -> Method:
    """Build a :class:`Method` by name; parameters not given take their declared defaults."""
    check_method_params(name, values)
    full = {p: jnp.float32(values.get(p, PARAMS.get(p).default)) for p in PARAMS.names()}
    return Method(kind=jnp.int32(method_kind(name)), params=full)


def stack_methods(methods: list[Method]) -> Method:
    """Stack methods into one pytree with a leading grid axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *methods)


def method_flags(method: Method) -> tuple[jax.Array, jax.Array]:
    """(ignores_human, forces_operator_active) of ``method``, as traced booleans."""
    defs = [METHODS.get(n) for n in METHODS.names()]
    ignores = jnp.asarray([d.ignores_human for d in defs])[method.kind]
    forces = jnp.asarray([d.forces_operator_active for d in defs])[method.kind]
    return ignores, forces


def arbitrate(method: Method, a_policy: jax.Array, a_human: jax.Array, context: ArbitrationContext | None = None):
    """Apply ``method`` (scalar leaves) to one pair of actions shaped ``(7,)``; ``context`` (default:
    :meth:`ArbitrationContext.start`) goes to the rules that use one.

    Every branch is cheap, so all are computed and one is selected: under vmap this avoids
    ``lax.switch`` turning into a select anyway, and keeps one program for the whole grid.
    """
    context = ArbitrationContext.start() if context is None else context
    outs = [d.rule(a_policy, a_human, **({"context": context} if d.uses_context else {}),
                   **{p: method.params[p] for p in d.params})
            for d in (METHODS.get(n) for n in METHODS.names())]
    a_exec = jnp.stack([o[0] for o in outs])[method.kind]
    alpha = jnp.stack([o[1] for o in outs])[method.kind]
    return a_exec, alpha
