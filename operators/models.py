"""Small pure building blocks of synthetic operators (jnp only, so every one of them vmaps).

A synthetic operator is a pipeline of these blocks, assembled in :mod:`operators.composable`:

    intent (proportional | minimum-jerk) -> noise (direction | Gaussian | Ornstein-Uhlenbeck | depth)
    -> corruption (random | bursty Markov) -> interface (keyboard | gamepad) -> gate by the
    intervention trigger (always | deviation | stall | watching the executed action)
    -> lag (repeat the previous command) -> reaction delay (ring buffer).

Conventions. Commands are 7-D (vx, vy, vz, wx, wy, wz, gripper); velocities in m/s (rad/s), gripper 0
open .. 1 close. A block with memory is ``block(state, inputs..., params..., key) -> (state, output)``
with its state a small pytree made by the matching ``*_init``; a memoryless block is
``block(inputs..., params..., key) -> output``. Parameters are plain arrays (or Python numbers), so a
batch of differently parameterised operators is one ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.geometry import clip_norm, unit

MAX_DELAY = 16  # ring buffer length, static: 0.8 s at 20 Hz, twice the slowest population delay


# --------------------------------------------------------------------------------------------- intent

def proportional_intent(target, pos, gain, speed):
    """Velocity ``gain * (target - pos)``, its norm capped at ``speed``: full speed far away,
    proportional within ``speed / gain`` of the subgoal (4 cm for the defaults 0.2 m/s, 5 /s)."""
    return clip_norm(gain * (target - pos), speed)


@struct.dataclass
class MinJerkState:
    start: jax.Array     # (3,) where the current movement began
    goal: jax.Array      # (3,) the subgoal it is heading for
    elapsed: jax.Array   # s since the movement began
    duration: jax.Array  # s the movement is planned to take
    started: jax.Array   # False until the first subgoal is seen


def min_jerk_init() -> MinJerkState:
    z = jnp.zeros(3)
    return MinJerkState(start=z, goal=z, elapsed=jnp.float32(0.0), duration=jnp.float32(1.0),
                        started=jnp.bool_(False))


def min_jerk_intent(state: MinJerkState, target, pos, gain, speed, jump, dt):
    """A minimum-jerk reach (Flash & Hogan 1985) toward ``target``, tracked in closed loop.

    The planned path is ``start + (goal - start) * (10 s^3 - 15 s^4 + 6 s^5)`` with ``s = t / T``;
    its velocity peaks at ``1.875 * distance / T`` mid-movement, so ``T`` is chosen to make that peak
    ``speed``. The command is the planned velocity plus ``gain`` times the lag behind the planned
    point (so the operator still arrives if the robot does not follow exactly), capped at ``speed``.
    A new movement starts when the subgoal jumps by more than ``jump`` metres; smaller drifts of the
    subgoal (it follows the tcp in some phases) just move the goal.
    """
    restart = ~state.started | (jnp.linalg.norm(target - state.goal) > jump)
    distance = jnp.linalg.norm(target - pos)
    fresh = MinJerkState(start=pos, goal=target, elapsed=jnp.float32(0.0),
                         duration=jnp.maximum(1.875 * distance / speed, dt), started=jnp.bool_(True))
    kept = state.replace(goal=target)
    st = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh, kept)
    s = jnp.clip(st.elapsed / st.duration, 0.0, 1.0)
    delta = st.goal - st.start
    planned = st.start + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    planned_vel = delta / st.duration * (30 * s**2 - 60 * s**3 + 30 * s**4)
    v = clip_norm(planned_vel + gain * (planned - pos), speed)
    return st.replace(elapsed=st.elapsed + dt), v


# ---------------------------------------------------------------------------------------------- noise

def direction_noise(v, dir_std, mag_std, speed, key):
    """The goal-directed operator's noise: a Gaussian nudge of the unit direction and a log-normal
    speed factor, capped at ``speed``; a zero command stays zero (no motion, nothing to misjudge)."""
    k_dir, k_mag = jax.random.split(key)
    norm = jnp.linalg.norm(v)
    direction = unit(unit(v) + dir_std * jax.random.normal(k_dir, (3,)))
    noisy = clip_norm(direction * norm * jnp.exp(mag_std * jax.random.normal(k_mag)), speed)
    return jnp.where(norm > 0, noisy, 0.0)


def gaussian_noise(v, std, key):
    """Isotropic white noise of ``std`` m/s per axis (hand tremor, imprecise pointing)."""
    return v + std * jax.random.normal(key, v.shape)


def ou_init():
    return jnp.zeros(3)


def ou_noise(state, v, std, tau, dt, key):
    """Temporally correlated noise: an Ornstein-Uhlenbeck process added to ``v``.

    Exact discretisation, so its stationary std is ``std`` per axis and its autocorrelation at a lag
    of k steps is ``exp(-k dt / tau)`` whatever ``dt``: a slow drift of the operator's aim.
    """
    decay = jnp.exp(-dt / tau)
    x = decay * state + std * jnp.sqrt(1.0 - decay**2) * jax.random.normal(key, (3,))
    return x, v + x


def depth_noise(v, std, depth_std, axis, key):
    """Isotropic noise ``std`` plus extra noise ``depth_std`` along the unit viewing ``axis``: a
    person judging a 3-D motion from one camera image misjudges distance along the line of sight
    most (the SAPS paper's remark on poor depth perception in simulation)."""
    k_iso, k_depth = jax.random.split(key)
    return gaussian_noise(v, std, k_iso) + depth_std * jax.random.normal(k_depth) * unit(axis)


# ------------------------------------------------------------------------------------ delay and lag

@struct.dataclass
class DelayState:
    buffer: jax.Array  # (MAX_DELAY, 7) the last MAX_DELAY commands issued
    head: jax.Array    # slot the next command is written to


def delay_init(dim: int = 7) -> DelayState:
    return DelayState(buffer=jnp.zeros((MAX_DELAY, dim)), head=jnp.int32(0))


def delay(state: DelayState, command, steps):
    """Reaction delay: emit the command issued ``steps`` control steps ago (zeros before that).

    A ring buffer of static length ``MAX_DELAY``, so the delay is data and vmaps.
    """
    buffer = state.buffer.at[state.head].set(command)
    steps = jnp.clip(steps, 0, MAX_DELAY - 1)
    out = buffer[(state.head - steps) % MAX_DELAY]
    return DelayState(buffer=buffer, head=((state.head + 1) % MAX_DELAY).astype(jnp.int32)), out


def lag(previous, command, prob, key):
    """A laggy operator (Reddy et al. 2018): repeat the previous command with probability ``prob``.
    Returns (new previous command, output) -- the two are the same."""
    out = jnp.where(jax.random.uniform(key) < prob, previous, command)
    return out, out


# ---------------------------------------------------------------------------------------- corruption

def random_command(speed, key):
    """A uniformly random translation within the ball of radius ``speed``, no rotation (this
    project's operators never rotate), and a random gripper button (0 or 1)."""
    k_dir, k_rad, k_grip = jax.random.split(key, 3)
    direction = unit(jax.random.normal(k_dir, (3,)))
    radius = speed * jax.random.uniform(k_rad) ** (1.0 / 3.0)  # r^2 density: uniform in volume
    grip = (jax.random.uniform(k_grip) < 0.5).astype(jnp.float32)
    return jnp.concatenate([direction * radius, jnp.zeros(3), grip[None]])


def random_corruption(command, eps, speed, key):
    """A noisy operator: with probability ``eps`` the command is replaced by a random one."""
    k_hit, k_cmd = jax.random.split(key)
    return jnp.where(jax.random.uniform(k_hit) < eps, random_command(speed, k_cmd), command)


def markov_init():
    return jnp.bool_(False)


def markov_corruption(corrupted, command, enter_prob, leave_prob, speed, key):
    """Bursty corruption: a two-state Markov chain (clean -> corrupt with ``enter_prob`` per step,
    corrupt -> clean with ``leave_prob``); while corrupt, commands are random. The long-run fraction of
    corrupt steps is ``enter_prob / (enter_prob + leave_prob)``, mean burst length ``1 / leave_prob``.
    Returns (new chain state, output)."""
    k_step, k_cmd = jax.random.split(key)
    u = jax.random.uniform(k_step)
    corrupted = jnp.where(corrupted, u >= leave_prob, u < enter_prob)
    return corrupted, jnp.where(corrupted, random_command(speed, k_cmd), command)


# ---------------------------------------------------------------------------------------- interfaces

def gripper_button(grip):
    """The gripper as a button: pressed (1, close) or not (0)."""
    return (grip > 0.5).astype(jnp.float32)


def keyboard(command, key_speed, press_threshold):
    """Keys held for whole control steps: per motion axis ``-key_speed``, 0 or ``+key_speed``, pressed
    when the wanted velocity along that axis exceeds ``press_threshold`` m/s; gripper a button."""
    motion = command[:6]
    pressed = jnp.abs(motion) > press_threshold
    motion = jnp.where(pressed, jnp.sign(motion) * key_speed, 0.0)
    return jnp.concatenate([motion, gripper_button(command[6:])])


def gamepad(command, full_scale, dead_zone):
    """Analogue sticks: the wanted velocity is a deflection ``command / full_scale`` in [-1, 1]
    (saturated); deflections within ``dead_zone`` read 0, the rest is rescaled so that the edge of the
    dead zone reads 0 and full deflection reads ``full_scale``. Gripper a button."""
    deflection = jnp.clip(command[:6] / full_scale, -1.0, 1.0)
    live = jnp.maximum(jnp.abs(deflection) - dead_zone, 0.0) / (1.0 - dead_zone)
    return jnp.concatenate([jnp.sign(deflection) * live * full_scale, gripper_button(command[6:])])


# ---------------------------------------------------------------------------- intervention triggers

def deviation_evidence(intent, watched, stall_speed):
    """Instantaneous evidence in [0, 1] that the watched action is not what the operator would do.

    Direction: ``1 - cos`` of the angle between the translations (0 aligned, 1 at 90 degrees or more);
    stall: the watched action barely moves while the operator would; gripper: the two disagree
    (counts half, a wrong gripper alone is a milder worry). Only while the operator wants to move
    (> 5 cm/s) do direction and stall count: at a subgoal any small motion is fine.
    """
    u, w = intent[:3], watched[:3]
    wants_motion = jnp.linalg.norm(u) > 0.05
    moving = jnp.linalg.norm(w) > stall_speed
    direction = jnp.where(wants_motion & moving, jnp.clip(1.0 - jnp.dot(unit(u), unit(w)), 0.0, 1.0), 0.0)
    stall = stall_evidence(intent, watched, stall_speed)
    gripper = jnp.where(jnp.abs(intent[6] - watched[6]) > 0.5, 0.5, 0.0)
    return jnp.maximum(jnp.maximum(direction, stall), gripper)


def stall_evidence(intent, watched, stall_speed):
    """1 when the operator wants to move (> 5 cm/s) but the watched action is slower than
    ``stall_speed``; 0 otherwise. A stall-only trigger ignores wrong directions."""
    wants_motion = jnp.linalg.norm(intent[:3]) > 0.05
    return (wants_motion & (jnp.linalg.norm(watched[:3]) <= stall_speed)).astype(jnp.float32)


@struct.dataclass
class TriggerState:
    evidence: jax.Array      # EMA of the instantaneous evidence
    active: jax.Array        # intervening now
    active_steps: jax.Array  # consecutive steps active


def trigger_init() -> TriggerState:
    return TriggerState(evidence=jnp.float32(0.0), active=jnp.bool_(False), active_steps=jnp.int32(0))


def hysteresis(state: TriggerState, evidence_now, rate, on_threshold, off_threshold, min_active_steps,
               force=False):
    """Sparse intervention: smooth the evidence (EMA, ``rate`` per step); step in above
    ``on_threshold``, let go below ``off_threshold`` but not before ``min_active_steps`` (so the
    operator does not chatter). ``force`` keeps it active (teleoperation). Returns (state, active)."""
    evidence = state.evidence + rate * (evidence_now - state.evidence)
    keep = (evidence > off_threshold) | (state.active_steps < min_active_steps)
    active = jnp.where(state.active, keep, evidence > on_threshold) | force
    steps = jnp.where(active, state.active_steps + 1, 0).astype(jnp.int32)
    return TriggerState(evidence=evidence, active=active, active_steps=steps), active


def watched_action(a_policy, last_action, watch_executed):
    """What the operator judges: the policy's proposal, or the action the robot actually executed at
    the previous step (which, under blending, includes the operator's own correction)."""
    return jnp.where(watch_executed, last_action, a_policy)
