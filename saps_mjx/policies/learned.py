"""A learned stand-in for the pretrained policy: a small flax MLP behaviour-cloned on expert demos.

The network maps the state observation (:func:`saps_mjx.policies.base.features`: tcp pose, fingers,
object and fixture positions, joint positions, the task row) to an action chunk of ``chunk_len``
7-D actions; the policy executes the first ``exec_steps`` and replans, as pi0.5 does. It was trained
in the training distribution only (:mod:`saps_mjx.training`); nothing is told to it about
perturbations, so its brittleness away from the training layout comes from the data alone.

This module is the runtime and the weights format: ``saps_mjx/weights/<scene>_bc.msgpack`` holds the
network ``params``, the input normalisation (``obs_mean``, ``obs_std``), ``hidden`` and ``chunk_len``
(and the training ``config`` and ``final_loss``, for the record).
"""

from __future__ import annotations

import os

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from saps_mjx.files import atomic_write_bytes
from saps_mjx.policies.base import Allowed, ChunkPolicy, check_exec_steps, features, param
from scenes.base import Obs, stage_row

WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "weights")
VEL_SCALE = 0.3      # m/s: velocities are learned in units of this


def weights_path(scene_name: str) -> str:
    return os.path.join(WEIGHTS_DIR, f"{scene_name}_bc.msgpack")


class ChunkMLP(nn.Module):
    """Observation -> (chunk_len, 7) action chunk."""

    hidden: int = 256
    chunk_len: int = 10

    @nn.compact
    def __call__(self, x):
        for _ in range(3):
            x = nn.gelu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.chunk_len * 7)(x).reshape(x.shape[:-1] + (self.chunk_len, 7))


# ---------------------------------------------------------------- the policy


@struct.dataclass
class LearnedPolicyParams:
    # At most the chunk length of the weights (or of a user's function), checked when the policy is built.
    exec_steps: int = param(5, Allowed(1, 10_000, integer=True), static=True,
                            what="actions executed of each predicted chunk before replanning",
                            source="a choice: half the chunk, as pi0.5 executes part of each chunk")


@struct.dataclass
class LearnedState:
    chunk: jax.Array
    index: jax.Array
    stage: jax.Array
    agreement: jax.Array  # the last replan's chunk agreement (saps_mjx.policies.base.chunk_agreement)

    @classmethod
    def start(cls, chunk_len: int, exec_steps: int) -> "LearnedState":
        """An empty chunk whose index says "replan now"."""
        return cls(chunk=jnp.zeros((chunk_len, 7)), index=jnp.int32(exec_steps), stage=jnp.int32(0),
                   agreement=jnp.float32(0.0))

    def planned(self, chunk: jax.Array, stage) -> "LearnedState":
        """This state with a new chunk for ``stage`` (its agreement is set by ``ChunkPolicy.replan``)."""
        return self.replace(chunk=chunk, index=jnp.int32(0), stage=jnp.asarray(stage, jnp.int32))


class LearnedPolicy(ChunkPolicy):
    """Runs the shipped BC weights of its scene (see the module docstring)."""

    name = "learned"
    Params = LearnedPolicyParams

    def __init__(self, scene, path: str | None = None):
        super().__init__(scene)
        path = path or weights_path(scene.name)
        if not os.path.exists(path):
            raise ValueError(f"policy: no learned weights for scene {scene.name!r} at {path}; "
                             f"train them with `saps-mjx train-policy --scene {scene.name}`")
        self.bundle = load_bundle(path)
        self.net = ChunkMLP(hidden=self.bundle["hidden"], chunk_len=self.bundle["chunk_len"])

    def predict(self, obs: Obs, row: dict) -> jax.Array:
        b = self.bundle
        x = (features(obs, row) - b["obs_mean"]) / b["obs_std"]
        out = self.net.apply({"params": b["params"]}, x)
        vel = out[:, :6] * VEL_SCALE
        grip = jnp.clip(out[:, 6:], 0.0, 1.0)
        return jnp.concatenate([vel, grip], axis=-1)

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> LearnedState:
        check_exec_steps(params.exec_steps, self.bundle["chunk_len"])  # static: refused when compiling
        return LearnedState.start(self.bundle["chunk_len"], params.exec_steps)

    def plan(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict,
             stage) -> LearnedState:
        return state.planned(self.predict(obs, stage_row(variant["task"], stage)), stage)


# ---------------------------------------------------------------- weights on disk


def save_bundle(path: str, bundle: dict) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    arrays = {k: jax.tree.map(np.asarray, v) for k, v in bundle.items() if k in ("params", "obs_mean", "obs_std")}
    atomic_write_bytes(path, serialization.msgpack_serialize({**bundle, **arrays}))


def load_bundle(path: str) -> dict:
    with open(path, "rb") as f:
        try:
            raw = serialization.msgpack_restore(f.read())
        except Exception as exc:
            raise ValueError(f"policy weights {path}: not a saps-mjx weights file ({type(exc).__name__})") from None
    for key in ("params", "obs_mean", "obs_std", "hidden", "chunk_len"):
        if key not in raw:
            raise ValueError(f"policy weights {path}: missing {key!r}")
    out = dict(raw)
    out["hidden"], out["chunk_len"] = int(raw["hidden"]), int(raw["chunk_len"])
    out["params"] = jax.tree.map(jnp.asarray, raw["params"])
    out["obs_mean"], out["obs_std"] = jnp.asarray(raw["obs_mean"]), jnp.asarray(raw["obs_std"])
    return out
