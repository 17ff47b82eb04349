"""The person in the operator's place: a command set from outside each step (driving), or a flag
beside what the operator model judges (watch and flag)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.scenes.base import Phase, stage_row

@struct.dataclass
class ExternalParams:
    """The external operator has no parameters of its own; ``always_active`` is there because the
    controller sets it for methods that force the operator active (a person's command is as given)."""

    always_active: jax.Array = False


@struct.dataclass
class ExternalState:
    command: jax.Array        # (7,) the person's command for the coming step, set from outside
    policy_action: jax.Array  # (7,) what the policy proposed at the latest step (the operator is shown it)


class ExternalOperator:
    """An operator whose command is read from its own state: whoever steps the controller writes
    :attr:`ExternalState.command` before each step. It also keeps the policy's action it was shown,
    so the driver can record what the policy proposed."""

    def __init__(self, scene):
        self.scene = scene

    def init(self, params, key, obs, variant) -> ExternalState:
        return ExternalState(command=jnp.zeros(7, jnp.float32), policy_action=jnp.zeros(7, jnp.float32))

    def act(self, params, state: ExternalState, obs, a_policy, key, variant, stage, last_action):
        return state.replace(policy_action=jnp.asarray(a_policy, jnp.float32)), state.command


@struct.dataclass
class WatchState(ExternalState):
    phase: Phase = None      # the scene's expert machine, run on the true state as the operator model runs it
    tcp: jax.Array = None    # (3,) where the gripper was when the step began
    objects: jax.Array = None  # (n_objects, 3) where the objects were then
    subgoal: jax.Array = None  # (3,) the expert machine's subgoal then: what the operator would steer to
    grip: jax.Array = None     # its gripper command then (0 open, 1 closed)


class WatchOperator(ExternalOperator):
    """The operator of a watch-and-flag episode: it never commands (its command is zero, and the
    ``policy`` method ignores it anyway) and records, per step, what the operator model would judge
    the robot's motion against: the gripper, the objects and the subgoal of the scene's expert
    machine on the true state (the model's camera perception is left out: the fit asks where the
    person's thresholds lie, not how well they saw)."""

    def init(self, params, key, obs, variant) -> WatchState:
        base = super().init(params, key, obs, variant)
        return WatchState(command=base.command, policy_action=base.policy_action, phase=Phase.start(),
                          tcp=jnp.asarray(obs.tcp_pos, jnp.float32), objects=jnp.asarray(obs.objects, jnp.float32),
                          subgoal=jnp.asarray(obs.tcp_pos, jnp.float32), grip=jnp.float32(0.0))

    def act(self, params, state: WatchState, obs, a_policy, key, variant, stage, last_action):
        phase, target, grip = self.scene.expert(state.phase.follow(stage), obs, obs.objects,
                                                stage_row(variant["task"], stage))
        return (state.replace(policy_action=jnp.asarray(a_policy, jnp.float32), phase=phase,
                              tcp=jnp.asarray(obs.tcp_pos, jnp.float32), objects=jnp.asarray(obs.objects, jnp.float32),
                              subgoal=jnp.asarray(target, jnp.float32), grip=jnp.asarray(grip, jnp.float32)),
                jnp.zeros(7, jnp.float32))


