"""A user's policy in any framework (PyTorch, TensorFlow, a remote server): a plain Python callable.

``fn(observation) -> chunk`` takes the observation dictionary of a batch, NumPy arrays with a leading
batch axis (``tcp_pos``, ``tcp_quat``, ``fingers``, ``objects``, ``joints``, ``task``: the state the
JAX policies see, see :func:`saps_mjx.policies.base.features`), and returns an action chunk per
episode as a NumPy array ``(batch, chunk_len, 7)`` = (vx, vy, vz, wx, wy, wz, gripper 0 open .. 1
closed). It runs on the host through ``jax.pure_callback``, once per replan for the whole batch
(``vmap_method="expand_dims"``), inside the same jitted controller as every other policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.policies.base import ChunkPolicy, features
from saps_mjx.policies.learned import LearnedPolicyParams, LearnedState
from scenes.base import Obs, stage_row


def observation_dict(obs: Obs, row: dict) -> dict:
    """What the host callable sees of one episode (batched by vmap)."""
    return {"tcp_pos": obs.tcp_pos, "tcp_quat": obs.tcp_quat, "fingers": obs.fingers, "objects": obs.objects,
            "joints": obs.joints, "task": features(obs, row)}


class HostFunctionPolicy(ChunkPolicy):
    """``fn(observation dict) -> (batch, chunk_len, 7)`` on the host, in chunks (see the module docstring)."""

    Params = LearnedPolicyParams
    fn = staticmethod(lambda observation: np.zeros((len(observation["tcp_pos"]), 10, 7)))
    chunk_len = 10

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> LearnedState:
        return LearnedState.start(self.chunk_len, params.exec_steps)

    def plan(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict,
             stage) -> LearnedState:
        shape = jax.ShapeDtypeStruct((self.chunk_len, 7), jnp.float32)
        call = lambda o: np.asarray(self.fn(o), np.float32).reshape(-1, self.chunk_len, 7)
        chunk = jax.pure_callback(call, shape, observation_dict(obs, stage_row(variant["task"], stage)),
                                  vmap_method="expand_dims")
        return state.planned(chunk, stage)


def host_policy(name: str, fn, chunk_len: int = 10) -> type[HostFunctionPolicy]:
    """The policy class that runs the host callable ``fn`` as ``name``."""
    if not callable(fn):
        raise ValueError(f"policy {name!r}: fn must be callable, got {type(fn).__name__}")
    return type(f"HostFunctionPolicy_{name}", (HostFunctionPolicy,),
                {"name": name, "fn": staticmethod(fn), "chunk_len": int(chunk_len)})
