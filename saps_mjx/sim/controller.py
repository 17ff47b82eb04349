"""The per-control-step function that every backend drives.

Everything between physics and metrics is one pure function of arrays,
``Controller.step(spec, state, sensordata) -> (state, command)``: observation -> policy (chunks) ->
synthetic operator -> arbitration -> end-effector controller -> metrics. The ``mjx`` and ``mjx-warp``
backends run it inside ``lax.scan`` with the physics in the same program; the ``mujoco`` (C engine),
``warp`` and ``host`` backends call its jitted, batched form once per control step, between physics
calls (:mod:`saps_mjx.backends.slots`). All of them therefore share every definition below.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.sim.arbitration import ACTIVITY_PARAM, ArbitrationContext, Method, arbitrate, human_active, method_flags
from saps_mjx.core.geometry import clip_norm, quat_integrate
from saps_mjx.scenes.base import Obs, TaskState, task_init, task_update

# Physics is called diverged when it produces non-finite sensors or implausible motion (MuJoCo's
# C engine silently resets a blown-up state, which shows up as the tcp jumping off its target).
MAX_OBJECT_SPEED = 5.0   # m/s
MAX_TRACKING_ERROR = 0.15  # m between the tcp and its commanded target
MAX_TARGET_LEAD = 0.05   # m: the target may not run further ahead of the tcp (anti wind-up)
# What the arm's operational-space controller accepts in one control step, per axis: robosuite's
# OSC_POSE defaults (output_max 0.05 m and 0.5 rad; robosuite/controllers/config/osc_pose.json), which
# LIBERO's Franka runs. A command beyond them is clipped, as that controller clips it.
OSC_MAX_TRANSLATION = 0.05  # m per control step
OSC_MAX_ROTATION = 0.5      # rad per control step


def osc_clipped(a_exec: jax.Array, dt) -> jax.Array:
    """The executed action (vx, vy, vz, wx, wy, wz, gripper) with each axis's per-step motion clipped to
    what the operational-space controller accepts; unchanged within the limits."""
    limit = jnp.asarray([OSC_MAX_TRANSLATION] * 3 + [OSC_MAX_ROTATION] * 3, a_exec.dtype) / dt
    motion = a_exec[:6]
    # The excess subtracted, not jnp.clip: within the limits it is zero, so the motion is the same bits
    excess = jnp.maximum(motion - limit, 0.0) - jnp.maximum(-limit - motion, 0.0)
    return jnp.concatenate([motion - excess, a_exec[6:]])


@struct.dataclass
class Metrics:
    done: jax.Array
    diverged: jax.Array
    steps: jax.Array         # control steps acted before the episode was done
    active_steps: jax.Array  # of those, steps with ||a_human[:6]|| > eps
    path: jax.Array          # tcp path length (m) until done
    alpha_sum: jax.Array
    last_tcp: jax.Array

    @classmethod
    def start(cls, tcp):
        f, i = jnp.float32(0.0), jnp.int32(0)
        return cls(done=jnp.bool_(False), diverged=jnp.bool_(False), steps=i, active_steps=i, path=f,
                   alpha_sum=f, last_tcp=tcp)


class KeyStream:
    """The streams an episode's key (:func:`saps_mjx.rollout.grid.episode_key`) is split into, one per purpose,
    as ``jax.random.fold_in(spec.key, KeyStream.NAME)``. Each purpose has its own stream so that drawing
    more for one never shifts another's numbers; the numbers are what every shipped result was drawn
    with, so changing one changes every episode."""
    RESET = 0       # the episode's start: the scene's jitter of every object (Scene.reset)
    EPISODE = 1     # once per episode: the policy's and the operator's initial draws (split in two)
    STEP = 2        # each control step, folded again with the step: the policy's and the operator's noise
    POPULATION = 3  # the operator drawn from the study's population (operators.populations.sample_spreads)


@struct.dataclass
class EpisodeSpec:
    """Everything that defines one episode; a batch of these is what a backend rolls out."""

    key: jax.Array
    variant: dict
    method: Method
    policy: object
    operator: object
    operator_type: jax.Array = 0  # index of the operator's type in its population (reporting only)


@struct.dataclass
class EpisodeState:
    t: jax.Array
    tcp_target: jax.Array
    quat_target: jax.Array
    last_action: jax.Array  # (7,) the action executed at the previous step (what a watching human sees)
    last_alpha: jax.Array   # the previous step's alpha (what a stateful arbitration rule filters)
    policy: object
    operator: object
    task: TaskState
    metrics: Metrics


def diverged(obs: Obs, tcp_target) -> jax.Array:
    """Non-finite sensors, a flying or fallen object, or a tcp far off its target."""
    speeds = jnp.linalg.norm(obs.object_vels, axis=-1)
    return (~obs.finite
            | jnp.any(speeds > MAX_OBJECT_SPEED)
            | (jnp.linalg.norm(obs.tcp_pos - tcp_target) > MAX_TRACKING_ERROR)
            | jnp.any(obs.objects[:, 2] < -0.05))


def observe(scene, variant, task: TaskState, m: Metrics, obs: Obs, t, tcp_target):
    """Fold one observation into the task progress and the metrics (divergence, path length).

    A diverged step never counts as progress: the task is only updated from sane physics.
    """
    diverged_now = diverged(obs, tcp_target)
    live = ~m.done
    updated = task_update(scene, variant, task, obs, t)
    task = jax.tree.map(lambda new, old: jnp.where(live & ~diverged_now, new, old), updated, task)
    finished = (task.stage >= variant["n_stages"]) | task.failed
    step = jnp.where(live & obs.finite, jnp.linalg.norm(obs.tcp_pos - m.last_tcp), 0.0)
    m = m.replace(
        done=m.done | finished | diverged_now,
        diverged=m.diverged | (live & diverged_now),
        path=m.path + jnp.nan_to_num(step),
        last_tcp=jnp.where(obs.finite, obs.tcp_pos, m.last_tcp),
    )
    return task, m


class Controller:
    """Scene + policy + operator, closed over as static structure; all data flows through args."""

    def __init__(self, scene, policy, operator, max_steps: int | None = None):
        self.scene, self.policy, self.operator = scene, policy, operator
        self.max_steps = max_steps or scene.horizon  # the longest episode (a study may scale the time limits)
        self.batched_programs = None  # its jitted batched pieces, made once while unchanged (backends/slots.py)

    def init(self, spec: EpisodeSpec, sensordata: jax.Array) -> EpisodeState:
        obs = self.scene.observe(sensordata)
        k_pol, k_op = jax.random.split(jax.random.fold_in(spec.key, KeyStream.EPISODE))
        tcp_target, quat_target = self.scene.start_target()
        return EpisodeState(t=jnp.int32(0), tcp_target=tcp_target, quat_target=quat_target,
                            last_action=jnp.zeros(7), last_alpha=jnp.float32(1.0),
                            policy=self.policy.init(spec.policy, k_pol, obs, spec.variant),
                            operator=self.operator.init(spec.operator, k_op, obs, spec.variant),
                            task=task_init(self.scene, spec.variant, obs), metrics=Metrics.start(obs.tcp_pos))

    def step(self, spec: EpisodeSpec, state: EpisodeState, sensordata: jax.Array):
        scene = self.scene
        obs = scene.observe(sensordata)
        task, metrics = observe(scene, spec.variant, state.task, state.metrics, obs, state.t, state.tcp_target)
        stage = jnp.minimum(task.stage, spec.variant["n_stages"] - 1)
        # Per-step keys depend only on (episode key, t): every method sees the same operator noise.
        k_step = jax.random.fold_in(jax.random.fold_in(spec.key, KeyStream.STEP), state.t)
        k_pol, k_op = jax.random.split(k_step)

        pol_state, a_policy = self.policy.act(spec.policy, state.policy, obs, k_pol, spec.variant, stage)
        ignores_human, forces_active = method_flags(spec.method)
        op_params = spec.operator.replace(always_active=spec.operator.always_active | forces_active)
        op_state, a_human = self.operator.act(op_params, state.operator, obs, a_policy, k_op, spec.variant, stage,
                                              state.last_action)
        a_human = jnp.where(ignores_human, 0.0, a_human)  # e.g. policy-only: no human in the loop
        context = ArbitrationContext(alpha=state.last_alpha, agreement=self.policy.agreement(pol_state),
                                     dt=jnp.float32(scene.ctrl_dt))
        a_exec, alpha = arbitrate(spec.method, a_policy, a_human, context)

        live = ~metrics.done
        a_exec = jnp.where(live, a_exec, 0.0)  # a finished episode holds still, gripper open
        a_exec = osc_clipped(jnp.nan_to_num(a_exec), scene.ctrl_dt)  # every method's, as the arm would
        active = human_active(a_human, spec.method.params[ACTIVITY_PARAM]) & live
        metrics = metrics.replace(steps=metrics.steps + live, active_steps=metrics.active_steps + active,
                                  alpha_sum=metrics.alpha_sum + jnp.where(live, alpha, 0.0))

        dt = scene.ctrl_dt
        tcp_now = jnp.where(obs.finite, obs.tcp_pos, state.tcp_target)
        tcp_target = scene.clip_target(state.tcp_target + a_exec[:3] * dt)
        tcp_target = tcp_now + clip_norm(tcp_target - tcp_now, MAX_TARGET_LEAD)
        quat_target = quat_integrate(state.quat_target, a_exec[3:6], dt)
        command = scene.command(tcp_target, quat_target, a_exec[6])
        new = EpisodeState(t=state.t + 1, tcp_target=tcp_target, quat_target=quat_target, last_action=a_exec,
                           last_alpha=alpha, policy=pol_state, operator=op_state, task=task, metrics=metrics)
        return new, command

    def finish(self, spec: EpisodeSpec, state: EpisodeState, sensordata: jax.Array) -> dict:
        """Final observation, then the per-episode results."""
        obs = self.scene.observe(sensordata)
        variant = spec.variant
        task, m = observe(self.scene, variant, state.task, state.metrics, obs, state.t, state.tcp_target)
        dt = self.scene.ctrl_dt
        steps = jnp.maximum(m.steps, 1)
        n_stages = variant["n_stages"]
        success = (task.stage >= n_stages) & ~m.diverged
        return {
            "success": success,
            "diverged": m.diverged,
            "stages_done": jnp.minimum(task.stage, n_stages),
            "n_stages": n_stages,
            # A failed episode counts as its full time limit (as the paper does for CALVIN).
            "completion_time_s": jnp.where(success, task.success_step * dt,
                                           jnp.minimum(variant["time_limit"], self.max_steps) * dt),
            "intervention_rate": m.active_steps / steps,
            "ee_path_m": m.path,
            "mean_alpha": m.alpha_sum / steps,
            "steps": m.steps,
        }

