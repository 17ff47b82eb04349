"""What every policy stand-in is: the protocol, the action-chunk loop, and the observation it sees.

A policy is built for one scene (``Policy(scene)``) and runs inside the jitted controller step:

- ``init(params, key, obs, variant) -> state`` at the start of an episode,
- ``act(params, state, obs, key, variant, stage) -> (state, a_policy)`` every control step, where
  ``a_policy`` is a 7-D action (vx, vy, vz, wx, wy, wz, gripper 0 open .. 1 closed).

``Params`` is a pytree dataclass (sweeps vmap it) whose fields are declared with
:func:`saps_mjx.core.parameters.param` (static ones are not pytree leaves);
``name`` is the registry name. Every shipped policy emits action chunks, as pi0.5 does: it predicts a
chunk of actions open-loop, executes the first ``exec_steps`` and predicts again. At each replan it
records how well the new chunk agrees with what the old one still planned (:func:`chunk_agreement`),
the policy's own confidence that the ``chunk-agreement`` arbitration rule reads.
"""

from __future__ import annotations

import abc

import jax
import jax.numpy as jnp

from saps_mjx.sim.arbitration import MOTION, vector_cosine
from saps_mjx.scenes.base import Obs
from saps_mjx.core.errors import UserError


def features(obs: Obs, row: dict) -> jax.Array:
    """The state observation a learned policy sees, flattened (the task row as numbers)."""
    task = [jnp.ravel(jnp.asarray(v, jnp.float32)) for _, v in sorted(row.items())]
    return jnp.concatenate([obs.tcp_pos, obs.tcp_quat, obs.fingers, jnp.ravel(obs.objects),
                            obs.joints, *task]).astype(jnp.float32)


def chunk_agreement(old_chunk: jax.Array, index, new_chunk: jax.Array) -> jax.Array:
    """How well a new chunk agrees with the old one over their overlapping steps: the cosine between
    the new chunk's motion and the old chunk's not-yet-executed motion (its actions from ``index``
    on), step for step, flattened; in [-1, 1], and 0 (no evidence) without overlap or motion."""
    steps = index + jnp.arange(new_chunk.shape[0])
    overlap = (steps < old_chunk.shape[0])[:, None]
    old = jnp.where(overlap, old_chunk[jnp.minimum(steps, old_chunk.shape[0] - 1), MOTION], 0.0)
    new = jnp.where(overlap, new_chunk[:, MOTION], 0.0)
    return vector_cosine(old.ravel(), new.ravel())


def check_exec_steps(exec_steps: int, chunk_len: int) -> None:
    """A chunk policy executes at most the whole chunk before replanning."""
    if exec_steps > chunk_len:
        raise UserError(f"policy.exec_steps: must be <= the chunk length {chunk_len}, got {exec_steps}")


class Policy(abc.ABC):
    """The protocol every policy stand-in follows (see the module docstring)."""

    name: str
    Params: type

    def __init__(self, scene):
        self.scene = scene

    @classmethod
    def check_combination(cls, params) -> None:
        """Refuse combinations of parameters the policy cannot run (one-line ValueError)."""

    @classmethod
    def fixed_assumptions(cls) -> tuple:
        """The policy's behavioural constants that are not parameters (e.g. a camera model baked into its
        weights), as ``(field, value, what, source)``: listed in every report's provenance section."""
        return ()

    @abc.abstractmethod
    def init(self, params, key: jax.Array, obs: Obs, variant: dict):
        """This episode's starting state."""

    @abc.abstractmethod
    def act(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        """``(state, a_policy)`` for this control step."""

    def agreement(self, state) -> jax.Array:
        """The policy's latest self-agreement in [-1, 1] (0: no evidence, e.g. a policy without chunks)."""
        return jnp.float32(0.0)


class ChunkPolicy(Policy):
    """A policy that predicts action chunks: replans every ``params.exec_steps`` steps, or at once when
    the task reaches a new stage, and otherwise executes the next action of its chunk.

    Its state carries ``chunk`` (chunk_len, 7), ``index`` (the next action to execute), the stage it
    planned for (:meth:`planned_stage`) and ``agreement`` (:func:`chunk_agreement` at the last replan,
    0 before the first); ``init`` sets ``index = exec_steps`` so the first step plans.
    """

    @abc.abstractmethod
    def plan(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        """The state with a new chunk for ``stage``, its index reset to 0."""

    chunk_len: int | None = None  # the length of its chunks where the class fixes it

    @classmethod
    def check_combination(cls, params) -> None:
        length = getattr(params, "chunk_len", cls.chunk_len)
        if length is not None:
            check_exec_steps(params.exec_steps, length)

    def planned_stage(self, state) -> jax.Array:
        return state.stage

    def agreement(self, state) -> jax.Array:
        return state.agreement

    def replan(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        """:meth:`plan`, recording the new chunk's agreement with the old one's remaining steps."""
        new = self.plan(params, state, obs, key, variant, stage)
        return new.replace(agreement=chunk_agreement(state.chunk, state.index, new.chunk))

    def act(self, params, state, obs: Obs, key: jax.Array, variant: dict, stage):
        # A new stage is a new instruction: replan at once rather than finish the old chunk.
        replan = (state.index >= params.exec_steps) | (self.planned_stage(state) != stage)
        state = jax.lax.cond(replan, lambda s: self.replan(params, s, obs, key, variant, stage), lambda s: s, state)
        return state.replace(index=state.index + 1), state.chunk[state.index]
