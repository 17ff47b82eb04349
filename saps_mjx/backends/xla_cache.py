"""JAX's persistent compilation cache: a study's compiled programs kept on disk between runs.

A study's programs (the MJX scan; the C engine's jitted controller pieces) take seconds to a minute
to compile and are the same from one run of a study or sweep to the next. The command line turns
JAX's persistent cache on once at start-up (:func:`enable`), never an import of a library module,
so library users and tests choose for themselves.

Where: ``$SAPS_MJX_CACHE_DIR``, else ``$XDG_CACHE_HOME/saps-mjx/jax``, else
``~/.cache/saps-mjx/jax``; ``SAPS_MJX_NO_CACHE=1`` (or ``enable(off=True)``) leaves it off. JAX's
thresholds are lowered to nothing so that the small CPU programs of the C engine (compiled in well
under a second each, a few hundred kB) are kept too. :func:`counts` says how many compiles were
served from the cache and how many were written to it (JAX's monitoring events), so that a run can
record whether its compile was a hit.
"""

from __future__ import annotations

import os
import pathlib

import jax
from saps_mjx.core.errors import UserError

CACHE_DIR_ENV = "SAPS_MJX_CACHE_DIR"
NO_CACHE_ENV = "SAPS_MJX_NO_CACHE"
_EVENTS = {"/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "misses"}
_counts = {"hits": 0, "misses": 0}
_listening = False


def default_dir() -> pathlib.Path:
    """``$SAPS_MJX_CACHE_DIR``, else the user's cache folder (XDG) / saps-mjx / jax."""
    if os.environ.get(CACHE_DIR_ENV):
        return pathlib.Path(os.environ[CACHE_DIR_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base) / "saps-mjx" / "jax"


def off_by_environment() -> bool:
    """Whether ``SAPS_MJX_NO_CACHE`` asks for no cache (any value but empty, 0, false, no)."""
    return os.environ.get(NO_CACHE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _count(event: str, **_kw) -> None:
    if event in _EVENTS:
        _counts[_EVENTS[event]] += 1


def listen() -> None:
    """Count cache hits and writes from now on (once per process)."""
    global _listening
    if not _listening:
        jax.monitoring.register_event_listener(_count)
        _listening = True


def counts() -> dict:
    """Compiles served from the persistent cache (``hits``) and written to it (``misses``) so far."""
    return dict(_counts)


def enable(path=None, *, off: bool = False) -> pathlib.Path | None:
    """Turn the persistent cache on in ``path`` (default :func:`default_dir`); returns the folder, or
    None when it stays off (``off``, or ``SAPS_MJX_NO_CACHE``). Safe to call again."""
    if off or off_by_environment():
        return None
    folder = pathlib.Path(path) if path is not None else default_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{CACHE_DIR_ENV}: cannot create the compilation cache {folder} ({exc.strerror})") from None
    listen()
    if active_dir() != str(folder):
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # -1: no size limit
        _reset()  # JAX decides once whether to use its cache: ask again
    return folder


def disable() -> None:
    """Back to no persistent cache (tests restore the process this way)."""
    jax.config.update("jax_compilation_cache_dir", None)
    _reset()


def active_dir() -> str | None:
    """The folder JAX caches compiled programs in now, or None."""
    return jax.config.jax_compilation_cache_dir if jax.config.jax_enable_compilation_cache else None


def _reset() -> None:
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()
