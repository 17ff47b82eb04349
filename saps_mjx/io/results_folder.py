"""Where a command's results go, so that no result is ever overwritten by another run's.

A results folder holds one configuration: its ``manifest.json`` records the study's config. A new run
goes to the folder asked for when that folder is new or empty. When it holds a run already, nothing
of it is written over, unless ``--overwrite`` is given:

- the same configuration's run is kept and the new run refused in one line (its numbers would be
  the same, its times and versions not): ``--overwrite`` runs it again;
- with another configuration, the default folder is kept and the run goes beside it, to
  ``NAME-HASH`` (the first 8 hex digits of the new configuration's sha256), where the same
  configuration finds its folder again; a folder named with ``--out`` is refused in one line.

:func:`check_unwritten` is the same rule for the commands that write named files into a folder.

Files are written into a hidden staging folder beside the target and moved in only when the run has
finished (the manifest last), so an interrupted run leaves nothing behind.

One writer per folder: a command that writes a folder first takes its claim (:func:`claimed`), an
exclusive ``flock`` on a hidden claim file, so a second command into the same folder at the same time
is refused in one line before any work. The operating system drops the lock when its process dies,
however it dies, so a killed run never blocks the next one, and the next one removes the staging
folders a killed run left. (On NFS, Linux implements ``flock`` with the server's byte-range locks;
where a filesystem has no ``flock`` at all, the claim is an exclusively created file instead, whose
holder's process is checked on the same host.)
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import glob
import hashlib
import json
import os
import pathlib
import shutil
import socket
import tempfile
import time
from typing import Iterator
from saps_mjx.core.errors import UserError

MANIFEST = "manifest.json"
CLAIM = ".writer"  # inside a folder written in place: the claim of the command writing it
STAGE_INFIX = ".partial-"  # a staging folder is ``.NAME.partial-XXXXXXXX`` beside its target
STAGE_SUFFIX_BYTES = len(STAGE_INFIX) + 2 + 8  # the dot, a spare, and mkdtemp's 8 random characters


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
    check_target(folder)
    stored = stored_config(folder)
    if stored is None and not holds_other_files(folder):
        return folder, ""
    same = stored is not None and not differences(stored, config)
    what = ("this configuration's run already" if same else
            f"a run with other {', '.join(differences(stored, config))}" if stored is not None
            else "files of no saps-mjx run")
    if overwrite:
        return folder, f"{folder} held {what}: replaced (--overwrite)"
    if same:  # nothing is written over a run, not even the same one's (its times and versions would change)
        raise UserError(f"--out {folder}: holds {what}, kept as it is; pass --overwrite to run it again, or "
                        f"name another folder")
    if requested:
        raise UserError(f"--out {folder}: holds {what}; choose another folder or pass --overwrite")
    beside = folder.with_name(f"{folder.name}-{config_sha256(config)[:8]}")
    there = stored_config(beside)
    if there is not None and differences(there, config):
        raise UserError(f"--out: {beside} holds another run; name a folder with --out")
    if there is not None:
        raise UserError(f"--out {beside}: holds this configuration's run already, kept as it is; pass --overwrite "
                        f"with --out {beside} to run it again, or name another folder")
    return beside, f"{folder} holds {what}; kept, and this run goes to {beside}"


def check_unwritten(folder, names, overwrite: bool = False, field: str = "--out", what: str = "run") -> None:
    """Refuse (one line, before any work) to write ``folder``'s ``names`` where one is there already,
    left by an earlier ``what``, unless ``overwrite``: a command never writes over what it wrote before."""
    folder = pathlib.Path(folder)
    there = [name for name in names if (folder / name).exists()]
    if there and not overwrite:
        raise UserError(f"{field} {folder}: holds {there[0]} of an earlier {what} already; pass --overwrite "
                        f"to replace it, or name another folder")


def check_parent_writable(folder: pathlib.Path, field: str = "--out") -> None:
    """Fail up front (one line) when the folder's parent cannot take a staging folder."""
    parent = folder.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(dir=parent, prefix=".write-probe-")
        pathlib.Path(probe).rmdir()
    except OSError as e:
        reason = " ".join((e.strerror or str(e)).split())
        raise UserError(f"{field}: cannot write to {folder}: {reason}") from e


def check_target(folder: pathlib.Path, field: str = "--out") -> None:
    """Refuse (one line) a folder that can never be written: an existing file, or a name too long for
    its filesystem once the staging suffix is added."""
    try:
        name_max = os.pathconf(".", "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255  # POSIX's usual NAME_MAX, where the filesystem does not say
    for part in folder.parts:
        if len(os.fsencode(part)) + STAGE_SUFFIX_BYTES > name_max:
            raise UserError(f"{field}: the folder name {part[:40]!r}... is {len(os.fsencode(part))} bytes; "
                            f"at most {name_max - STAGE_SUFFIX_BYTES} are allowed")
    if folder.exists() and not folder.is_dir():
        raise UserError(f"{field}: {folder} is a file, not a folder; name a folder")


def claim_file(folder: pathlib.Path, in_place: bool) -> pathlib.Path:
    """Where ``folder``'s claim lives: inside it when it is written in place, else beside it (a staged
    folder does not exist until its run has finished)."""
    folder = folder.resolve()
    return folder / CLAIM if in_place else folder.parent / f".{folder.name}{CLAIM}"


def _lock(path: pathlib.Path, folder: pathlib.Path, field: str) -> int:
    """An open descriptor holding the exclusive lock of claim file ``path``; a held one is a one-line
    ValueError naming its holder."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 200).decode("utf-8", "replace").strip() or "another command"
            os.close(fd)
            raise UserError(f"{field}: {folder} is being written by {holder}; wait for it to finish or name "
                            f"another folder") from None
        except OSError as exc:
            if exc.errno not in NO_FLOCK:
                raise
            os.close(fd)  # a filesystem without flock (Lustre unless mounted -o flock): an exclusive file
            return _exclusive_claim(path, folder, field)
        try:  # the file may have been released and removed between open and flock: lock the one there now
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


# flock's errors where a filesystem does not offer it at all (as opposed to a lock someone holds)
NO_FLOCK = {errno.ENOSYS, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL}


def holder_text() -> bytes:
    return f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode()


def _exclusive_claim(path: pathlib.Path, folder: pathlib.Path, field: str) -> int:
    """Where flock is missing: the claim file, written whole to a draft and linked to its name (``link``
    fails where the name exists), holding its holder. One that names no holder, or a process of this
    host that no longer runs, is stale and replaced; any other refuses (one line)."""
    draft = path.with_name(f"{path.name}.{os.getpid()}.draft")
    draft.write_bytes(holder_text())
    try:
        while True:
            try:
                os.link(draft, path)
                return os.open(path, os.O_RDWR)
            except FileExistsError:
                pass
            try:
                holder = path.read_text(encoding="utf-8", errors="replace").strip()
            except FileNotFoundError:
                continue
            words = holder.split()
            mine = len(words) >= 4 and words[0] == "pid" and words[1].isdigit()
            if not mine or (words[3] == socket.gethostname() and not _alive(int(words[1]))):
                path.unlink(missing_ok=True)  # empty (the flock probe's) or its process is gone
                continue
            raise UserError(f"{field}: {folder} is being written by {holder}; wait for it to finish, or "
                            f"remove {path} if no command is writing it")
    finally:
        draft.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def claimed(folder, field: str = "--out", in_place: bool = True) -> Iterator[pathlib.Path]:
    """Hold the one-writer claim of ``folder`` while the block runs (see the module's docstring).
    ``in_place``: the command writes into ``folder`` itself (created here); else it stages beside it."""
    folder = pathlib.Path(folder)
    check_target(folder, field)
    if in_place:
        from saps_mjx.io.files import check_writable_dir

        check_writable_dir(folder, field)
    else:
        check_parent_writable(folder, field)
    path = claim_file(folder, in_place)
    fd = _lock(path, folder, field)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, holder_text())
        remove_abandoned_stages(folder)
        yield folder
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # before the lock goes, so a waiting opener finds no stale file (see _lock)
        os.close(fd)


def remove_abandoned_stages(folder: pathlib.Path) -> None:
    """Remove the staging folders a killed run into ``folder`` left; only the claim's holder calls this,
    so no live run is writing them."""
    parent = folder.resolve().parent
    for stage in parent.glob(f".{glob.escape(folder.resolve().name)}{STAGE_INFIX}*"):
        if stage.is_dir() and not stage.is_symlink():
            shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def staged(folder: pathlib.Path) -> Iterator[pathlib.Path]:
    """A hidden folder beside ``folder`` to write into; on success its files move into ``folder``
    (the manifest last, so its presence marks a complete folder); on any error it is removed."""
    check_parent_writable(folder)
    stage = pathlib.Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}{STAGE_INFIX}"))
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
