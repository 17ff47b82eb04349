"""A long command's finished work, kept in its output folder, so that the same command run again after a
crash (a killed job, a full disk, a lost node) resumes where it stopped and ends with the same bytes.

``saps-mjx calibrate`` keeps its optimiser's state after every generation; ``saps-mjx sensitivity``
keeps the rows of each finished chunk of sample points. Both live in ``OUT/progress/``:
``identity.json`` (what the work depends on: the config, the engine, the versions -- and its
fingerprint) and one file per finished step, each written atomically (a temporary file renamed over
it), so a step file is whole or absent. A folder holding another run's progress is refused before any
work. The folder is removed once the command's results are written.

A state file is a pickle (pycma's optimiser pickles, nothing else keeps it): like any pickle it runs
code when read, so resume only from an output folder you wrote.
"""

from __future__ import annotations

import json
import pathlib
import pickle
import shutil

from saps_mjx.chunk_store import canonical, fingerprint, result_versions

PROGRESS = "progress"
IDENTITY = "identity.json"
PICKLE_PROTOCOL = 4  # a choice: readable by every Python this project supports, and stable across them


def config_identity(config) -> dict:
    """What a command's work depends on: its whole parsed config (a frozen dataclass: the study, the
    targets or factors, the search's settings) with the engine resolved (``auto`` is this machine's)."""
    import dataclasses

    from saps_mjx.backends import resolve_backend_name

    settings = config.settings
    backend = resolve_backend_name(settings.backend) if isinstance(settings.backend, str) else settings.backend.name
    fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name != "settings"}
    return {"config": fields, "backend": backend, "batch_per_device": settings.batch_per_device}


class Progress:
    """The progress folder of one command's output folder ``out``, for work of ``identity``."""

    def __init__(self, out, command: str, identity: dict):
        self.folder = pathlib.Path(out) / PROGRESS
        content = {"command": command, "identity": canonical(identity), "versions": result_versions()}
        self.record = {**content, "fingerprint": fingerprint(content)}

    def check(self) -> bool:
        """Whether there is progress to resume (False: none); progress of other work is a one-line ValueError."""
        path = self.folder / IDENTITY
        if not path.is_file():
            return False
        try:
            found = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            found = None
        if not isinstance(found, dict) or found.get("fingerprint") != self.record["fingerprint"]:
            what = found.get("command", "another command") if isinstance(found, dict) else "a damaged record"
            raise ValueError(f"--out: {self.folder} holds the progress of other work ({what} with another config, "
                             f"settings or versions); resume with those, or remove {self.folder}, or use another "
                             f"folder")
        return True

    def start(self) -> None:
        """Keep the identity (once), so that later step files are known to be of this work."""
        from saps_mjx.files import write_json

        if not self.check():
            self.folder.mkdir(parents=True, exist_ok=True)
            write_json(self.folder / IDENTITY, self.record)

    def save_state(self, name: str, state) -> None:
        from saps_mjx.files import atomic_write_bytes

        atomic_write_bytes(self.folder / f"{name}.pkl", pickle.dumps(state, protocol=PICKLE_PROTOCOL))

    def load_state(self, name: str):
        """The state saved under ``name``, or None when there is none (or no progress at all)."""
        path = self.folder / f"{name}.pkl"
        if not self.check() or not path.is_file():
            return None
        try:
            return pickle.loads(path.read_bytes())
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, TypeError) as exc:
            raise ValueError(f"--out: {path} is damaged ({type(exc).__name__}); remove {self.folder} to start "
                             f"again") from None

    def save_rows(self, index: int, rows: list[dict]) -> list[dict]:
        """Keep chunk ``index``'s rows; returns them as they read back (a tuple is a list), which is what
        the caller must go on with, so that a resumed run and an uninterrupted one see the same rows."""
        from saps_mjx.files import atomic_write_text

        text = json.dumps(rows)
        atomic_write_text(self.folder / f"chunk_{index:06d}.json", text)
        return json.loads(text)

    def load_rows(self, index: int) -> list[dict] | None:
        """The rows of finished chunk ``index``, or None when it is not finished (or unreadable: run again)."""
        path = self.folder / f"chunk_{index:06d}.json"
        try:
            rows = json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        return rows if isinstance(rows, list) else None

    def clear(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
