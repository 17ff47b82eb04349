"""A user's own JAX policy, run in chunks like the shipped ones (docs/extending.md)."""

from __future__ import annotations

import jax.numpy as jnp

from saps_mjx.policies.base import ChunkPolicy, features
from saps_mjx.policies.learned import LearnedPolicyParams, LearnedState
from saps_mjx.scenes.base import Obs, stage_row
from saps_mjx.core.errors import UserError


class FunctionPolicy(ChunkPolicy):
    """A user's JAX policy ``fn(observation, key) -> (chunk_len, 7)`` run in chunks (see
    :func:`function_policy`); it takes the learned policy's params and state.

    ``observation`` is :func:`saps_mjx.policies.base.features` of the current state and task stage.
    """

    Params = LearnedPolicyParams
    fn = staticmethod(lambda x, key: jnp.zeros((10, 7)))
    chunk_len = 10

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> LearnedState:
        return LearnedState.start(self.chunk_len, params.exec_steps)

    def plan(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict,
             stage) -> LearnedState:
        x = features(obs, stage_row(variant["task"], stage))
        return state.planned(self.fn(x, key).reshape(self.chunk_len, 7), stage)


def function_policy(name: str, fn, chunk_len: int = 10) -> type[FunctionPolicy]:
    """The policy class that runs ``fn(observation, key) -> (chunk_len, 7) action chunk`` as ``name``.

    Actions are (vx, vy, vz, wx, wy, wz, gripper) with gripper 0 open .. 1 closed; the first
    ``exec_steps`` (a policy parameter, default 5) of each chunk are executed before replanning.
    """
    if not callable(fn):
        raise UserError(f"policy {name!r}: fn must be callable, got {type(fn).__name__}")
    return type(f"FunctionPolicy_{name}", (FunctionPolicy,),
                {"name": name, "fn": staticmethod(fn), "chunk_len": int(chunk_len)})
