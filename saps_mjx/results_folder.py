"""Where a command's results go, so that no result is ever overwritten by another run's.

A results folder holds one configuration: its ``manifest.json`` records the study's config. A new run
goes to the folder asked for when that folder is new, empty, or holds the same configuration (the
same seed gives the same numbers, so nothing is lost). When it holds another configuration:

- the default folder is kept and the run goes beside it, to ``NAME-HASH`` (the first 8 hex digits of
  the new configuration's sha256), so the same configuration finds its folder again;
- a folder named with ``--out`` is refused in one line, unless ``--overwrite`` is given.

Files are written into a hidden staging folder beside the target and moved in only when the run has
finished (the manifest last), so an interrupted run leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pathlib
import shutil
import tempfile
from typing import Iterator

MANIFEST = "manifest.json"


def config_sha256(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def stored_config(folder: pathlib.Path) -> dict | None:
    """The configuration a results folder was made with (None: no readable manifest)."""
    try:
        record = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return record.get("config") if isinstance(record, dict) else None


def _normal(config: dict) -> dict:
    """``config`` as JSON reads it back (tuples as lists), so a stored one compares equal."""
    return json.loads(json.dumps(config, default=str))


def differences(old: dict, new: dict) -> list[str]:
    """The top-level fields where two configurations differ."""
    old, new = _normal(old), _normal(new)
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def holds_other_files(folder: pathlib.Path) -> bool:
    return folder.is_dir() and any(not p.name.startswith(".") for p in folder.iterdir())


def choose(requested: str | None, default: str, config: dict, overwrite: bool = False) -> tuple[pathlib.Path, str]:
    """(the folder this run writes to, why, in words for the console). Raises ``ValueError`` naming
    ``--out`` when an explicitly named folder holds another run and ``overwrite`` is not set."""
    folder = pathlib.Path(requested or default)
    stored = stored_config(folder)
    if stored is None and not holds_other_files(folder):
        return folder, ""
    if stored is not None and not differences(stored, config):
        return folder, f"{folder} holds the same configuration: its files are replaced"
    what = (f"a run with other {', '.join(differences(stored, config))}" if stored is not None
            else "files of no saps-mjx run")
    if overwrite:
        return folder, f"{folder} held {what}: replaced (--overwrite)"
    if requested:
        raise ValueError(f"--out {folder}: holds {what}; choose another folder or pass --overwrite")
    beside = folder.with_name(f"{folder.name}-{config_sha256(config)[:8]}")
    there = stored_config(beside)
    if there is not None and differences(there, config):
        raise ValueError(f"--out: {beside} holds another run; name a folder with --out")
    return beside, f"{folder} holds {what}; kept, and this run goes to {beside}"


def check_parent_writable(folder: pathlib.Path, field: str = "--out") -> None:
    """Fail up front (one line) when the folder's parent cannot take a staging folder."""
    parent = folder.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(dir=parent, prefix=".write-probe-")
        pathlib.Path(probe).rmdir()
    except OSError as e:
        reason = " ".join((e.strerror or str(e)).split())
        raise ValueError(f"{field}: cannot write to {folder}: {reason}") from e


@contextlib.contextmanager
def staged(folder: pathlib.Path) -> Iterator[pathlib.Path]:
    """A hidden folder beside ``folder`` to write into; on success its files move into ``folder``
    (the manifest last, so its presence marks a complete folder); on any error it is removed."""
    check_parent_writable(folder)
    stage = pathlib.Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.partial-"))
    stage.chmod(0o777 & ~_umask())  # mkdtemp's 0700 would make a results folder private
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    publish(stage, folder)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish(stage: pathlib.Path, folder: pathlib.Path) -> None:
    if not folder.exists():
        stage.rename(folder)
        return
    (folder / MANIFEST).unlink(missing_ok=True)  # a half-replaced folder must not look complete
    entries = sorted(stage.iterdir(), key=lambda p: p.name == MANIFEST)
    for entry in entries:
        target = folder / entry.name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        entry.replace(target)
    stage.rmdir()
