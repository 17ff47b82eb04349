"""Arbitration kernels: how the policy's and the operator's 7-D actions become one.

All functions are pure ``jnp`` code on arrays shaped ``(..., 7)``: dims 0-5 are end-effector motion
(translation and rotation velocity), dim 6 is the gripper (0 = open / no request, 1 = close).
They follow the SAPS paper exactly:

- the human is *active* when ``||a_human[:6]||_2 > eps``; while inactive, alpha = 1 (policy only);
- motion is blended ``alpha * a_policy + (1 - alpha) * a_human``;
- the gripper is ``max(a_policy[6], a_human[6])``: either side may close, closing wins.

Each kernel returns ``(a_exec, alpha)`` with ``alpha`` shaped ``(...)``.

A method together with its parameters is a :class:`Method` pytree, so a grid of
(method, k, eps, alpha) values is an array-valued ``Method`` that ``jax.vmap`` maps over in one
compiled program (see :func:`arbitrate`).
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

MOTION = slice(0, 6)
GRIPPER = 6

# Method ids: the order is part of the on-disk format of nothing, but keep it stable anyway.
POLICY, TELEOP, TAKEOVER, BLENDING, COSINE = range(5)
METHOD_IDS = {"policy": POLICY, "teleop": TELEOP, "takeover": TAKEOVER, "blending": BLENDING, "cosine": COSINE}

# Paper defaults.
DEFAULT_EPS = 1e-3
DEFAULT_ALPHA = 0.5
DEFAULT_K = 6.0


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


def cosine_similarity(a: jax.Array, b: jax.Array) -> jax.Array:
    """Cosine of the angle between the motion parts of ``a`` and ``b``.

    Defined as 0 (no evidence of agreement or disagreement) when either motion has zero norm,
    so the result is never NaN; gradients are finite too (the norm is guarded before division).
    """
    a6, b6 = a[..., MOTION], b[..., MOTION]
    na, nb = _safe_norm(a6), _safe_norm(b6)
    denom = na * nb
    safe = denom > 0
    dot = jnp.sum(a6 * b6, axis=-1)
    return jnp.where(safe, dot / jnp.where(safe, denom, 1.0), 0.0)


def cosine(a_policy, a_human, *, k=DEFAULT_K, eps=DEFAULT_EPS):
    """Confidence blend: alpha = sigmoid(k * cos(a_human[:6], a_policy[:6])) while active.

    With a zero-norm policy motion the cosine is defined as 0, so alpha = sigmoid(0) = 0.5.
    """
    c = cosine_similarity(a_human, a_policy)
    return _gated(a_policy, a_human, eps, jax.nn.sigmoid(k * c))


def policy_only(a_policy, a_human, **_):
    """The autonomous baseline: alpha = 1 always (the human is ignored)."""
    alpha = jnp.ones(a_policy.shape[:-1], a_policy.dtype)
    return mix(a_policy, jnp.zeros_like(a_human), alpha), alpha


def teleop_only(a_policy, a_human, **_):
    """The teleoperation baseline: alpha = 0 always (the policy is ignored, gripper included)."""
    alpha = jnp.zeros(a_policy.shape[:-1], a_policy.dtype)
    return mix(jnp.zeros_like(a_policy), a_human, alpha), alpha


@struct.dataclass
class Method:
    """A method and its parameters as arrays: stack several to get a grid that vmap maps over.

    ``kind`` is one of the ids in :data:`METHOD_IDS`; parameters a method does not use are ignored.
    """

    kind: jax.Array
    k: jax.Array
    eps: jax.Array
    alpha: jax.Array


def make_method(name: str, *, k: float = DEFAULT_K, eps: float = DEFAULT_EPS,
                alpha: float = DEFAULT_ALPHA) -> Method:
    """Build a :class:`Method` by name, validating parameters (one-line errors name the field)."""
    if name not in METHOD_IDS:
        raise ValueError(f"method: unknown method {name!r}; choose one of {', '.join(METHOD_IDS)}")
    for field, value, low, high in (("k", k, 0.0, math.inf), ("eps", eps, 0.0, math.inf),
                                    ("alpha", alpha, 0.0, 1.0)):
        v = float(value)
        if not math.isfinite(v) or not low <= v <= high:
            allowed = f"in [{low}, {high}]" if math.isfinite(high) else f">= {low}"
            raise ValueError(f"{field}: must be a finite number {allowed}, got {value!r}")
    return Method(kind=jnp.int32(METHOD_IDS[name]), k=jnp.float32(k), eps=jnp.float32(eps),
                  alpha=jnp.float32(alpha))


def stack_methods(methods: list[Method]) -> Method:
    """Stack methods into one pytree with a leading grid axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *methods)


_BRANCHES: tuple[Callable, ...] = (
    lambda ap, ah, m: policy_only(ap, ah),
    lambda ap, ah, m: teleop_only(ap, ah),
    lambda ap, ah, m: takeover(ap, ah, eps=m.eps),
    lambda ap, ah, m: blending(ap, ah, alpha=m.alpha, eps=m.eps),
    lambda ap, ah, m: cosine(ap, ah, k=m.k, eps=m.eps),
)


def arbitrate(method: Method, a_policy: jax.Array, a_human: jax.Array):
    """Apply ``method`` (scalar leaves) to one pair of actions shaped ``(7,)``.

    Every branch is cheap, so all are computed and one is selected: under vmap this avoids
    ``lax.switch`` turning into a select anyway, and keeps one program for the whole grid.
    """
    outs = [branch(a_policy, a_human, method) for branch in _BRANCHES]
    a_exec = jnp.stack([o[0] for o in outs])[method.kind]
    alpha = jnp.stack([o[1] for o in outs])[method.kind]
    return a_exec, alpha
