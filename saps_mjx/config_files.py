"""Reading the project's TOML files, and the one-line errors every config check raises.

Sweep, screen, calibration and sensitivity configs and the paper data are all read here, so a missing
file, a file that is not TOML, an unknown field or a value of the wrong kind reads the same wherever
it is found: ``FIELD: what is wrong; what is allowed``, as a ``ValueError`` that the command line
prints as one line.
"""

from __future__ import annotations

import hashlib
import math
import pathlib
import tomllib


def read_toml(path, what: str, overrides: dict | None = None) -> tuple[dict, str]:
    """A ``what`` config file's table, with ``overrides`` (those not None) replacing its top-level
    fields, and the file's sha256; a missing or malformed file is a one-line error."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"{what} config {path}: no such file")
    raw = path.read_bytes()
    try:
        config = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{what} config {path}: not valid TOML ({exc})") from None
    config.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return config, hashlib.sha256(raw).hexdigest()


def read_data_file(path: pathlib.Path) -> dict:
    """A data file shipped with the package (the paper's numbers, the stand-in's constants)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path.name}: not valid TOML ({e})") from None


def field(where: str, name: str) -> str:
    """The dotted name of field ``name`` inside ``where`` (``""`` for the top level)."""
    return f"{where}.{name}" if where else name


def check_keys(where: str, table, allowed: set) -> None:
    """Refuse a table that is not a table, or holds a field not in ``allowed``."""
    if not isinstance(table, dict):
        raise ValueError(f"{where or 'config'}: must be a table")
    extra = sorted(set(table) - allowed)
    if extra:
        raise ValueError(f"{field(where, extra[0])}: unknown field; allowed: {', '.join(sorted(allowed))}")


def is_number(x) -> bool:
    """A finite int or float (TOML's booleans are not numbers here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def positive_int(where: str, x, high: int = 2**31) -> int:
    if not isinstance(x, int) or isinstance(x, bool) or not 0 < x < high:
        raise ValueError(f"{where}: must be a positive integer, got {x!r}")
    return x
