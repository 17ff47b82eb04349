"""Small quaternion and vector helpers in jnp (MuJoCo's w-x-y-z quaternion order)."""

from __future__ import annotations

import jax.numpy as jnp


def quat_mul(a, b):
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_rotate(q, v):
    """Rotate vector ``v`` by unit quaternion ``q``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def quat_integrate(q, omega, dt):
    """Advance ``q`` by world-frame angular velocity ``omega`` over ``dt`` (exact for constant omega)."""
    angle = jnp.linalg.norm(omega, axis=-1, keepdims=True) * dt
    safe = jnp.where(angle > 1e-9, angle, 1.0)
    axis = omega * dt / safe
    half = 0.5 * angle
    dq = jnp.concatenate([jnp.cos(half), jnp.where(angle > 1e-9, jnp.sin(half) * axis, 0.0)], axis=-1)
    out = quat_mul(dq, q)
    return out / jnp.linalg.norm(out, axis=-1, keepdims=True)


def clip_norm(v, max_norm):
    """Scale ``v`` down so that its norm is at most ``max_norm``."""
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return v * jnp.minimum(1.0, max_norm / jnp.maximum(n, 1e-12))


def toward(target, pos, gain, vmax):
    """Saturated proportional velocity command from ``pos`` to ``target``."""
    return clip_norm(gain * (target - pos), vmax)


def unit(v, eps=1e-9):
    n = jnp.linalg.norm(v, axis=-1, keepdims=True)
    return jnp.where(n > eps, v / jnp.maximum(n, eps), 0.0)
