"""A long command's finished work, kept in its output folder, so that the same command run again after a
crash (a killed job, a full disk, a lost node) resumes where it stopped and ends with the same bytes.

``saps-mjx calibrate`` keeps, after every generation, what its optimisers asked and were told (the
candidates and their losses) with the best candidates and the loss curve; ``saps-mjx sensitivity``
keeps the rows of each finished chunk of sample points. Both live in ``OUT/progress/``:
``identity.json`` (what the work depends on: the config, the engine, the versions -- and its
fingerprint) and one file per finished step, each written atomically (a temporary file renamed over
it), so a step file is whole or absent. A folder holding another run's progress is refused before any
work. The folder is removed once the command's results are written.

Every file kept is JSON, read back as numbers, strings, lists and mappings, nothing else: nothing in
the folder is run or turned into objects, so a file anyone could write there (the identity's
fingerprint is no secret, so it proves nothing) can at worst hold wrong numbers. calibrate's state is
checked for the shape its fit expects and replayed through fresh optimisers, which must ask for the
very candidates it records; a file that fails either is refused in one line. A pickle (what older
versions kept) is refused unread, since reading one runs code.
"""

from __future__ import annotations

import json
import pathlib
import shutil
from typing import Callable

from saps_mjx.store.chunk_store import canonical, fingerprint, result_versions
from saps_mjx.core.errors import UserError

PROGRESS = "progress"
IDENTITY = "identity.json"


def config_identity(config) -> dict:
    """What a command's work depends on: its whole parsed config (a frozen dataclass: the study, the
    targets or factors, the search's settings) with the engine resolved (``auto`` is this machine's)."""
    import dataclasses

    from saps_mjx.backends.base import resolve_choice

    settings = config.settings
    backend = resolve_choice(settings.backend).label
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
            raise UserError(f"--out: {self.folder} holds the progress of other work ({what} with another config, "
                            f"settings or versions); resume with those, or remove {self.folder}, or use another "
                            f"folder")
        pickles = sorted(self.folder.glob("*.pkl"))
        if pickles:
            raise UserError(f"--out: {pickles[0]} is damaged (a pickle, which is never read: reading one runs "
                            f"code); remove {self.folder} to start again")
        return True

    def start(self) -> None:
        """Keep the identity (once), so that later step files are known to be of this work."""
        from saps_mjx.io.files import write_json

        if not self.check():
            self.folder.mkdir(parents=True, exist_ok=True)
            write_json(self.folder / IDENTITY, self.record)

    def save_state(self, name: str, state):
        """Keep ``state`` (JSON: numbers, strings, lists, mappings) under ``name``; returns it as it reads
        back (a tuple is a list), which is what the caller must go on with, as :meth:`save_rows`."""
        from saps_mjx.io.files import atomic_write_text

        text = json.dumps(state)  # NaN and Infinity as Python's json writes and reads them: a loss may be either
        atomic_write_text(self.folder / f"{name}.json", text)
        return json.loads(text)

    def load_state(self, name: str, read: Callable):
        """``read`` of the state saved under ``name`` (None when there is none, or no progress at all).
        ``read`` takes the file's JSON value and returns the state it holds, or raises a ValueError saying
        what is wrong, which becomes the one-line refusal of the file."""
        path = self.folder / f"{name}.json"
        if not self.check() or not path.is_file():
            return None
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, RecursionError) as exc:  # not UTF-8, not JSON, an integer of 4300+ digits, too deep
            raise UserError(f"--out: {path} is damaged (not JSON: {type(exc).__name__}); remove {self.folder} "
                            f"to start again") from None
        try:
            return read(data)
        except ValueError as exc:
            raise UserError(f"--out: {path} is damaged ({exc}); remove {self.folder} to start again") from None

    def save_rows(self, index: int, rows: list[dict]) -> list[dict]:
        """Keep chunk ``index``'s rows; returns them as they read back (a tuple is a list), which is what
        the caller must go on with, so that a resumed run and an uninterrupted one see the same rows."""
        from saps_mjx.io.files import atomic_write_text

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
