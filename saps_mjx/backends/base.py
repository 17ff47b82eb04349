"""What every physics backend provides, and the backend registry.

A backend turns the controller (one pure step function) and a scene into a batched rollout
``specs -> results`` (one dict of per-episode arrays). ``mujoco`` (MuJoCo's C engine, stepping the
live episodes between jitted controller calls; the fast one on CPUs), ``warp`` (the same loop with
MuJoCo Warp's GPU kernels for the physics; the fast one on NVIDIA GPUs), ``mjx`` (a jitted scan of a
segment of control steps over all slots at once) and ``host`` (environments stepping in Python). All
batch continuously: the compiled rollout's ``stream(blocks)`` runs any number of episodes through a fixed
number of slots, a finished episode's slot taking the next episode of the grid.
"""

from __future__ import annotations

import abc
import importlib
import importlib.util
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
        one episode's shapes, showing what a slot holds)."""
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
# MJX's compiled rollout with MuJoCo Warp's physics inside it (the same extra)
BACKENDS.register("mjx-warp", "saps_mjx.backends.mjx_warp_backend:MJXWarpBackend")
# Environments that step in Python (real LIBERO through robosuite: pip install -e ".[libero]").
BACKENDS.register("host", "saps_mjx.backends.host_backend:HostBackend")
BACKENDS.register("libero", "saps_mjx.backends.host_backend:HostBackend")  # the spelling
HOST_BACKENDS = ("host", "libero")


def default_backend_name() -> str:
    """What ``auto`` picks: the fastest backend measured on this machine, else for this kind of
    machine (docs/benchmarks.md)."""
    return default_backend_choice()[0]


def default_backend_choice(combinations: bool = False) -> tuple[str, str]:
    """``(backend, why)`` for ``auto``: the fastest ``bench --study --backend all`` measured on this
    machine (:mod:`measured_choice`; a combination such as ``warp+mujoco`` only with
    ``combinations``), else from the figures measured on each kind of machine."""
    from saps_mjx.backends import measured_choice

    measured = measured_choice.fastest(combinations)
    if measured is not None:
        return measured
    if jax.default_backend() == "cpu":
        return "mujoco", "a CPU: the C engine is an order of magnitude faster than MJX there"
    if jax.default_backend() == "gpu":
        nvidia = "nvidia" in jax.devices()[0].device_kind.lower()  # Warp's kernels are CUDA's
        if nvidia and importlib.util.find_spec("warp") is not None:
            return "warp", ("an NVIDIA GPU with warp-lang: MuJoCo Warp ran the 50,000-episode distance study in "
                            "45-47 s on one H100, against 127 s for the C engine on its 16 cores and 135 s for MJX")
        return "mjx", "a GPU without warp-lang (pip install -e '.[warp]' for MuJoCo Warp, about 3x faster)"
    return "mjx", f"a {jax.default_backend()} accelerator: MJX is the backend that runs there"


def resolve_backend_name(name: str) -> str:
    """``auto`` -> this machine's default; anything else must be registered."""
    return default_backend_name() if name == "auto" else BACKENDS.check(name)


def backend_class(name: str) -> type[Backend]:
    module, cls = BACKENDS.get(resolve_backend_name(name)).split(":")
    return getattr(importlib.import_module(module), cls)


def make_backend(name: str, scene, **kw) -> Backend:
    return backend_class(name)(scene, **kw)
