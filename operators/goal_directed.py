"""A noisy, goal-directed synthetic human operator.

The operator knows the true task (the scene's expert machine, fed with the true object position),
and commands a tcp velocity toward its current subgoal: full speed (capped at ``speed``, 0.2 m/s as
in the SAPS study) far from it, proportional within ``speed / gain`` of it. Its commands carry
direction noise (a Gaussian perturbation of the unit direction) and magnitude noise (log-normal),
and reach the robot ``delay_steps`` control steps late (reaction time).

When to intervene: the operator watches the policy's proposed action and accumulates evidence of
trouble -- the proposal points away from where the operator would go, the policy stalls while the
operator would move, or the gripper commands disagree -- in an exponential moving average. It becomes
active above ``on_threshold`` and idle again below ``off_threshold`` after at least
``min_active_steps`` (hysteresis, so it does not chatter). Idle means an exact zero command.
The teleoperation baseline is the same operator with ``always_active``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.geometry import clip_norm, toward, unit
from scenes.base import Obs, Phase, stage_row

MAX_DELAY = 16  # length of the reaction-delay buffer (static); delay_steps must be < this


@struct.dataclass
class OperatorParams:
    speed: float = 0.2              # m/s cap (SAPS: ~0.2 m/s for safety)
    gain: float = 5.0               # 1/s: proportional within 4 cm of the subgoal (stable with the delay)
    dir_noise: float = 0.25         # std of the Gaussian added to the unit direction
    mag_noise: float = 0.2          # std of the log of the speed factor
    delay_steps: int = 4            # reaction delay in control steps (200 ms at 20 Hz)
    evidence_rate: float = 0.15     # EMA rate of the trouble evidence per step
    on_threshold: float = 0.6
    off_threshold: float = 0.2
    min_active_steps: int = 10      # once active, stay so at least this long (0.5 s)
    stall_speed: float = 0.02       # m/s: a policy slower than this while the operator would move stalls
    always_active: bool = False     # teleoperation: never idle

    @classmethod
    def oracle(cls) -> "OperatorParams":
        """Noise-free, delay-free, always active: the upper bound used to check a scene is solvable."""
        return cls(dir_noise=0.0, mag_noise=0.0, delay_steps=0, always_active=True)


@struct.dataclass
class OperatorState:
    phase: Phase
    evidence: jax.Array
    active: jax.Array
    active_steps: jax.Array
    buffer: jax.Array  # (MAX_DELAY, 7): buffer[d] is the command issued d steps ago


def trouble(intent: jax.Array, a_policy: jax.Array, stall_speed) -> jax.Array:
    """Evidence in [0, 1] that the policy is not doing what the operator would do."""
    u, p = intent[:3], a_policy[:3]
    wants_motion = jnp.linalg.norm(u) > 0.05
    cos = jnp.sum(unit(u) * unit(p))
    # 0 when aligned, 0.5 at 60 degrees, 1 at 90 degrees or more.
    direction = jnp.where(wants_motion & (jnp.linalg.norm(p) > stall_speed), jnp.clip(1.0 - cos, 0.0, 1.0), 0.0)
    stall = (wants_motion & (jnp.linalg.norm(p) <= stall_speed)).astype(jnp.float32)
    gripper = 0.5 * (jnp.abs(intent[6] - a_policy[6]) > 0.5).astype(jnp.float32)
    return jnp.maximum(jnp.maximum(direction, stall), gripper)


def noisy(command: jax.Array, params: OperatorParams, key: jax.Array) -> jax.Array:
    """Direction and magnitude noise on the translation part; speed cap kept."""
    k_dir, k_mag = jax.random.split(key)
    v = command[:3]
    speed = jnp.linalg.norm(v)
    direction = unit(unit(v) + params.dir_noise * jax.random.normal(k_dir, (3,)))
    factor = jnp.exp(params.mag_noise * jax.random.normal(k_mag))
    v = clip_norm(direction * speed * factor, params.speed)
    return command.at[:3].set(jnp.where(speed > 0, v, 0.0))


class GoalDirectedOperator:
    name = "goal-directed"
    Params = OperatorParams

    def __init__(self, scene):
        self.scene = scene

    def init(self, params: OperatorParams, key: jax.Array, obs: Obs, variant: dict | None = None) -> OperatorState:
        return OperatorState(phase=Phase.start(), evidence=jnp.float32(0.0), active=jnp.bool_(False),
                             active_steps=jnp.int32(0), buffer=jnp.zeros((MAX_DELAY, 7)))

    def intent(self, params: OperatorParams, state: OperatorState, obs: Obs, variant: dict, stage):
        """What the operator would command now (noise-free), and its updated subgoal machine."""
        phase, target, grip = self.scene.expert(state.phase.follow(stage), obs, obs.objects,
                                                stage_row(variant["task"], stage))
        v = toward(target, obs.tcp_pos, params.gain, params.speed)
        return phase, jnp.concatenate([v, jnp.zeros(3), grip[None]])

    def act(self, params: OperatorParams, state: OperatorState, obs: Obs, a_policy: jax.Array,
            key: jax.Array, variant: dict, stage, last_action: jax.Array | None = None):
        phase, intent = self.intent(params, state, obs, variant, stage)
        evidence = state.evidence + params.evidence_rate * (trouble(intent, a_policy, params.stall_speed)
                                                            - state.evidence)
        stay = (evidence > params.off_threshold) | (state.active_steps < params.min_active_steps)
        active = jnp.where(state.active, stay, evidence > params.on_threshold) | params.always_active
        command = jnp.where(active, noisy(intent, params, key), 0.0)
        buffer = jnp.roll(state.buffer, 1, axis=0).at[0].set(command)
        delay = jnp.clip(params.delay_steps, 0, MAX_DELAY - 1)
        new = OperatorState(phase=phase, evidence=evidence, active=active,
                            active_steps=jnp.where(active, state.active_steps + 1, 0).astype(jnp.int32),
                            buffer=buffer)
        return new, buffer[delay]


def goal_directed_params(**overrides) -> OperatorParams:
    """Defaults with ``overrides``, refusing unknown fields and out-of-range delays (one line)."""
    fields = {f.name for f in dataclasses.fields(OperatorParams)}
    for k in overrides:
        if k not in fields:
            raise ValueError(f"operator.{k}: unknown parameter; allowed: {', '.join(sorted(fields))}")
    params = OperatorParams(**overrides)
    if not 0 <= int(params.delay_steps) < MAX_DELAY:
        raise ValueError(f"operator.delay_steps: must be an integer in [0, {MAX_DELAY - 1}], got {params.delay_steps}")
    return params
