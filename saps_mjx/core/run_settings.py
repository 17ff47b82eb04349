"""How a study is run, as opposed to what it is: the backend, the episodes one device steps at once,
and the chunk a results store keeps. Every command that rolls episodes out takes one of these.

Numbers depend on the per-device batch only with MJX (the C engine's episodes are the same at any
batch); never on the number of devices, since a call holds ``batch_per_device`` x devices episodes.
"""

from __future__ import annotations

import dataclasses

from saps_mjx.io.config_files import positive_int
from saps_mjx.core.errors import UserError

AUTO = "auto"  # this machine's pick (saps_mjx.backends.base.resolve_choice)
COMBINE = "+"  # "warp+mujoco": both backends take episodes from one grid


@dataclasses.dataclass(frozen=True)
class BackendChoice:
    """Which backend runs a study: ``auto``, a registered backend's name, several joined by ``+`` (one
    grid, each backend taking episodes from it: ``run.run_together``), or backends the caller made (the
    host backend with cameras). :func:`saps_mjx.backends.base.resolve_choice` replaces ``auto`` by this
    machine's pick, once per command, and keeps ``why`` it chose it."""

    parts: tuple = (AUTO,)      # backend names, or backends the caller made
    combinations: bool = False  # auto may pick a combination measured fastest here (saps-mjx run)
    why: str | None = None      # set once auto is resolved: why it chose ``parts``

    def __post_init__(self):
        if (not isinstance(self.parts, tuple) or not self.parts
                or any(not (isinstance(b, str) and b) and not hasattr(b, "make_rollout") for b in self.parts)):
            raise UserError(f"backend: must be a backend name, a backend or a tuple of them, got {self.parts!r}")

    @classmethod
    def of(cls, value, combinations: bool = False) -> "BackendChoice":
        """``value`` as a choice: a choice itself, a name (``"auto"``, ``"mujoco"``, ``"warp+mujoco"``), a
        tuple or list of names or backends, or a made backend."""
        if isinstance(value, BackendChoice):
            return value
        if isinstance(value, str):
            parts = tuple(value.split(COMBINE)) if COMBINE in value else (value,)
        else:
            parts = tuple(value) if isinstance(value, (tuple, list)) else (value,)
        try:
            return cls(parts, combinations=combinations)
        except ValueError:  # said of what was given, not of its parts
            raise UserError(f"backend: must be a backend name, a backend or a tuple of them, got {value!r}") from None

    @property
    def is_auto(self) -> bool:
        return self.parts == (AUTO,)

    @property
    def is_combination(self) -> bool:
        return len(self.parts) > 1

    @property
    def single(self):
        """The one backend (a name or a made backend) of a choice that is no combination."""
        if self.is_combination:
            raise UserError(f"backend: {self.label} is a combination; one backend is needed here")
        return self.parts[0]

    @property
    def label(self) -> str:
        """The names, joined as a combination is written (``warp+mujoco``)."""
        return COMBINE.join(b if isinstance(b, str) else b.name for b in self.parts)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    backend: BackendChoice = BackendChoice()  # also given as what BackendChoice.of takes: a name, auto (the
                                              # fastest measured here, else the C engine on CPU, Warp on an
                                              # NVIDIA GPU with warp-lang, else MJX), "A+B", a tuple, a backend
    batch_per_device: int | None = None  # None: the backend's choice (an accelerator: what its memory holds)
    chunk_size: int | None = None        # None: one call's worth of episodes

    def __post_init__(self):
        object.__setattr__(self, "backend", BackendChoice.of(self.backend))
        for name in ("batch_per_device", "chunk_size"):
            value = getattr(self, name)
            if value is not None:
                positive_int("batch_size" if name == "batch_per_device" else name, value)

    @classmethod
    def from_config(cls, config: dict) -> "RunSettings":
        """A config file's ``backend`` and ``batch_size`` (episodes per device), checked."""
        return cls(backend=config.get("backend", AUTO), batch_per_device=config.get("batch_size"))

    def episodes_per_call(self, default_per_device: int, devices: int) -> int:
        """Episodes one compiled call steps: the per-device batch on every device."""
        return int(self.batch_per_device or default_per_device) * devices
