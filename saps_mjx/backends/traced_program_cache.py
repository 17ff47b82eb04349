"""The MJX segment program kept on disk, traced: a later run of the same study skips MJX's trace.

JAX's persistent cache (:mod:`xla_cache`) saves XLA's compile, but JAX still traces and lowers
the program before it can look the compile up: 10.6 s of a cache hit's 12.3 s on the 2-core CPU
(trace 8.5 s, nearly all of it MJX's forward pass; lowering 2.1 s; measured on the CPU). This cache
keeps the traced and lowered program (a ``jax.export`` artifact, StableHLO) under a key that says
what it was traced from, so the next run deserializes it and goes straight to the (cached) compile.

The key (:func:`program_key`) is computed without tracing MJX:
- the program traced with the backend's physics replaced by the identity (``physics_stood_in``): its jaxpr
  and constants cover everything around the physics -- the controller, operators, policies (a
  user's own too), the scene's resets, the scheduler -- in about a second;
- the physics itself: the MuJoCo model's bytes, MJX's source files, and this package's MJX backend;
- the platform, devices, versions and JAX configuration.
Anything the key cannot see (a Python callback in the program, whose jaxpr names a memory address)
gives a key that never repeats: a miss, never a stale program. On with the persistent cache, in a
:data:`FOLDER` inside it; :func:`store` writes atomically, and a file that does not load is a miss.
"""

from __future__ import annotations

import hashlib
import pathlib

import jax
import jax.export  # the submodule is not imported by ``import jax`` in 0.6
import jax.numpy as jnp
import numpy as np

from saps_mjx.backends import xla_cache
from saps_mjx.io.files import atomic_write_bytes

# Bumped when what a file holds, or what the key covers, changes (a choice).
FORMAT = 1
FOLDER = "saps-mjx-programs"


def folder() -> pathlib.Path | None:
    """Where programs are kept: inside the active persistent cache, or None when it is off."""
    active = xla_cache.active_dir()
    return None if active is None else pathlib.Path(active) / FOLDER


def digest(parts) -> str:
    """SHA-256 of a sequence of str, bytes and arrays (dtype, shape and bytes of each array)."""
    h = hashlib.sha256(f"saps-mjx program v{FORMAT}".encode())
    for part in parts:
        if isinstance(part, str):
            part = part.encode()
        elif not isinstance(part, bytes):
            array = np.asarray(part)
            part = f"{array.dtype}{array.shape}".encode() + array.tobytes()
        h.update(len(part).to_bytes(8, "little") + part)
    return h.hexdigest()


def environment_parts(devices) -> list[str]:
    """What a program's trace and lowering depend on besides the code: versions, the devices it runs
    on, JAX's configuration."""
    import jaxlib

    config = sorted((k, repr(v)) for k, v in jax.config.values.items())
    return [jax.__version__, jaxlib.__version__, devices[0].platform, devices[0].device_kind, str(len(devices)),
            repr(config)]


def jaxpr_parts(closed) -> list:
    """A closed jaxpr as key parts: its text (deterministic names; no values) and its constants."""
    return [str(closed.jaxpr), *closed.consts]


def program_key(stand_in_jaxpr, physics_parts: list, devices) -> str:
    """The key of a program: its jaxpr with the physics stood in, the physics' own parts, the environment."""
    return digest([*jaxpr_parts(stand_in_jaxpr), *physics_parts, *environment_parts(devices)])


def export(jitted, args) -> jax.export.Exported | None:
    """``jitted`` traced and lowered for ``args`` as an exported program, or None when JAX refuses to
    export it (a custom call outside the targets it keeps stable): the caller then compiles it directly."""
    try:
        return jax.export.export(jitted)(*args)
    except ValueError as exc:
        if "custom calls" not in str(exc):
            raise
        return None


def load(key: str) -> jax.export.Exported | None:
    """The program stored under ``key``, or None (none stored, the cache off, or a file that does not load)."""
    where = folder()
    path = None if where is None else where / f"{key}.exported"
    if path is None or not path.is_file():
        return None
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception:  # noqa: BLE001 -- a truncated or foreign file is a miss; store() replaces it
        return None


def store(key: str, exported: jax.export.Exported) -> bool:
    """Keep ``exported`` under ``key`` (atomically); False when the cache is off."""
    where = folder()
    if where is None:
        return False
    where.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(where / f"{key}.exported", bytes(exported.serialize()))
    return True


def prepare_kernels(device) -> None:
    """Initialise the CPU's LAPACK kernels, which jaxlib 0.6 does only while lowering a linear-algebra
    op: a deserialized program that calls them first segfaults otherwise (jax-ml/jax#29610, fixed in
    jax 0.8). Lowering a 2x2 Cholesky factor for ``device`` (nothing is compiled) does it; GPUs need nothing."""
    if device.platform == "cpu":
        with jax.default_device(device):
            jax.jit(jnp.linalg.cholesky).lower(jax.ShapeDtypeStruct((2, 2), jnp.float32))
