"""What a results file records of where it was made: package versions and the machine."""

from __future__ import annotations

import importlib.metadata
import os
import platform

# The packages whose versions a results folder records (those that change numbers, and the stack).
RECORDED_PACKAGES = ("saps-mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy", "flax")


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in RECORDED_PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def machine() -> dict:
    import jax

    return {"platform": jax.default_backend(), "device": str(jax.devices()[0].device_kind),
            "device_count": jax.device_count(), "cpu_count": os.cpu_count(), "machine": platform.machine(),
            "system": platform.platform()}
