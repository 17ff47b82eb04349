"""A learned stand-in for the pretrained policy: a small flax MLP behaviour-cloned on expert demos (v2).

The network sees what a VLA's cameras and joints give it (:func:`sighted_features`), not the true
state:

- *agent view*: every object and fixture point (``Obs.objects``) as a fixed camera sees it, off by a
  per-episode bias (drawn at ``init`` from the episode's key) plus a fresh per-step error (drawn at
  each replan from the step's key), so a run is reproducible;
- *wrist view*: each point relative to the gripper, in the gripper's frame, with a visibility flag,
  present only inside the wrist camera's field of view (a cone about the approach axis, up to a range)
  and zeros outside;
- proprioception (tcp position and orientation, fingers), the articulated joints (``Obs.joints``, read
  as they are) and the task row, as before.

It maps them to an action chunk of ``chunk_len`` 7-D actions; the policy executes the first
``exec_steps`` and replans, as pi0.5 does. It was trained in the training distribution only, on demos
whose demonstrator executed perturbed actions while the labels are the clean expert's
(:mod:`saps_mjx.analyses.training`, DART-style). No rule tells it to follow a human: whatever steerability it
has (the wrist view looking like training data again once a person brings the gripper to the object)
comes from the data.

This module is the runtime and the weights format: ``saps_mjx/weights/<scene>_bc.msgpack`` holds
``format`` (:data:`FORMAT`), the network ``params``, the input normalisation (``obs_mean``,
``obs_std``), ``hidden``, ``chunk_len``, the camera model it was trained with (``sight``, see
:data:`DEFAULT_SIGHT`; the runtime reads it from the bundle, so it sees what it was trained on) and,
for the record, the training ``config`` and ``final_loss``.
"""

from __future__ import annotations

import math
import os

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from saps_mjx.io.files import atomic_write_bytes
from saps_mjx.core.geometry import quat_rotate
from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.base import ChunkPolicy, check_exec_steps
from saps_mjx.scenes.arm import TCP_OFFSET
from saps_mjx.scenes.base import Obs, stage_row
from saps_mjx.core.errors import UserError

WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "weights")
VEL_SCALE = 0.3      # m/s: velocities are learned in units of this
FORMAT = 2           # the weights format: 2 = agent-view and wrist features (v1 bundles saw the true state)

# The camera model the shipped weights are trained and run with (recorded in each bundle as ``sight``).
# The agentview camera (pos 1.3 0 0.75, MuJoCo's default fovy 45 deg) is 1.1 m from the table centre:
# one pixel of a 224-px image (pi0.5's input) covers 2 * 1.13 * tan(22.5 deg) / 224 = 4 mm there.
DEFAULT_SIGHT = {
    "view_noise_m": 0.004,  # per-step std per axis of each point's agent-view estimate: one pixel (above)
    "view_bias_m": 0.01,    # per-episode std per axis: a choice, ~2-3 px, a monocular estimate's offset
    # The wrist camera sits on the hand, TCP_OFFSET (10 cm) behind the point between the finger pads (as
    # an eye-in-hand camera is mounted; so an object in the grip stays in view), looking along the approach
    # axis (the gripper's +z): a choice near a RealSense D405 (87 x 58 deg field, 7-50 cm working range),
    # a round cone of 40 deg half-angle out to 0.5 m. At that range a pixel is under 1 mm, so its relative
    # positions carry no noise.
    "wrist_half_angle_deg": 40.0,
    "wrist_range_m": 0.5,
}
# What each camera constant is and where its number comes from (listed in every report's provenance).
SIGHT_SOURCES = {
    "view_noise_m": ("agent-view error per step, std per axis (m)",
                     "derived from the agentview camera: one pixel of a 224-px image at 1.13 m"),
    "view_bias_m": ("agent-view error per episode, std per axis (m)", "a choice: ~2-3 px, a monocular offset"),
    "wrist_half_angle_deg": ("wrist camera field of view, half-angle of its cone (deg)",
                             "a choice near a RealSense D405 (87 x 58 deg)"),
    "wrist_range_m": ("wrist camera range (m)", "a choice near a RealSense D405 (7-50 cm working range)"),
}


def weights_path(scene_name: str) -> str:
    return os.path.join(WEIGHTS_DIR, f"{scene_name}_bc.msgpack")


def view_bias(key, n_points: int, sight: dict) -> jax.Array:
    """An episode's agent-view bias of each point, (n_points, 3)."""
    return sight["view_bias_m"] * jax.random.normal(key, (n_points, 3))


def view_error(bias: jax.Array, key, sight: dict) -> jax.Array:
    """The agent view's error of each point at one step: the episode's bias plus a fresh error."""
    return bias + sight["view_noise_m"] * jax.random.normal(key, bias.shape)


def wrist_view(obs: Obs, sight: dict) -> jax.Array:
    """(n_points, 4): visible (1/0) and the point's position in the gripper frame from the wrist camera
    (zeros when not visible), for points inside the camera's cone (about the gripper's +z) and range."""
    conj = obs.tcp_quat * jnp.array([1.0, -1.0, -1.0, -1.0])
    rel = quat_rotate(conj[None], obs.objects - obs.tcp_pos[None]) + jnp.array([0.0, 0.0, TCP_OFFSET])
    dist = jnp.linalg.norm(rel, axis=-1)
    cos_half = math.cos(math.radians(sight["wrist_half_angle_deg"]))
    visible = (rel[:, 2] > 0) & (rel[:, 2] >= cos_half * dist) & (dist <= sight["wrist_range_m"])
    v = visible.astype(jnp.float32)
    return jnp.concatenate([v[:, None], rel * v[:, None]], axis=-1)


def sighted_features(obs: Obs, row: dict, error: jax.Array, sight: dict) -> jax.Array:
    """What the learned policy sees, flattened: proprioception, the agent view (``obs.objects`` off by
    ``error``, see :func:`view_error`), the joints, the wrist view (:func:`wrist_view`), the task row."""
    task = [jnp.ravel(jnp.asarray(v, jnp.float32)) for _, v in sorted(row.items())]
    return jnp.concatenate([obs.tcp_pos, obs.tcp_quat, obs.fingers, jnp.ravel(obs.objects + error), obs.joints,
                            jnp.ravel(wrist_view(obs, sight)), *task]).astype(jnp.float32)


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
    def start(cls, chunk_len: int, exec_steps: int, **extra) -> "LearnedState":
        """An empty chunk whose index says "replan now"."""
        return cls(chunk=jnp.zeros((chunk_len, 7)), index=jnp.int32(exec_steps), stage=jnp.int32(0),
                   agreement=jnp.float32(0.0), **extra)

    def planned(self, chunk: jax.Array, stage) -> "LearnedState":
        """This state with a new chunk for ``stage`` (its agreement is set by ``ChunkPolicy.replan``)."""
        return self.replace(chunk=chunk, index=jnp.int32(0), stage=jnp.asarray(stage, jnp.int32))


@struct.dataclass
class SightedState(LearnedState):
    view_bias: jax.Array = None  # (n_points, 3) this episode's agent-view bias


class LearnedPolicy(ChunkPolicy):
    """Runs the shipped BC weights of its scene (see the module docstring)."""

    name = "learned"
    Params = LearnedPolicyParams

    def __init__(self, scene, path: str | None = None):
        super().__init__(scene)
        path = path or weights_path(scene.name)
        if not os.path.exists(path):
            raise UserError(f"policy: no learned weights for scene {scene.name!r} at {path}; "
                            f"train them with `saps-mjx train-policy --scene {scene.name}`")
        self.bundle = load_bundle(path, scene.name)
        self.net = ChunkMLP(hidden=self.bundle["hidden"], chunk_len=self.bundle["chunk_len"])

    @classmethod
    def fixed_assumptions(cls) -> tuple:
        """Its camera model, which the shipped weights were trained with (``sight.*``)."""
        return tuple((f"sight.{k}", DEFAULT_SIGHT[k], what, source) for k, (what, source) in SIGHT_SOURCES.items())

    def predict(self, obs: Obs, row: dict, error: jax.Array) -> jax.Array:
        b = self.bundle
        x = (sighted_features(obs, row, error, b["sight"]) - b["obs_mean"]) / b["obs_std"]
        out = self.net.apply({"params": b["params"]}, x)
        vel = out[:, :6] * VEL_SCALE
        grip = jnp.clip(out[:, 6:], 0.0, 1.0)
        return jnp.concatenate([vel, grip], axis=-1)

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> SightedState:
        check_exec_steps(params.exec_steps, self.bundle["chunk_len"])  # static: refused when compiling
        n_points = variant["train_objects"].shape[0]
        return SightedState.start(self.bundle["chunk_len"], params.exec_steps,
                                  view_bias=view_bias(key, n_points, self.bundle["sight"]))

    def plan(self, params: LearnedPolicyParams, state: SightedState, obs: Obs, key, variant: dict,
             stage) -> SightedState:
        error = view_error(state.view_bias, key, self.bundle["sight"])
        return state.planned(self.predict(obs, stage_row(variant["task"], stage), error), stage)


# ---------------------------------------------------------------- weights on disk

ARRAYS = ("params", "obs_mean", "obs_std")


def save_bundle(path: str, bundle: dict) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    arrays = {k: jax.tree.map(np.asarray, v) for k, v in bundle.items() if k in ARRAYS}
    atomic_write_bytes(path, serialization.msgpack_serialize({**bundle, **arrays}))


def load_bundle(path: str, scene_name: str | None = None) -> dict:
    with open(path, "rb") as f:
        try:
            raw = serialization.msgpack_restore(f.read())
        except Exception as exc:
            raise UserError(f"policy weights {path}: not a saps-mjx weights file ({type(exc).__name__})") from None
    if not isinstance(raw, dict):
        raise UserError(f"policy weights {path}: not a saps-mjx weights file (no table)")
    if raw.get("format") != FORMAT:
        again = f"saps-mjx train-policy --scene {scene_name or 'SCENE'}" + ("" if scene_name else " --out " + path)
        raise UserError(f"policy weights {path}: format {raw.get('format', 1)}, this saps-mjx reads format {FORMAT} "
                        f"(agent-view and wrist features); retrain them with `{again}`")
    for key in ("params", "obs_mean", "obs_std", "hidden", "chunk_len", "sight"):
        if key not in raw:
            raise UserError(f"policy weights {path}: missing {key!r}")
    for key in DEFAULT_SIGHT:
        if not isinstance(raw["sight"], dict) or key not in raw["sight"]:
            raise UserError(f"policy weights {path}: missing 'sight.{key}'")
    out = dict(raw)
    out["hidden"], out["chunk_len"] = int(raw["hidden"]), int(raw["chunk_len"])
    out["sight"] = {k: float(raw["sight"][k]) for k in DEFAULT_SIGHT}
    out["params"] = jax.tree.map(jnp.asarray, raw["params"])
    out["obs_mean"], out["obs_std"] = jnp.asarray(raw["obs_mean"]), jnp.asarray(raw["obs_std"])
    return out
