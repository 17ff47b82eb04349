"""Small pure building blocks of synthetic operators (jnp only, so every one of them vmaps).

A synthetic operator is a pipeline of these blocks, assembled in :mod:`saps_mjx.operators.composable`:

    perception (true state | camera estimate) -> intent (proportional | minimum-jerk | Fitts
    submovements with stop-and-look pauses) -> noise (direction | Gaussian | Ornstein-Uhlenbeck |
    depth | signal-dependent) -> corruption (random | bursty Markov) -> interface (keyboard |
    gamepad) -> gate by the intervention trigger (always | deviation | stall | watching the executed
    action | persistent; released when the evidence falls, or on progress after test releases) -> lag
    (repeat the previous command) -> reaction delay (ring buffer).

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

from saps_mjx.core.geometry import clip_norm, unit

MAX_DELAY = 16  # ring buffer length, static: 0.8 s at 20 Hz, twice the slowest population delay


# ----------------------------------------------------------------------------------------- perception
# A person steering from the agentview image reads where things are in the image plane well and
# judges distance along the line of sight poorly (the SAPS paper: "limited depth perception from
# camera observations, making it harder to judge object distance, gripper alignment, and contact
# timing"); next to the gripper the judgement is relative (gripper and object in one glance) and
# much better. The operator sees the robot itself (tcp, fingers) as it is.

def view_error(key, shape, depth_std, lateral_std, axis):
    """Gaussian position errors of ``shape + (3,)``: ``depth_std`` along the unit viewing ``axis``,
    ``lateral_std`` per axis across it (in the image plane)."""
    k_depth, k_lat = jax.random.split(key)
    a = unit(axis)
    lateral = lateral_std * jax.random.normal(k_lat, shape + (3,))
    lateral = lateral - jnp.sum(lateral * a, axis=-1, keepdims=True) * a
    return depth_std * jax.random.normal(k_depth, shape + (1,)) * a + lateral


def near_factor(objects, tcp, near_sight_m, near_error):
    """Per object, the fraction of the far-view error left: ``near_error`` with the gripper at the
    object, rising linearly to 1 at ``near_sight_m`` away and beyond."""
    gap = jnp.linalg.norm(objects - tcp, axis=-1)
    return near_error + (1.0 - near_error) * jnp.clip(gap / near_sight_m, 0.0, 1.0)


def camera_estimate(objects, tcp, bias, noise_std, axis, near_sight_m, near_error, key):
    """Where the operator believes the objects are: the truth plus its per-episode ``bias`` (drawn
    once with :func:`view_error`) and a fresh depth error of ``noise_std`` along the viewing axis,
    both scaled by :func:`near_factor`."""
    flicker = noise_std * jax.random.normal(key, objects.shape[:-1] + (1,)) * unit(axis)
    return objects + near_factor(objects, tcp, near_sight_m, near_error)[:, None] * (bias + flicker)


def judged_intent(target, pos, gain, speed, tolerance):
    """What the operator judges the robot's motion against: the proportional direction to its
    subgoal, zero within ``tolerance`` of it (it does not object to an offset it cannot resolve)."""
    far = jnp.linalg.norm(target - pos) > tolerance
    return jnp.where(far, proportional_intent(target, pos, gain, speed), 0.0)


# --------------------------------------------------------------------------------------------- intent

def proportional_intent(target, pos, gain, speed):
    """Velocity ``gain * (target - pos)``, its norm capped at ``speed``: full speed far away,
    proportional within ``speed / gain`` of the subgoal (4 cm for the defaults 0.2 m/s, 5 /s)."""
    return clip_norm(gain * (target - pos), speed)


# Flash & Hogan 1985: the peak speed of a minimum-jerk movement is 1.875 * distance / duration.
MIN_JERK_PEAK = 1.875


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
                         duration=jnp.maximum(MIN_JERK_PEAK * distance / speed, dt), started=jnp.bool_(True))
    kept = state.replace(goal=target)
    st = jax.tree.map(lambda a, b: jnp.where(restart, a, b), fresh, kept)
    v = _track_min_jerk(st.start, st.goal, st.elapsed, st.duration, pos, gain, speed)
    return st.replace(elapsed=st.elapsed + dt), v


def _track_min_jerk(start, end, elapsed, duration, pos, gain, speed):
    """The planned velocity of the minimum-jerk path ``start -> end`` at ``elapsed`` plus ``gain``
    times the lag behind its planned point, capped at ``speed``."""
    s = jnp.clip(elapsed / duration, 0.0, 1.0)
    delta = end - start
    planned = start + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    planned_vel = delta / duration * (30 * s**2 - 60 * s**3 + 30 * s**4)
    return clip_norm(planned_vel + gain * (planned - pos), speed)


# Fitts' effective width (MacKenzie 1992): a movement to a target of width W lands with a spread
# whose std is W / 4.133 (96 % of the hits inside W) when the speed-accuracy trade-off holds.
EFFECTIVE_WIDTH_STDS = 4.133


def fitts_time(distance, width, intercept, throughput):
    """Fitts' law, Shannon form (MacKenzie 1992): ``intercept + log2(D / W + 1) / throughput`` s."""
    return intercept + jnp.log2(distance / width + 1.0) / throughput


@struct.dataclass
class SubmovementState:
    start: jax.Array     # (3,) where the current submovement began
    goal: jax.Array      # (3,) the subgoal it was planned for
    error: jax.Array     # (3,) its endpoint error: it aims at goal + error
    elapsed: jax.Array   # s since it began
    duration: jax.Array  # s its Fitts movement time
    looked: jax.Array    # the stop-and-look after it has been decided
    pause: jax.Array     # control steps of stop-and-look left
    started: jax.Array   # False until the first subgoal is seen


def submovement_init() -> SubmovementState:
    z = jnp.zeros(3)
    return SubmovementState(start=z, goal=z, error=z, elapsed=jnp.float32(0.0), duration=jnp.float32(1.0),
                            looked=jnp.bool_(True), pause=jnp.int32(0), started=jnp.bool_(False))


def at_rest(state: SubmovementState):
    """The hand is between submovements: the last one is over, or the operator stops to look."""
    return (state.elapsed >= state.duration) | (state.pause > 0)


def submovement_intent(state: SubmovementState, target, pos, *, gain, speed, jump, width, intercept, throughput,
                       pause_prob, pause_steps, restart, dt, key):
    """Aimed submovements (Meyer et al. 1988) timed by Fitts' law, each a minimum-jerk segment.

    A submovement from ``pos`` to ``target`` takes ``fitts_time(D, width, intercept, throughput)``
    (no less than a minimum-jerk movement whose peak is ``speed``) and aims at the target plus an
    endpoint error of std ``width / 4.133`` per axis, so far moves are fast and fine alignment slow.
    It is open loop (ballistic: feedback within it would overshoot through the reaction delay);
    after it the hand homes in on its aim point at ``gain`` (Woodworth's two components: an
    impulse, then visually guided homing). When it is over, the operator stops to look with
    probability ``pause_prob`` for ``pause_steps`` control steps (move-and-wait, Ferrell 1965);
    then, if the hand is more than ``width / 2`` from the target, a corrective submovement starts
    from where it is. A new submovement also starts when the subgoal jumps by
    more than ``jump`` (not during a pause), and on every step with ``restart`` (an idle operator
    plans from where the robot is when it steps in). Returns (state, velocity); zero while paused.
    """
    k_aim, k_pause = jax.random.split(key)
    over = state.started & (state.elapsed >= state.duration)
    look = over & ~state.looked
    pause = jnp.where(look & (jax.random.uniform(k_pause) < pause_prob), pause_steps,
                      jnp.maximum(state.pause - 1, 0)).astype(jnp.int32)
    moving_on = (pause == 0) & ((jnp.linalg.norm(target - state.goal) > jump)
                                | (over & (jnp.linalg.norm(target - pos) > width / 2)))
    new = ~state.started | restart | moving_on
    distance = jnp.linalg.norm(target - pos)
    duration = jnp.maximum(jnp.maximum(fitts_time(distance, width, intercept, throughput),
                                       MIN_JERK_PEAK * distance / speed), dt)
    fresh = SubmovementState(start=pos, goal=target, error=width / EFFECTIVE_WIDTH_STDS * jax.random.normal(k_aim, (3,)),
                             elapsed=jnp.float32(0.0), duration=duration, looked=jnp.bool_(False),
                             pause=pause, started=jnp.bool_(True))
    # small drifts of the subgoal (it follows the tcp in some phases) move the aim with it
    kept = state.replace(goal=jnp.where(jnp.linalg.norm(target - state.goal) > jump, state.goal, target),
                         looked=state.looked | look, pause=pause)
    st = jax.tree.map(lambda a, b: jnp.where(new, a, b), fresh, kept)
    homing = jnp.where(st.elapsed >= st.duration, gain, 0.0)
    v = _track_min_jerk(st.start, st.goal + st.error, st.elapsed, st.duration, pos, homing, speed)
    v = jnp.where(st.pause > 0, 0.0, v)
    return st.replace(elapsed=st.elapsed + jnp.where(st.pause > 0, 0.0, dt)), v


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


def signal_dependent_noise(v, cv, std, key):
    """Motor noise whose spread grows with the command (Harris & Wolpert 1998; van Beers et al. 2004):
    per axis a Gaussian of std ``cv * |v| + std``; a hand at rest (zero command) adds none."""
    noisy = v + (cv * jnp.linalg.norm(v) + std) * jax.random.normal(key, v.shape)
    return jnp.where(jnp.linalg.norm(v) > 0, noisy, 0.0)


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


def keyboard(command, key_speed, press_threshold, keys_at_once=3):
    """Keys held for whole control steps: per motion axis ``-key_speed``, 0 or ``+key_speed``, pressed
    when the wanted velocity along that axis exceeds ``press_threshold`` m/s; gripper a button.

    At most ``keys_at_once`` translation keys are held, those of the axes wanted fastest: 1 moves one
    axis at a time, the straight-line staircase of keyboard teleoperation (LIBERO issue #128); 3
    holds every key that is wanted."""
    motion = command[:6]
    pressed = jnp.abs(motion) > press_threshold
    pressed = pressed.at[:3].set(pressed[:3] & (_rank_by_size(motion[:3]) < keys_at_once))
    motion = jnp.where(pressed, jnp.sign(motion) * key_speed, 0.0)
    return jnp.concatenate([motion, gripper_button(command[6:])])


def _rank_by_size(x):
    """Each element's rank by decreasing magnitude (0 = largest; ties go to the lower index)."""
    a = jnp.abs(x)
    i = jnp.arange(x.shape[-1])
    ahead = (a[None, :] > a[:, None]) | ((a[None, :] == a[:, None]) & (i[None, :] < i[:, None]))
    return jnp.sum(ahead, axis=-1)


def gamepad(command, full_scale, dead_zone, dead_zone_skill=0.0):
    """Analogue sticks: the wanted velocity is a deflection ``command / full_scale`` in [-1, 1]
    (saturated); deflections within ``dead_zone`` read 0, the rest is rescaled so that the edge of the
    dead zone reads 0 and full deflection reads ``full_scale``. Gripper a button.

    ``dead_zone_skill`` is how much of the dead zone the hand pushes through before the wanted
    deflection: 0 a naive push (small wanted speeds are lost), 1 a person who has felt where the
    robot starts to move (the wanted speed comes out, however small)."""
    deflection = jnp.clip(command[:6] / full_scale, -1.0, 1.0)
    push = dead_zone_skill * dead_zone
    deflection = jnp.sign(deflection) * (push + (1.0 - push) * jnp.abs(deflection))
    live = jnp.maximum(jnp.abs(deflection) - dead_zone, 0.0) / (1.0 - dead_zone)
    return jnp.concatenate([jnp.sign(deflection) * live * full_scale, gripper_button(command[6:])])


# ---------------------------------------------------------------------------- intervention triggers

def deviation_evidence(intent, watched, stall_speed, still_long=True):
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
    stall = stall_evidence(intent, watched, stall_speed, still_long)
    gripper = jnp.where(jnp.abs(intent[6] - watched[6]) > 0.5, 0.5, 0.0)
    return jnp.maximum(jnp.maximum(direction, stall), gripper)


def stall_evidence(intent, watched, stall_speed, still_long=True):
    """1 when the operator wants to move (> 5 cm/s) but the watched action is slower than
    ``stall_speed`` (and, with ``still_long``, has been for longer than the operator's patience);
    0 otherwise. A stall-only trigger ignores wrong directions."""
    wants_motion = jnp.linalg.norm(intent[:3]) > 0.05
    return (wants_motion & (jnp.linalg.norm(watched[:3]) <= stall_speed) & still_long).astype(jnp.float32)


def still_steps(count, watched, stall_speed):
    """Consecutive control steps the watched action has been slower than ``stall_speed``."""
    return jnp.where(jnp.linalg.norm(watched[:3]) <= stall_speed, count + 1, 0).astype(jnp.int32)


@struct.dataclass
class TriggerState:
    evidence: jax.Array      # EMA of the instantaneous evidence
    active: jax.Array        # intervening now (under the progress release, also during a test release)
    active_steps: jax.Array  # consecutive steps active
    still_steps: jax.Array   # consecutive steps the watched robot has been still (see still_steps)
    test_steps: jax.Array    # progress release: control steps into the test release under way (0: none)
    test_start: jax.Array    # (3,) progress release: where the gripper was when that test began
    test_failed: jax.Array   # progress release: a test failed since the operator's subgoal last moved on


def trigger_init() -> TriggerState:
    return TriggerState(evidence=jnp.float32(0.0), active=jnp.bool_(False), active_steps=jnp.int32(0),
                        still_steps=jnp.int32(0), test_steps=jnp.int32(0), test_start=jnp.zeros(3),
                        test_failed=jnp.bool_(False))


def hysteresis(state: TriggerState, evidence_now, rate, on_threshold, off_threshold, min_active_steps,
               force=False, can_release=True):
    """Sparse intervention: smooth the evidence (EMA, ``rate`` per step); step in above
    ``on_threshold``, let go below ``off_threshold`` but not before ``min_active_steps`` (so the
    operator does not chatter) and only when ``can_release`` (e.g. the hand is at rest between two
    submovements: a person finishes a movement before letting go). ``force`` keeps it active
    (teleoperation). Returns (state, active)."""
    evidence = state.evidence + rate * (evidence_now - state.evidence)
    keep = (evidence > off_threshold) | (state.active_steps < min_active_steps) | jnp.logical_not(can_release)
    active = jnp.where(state.active, keep, evidence > on_threshold) | force
    steps = jnp.where(active, state.active_steps + 1, 0).astype(jnp.int32)
    return state.replace(evidence=evidence, active=active, active_steps=steps), active


def closing_speed(target, start, pos, elapsed_s):
    """m/s at which the gripper closed on ``target`` while it moved from ``start`` to ``pos`` in
    ``elapsed_s``: the fall of its distance to ``target`` (the subgoal as the operator sees it now, at
    both ends, so a subgoal that jumps or flickers between two looks is no motion) over the time;
    negative when it went away. The same quantity a watch-and-flag fit reads off a trace
    (:func:`saps_mjx.core.trace_statistics.closing_speeds`)."""
    fall = jnp.linalg.norm(target - start, axis=-1) - jnp.linalg.norm(target - pos, axis=-1)
    return fall / jnp.maximum(elapsed_s, 1e-9)


def progress_hysteresis(state: TriggerState, evidence_now, rate, on_threshold, min_active_steps, test_steps,
                        release_speed, region_m, target, pos, tolerance, dt, settle_steps=0, force=False,
                        can_test=True, moved_on=False, trouble_once_off=False):
    """Release on progress, with test releases (supervisory control: the operator steps in, then lets
    go briefly to watch whether the automation carries on, Sheridan 1992; reliance follows the
    automation's observed performance, Lee & See 2004).

    The evidence is smoothed (EMA, ``rate``) as in :func:`hysteresis`, and the operator steps in when
    it exceeds ``on_threshold``. Once it has been in for ``min_active_steps``, at the end of a movement
    (``can_test``: the hand at rest, or the gripper in the hand-off region; or ``moved_on``: its
    subgoal moved on), it makes a *test release*: it issues nothing and watches. Its hand is off at
    the robot ``settle_steps`` later (the operator's reaction delay, which the delay block puts on its
    output); from then it watches ``test_steps`` control steps. A test ends early, the operator back
    in at once, when the evidence exceeds ``on_threshold`` again (renewed trouble). At its end the
    operator lets go for good if the robot made progress on its own: the gripper closed on the
    operator's subgoal (``target``, as it perceives it) faster than ``release_speed`` m/s over those
    steps (:func:`closing_speed`), or it is in the hand-off region, within ``region_m`` plus the
    operator's perception ``tolerance`` of the subgoal; otherwise it steps back in. After a failed
    test it steers on to its subgoal and tests again only once the subgoal has moved on (its reliance
    on this automation, here, has dropped); after a release it steps in again only on renewed
    evidence (``on_threshold``). ``force`` keeps it in and never tests (teleoperation).
    ``trouble_once_off``: renewed trouble ends a test only once the hand is off at the robot (the
    test's step count past ``settle_steps``, the moment the progress check starts from); before that
    the operator keeps watching (False: trouble counts from the test's first step, the rule before it).

    Returns (state, active, testing): ``active`` the operator is engaged (in, or testing), ``testing``
    its hand is off for a test release (its command must be zero this step)."""
    force, can_test, moved_on, once_off = (jnp.asarray(x, jnp.bool_)
                                           for x in (force, can_test, moved_on, trouble_once_off))  # ~ is logical
    evidence = state.evidence + rate * (evidence_now - state.evidence)
    trouble = evidence > on_threshold
    was_testing = state.active & (state.test_steps > 0)
    watched = state.test_steps - settle_steps  # steps watched with the hand off at the robot
    # renewed trouble that ends a test: from its first step, or (trouble_once_off) once the hand is off
    renewed = trouble & (~once_off | (watched > 0))
    progress = (closing_speed(target, state.test_start, pos, watched * dt) > release_speed) | \
        (jnp.linalg.norm(target - pos) <= region_m + tolerance)
    test_over = was_testing & ~renewed & (watched >= test_steps)
    released = test_over & progress & ~force
    resumed = was_testing & (renewed | force | (test_over & ~released))
    failed = (state.test_failed & ~moved_on & state.active & ~released) | resumed
    begin = state.active & ~was_testing & (state.active_steps >= min_active_steps) & ~force & \
        (moved_on | (can_test & ~state.test_failed))
    testing = (was_testing & ~test_over & ~resumed) | begin
    active = jnp.where(state.active, ~released, trouble) | force
    steps = jnp.where(active, jnp.where(resumed, 1, state.active_steps + 1), 0).astype(jnp.int32)
    count = jnp.where(testing, state.test_steps + 1, 0).astype(jnp.int32)
    # where the gripper is when the hand is off at the robot: the start of what the test watches
    off_now = testing & (count - 1 == settle_steps)
    new = state.replace(evidence=evidence, active=active, active_steps=steps, test_steps=count,
                        test_start=jnp.where(off_now, pos, state.test_start), test_failed=failed & active)
    return new, active, testing


def watched_action(a_policy, last_action, watch_executed):
    """What the operator judges: the policy's proposal, or the action the robot actually executed at
    the previous step (which, under blending, includes the operator's own correction)."""
    return jnp.where(watch_executed, last_action, a_policy)


# ------------------------------------------------------------------------------ adaptation to the rule

# A choice: the gain rises at most tenfold, where a device's cap has long stopped it anyway.
MAX_COMPENSATION = 10.0

def resistance(previous_command, executed, rate, state):
    """An EMA (rate ``rate`` per step) of how much of the operator's last command the robot failed to
    carry out: 1 - (the executed motion's part along the command) / |command|, clipped to [0, 1]; it
    holds still while the operator issues nothing (nothing to judge)."""
    c = previous_command[:3]
    c2 = jnp.sum(c * c)
    progress = jnp.clip(jnp.sum(executed[:3] * c) / jnp.maximum(c2, 1e-12), 0.0, 1.0)
    return jnp.where(c2 > 1e-12, (1.0 - rate) * state + rate * (1.0 - progress), state)


def blend_weight_evidence(state, delivered, executed, proposal, rate):
    """EMAs (rate ``rate`` per step) of the two least-squares terms of how the robot's last motion
    splits between the operator's command and the policy's proposal, on the translation: with
    executed = u + alpha (p - u), ``((e - u) . (p - u), |p - u|^2)``. It holds still while the operator
    issues nothing (nothing of its own to attribute), as :func:`resistance` does."""
    u, e, p = delivered[:3], executed[:3], proposal[:3]
    d = p - u
    new = (1.0 - rate) * state + rate * jnp.stack([jnp.sum((e - u) * d), jnp.sum(d * d)])
    return jnp.where(jnp.sum(u * u) > 0, new, state)


def command_authority(evidence):
    """The share of the robot's motion the operator's command accounted for, 1 - alpha from
    :func:`blend_weight_evidence`'s terms, in [0, 1]; 1 before there is any evidence."""
    num, den = evidence[0], evidence[1]
    alpha = jnp.where(den > 0, jnp.clip(num / jnp.where(den > 0, den, 1.0), 0.0, 1.0), 0.0)
    return 1.0 - alpha


def authority_hold_steps(min_active_steps, authority, max_factor=MAX_COMPENSATION):
    """The hold before a test release when the command has ``authority``: ``min_active_steps`` divided by
    it, at most ``max_factor`` times as long, in whole steps; exactly ``min_active_steps`` at full authority."""
    steps = jnp.ceil(min_active_steps / jnp.maximum(authority, 1.0 / max_factor))
    return jnp.where(authority >= 1.0, min_active_steps, steps.astype(jnp.int32))


def compensate(command, resisted, adapt, saturation):
    """The crossover model's adjustment (McRuer & Jex 1967): where the controlled system carries out
    only a share 1 - ``resisted`` of the command, the operator's gain rises by its inverse, up to the
    device's ``saturation`` speed; ``adapt`` in [0, 1] is how fully (0: not at all)."""
    gain = 1.0 / jnp.maximum(1.0 - adapt * resisted, 1.0 / MAX_COMPENSATION)
    v = clip_norm(command[:3] * gain, jnp.maximum(saturation, jnp.linalg.norm(command[:3])))  # never below what it was
    return jnp.where(adapt > 0, command.at[:3].set(v), command)  # exactly the command when it does not adapt
