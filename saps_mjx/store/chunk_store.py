"""The chunk store: a sweep's episodes kept as verified chunks that any number of workers fill.

A store (a folder) holds ``sweep.json`` (the store's identity -- the expanded config, backend,
per-device batch, chunk size and the versions that change results -- and its fingerprint, a hash of
all of it, so a hand-edited ``sweep.json`` is refused) and ``chunks/chunk_NNNNNN.parquet``, each
written atomically when its chunk finishes, carrying in its Parquet metadata what proves it whole:
its index, row count, a checksum of its rows and the fingerprint. Every chunk is verified whenever
the store is opened; a damaged one is set aside (``.bad``) and run again, a file that is no chunk
of the store is refused. Chunk ``i`` always holds the same episodes, so a store is resumed by
running only its missing chunks, none lost and none twice.

Workers share a store with no coordinator and no lock (``flock`` is unreliable on NFS and Lustre):
a worker claims chunk ``i`` by publishing ``chunks/chunk_NNNNNN.claim`` exclusively and whole, renews
that lease while the chunk runs and removes it once the chunk file is written; a claim left unrenewed
for :data:`LEASE_S` (its worker died), or one that names no worker (empty, truncated), is taken over
(:class:`Claims`). ``saps-mjx screen``, whose rounds depend on the one before, keeps one run per store
with :meth:`Store.locked` instead.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import hashlib
import json
import math
import os
import pathlib
import re
import secrets
import socket
import threading
import time

import numpy as np

from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

SWEEP_JSON = "sweep.json"
CHUNKS = "chunks"

STORE_FORMAT = 3  # 1: unverified CSV chunks; 2: JSON chunks; 3: Parquet chunks
JSON_CHUNKS_FORMAT = 2  # an older saps-mjx's stores: refused with a way out, not read
RESULT_VERSIONS = ("saps-mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx")  # packages whose version changes numbers
CHUNK_SUFFIX = ".parquet"
CHUNK_NAME = re.compile(r"chunk_(\d{6,})\.parquet")
CHUNK_LIKE = (CHUNK_SUFFIX, ".json")  # suffixes of files that would pass for chunks (".json": an older store's)
PROOF_KEY = b"saps_mjx.chunk"  # the Parquet schema metadata key of a chunk's proof of wholeness


# The errors of a full filesystem: no space left, and over the user's quota (common on cluster filesystems).
NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


class StorageFull(OSError):
    """A chunk could not be written for want of space. Its temporary file is removed (the store holds its
    finished chunks, each whole) and the chunk runs again when the command is run again."""


def result_versions() -> dict[str, str]:
    from saps_mjx.io.run_metadata import versions

    every = versions()
    return {pkg: every[pkg] for pkg in RESULT_VERSIONS}


def identity(study: Study, backend: str, batch_size: int, chunk_size: int) -> dict:
    """Everything a sweep's episodes depend on: the study (less its free-text description), the engine,
    the per-device batch (MJX's numbers depend on it), the chunking and the versions."""
    config = study.to_dict()
    config.pop("description", None)
    return {"study": config, "backend": backend, "batch_size": batch_size, "chunk_size": chunk_size,
            "versions": result_versions()}


def fingerprint(content: dict) -> str:
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:16]


def canonical(value):
    """``value`` as it reads back from JSON (tuples are lists), so a fresh identity compares with a stored one."""
    return json.loads(json.dumps(value, default=str))


def chunk_count(total: int, chunk: int) -> int:
    return math.ceil(total / chunk)


def rows_digest(rows: list[dict], columns: list[str]) -> str:
    """A checksum of rows (of their CSV text), so it is the same whatever file format holds them."""
    from saps_mjx.io.files import csv_text

    return hashlib.sha256(csv_text(rows, columns).encode()).hexdigest()


def _plain(value):
    """A row value as Python's own type (a numpy scalar becomes its Python number)."""
    return value.item() if isinstance(value, np.generic) else value


def column_type(name: str, values: list):
    """The Arrow type of one episode column: bool, int64, float64 (a mix of ints and floats too), string,
    or null when every value is None; anything else is an error naming the column."""
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if not kinds:
        return pa.null()
    for only, arrow in ((bool, pa.bool_()), (int, pa.int64()), (str, pa.string())):
        if kinds == {only}:
            return arrow
    if kinds <= {int, float}:
        return pa.float64()
    raise UserError(f"column {name!r}: values of types {sorted(k.__name__ for k in kinds)} share no Parquet type")


def rows_table(rows: list[dict]):
    """``rows`` as an Arrow table, one typed column per key of the first row."""
    import pyarrow as pa

    columns = {}
    for name in rows[0]:
        values = [_plain(row[name]) for row in rows]
        kind = column_type(name, values)
        if pa.types.is_floating(kind):  # ints among floats are stored (and so read back) as floats
            values = [None if v is None else float(v) for v in values]
        columns[name] = pa.array(values, type=kind)
    return pa.table(columns)


def chunk_bytes(table, proof: dict) -> bytes:
    """A chunk file's bytes: ``table`` as Parquet with ``proof`` in its schema metadata."""
    from saps_mjx.io.files import parquet_bytes

    return parquet_bytes(table, {PROOF_KEY: json.dumps(proof, sort_keys=True).encode()})


def chunk_contents(data: bytes) -> tuple[list[dict], dict]:
    """The rows and the proof of a chunk file's bytes; a file that is no such chunk raises ValueError."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(pa.BufferReader(data))
        proof = json.loads((table.schema.metadata or {})[PROOF_KEY])
    except (OSError, pa.ArrowException, KeyError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"unreadable ({type(exc).__name__})") from None
    if not isinstance(proof, dict):
        raise UserError("unreadable (its proof is not a record)")
    return table.to_pylist(), proof


@dataclasses.dataclass
class ChunkCheck:
    """What a store's chunk folder holds: the chunks that prove themselves whole, the damaged ones
    (index -> why) and files that are no chunk of this sweep."""

    valid: set[int]
    damaged: dict[int, str]
    foreign: list[pathlib.Path]


@dataclasses.dataclass
class Store:
    """A sweep's results store (see the module docstring); every chunk is verified whenever it is read."""

    root: pathlib.Path

    def __post_init__(self):
        self.root = pathlib.Path(self.root)

    @property
    def chunk_dir(self) -> pathlib.Path:
        return self.root / CHUNKS

    @property
    def header_path(self) -> pathlib.Path:
        return self.root / SWEEP_JSON

    def chunk_path(self, index: int) -> pathlib.Path:
        return self.chunk_dir / f"chunk_{index:06d}{CHUNK_SUFFIX}"

    def claim_path(self, index: int) -> pathlib.Path:
        return self.chunk_dir / f"chunk_{index:06d}{CLAIM_SUFFIX}"

    @property
    def report_claim_path(self) -> pathlib.Path:
        return self.chunk_dir / f"report{CLAIM_SUFFIX}"

    def done_chunks(self) -> set[int]:
        """Indices of the chunk files present (not yet verified: see :meth:`check`)."""
        if not self.chunk_dir.is_dir():
            return set()
        return {int(m.group(1)) for p in self.chunk_dir.iterdir() if (m := CHUNK_NAME.fullmatch(p.name))}

    # ---- the header: sweep.json
    def header(self) -> dict | None:
        """The verified ``sweep.json``, or None when there is none; a damaged or hand-edited one is refused."""
        if not self.header_path.is_file():
            return None
        where = f"{self.header_path}"
        try:
            header = json.loads(self.header_path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UserError(f"{where}: damaged (not JSON: {exc}); use another folder") from None
        if isinstance(header, dict) and header.get("format") == JSON_CHUNKS_FORMAT:
            raise UserError(f"{where}: a store of an older saps-mjx (JSON chunks), which this one does not "
                            f"read; rerun the sweep into a new --out")
        if not isinstance(header, dict) or header.get("format") != STORE_FORMAT:
            raise UserError(f"{where}: not a store of this saps-mjx (format {STORE_FORMAT}); use another folder")
        content = {k: v for k, v in header.items() if k != "fingerprint"}
        if header.get("fingerprint") != fingerprint(content):
            raise UserError(f"{where}: its fingerprint does not match its contents (edited by hand or damaged); "
                            f"a store's identity cannot be changed: use another folder")
        return header

    def new_header(self, ident: dict, total: int) -> dict:
        content = {"format": STORE_FORMAT, "identity": canonical(ident), "episodes_total": total,
                   "chunks_total": chunk_count(total, ident["chunk_size"])}
        return {**content, "fingerprint": fingerprint(content)}

    def keep_header(self, header: dict) -> dict:
        """Write ``sweep.json`` unless it is there, and return the store's header. Published exclusively
        (a hard link of a whole file fails where one exists), so of workers starting together one
        header wins and the others read it; written with the first claim or chunk, so a failed start
        leaves no store behind."""
        from saps_mjx.io.files import write_json

        if self.header_path.is_file():
            return self.header()
        self.chunk_dir.mkdir(parents=True, exist_ok=True)
        draft = self.root / f".{SWEEP_JSON}.{secrets.token_hex(8)}"
        write_json(draft, header)
        try:
            os.link(draft, self.header_path)
        except FileExistsError:
            return self.header()
        finally:
            draft.unlink()
        return header

    # ---- chunks
    def write_chunk(self, header: dict, index: int, rows: list[dict]) -> list[dict]:
        """Write chunk ``index`` with what proves it whole; atomic, so a chunk file is complete or absent.
        Returns the rows as the chunk holds them (ints among a column's floats are floats)."""
        from saps_mjx.io.files import atomic_write_bytes

        if self.keep_header(header)["fingerprint"] != header["fingerprint"]:
            raise UserError(f"--out {self.root}: another worker started this store with other settings (config, "
                            f"backend or batch); run again to join it with the store's, or use another folder")
        table = rows_table(rows)
        kept = table.to_pylist()
        proof = {"index": index, "fingerprint": header["fingerprint"], "rows": len(kept),
                 "sha256": rows_digest(kept, table.column_names)}
        try:
            atomic_write_bytes(self.chunk_path(index), chunk_bytes(table, proof))
        except OSError as exc:
            if exc.errno in NO_SPACE:
                raise StorageFull(exc.errno, f"{self.chunk_path(index).name}: {os.strerror(exc.errno)}") from None
            raise
        return kept

    def read_chunk(self, header: dict, index: int) -> list[dict]:
        """Chunk ``index``'s rows, or a one-line ValueError saying why it is not whole."""
        path = self.chunk_path(index)
        chunk = header["identity"]["chunk_size"]
        expected = min(chunk, header["episodes_total"] - index * chunk)
        try:
            rows, proof = chunk_contents(path.read_bytes())
        except OSError as exc:
            raise UserError(f"{path.name}: unreadable ({type(exc).__name__})") from None
        except ValueError as exc:
            raise UserError(f"{path.name}: {exc}") from None
        for field, want in (("index", index), ("fingerprint", header["fingerprint"]), ("rows", expected)):
            if proof.get(field) != want:
                raise UserError(f"{path.name}: {field} is {proof.get(field)!r}, this store needs {want!r}")
        if len(rows) != expected or proof.get("sha256") != rows_digest(rows, list(rows[0]) if rows else []):
            raise UserError(f"{path.name}: its rows do not match its checksum")
        return rows

    def foreign(self, header: dict) -> list[pathlib.Path]:
        """Files named like chunks that are no chunk of this sweep (an index past its last chunk, or an
        older store's JSON chunk)."""
        if not self.chunk_dir.is_dir():
            return []
        n_chunks = header["chunks_total"]
        return sorted(p for p in self.chunk_dir.iterdir() if p.name.startswith("chunk_") and p.suffix in CHUNK_LIKE
                      and not ((m := CHUNK_NAME.fullmatch(p.name)) and int(m.group(1)) < n_chunks))

    def check(self, header: dict, trusted: set[int] = frozenset()) -> ChunkCheck:
        """Verify every chunk file against the header (those in ``trusted`` were verified already)."""
        valid, damaged = set(), {}
        for index in sorted(i for i in self.done_chunks() if i < header["chunks_total"]):
            try:
                if index not in trusted:
                    self.read_chunk(header, index)
                valid.add(index)
            except ValueError as exc:
                damaged[index] = str(exc)
        return ChunkCheck(valid, damaged, self.foreign(header))

    def set_aside(self, index: int) -> None:
        """Keep a damaged chunk as evidence (``.bad``), out of the way of the one that replaces it."""
        path = self.chunk_path(index)
        with contextlib.suppress(FileNotFoundError):  # already set aside by another worker
            path.replace(path.with_name(path.name + ".bad"))

    def rows(self) -> list[dict]:
        """The rows of every chunk there, in grid order, each chunk verified; damage is a one-line error."""
        header = self.header()
        if header is None:
            raise UserError(f"{self.root}: no {SWEEP_JSON}, so its chunks cannot be verified")
        foreign = self.foreign(header)
        if foreign:
            raise UserError(f"{self.root}: {foreign[0].name} is not a chunk of this sweep; remove it")
        out = []
        try:
            for index in sorted(i for i in self.done_chunks() if i < header["chunks_total"]):
                out.extend(self.read_chunk(header, index))
        except ValueError as exc:
            raise UserError(f"{self.root}: {exc}; run the sweep again to repair it") from None
        return out

    @contextlib.contextmanager
    def locked(self):
        """Hold the store for one process (a screen's rounds, which take no claims), so a second run into
        it is refused, not run twice. The kernel drops the lock with the process, however it ends."""
        import fcntl

        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".lock", "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                raise UserError(f"--out {self.root}: {holder} is running into it; wait for it to "
                                f"finish (then run again) or use another folder") from None
            f.truncate(0)
            f.write(f"saps-mjx pid {os.getpid()}")
            f.flush()
            yield


# ---------------------------------------------------------------- claims with leases

CLAIM_SUFFIX = ".claim"
# A choice: two minutes is far beyond the clock skew of NTP-synchronised nodes (milliseconds) and a
# shared filesystem's stalls (seconds), so a live worker never loses a claim, and short enough that
# a dead worker's chunk waits little before another takes it over.
LEASE_S = 120.0
RENEW_S = LEASE_S / 4  # a choice: within the LEASE_S / 3 a lease needs, so one late renewal is no loss


def new_worker() -> dict:
    """This worker's id: its host, its pid and a random token (a pid alone is reused, and is per host)."""
    return {"host": socket.gethostname(), "pid": os.getpid(), "token": secrets.token_hex(8)}


def process_exists(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (signal 0 checks without signalling)."""
    if pid <= 0:  # 0 and negative pids name process groups, not a process
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


@dataclasses.dataclass(frozen=True)
class SeenClaim:
    """A claim file as read: the file (inode and time stamp, so a renewed or new claim differs) and its text."""

    inode: int
    mtime_ns: int
    text: bytes

    def record(self) -> dict | None:
        """The claim's worker and time, or None when the file holds no such record (empty, truncated,
        unreadable or not a claim)."""
        try:
            record = json.loads(self.text)
        except (UnicodeDecodeError, json.JSONDecodeError):
            return None
        return record if isinstance(record, dict) and isinstance(record.get("time"), (int, float)) else None


def seen_claim(path: pathlib.Path) -> SeenClaim | None:
    """The claim at ``path`` as it is now, or None when there is none; one this user may not read is
    seen with no text, so it holds nothing (the folder's permissions, not the file's, let it be replaced)."""
    try:
        with open(path, "rb") as f:
            stat = os.fstat(f.fileno())
            return SeenClaim(stat.st_ino, stat.st_mtime_ns, f.read())
    except FileNotFoundError:
        return None
    except PermissionError:
        try:
            stat = os.stat(path)
        except FileNotFoundError:
            return None
        return SeenClaim(stat.st_ino, stat.st_mtime_ns, b"")


def claim_is_live(claim: SeenClaim, now: float, host: str) -> bool:
    """Whether a claim still holds: it names its worker and time, was renewed within LEASE_S and, when
    made on ``host``, by a process that still runs there. A claim is published whole (:meth:`Claims._create`)
    and renewed by rename, so one naming no worker (empty, truncated, garbage) was never a live claim of
    this saps-mjx -- every worker of a store runs the same one, its version being in the store's identity --
    and is taken over at once."""
    record = claim.record()
    if record is None:
        return False
    if record.get("host") == host and isinstance(record.get("pid"), int) and not process_exists(record["pid"]):
        return False  # its worker died on this very host: no need to wait out the lease
    return now - record["time"] < LEASE_S


class Claims:
    """One worker's claims on files of a shared folder, each a lease that :meth:`renewing` keeps alive.

    A claim is a file published exclusively and whole (written to a draft, then hard-linked to its name:
    atomic on local disks, NFS and Lustre, unlike ``flock``), holding the worker's id and the time; the
    worker rewrites that time (atomically) every RENEW_S. A claim not renewed for LEASE_S, or naming no
    worker, is expired and may be taken over: under a takeover lock (``.chunk_NNNNNN.claim.takeover``,
    created exclusively, so one taker at a time) it is checked to be still the very claim found expired,
    removed, and claimed anew exclusively -- so of workers racing for it one wins. The races left (an expired worker renews in the instant it is taken over;
    a taker dies holding the lock and two workers clear it at once) cost a chunk run twice, never a
    wrong one: both workers write the same bytes, atomically."""

    def __init__(self, worker: dict | None = None, clock=time.time):
        self.worker, self.clock = worker or new_worker(), clock
        self.held: set[pathlib.Path] = set()
        self._guard = threading.Lock()  # the renewing thread and the worker both change ``held``

    def record(self) -> bytes:
        return json.dumps({**self.worker, "time": self.clock()}, sort_keys=True).encode()

    def owns(self, claim: SeenClaim | None) -> bool:
        record = claim and claim.record()
        return bool(record) and record.get("token") == self.worker["token"]

    def take(self, path: pathlib.Path) -> bool:
        """Claim ``path``: create it, or take it over when its claim has expired. True when this worker holds it."""
        if self._create(path):
            return True
        seen = seen_claim(path)
        if seen is None:  # released in the meantime
            return self._create(path)
        if claim_is_live(seen, self.clock(), self.worker["host"]):
            return False
        return self._take_over(path, seen)

    def _create(self, path: pathlib.Path) -> bool:
        """Publish this worker's claim at ``path`` unless a claim is there; True when this call made it.

        The claim is written whole (and synced) to a draft of its own name, then hard-linked to ``path``:
        ``link`` fails where the name exists, as exclusive as ``O_EXCL``, and the name never shows a file
        still being written. ``O_EXCL`` alone makes the name first and writes after, so a worker failing
        in between (a full disk, a kill) would leave an empty claim that others could not tell from a
        live one."""
        from saps_mjx.io.files import atomic_write_bytes

        draft = path.with_name(f".{path.name}.{secrets.token_hex(8)}")
        try:
            atomic_write_bytes(draft, self.record())
        except OSError as exc:
            if exc.errno in NO_SPACE:  # nothing was published: the chunk stays free for the next run
                raise StorageFull(exc.errno, f"{path.name}: {os.strerror(exc.errno)}") from None
            raise
        try:
            os.link(draft, path)
        except FileExistsError:
            # an NFSv2/v3 client may resend a LINK that succeeded and get EEXIST: the draft's link count
            # tells (the check link(2) and open(2) advise)
            if os.stat(draft).st_nlink != 2:
                return False
        finally:
            draft.unlink()
        with self._guard:
            self.held.add(path)
        return True

    def _take_over(self, path: pathlib.Path, expired: SeenClaim) -> bool:
        """Replace the ``expired`` claim at ``path`` with this worker's, under the takeover lock, so that a
        claim is removed only while it is still the one found expired (not another taker's new one)."""
        lock = path.with_name(f".{path.name}.takeover")
        if not self._lock_takeover(lock):
            return False
        try:
            if seen_claim(path) != expired:  # renewed, or taken over by another worker already
                return False
            path.unlink(missing_ok=True)
            return self._create(path)  # a worker claiming the free chunk meanwhile wins instead: one does
        finally:
            lock.unlink(missing_ok=True)

    def _lock_takeover(self, lock: pathlib.Path) -> bool:
        """Create the takeover lock exclusively; one left by a taker that died (older than LEASE_S; a taker
        holds it for milliseconds) is removed, so that the next try can take the claim over."""
        from saps_mjx.io.files import FILE_MODE

        try:
            os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, FILE_MODE))
            return True
        except FileExistsError:
            with contextlib.suppress(FileNotFoundError):
                if self.clock() - lock.stat().st_mtime > LEASE_S:
                    lock.unlink()
            return False

    def release(self, path: pathlib.Path) -> None:
        """Give up ``path`` (removing it, unless another worker's claim has replaced this worker's)."""
        with self._guard:
            self.held.discard(path)
            if self.owns(seen_claim(path)):
                path.unlink(missing_ok=True)

    def renew(self) -> None:
        """Rewrite the time of every claim held; one taken over by another worker is let go."""
        from saps_mjx.io.files import atomic_write_bytes

        with self._guard:
            for path in list(self.held):
                if self.owns(seen_claim(path)):
                    atomic_write_bytes(path, self.record())
                else:
                    self.held.discard(path)

    @contextlib.contextmanager
    def renewing(self):
        """Renew the claims held every RENEW_S while the block runs; release them all when it ends."""
        stop = threading.Event()

        def keep_renewing():
            while not stop.wait(RENEW_S):
                self.renew()

        thread = threading.Thread(target=keep_renewing, name="claim-renewal", daemon=True)
        thread.start()
        try:
            yield self
        finally:
            stop.set()
            thread.join()
            for path in list(self.held):
                self.release(path)
