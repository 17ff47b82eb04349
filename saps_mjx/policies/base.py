"""What every policy stand-in is: the protocol, the action-chunk loop, and the observation it sees.

A policy is built for one scene (``Policy(scene)``) and runs inside the jitted controller step:

- ``init(params, key, obs, variant) -> state`` at the start of an episode,
- ``act(params, state, obs, key, variant, stage) -> (state, a_policy)`` every control step, where
  ``a_policy`` is a 7-D action (vx, vy, vz, wx, wy, wz, gripper 0 open .. 1 closed).

``Params`` is a pytree dataclass (sweeps vmap it; fields marked ``pytree_node=False`` are static);
``name`` is the registry name. Every shipped policy emits action chunks, as pi0.5 does: it predicts a
chunk of actions open-loop, executes the first ``exec_steps`` and predicts again.
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp

from scenes.base import Obs


def features(obs: Obs, row: dict) -> jax.Array:
    """The state observation a learned policy sees, flattened (the task row as numbers)."""
    task = [jnp.ravel(jnp.asarray(v, jnp.float32)) for _, v in sorted(row.items())]
    return jnp.concatenate([obs.tcp_pos, obs.tcp_quat, obs.fingers, jnp.ravel(obs.objects),
                            obs.joints, *task]).astype(jnp.float32)


class Policy(abc.ABC):
    """The protocol every policy stand-in follows (see the module docstring)."""

    name: str
    Params: type

    def __init__(self, scene):
        self.scene = scene

    @abc.abstractmethod
    def init(self, params, key: jax.Array, obs: Obs, variant: dict):
        """This episode's starting state."""

    @abc.abstractmethod
    def act(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        """``(state, a_policy)`` for this control step."""


class ChunkPolicy(Policy):
    """A policy that predicts action chunks: replans every ``params.exec_steps`` steps, or at once when
    the task reaches a new stage, and otherwise executes the next action of its chunk.

    Its state carries ``chunk`` (chunk_len, 7), ``index`` (the next action to execute) and the stage it
    planned for (:meth:`planned_stage`); ``init`` sets ``index = exec_steps`` so the first step plans.
    """

    @abc.abstractmethod
    def plan(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        """The state with a new chunk for ``stage``, its index reset to 0."""

    def planned_stage(self, state) -> jax.Array:
        return state.stage

    def act(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        # A new stage is a new instruction: replan at once rather than finish the old chunk.
        replan = (state.index >= params.exec_steps) | (self.planned_stage(state) != stage)
        state = jax.lax.cond(replan, lambda s: self.plan(params, s, obs, key, variant, stage), lambda s: s, state)
        return state.replace(index=state.index + 1), state.chunk[state.index]
