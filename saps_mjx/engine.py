"""The per-control-step function that every backend drives.

Everything between physics and metrics is one pure function of arrays,
``Controller.step(spec, state, sensordata) -> (state, command)``: observation -> policy (chunks) ->
synthetic operator -> arbitration -> end-effector controller -> metrics. An MJX backend runs it
inside ``lax.scan``; the MuJoCo C-engine backend calls its jitted, batched form once per control
step between ``mujoco.rollout`` calls. Both therefore share every definition below.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.arbitration import POLICY, TELEOP, Method, arbitrate, human_active
from saps_mjx.geometry import clip_norm, quat_integrate
from scenes.base import Obs

# Physics is called diverged when it produces non-finite sensors or implausible motion (MuJoCo's
# C engine silently resets a blown-up state, which shows up as the tcp jumping off its target).
MAX_OBJECT_SPEED = 5.0   # m/s
MAX_TRACKING_ERROR = 0.15  # m between the tcp and its commanded target
MAX_TARGET_LEAD = 0.05   # m: the target may not run further ahead of the tcp (anti wind-up)


@struct.dataclass
class Metrics:
    done: jax.Array
    success: jax.Array
    diverged: jax.Array
    success_step: jax.Array
    steps: jax.Array         # control steps acted before the episode was done
    active_steps: jax.Array  # of those, steps with ||a_human[:6]|| > eps
    path: jax.Array          # tcp path length (m) until done
    alpha_sum: jax.Array
    last_tcp: jax.Array

    @classmethod
    def start(cls, tcp):
        f, i = jnp.float32(0.0), jnp.int32(0)
        return cls(done=jnp.bool_(False), success=jnp.bool_(False), diverged=jnp.bool_(False),
                   success_step=jnp.int32(-1), steps=i, active_steps=i, path=f, alpha_sum=f, last_tcp=tcp)


@struct.dataclass
class EpisodeSpec:
    """Everything that defines one episode; a batch of these is what a backend rolls out."""

    key: jax.Array
    variant: dict
    method: Method
    policy: object
    operator: object


@struct.dataclass
class EpisodeState:
    t: jax.Array
    tcp_target: jax.Array
    quat_target: jax.Array
    policy: object
    operator: object
    metrics: Metrics


def observe_metrics(scene, m: Metrics, obs: Obs, t, tcp_target) -> Metrics:
    """Fold one observation into the metrics: success, divergence, path length."""
    diverged_now = (~obs.finite
                    | (jnp.linalg.norm(obs.obj_vel) > MAX_OBJECT_SPEED)
                    | (jnp.linalg.norm(obs.tcp_pos - tcp_target) > MAX_TRACKING_ERROR)
                    | (obs.obj_pos[2] < -0.05))
    success_now = scene.success(obs) & ~diverged_now
    live = ~m.done
    step = jnp.where(live & obs.finite, jnp.linalg.norm(obs.tcp_pos - m.last_tcp), 0.0)
    return m.replace(
        done=m.done | success_now | diverged_now,
        success=m.success | (live & success_now),
        diverged=m.diverged | (live & diverged_now),
        success_step=jnp.where(live & success_now, t, m.success_step).astype(jnp.int32),
        path=m.path + jnp.nan_to_num(step),
        last_tcp=jnp.where(obs.finite, obs.tcp_pos, m.last_tcp),
    )


class Controller:
    """Scene + policy + operator, closed over as static structure; all data flows through args."""

    def __init__(self, scene, policy, operator):
        self.scene, self.policy, self.operator = scene, policy, operator

    def init(self, spec: EpisodeSpec, sensordata: jax.Array) -> EpisodeState:
        obs = self.scene.observe(sensordata)
        k_pol, k_op = jax.random.split(jax.random.fold_in(spec.key, 1))
        tcp_target, quat_target = self.scene.start_target()
        return EpisodeState(t=jnp.int32(0), tcp_target=tcp_target, quat_target=quat_target,
                            policy=self.policy.init(spec.policy, k_pol, obs),
                            operator=self.operator.init(spec.operator, k_op, obs),
                            metrics=Metrics.start(obs.tcp_pos))

    def step(self, spec: EpisodeSpec, state: EpisodeState, sensordata: jax.Array):
        scene = self.scene
        obs = scene.observe(sensordata)
        metrics = observe_metrics(scene, state.metrics, obs, state.t, state.tcp_target)
        # Per-step keys depend only on (episode key, t): every method sees the same operator noise.
        k_step = jax.random.fold_in(jax.random.fold_in(spec.key, 2), state.t)
        k_pol, k_op = jax.random.split(k_step)

        pol_state, a_policy = self.policy.act(spec.policy, state.policy, obs, k_pol)
        kind = spec.method.kind
        op_params = spec.operator.replace(always_active=spec.operator.always_active | (kind == TELEOP))
        op_state, a_human = self.operator.act(op_params, state.operator, obs, a_policy, k_op)
        a_human = jnp.where(kind == POLICY, 0.0, a_human)  # policy-only: no human in the loop
        a_exec, alpha = arbitrate(spec.method, a_policy, a_human)

        live = ~metrics.done
        a_exec = jnp.where(live, a_exec, 0.0)  # a finished episode holds still, gripper open
        a_exec = jnp.nan_to_num(a_exec)
        active = human_active(a_human, spec.method.eps) & live
        metrics = metrics.replace(steps=metrics.steps + live, active_steps=metrics.active_steps + active,
                                  alpha_sum=metrics.alpha_sum + jnp.where(live, alpha, 0.0))

        dt = scene.ctrl_dt
        tcp_now = jnp.where(obs.finite, obs.tcp_pos, state.tcp_target)
        tcp_target = scene.clip_target(state.tcp_target + a_exec[:3] * dt)
        tcp_target = tcp_now + clip_norm(tcp_target - tcp_now, MAX_TARGET_LEAD)
        quat_target = quat_integrate(state.quat_target, a_exec[3:6], dt)
        command = scene.command(tcp_target, quat_target, a_exec[6])
        new = EpisodeState(t=state.t + 1, tcp_target=tcp_target, quat_target=quat_target,
                           policy=pol_state, operator=op_state, metrics=metrics)
        return new, command

    def finish(self, spec: EpisodeSpec, state: EpisodeState, sensordata: jax.Array) -> dict:
        """Final observation, then the per-episode results."""
        obs = self.scene.observe(sensordata)
        m = observe_metrics(self.scene, state.metrics, obs, state.t, state.tcp_target)
        dt, horizon = self.scene.ctrl_dt, self.scene.horizon
        steps = jnp.maximum(m.steps, 1)
        return {
            "success": m.success,
            "diverged": m.diverged,
            # A failed episode counts as the full horizon (as the paper does for CALVIN).
            "completion_time_s": jnp.where(m.success, m.success_step * dt, horizon * dt),
            "intervention_rate": m.active_steps / steps,
            "ee_path_m": m.path,
            "mean_alpha": m.alpha_sum / steps,
            "steps": m.steps,
        }

