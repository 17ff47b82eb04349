"""saps-mjx: pre-screen shared-autonomy methods on batched MuJoCo with synthetic operators.

Importing the package changes nothing in the process. Before its first JAX work (the CLI's ``main``, and
:func:`saps_mjx.scenes.get_scene`, which every study, set-up and backend goes through) the package asks
XLA for deterministic GPU kernels (:func:`use_deterministic_gpu_kernels`): MJX's scatter-adds are
otherwise atomics whose order changes from run to run, and contact physics turns those last-bit
differences into different episodes. Measured on an H100: two runs of the same 50,000-episode study with
the same seed differed (blending 90.4% vs 90.2% success); with deterministic kernels they were
identical, at 1.38x the rollout time. ``SAPS_MJX_GPU_NONDETERMINISTIC=1`` keeps XLA's fast kernels (runs
then differ); an ``xla_gpu_deterministic_ops`` already in ``XLA_FLAGS`` is the user's and is left as it is.
"""

import os
import sys

NONDETERMINISTIC_ENV = "SAPS_MJX_GPU_NONDETERMINISTIC"
DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_xla_flags(flags: str, opt_out: str = "") -> str:
    """``XLA_FLAGS`` with deterministic GPU ops added, unless the flags already choose or ``opt_out``
    (the environment variable's value) is set. CPUs ignore the flag."""
    if "xla_gpu_deterministic_ops" in flags or opt_out.strip().lower() not in ("", "0", "false", "no"):
        return flags
    return f"{flags} {DETERMINISTIC_FLAG}".strip()


def gpu_deterministic(flags: str | None = None) -> bool:
    """Whether ``XLA_FLAGS`` (default: this process's) asks for deterministic GPU ops."""
    flags = os.environ.get("XLA_FLAGS", "") if flags is None else flags
    return any(f.strip() in (DETERMINISTIC_FLAG, "--xla_gpu_deterministic_ops") for f in flags.split())


def _jax_backends_started() -> bool:
    """Whether JAX already started its backends (XLA_FLAGS set now would not reach them)."""
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    started = getattr(xla_bridge, "backends_are_initialized", None)  # private API: absent means unknown
    return bool(started and started())


_gpu_deterministic: bool | None = None  # what use_deterministic_gpu_kernels found, once per process


def use_deterministic_gpu_kernels() -> bool:
    """Add the deterministic-kernel flag to ``XLA_FLAGS`` (:func:`deterministic_xla_flags`) and say
    whether this process's GPU kernels are deterministic (run info records it; the MJX backend warns
    when False on a GPU). XLA reads ``XLA_FLAGS`` when JAX starts its backends, so this runs before the
    first JAX work; called after it, the answer is False. The first call decides; later ones repeat it."""
    global _gpu_deterministic
    if _gpu_deterministic is None:
        started = _jax_backends_started()
        os.environ["XLA_FLAGS"] = deterministic_xla_flags(os.environ.get("XLA_FLAGS", ""),
                                                          os.environ.get(NONDETERMINISTIC_ENV, ""))
        _gpu_deterministic = gpu_deterministic() and not started
    return _gpu_deterministic


def __getattr__(name: str):
    """``saps_mjx.load`` and ``saps_mjx.load_sweep`` (:mod:`saps_mjx.reports.dataframes`), imported on first use
    so that importing the package does not import pandas."""
    if name in ("load", "load_sweep"):
        from saps_mjx.reports import dataframes

        return getattr(dataframes, name)
    raise AttributeError(f"module 'saps_mjx' has no attribute {name!r}")
