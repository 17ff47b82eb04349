"""What every scene provides, and the scene registry.

A scene is a MuJoCo model plus a task: how an episode starts (per perturbation variant), what the
agents observe, the expert's subgoal machine (shared by the synthetic operator, who perceives the
truth, and the policy stand-in, who perceives a distorted world), and the success test. Variants are
data (a pytree of arrays), so all variants of a scene run in one compiled program.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
from flax import struct


@dataclasses.dataclass(frozen=True)
class Variant:
    """One perturbation of a scene's nominal layout (Python-side metadata and its array params)."""

    name: str
    distance_m: float
    params: dict[str, Any]  # arrays: becomes the variant pytree that vmap maps over
    description: str = ""


@struct.dataclass
class PhysicsInit:
    """An episode's initial physics state, the same for every backend."""

    qpos: jax.Array
    qvel: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    ctrl: jax.Array


@struct.dataclass
class Command:
    """What the controller sends to physics once per control step."""

    mocap_pos: jax.Array
    mocap_quat: jax.Array
    ctrl: jax.Array


@struct.dataclass
class Obs:
    """What both agents and the metrics read from the simulator's sensors."""

    tcp_pos: jax.Array
    tcp_quat: jax.Array
    obj_pos: jax.Array
    obj_vel: jax.Array
    fingers: jax.Array  # (2,) finger slide positions, 0 = closed, 0.04 = open
    finite: jax.Array  # all sensor values finite


@struct.dataclass
class Phase:
    """The expert's subgoal machine state (discrete phase, a timer and a count of failed grasps)."""

    phase: jax.Array
    timer: jax.Array
    failures: jax.Array

    @classmethod
    def start(cls):
        return cls(phase=jnp.int32(0), timer=jnp.int32(0), failures=jnp.int32(0))


SCENES: dict[str, Callable[[], Any]] = {}


def register_scene(name: str):
    def deco(factory):
        SCENES[name] = factory
        return factory
    return deco


_CACHE: dict[str, Any] = {}


def get_scene(name: str):
    """Load a scene by name (built once per process)."""
    if name not in SCENES:
        raise ValueError(f"scene: unknown scene {name!r}; choose one of {', '.join(sorted(SCENES))}")
    if name not in _CACHE:
        _CACHE[name] = SCENES[name]()
    return _CACHE[name]


def load_model(path: str) -> mujoco.MjModel:
    """Load an MJCF file with a one-line error that names the file."""
    try:
        return mujoco.MjModel.from_xml_path(path)
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"model file {path}: {first}") from None
