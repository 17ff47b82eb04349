"""What every physics backend provides, and the backend registry.

A backend turns the controller (one pure step function) and a scene into a batched rollout
``specs -> results`` (one dict of per-episode arrays). Two ship: ``mujoco`` (MuJoCo's C engine,
stepping the live episodes between jitted controller calls, refilling finished slots with the next
episodes; the fast one on CPUs) and ``mjx`` (the whole episode batch as one jitted scan; the fast
one on GPUs).
"""

from __future__ import annotations

import abc
import importlib
from typing import Callable

import jax

from saps_mjx.registry import Registry


class Backend(abc.ABC):
    """Batched physics for one scene; see the module docstring."""

    name: str
    n_devices: int = 1  # devices one call is spread over (the compiled batch is per device x this)
    # Continuous batching: the compiled rollout has ``stream(blocks)``, which runs any number of
    # episodes over the compiled batch's slots (see mujoco_backend.EngineRollout); otherwise one call
    # rolls out exactly one compiled batch.
    continuous: bool = False
    physics_s: float | None = None  # seconds inside physics calls, where physics runs apart (C engine)

    def __init__(self, scene):
        self.scene = scene

    @abc.abstractmethod
    def make_rollout(self, controller, horizon: int | None = None) -> Callable:
        """A function ``specs -> results`` for a batch of EpisodeSpecs (leading axis)."""

    @abc.abstractmethod
    def compile(self, rollout: Callable, specs) -> Callable:
        """``rollout`` compiled for this batch shape (so compile time is measured apart)."""

    @abc.abstractmethod
    def raw_physics(self, batch: int, n_control_steps: int) -> Callable:
        """Fixed-control physics called exactly as the loop calls it: the benchmark's baseline."""

    def place(self, specs):
        """Put a batch of specs where the rollout runs (identity on one device)."""
        return specs

    def close(self) -> None:
        """Release thread pools and the like."""

    @staticmethod
    def default_batch_size() -> int:
        """Episodes per device per call when the user gives none."""
        return 8192 if jax.default_backend() != "cpu" else 128


# name -> "module:Class", imported on first use: MJX's import is slow, and the C engine's thread
# pool is not wanted with MJX.
BACKENDS: Registry[str] = Registry("backend")
BACKENDS.register("mujoco", "saps_mjx.backends.mujoco_backend:MuJoCoBackend")
BACKENDS.register("mjx", "saps_mjx.backends.mjx_backend:MJXBackend")


def default_backend_name() -> str:
    """The C engine on CPUs (an order of magnitude faster there), MJX on GPUs and TPUs."""
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


def resolve_backend_name(name: str) -> str:
    """``auto`` -> this machine's default; anything else must be registered."""
    return default_backend_name() if name == "auto" else BACKENDS.check(name)


def backend_class(name: str) -> type[Backend]:
    module, cls = BACKENDS.get(resolve_backend_name(name)).split(":")
    return getattr(importlib.import_module(module), cls)


def make_backend(name: str, scene, **kw) -> Backend:
    return backend_class(name)(scene, **kw)
