"""How a study is run, as opposed to what it is: the backend, the episodes one device steps at once,
and the chunk a results store keeps. Every command that rolls episodes out takes one of these.

Numbers depend on the per-device batch only with MJX (the C engine's episodes are the same at any
batch); never on the number of devices, since a call holds ``batch_per_device`` x devices episodes.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from saps_mjx.config_files import positive_int


@dataclasses.dataclass(frozen=True)
class RunSettings:
    backend: Any = "auto"                # a registered backend's name, auto (C engine on CPU, Warp or MJX on GPU),
                                         # or a backend the caller made (the host backend with cameras);
                                         # "A+B" or a tuple: several backends share one grid (run.run_together)
    batch_per_device: int | None = None  # None: the backend's choice (an accelerator: what its memory holds)
    chunk_size: int | None = None        # None: one call's worth of episodes

    def __post_init__(self):
        parts = self.backend if isinstance(self.backend, (tuple, list)) else (self.backend,)
        if not parts or any(not isinstance(b, str) and not hasattr(b, "n_devices") for b in parts):
            raise ValueError(f"backend: must be a backend name, a backend or a tuple of them, got {self.backend!r}")
        for name in ("batch_per_device", "chunk_size"):
            value = getattr(self, name)
            if value is not None:
                positive_int("batch_size" if name == "batch_per_device" else name, value)

    @classmethod
    def from_config(cls, config: dict) -> "RunSettings":
        """A config file's ``backend`` and ``batch_size`` (episodes per device), checked."""
        return cls(backend=config.get("backend", "auto"), batch_per_device=config.get("batch_size"))

    def episodes_per_call(self, default_per_device: int, devices: int) -> int:
        """Episodes one compiled call steps: the per-device batch on every device."""
        return int(self.batch_per_device or default_per_device) * devices
