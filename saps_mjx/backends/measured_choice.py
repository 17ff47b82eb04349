"""The fastest backend measured on this machine, kept for ``--backend auto``.

``saps-mjx bench --study STUDY --backend all`` times every backend that runs here (on a GPU also the
GPU's backend and the C engine together) at each backend's own batch, and keeps the episodes/s it
measured in :func:`path`, under this machine's :func:`signature`. ``auto`` then picks the fastest of
them on a machine with the same signature (``saps-mjx run`` a combination too; commands that keep a
results store one backend), and the run's manifest says so in ``backend_chosen``. On any other
machine ``auto`` falls back to the figures measured on each kind of machine
(:func:`saps_mjx.backends.base.default_backend_choice`). The record sits beside the compilation
cache, so ``SAPS_MJX_CACHE_DIR`` moves it too, and deleting it returns ``auto`` to those figures.
A combination of backends sizes each one's slots by these rates (:func:`rates`;
:func:`saps_mjx.rollout.run.rate_sized_slots`).
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib

FILE = "fastest-backend.json"


def path() -> pathlib.Path:
    from saps_mjx.backends import xla_cache

    return xla_cache.default_dir() / FILE


def signature() -> dict:
    """What a measured speed depends on: the devices, the cores and the versions that run them."""
    import importlib.util

    import jax
    import mujoco

    device = jax.devices()[0]
    return {"platform": device.platform, "device_kind": device.device_kind, "devices": jax.device_count(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "mujoco": mujoco.__version__,
            "warp": importlib.util.find_spec("warp") is not None}


def record(study: str, rows: list[dict]) -> pathlib.Path:
    """Keep ``rows`` (bench rows: ``backend``, ``episodes_per_s``) as this machine's measurement."""
    from saps_mjx.io.files import write_json

    where = path()
    where.parent.mkdir(parents=True, exist_ok=True)
    write_json(where, {"signature": signature(), "study": study,
                       "measured_on": datetime.date.today().isoformat(),
                       "episodes_per_s": {r["backend"]: round(float(r["episodes_per_s"]), 2) for r in rows},
                       # the slots each rate was measured at: a device's rate grows with its slots
                       "batch": {r["backend"]: int(r["batch"]) for r in rows if r.get("batch")}})
    return where


def kept_here() -> dict | None:
    """The record kept on this machine (``episodes_per_s`` as floats), or None where none is kept, it
    is not one of ours, or it was measured on a machine with another signature."""
    try:
        kept = json.loads(path().read_text())
        kept["episodes_per_s"] = {name: float(eps) for name, eps in kept["episodes_per_s"].items()}
        same_machine = kept["signature"] == signature()
    except (OSError, ValueError, KeyError, TypeError, AttributeError):  # none kept, or not one of ours
        return None
    return kept if same_machine else None


def fastest(combinations: bool = False) -> tuple[str, str] | None:
    """``(backend, why)``: the fastest measured here (combinations only when asked), or None where
    nothing was measured on a machine with this signature."""
    kept = kept_here()
    if kept is None:
        return None
    speeds = {name: eps for name, eps in kept["episodes_per_s"].items() if combinations or "+" not in name}
    if not speeds:
        return None
    best = max(speeds, key=speeds.get)
    return best, (f"the fastest measured on this machine: bench --study {kept.get('study')} on "
                  f"{kept.get('measured_on')} gave {best} {speeds[best]:,.1f} episodes/s, of "
                  + ", ".join(f"{n} {e:,.1f}" for n, e in sorted(speeds.items(), key=lambda kv: -kv[1])))


def rates(names) -> tuple[dict[str, float], str] | None:
    """``(episodes/s by name, where they come from)`` for every one of the backends ``names``, as
    measured on this machine; None where any of them was not (or nothing was measured here)."""
    kept = kept_here()
    if kept is None:
        return None
    speeds = kept["episodes_per_s"]
    if any(not speeds.get(name, 0.0) > 0 for name in names):  # unmeasured, or no rate (NaN, zero)
        return None
    return ({name: speeds[name] for name in names},
            f"bench --study {kept.get('study')} on {kept.get('measured_on')}, this machine")


def batches(names) -> dict[str, int]:
    """The batch (slots) each of ``names`` was measured at on this machine, for those kept with one."""
    kept = kept_here()
    if kept is None:
        return {}
    measured_at = kept.get("batch") or {}
    return {name: int(measured_at[name]) for name in names if name in measured_at}
