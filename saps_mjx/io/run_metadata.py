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


def code_version() -> dict:
    """The code a result came from: the package version and, in a git checkout, the commit and whether
    the working tree had changes (then the commit alone does not name the code)."""
    import pathlib
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[2]
    out = {"version": versions()["saps-mjx"], "commit": None, "dirty": None}
    if (root / ".git").exists():
        try:
            git = lambda *a: subprocess.run(["git", *a], cwd=root, capture_output=True, text=True, check=True,
                                            timeout=10).stdout.strip()
            out["commit"], out["dirty"] = git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
        except (OSError, subprocess.SubprocessError):
            pass
    return out
