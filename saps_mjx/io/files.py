"""Atomic file output: a reader (or a crashed run) never sees a half-written result file.

Every writer streams into a temporary file in the destination's own folder (so the final
``os.replace`` is a rename within one file system, which POSIX makes atomic), flushes and
fsyncs it, then renames it over the target. On any exception the temporary file is removed
and the target is left as it was.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import pathlib
import re
import tempfile
from typing import IO, Any, Iterator

import numpy as np
from saps_mjx.core.errors import UserError

PathLike = str | os.PathLike

# mkstemp creates files 0600; give results the mode a plain open() would (0666 minus umask).
# The umask can only be read by setting it, so read it once here rather than racing threads later.
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK
FILE_MODE = _FILE_MODE  # what a results file written atomically gets

# Strict number syntax for read_csv: Python's int()/float() also accept " 1", "1_000" and the
# like, which would silently turn labels into numbers.
_INT_RE = re.compile(r"[+-]?\d+")
_FLOAT_RE = re.compile(
    r"[+-]?(?:\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?|nan|inf|infinity)",
    re.IGNORECASE,
)


@contextlib.contextmanager
def _atomic_file(path: PathLike, mode: str) -> Iterator[IO]:
    """Yield a temp file next to ``path``; on a clean exit it replaces ``path`` atomically."""
    target = pathlib.Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        kwargs = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), _FILE_MODE)
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with _atomic_file(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8, newlines untranslated) to ``path`` atomically."""
    with _atomic_file(path, "w") as f:
        f.write(text)


def _json_default(obj: Any) -> Any:
    """Make numpy values (and paths) JSON-serialisable; anything else is an error."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, pathlib.PurePath):
        return str(obj)
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def write_json(path: PathLike, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON, atomically."""
    with _atomic_file(path, "w") as f:
        # Streamed (json.dump, not dumps) so a big object is never held twice in memory.
        json.dump(obj, f, indent=2, sort_keys=True, default=_json_default)
        f.write("\n")


def _csv_cell(value: Any) -> str:
    """Text for one CSV cell: bools as 0/1, floats with round-trip (repr) precision."""
    if isinstance(value, np.generic):
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, bool):  # before int: bool is an int subclass
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _columns_of(rows: list[dict], columns: list[str] | None) -> list[str]:
    """``columns``, or the first row's keys when not given (then a later row with another key is an
    error rather than silently losing data)."""
    if columns is not None:
        return columns
    columns = list(rows[0]) if rows else []
    known = set(columns)
    for i, row in enumerate(rows):
        extra = set(row) - known
        if extra:
            raise UserError(f"write_csv: row {i} has keys not in the first row: {sorted(extra)}")
    return columns


def _write_rows(f: IO, rows: list[dict], columns: list[str]) -> None:
    writer = csv.writer(f, lineterminator="\n")
    if columns:
        writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_cell(row.get(c)) for c in columns])


def write_csv(path: PathLike, rows: list[dict], columns: list[str] | None = None) -> None:
    """Write ``rows`` as CSV, atomically.

    ``columns`` defaults to the first row's keys, in order. With explicit columns, other keys
    are left out on purpose; with defaulted columns, a later row with an unknown key is an
    error rather than silently losing data. Missing keys give empty cells.
    """
    columns = _columns_of(rows, columns)
    with _atomic_file(path, "w") as f:
        _write_rows(f, rows, columns)


def csv_text(rows: list[dict], columns: list[str] | None = None) -> str:
    """The text :func:`write_csv` would write (what a checksum of rows is taken over)."""
    out = io.StringIO(newline="")
    _write_rows(out, rows, _columns_of(rows, columns))
    return out.getvalue()


def parquet_bytes(table, metadata: dict[bytes, bytes] | None = None) -> bytes:
    """A pyarrow Table as the bytes of a Parquet file (for :func:`atomic_write_bytes`), with
    ``metadata`` added to its schema's (how a file says what it holds)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **metadata})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def parse_cell(text: str) -> int | float | str:
    """Inverse of the CSV cell format: int for integral text, float for numeric, else str."""
    if _INT_RE.fullmatch(text):
        return int(text)
    if _FLOAT_RE.fullmatch(text):
        return float(text)
    return text


_EXTRA = object()  # DictReader's key for cells beyond the header


def _cells(row: dict) -> int:
    """How many cells a DictReader row really had (it pads a short row with None)."""
    return sum(v is not None for k, v in row.items() if k is not _EXTRA) + len(row.get(_EXTRA, ()))


def read_csv(path: PathLike) -> list[dict]:
    """Read a CSV with a header row; numbers are parsed back (bools come back as 0/1).

    A row with more or fewer cells than the header (a truncated or damaged file) or text that is not
    UTF-8 is a one-line ValueError naming the file and the line."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            reader = csv.DictReader(f, restkey=_EXTRA)
            rows = []
            for row in reader:
                if _EXTRA in row or None in row.values():
                    raise UserError(f"{path}: line {reader.line_num} has {_cells(row)} cells where the header "
                                    f"has {len(reader.fieldnames)} (a truncated or damaged file)")
                rows.append({k: parse_cell(v) for k, v in row.items()})
            return rows
    except (UnicodeDecodeError, csv.Error) as exc:
        raise UserError(f"{path}: not a CSV file ({' '.join(str(exc).split())})") from None


def check_writable_dir(path: PathLike, field: str = "--out") -> pathlib.Path:
    """Create ``path`` (with parents) and prove it is writable with a probe file.

    Raises ``ValueError("FIELD: cannot write to PATH: REASON")`` so the CLI can fail up front
    instead of after a long simulation.
    """
    folder = pathlib.Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        reason = " ".join((e.strerror or str(e)).split())  # one line, whatever the OS says
        raise UserError(f"{field}: cannot write to {path}: {reason}") from e
    return folder


# A name that names a folder of its own and nothing else: no separators, no leading dot (no "..", no
# hidden folder), no control characters; 100 characters is a choice that stays far below every
# filesystem's 255-byte limit on a component once a "-HASH" or ".partial-XXXX" suffix is added.
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")
PLAIN_NAME_RULE = "a plain name: letters, digits, '-', '_' and '.', not starting with '.', at most 100 characters"


def check_plain_name(field: str, name) -> str:
    """``name`` when it is a plain name (:data:`PLAIN_NAME`), else a one-line ValueError naming ``field``."""
    if not isinstance(name, str) or not PLAIN_NAME.fullmatch(name):
        raise UserError(f"{field}: must be {PLAIN_NAME_RULE}, got {name!r}")
    return name


def default_folder(parent: PathLike, name: str, field: str = "name") -> pathlib.Path:
    """``parent/name``, the folder a command writes to when ``--out`` is not given: ``name`` must be a
    plain name, and the folder, resolved, must lie inside ``parent`` (a link cannot lead it out)."""
    check_plain_name(field, name)
    folder = pathlib.Path(parent) / name
    root = pathlib.Path(parent).resolve()
    if not folder.resolve().is_relative_to(root):
        raise UserError(f"{field}: {folder} leads outside {parent}; name another folder with --out")
    return folder


__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "write_json",
    "write_csv",
    "csv_text",
    "read_csv",
    "parse_cell",
    "check_writable_dir",
    "check_plain_name",
    "default_folder",
]


PROJECT_ROOT = pathlib.Path(__file__).resolve().parents[2]  # the checkout, in an editable install


def portable_path(path: PathLike) -> str:
    """How a results file names an input file: relative to the project (or else to the current
    folder) when it is inside it, else by its name alone, so that no file records a machine's folders."""
    resolved = pathlib.Path(path).resolve()
    for root in (PROJECT_ROOT, pathlib.Path.cwd().resolve()):
        if resolved.is_relative_to(root):
            return resolved.relative_to(root).as_posix()
    return resolved.name


def file_sha256(path: PathLike) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


def read_format_json(path: PathLike, field: str, what: str, format_name: str) -> dict:
    """A JSON record of the project's own ``format_name`` (a calibration, a probe), checked: a missing
    file, a file that is not JSON or of another format is a one-line ValueError naming ``field``."""
    from saps_mjx.io.config_files import MAX_DEPTH, nesting_depth, read_input_bytes

    path = pathlib.Path(path)
    raw = read_input_bytes(path, field)
    try:
        text = raw.decode("utf-8")
        if nesting_depth(text) > MAX_DEPTH:
            raise UserError(f"{field} {path}: not a {what} file (nested more than {MAX_DEPTH} deep)")
        record = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise UserError(f"{field} {path}: not a {what} file (not JSON: {exc})") from None
    if not isinstance(record, dict) or record.get("format") != format_name:
        raise UserError(f"{field} {path}: not a {what} file (format is not {format_name!r})")
    return record
