"""What every physics backend provides, and the backend registry.

A backend turns the controller (one pure step function) and a scene into a batched rollout
``specs -> results`` (one dict of per-episode arrays). Two ship: ``mujoco`` (MuJoCo's C engine,
stepping the live episodes between jitted controller calls; the fast one on CPUs) and ``mjx`` (a
jitted scan of a segment of control steps over all slots at once; the fast one on GPUs). Both batch
continuously: the compiled rollout's ``stream(blocks)`` runs any number of episodes through a fixed
number of slots, a finished episode's slot taking the next episode of the grid.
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
    physics_s: float | None = None  # seconds inside physics calls, where physics runs apart (C engine)
    deterministic: bool = True  # the same inputs give the same bits run after run (see saps_mjx/__init__.py)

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

    def auto_batch_size(self, controller, spec, work_left: int) -> int:
        """Slots per device when the user gives none, for ``work_left`` episodes per device (``spec``:
        one episode's, showing what a slot holds)."""
        return min(self.default_batch_size(), work_left)


def slots_for_memory(free_bytes: float, bytes_per_episode: float, work_left: int, *, tail: int = 0,
                     headroom: float = 1.0, waves: int = 1, quantum: int = 128) -> int:
    """Usable slots per device that fit ``headroom`` of ``free_bytes`` at ``bytes_per_episode`` each
    (``tail`` never-used slots come on top) and leave every slot ``waves`` of the ``work_left``
    episodes, in whole ``quantum``s (a choice: a GPU's blocks of threads); at least one."""
    if bytes_per_episode <= 0:
        raise ValueError(f"bytes_per_episode: must be positive, got {bytes_per_episode}")
    fit = min(int(free_bytes * headroom // bytes_per_episode) - tail, work_left // waves)
    fit = fit // quantum * quantum if fit >= quantum else fit
    return max(1, fit)


# name -> "module:Class", imported on first use: MJX's import is slow, and the C engine's thread
# pool is not wanted with MJX.
BACKENDS: Registry[str] = Registry("backend")
BACKENDS.register("mujoco", "saps_mjx.backends.mujoco_backend:MuJoCoBackend")
BACKENDS.register("mjx", "saps_mjx.backends.mjx_backend:MJXBackend")
# MuJoCo Warp's GPU kernels for the physics, the C engine's loop around them: pip install -e ".[warp]"
BACKENDS.register("warp", "saps_mjx.backends.warp_backend:WarpBackend")
# Environments that step in Python (real LIBERO through robosuite: pip install -e ".[libero]").
BACKENDS.register("host", "saps_mjx.backends.host_backend:HostBackend")
BACKENDS.register("libero", "saps_mjx.backends.host_backend:HostBackend")  # the spelling
HOST_BACKENDS = ("host", "libero")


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
