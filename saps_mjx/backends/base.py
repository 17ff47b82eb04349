"""What every physics backend provides, what it declares it can do, and the backend registry.

A backend turns the controller (one pure step function) and a scene into a batched rollout
``specs -> results`` (one dict of per-episode arrays). Five are registered:

- ``mujoco``: MuJoCo's C engine, stepping the live episodes on a thread pool between jitted
  controller calls; the fast one on CPUs.
- ``warp``: the same loop with MuJoCo Warp's GPU kernels for the physics; the fast one on NVIDIA GPUs.
- ``mjx``: a jitted scan of a segment of control steps over all slots at once, physics in JAX (any
  accelerator JAX runs on).
- ``mjx-warp``: MJX's compiled program with MuJoCo Warp's physics inside it (NVIDIA GPUs).
- ``host`` (also ``libero``): environments stepping in Python worker processes (real LIBERO).

All batch continuously: the compiled rollout's ``stream(blocks)`` runs any number of episodes through
a fixed number of slots, a finished episode's slot taking the next episode of the grid (the slot loop
of ``mujoco``, ``warp`` and ``host`` is :mod:`saps_mjx.backends.slots`; MJX's runs inside its program).
Each registered name declares its :class:`Capabilities`; a backend's ``capabilities`` add what only
the made backend knows (whether it shares physics, whether its kernels are deterministic). ``auto``
and combinations are resolved by :func:`resolve_choice`, once per command.
"""

from __future__ import annotations

import abc
import dataclasses
import importlib
import importlib.util
from typing import Callable

import jax

from saps_mjx.core.registry import Registry
from saps_mjx.core.run_settings import BackendChoice
from saps_mjx.core.errors import UserError


# Where a backend's physics runs (Capabilities.physics_on).
CPU_THREADS = "cpu threads"         # MuJoCo's C engine on this machine's cores, between controller calls
WARP_DEVICE = "warp device"         # MuJoCo Warp's kernels on Warp's device, between controller calls
IN_PROGRAM = "in program"           # inside the compiled program, on JAX's devices (MJX)
HOST_PROCESSES = "host processes"   # environments stepped in Python worker processes


@dataclasses.dataclass(frozen=True)
class Capabilities:
    """What a backend does, declared with its name in :data:`BACKENDS` and read by every caller (a
    backend's :attr:`Backend.capabilities` adds what only the made backend knows)."""

    physics_on: str                  # CPU_THREADS, WARP_DEVICE, IN_PROGRAM or HOST_PROCESSES
    shares_physics: bool = False     # bit-identical (state, command) rows stepped once; an episode's methods
                                     # take slots together (the grid's blocks are ordered for it)
    records_traces: bool = False     # its rollout records every step's physics state (render, training)
    host_environments: bool = False  # steps environments in Python (the real benchmarks), not the project's
                                     # MuJoCo scenes: never combined, timed by bench or recorded again
    deterministic: bool = True       # the same inputs give the same bits run after run
    all_local_devices: bool = False  # one call is spread over every local device (the batch is per device)
    rows_depend_on_batch: bool = False  # an episode's numbers change with the slots per device (MJX's XLA
                                        # rounding), so a combination never resizes its slots
    extra: str = ""                  # the pip extra it needs beyond the base install ("" for none)


class Backend(abc.ABC):
    """Batched physics for one scene; see the module docstring."""

    name: str
    n_devices: int = 1  # devices one call is spread over (the compiled batch is per device x this)
    physics_s: float | None = None  # seconds inside physics calls, where physics runs apart (C engine)
    deterministic: bool = True  # the same inputs give the same bits run after run (see saps_mjx/__init__.py)
    share_physics: bool = False  # step bit-identical (state, command) rows once (where declared, see mujoco_backend)

    def __init__(self, scene):
        self.scene = scene

    @property
    def capabilities(self) -> Capabilities:
        """What this backend does: its name's declaration, with whether this one shares physics and
        whether its kernels are deterministic where it runs."""
        declared = capabilities_of(self.name)
        return dataclasses.replace(declared, shares_physics=declared.shares_physics and bool(self.share_physics),
                                   deterministic=bool(self.deterministic))

    def physics_stats(self) -> dict:
        """For the run info: what the backend counts of its physics (warnings, overflows); none here."""
        return {}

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
        raise UserError(f"bytes_per_episode: must be positive, got {bytes_per_episode}")
    fit = min(int(free_bytes * headroom // bytes_per_episode) - tail, work_left // waves)
    fit = fit // quantum * quantum if fit >= quantum else fit
    return max(1, fit)


@dataclasses.dataclass(frozen=True)
class BackendEntry:
    """A registered backend: ``"module:Class"`` (imported on first use: MJX's import is slow, and the
    C engine's thread pool is not wanted with MJX) and what it declares it can do."""

    target: str
    capabilities: Capabilities


BACKENDS: Registry[BackendEntry] = Registry("backend")
BACKENDS.register("mujoco", BackendEntry("saps_mjx.backends.mujoco_backend:MuJoCoBackend", Capabilities(
    physics_on=CPU_THREADS, shares_physics=True, records_traces=True)))
BACKENDS.register("mjx", BackendEntry("saps_mjx.backends.mjx_backend:MJXBackend", Capabilities(
    physics_on=IN_PROGRAM, all_local_devices=True, rows_depend_on_batch=True)))
# MuJoCo Warp's GPU kernels for the physics, the C engine's loop around them: pip install -e ".[warp]"
BACKENDS.register("warp", BackendEntry("saps_mjx.backends.warp_backend:WarpBackend", Capabilities(
    physics_on=WARP_DEVICE, shares_physics=True, records_traces=True, extra="warp")))
# MJX's compiled rollout with MuJoCo Warp's physics inside it (the same extra), on one device
BACKENDS.register("mjx-warp", BackendEntry("saps_mjx.backends.mjx_warp_backend:MJXWarpBackend", Capabilities(
    physics_on=IN_PROGRAM, extra="warp")))
# Environments that step in Python (real LIBERO through robosuite: pip install -e ".[libero]").
HOST = Capabilities(physics_on=HOST_PROCESSES, host_environments=True, extra="libero")
BACKENDS.register("host", BackendEntry("saps_mjx.backends.host_backend:HostBackend", HOST))
BACKENDS.register("libero", BackendEntry("saps_mjx.backends.host_backend:HostBackend", HOST))  # the spelling


def capabilities_of(backend) -> Capabilities:
    """What a registered backend's name declares, or what a made backend says of itself."""
    if isinstance(backend, str):
        return BACKENDS.get(backend).capabilities
    return backend.capabilities


def physics_backends() -> tuple[str, ...]:
    """The registered backends that step the project's MuJoCo scenes (what ``all`` and a combination mean)."""
    return tuple(name for name, entry in BACKENDS.items() if not entry.capabilities.host_environments)


def steps_host_environments(choice) -> bool:
    """Whether ``choice`` (a :class:`BackendChoice` or what one is made of) runs environments stepped in
    Python (the real benchmarks); ``auto`` never does."""
    choice = BackendChoice.of(choice)
    return not choice.is_auto and any(capabilities_of(part).host_environments for part in choice.parts)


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
            return "mjx-warp", ("an NVIDIA GPU with warp-lang: MJX's program with Warp's physics ran the 50,000-episode "
                                "distance study in 27.5 s on one H100, against 56.7 s for warp and 197 s for the "
                                "C engine on its 16 cores")
        return "mjx", "a GPU without warp-lang (pip install -e '.[warp]' for MuJoCo Warp, about 3x faster)"
    return "mjx", f"a {jax.default_backend()} accelerator: MJX is the backend that runs there"


def auto_choice(combinations: bool = False) -> tuple[str, str]:
    """``(backend, why)`` for ``auto``: with ``combinations``, a combination where one was measured the
    fastest on this machine; else :func:`default_backend_choice`'s one backend."""
    if combinations:
        measured = default_backend_choice(combinations=True)
        if BackendChoice.of(measured[0]).is_combination:
            return measured
    return default_backend_choice()


def resolve_choice(choice) -> BackendChoice:
    """``choice`` (a :class:`BackendChoice` or what one is made of) with ``auto`` replaced by this machine's
    pick and why (:func:`auto_choice`), every name checked against :data:`BACKENDS`. A resolved choice
    comes back as it is, so a command resolves once and passes the result on."""
    choice = BackendChoice.of(choice)
    if choice.is_auto:
        name, why = auto_choice(choice.combinations)
        return BackendChoice(BackendChoice.of(name).parts, combinations=choice.combinations, why=why)
    for part in choice.parts:
        if isinstance(part, str):
            BACKENDS.check(part)
    return choice


def resolve_backend_name(choice) -> str:
    """The registered name of ``choice``'s one backend (a name, ``auto``: this machine's default, or a
    :class:`BackendChoice` of one), for what keeps a backend's name (a results store's identity)."""
    part = resolve_choice(choice).single
    if not isinstance(part, str):
        raise UserError(f"backend: give a registered backend's name here, not a {part.name} backend already made")
    return part


def backend_class(name: str) -> type[Backend]:
    module, cls = BACKENDS.get(resolve_backend_name(name)).target.split(":")
    return getattr(importlib.import_module(module), cls)


def make_backend(backend, scene, **kw) -> Backend:
    """The one backend of ``backend`` (a name, ``auto``, a :class:`BackendChoice` of one, or a made backend,
    returned as it is) for ``scene``."""
    part = BackendChoice.of(backend).single
    if not isinstance(part, str):
        return part
    return backend_class(part)(scene, **kw)
