"""What a results folder records of how it was made (``manifest.json``)."""

from __future__ import annotations

import datetime as _dt


def manifest(study, command: str, **extra) -> dict:
    """Config, versions, machine, the command that made it, and the provenance of its inputs (what was
    set or calibrated from where, and which numbers are predictions), with ``extra`` run facts."""
    from saps_mjx.reports.provenance import provenance_record
    from saps_mjx.io.run_metadata import machine, versions

    here = machine()
    return {"study": study.name, "scene": study.scene, "episodes": study.episodes, "seed": study.seed,
            "config": study.to_dict(), "provenance": provenance_record(study.to_dict()),
            "versions": versions(), "machine": here, "device": here["device"], "command": command,
            "finished_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **extra}
