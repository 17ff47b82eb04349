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
from typing import Sequence


def read_toml(path, what: str, overrides: dict | None = None, settings: Sequence[str] = ()) -> tuple[dict, str]:
    """A ``what`` config file's table, with ``overrides`` (those not None) replacing its top-level
    fields and then each ``--set KEY=VALUE`` of ``settings`` applied, and the sha256 of what was read
    (the file's bytes, then the settings); a missing or malformed file is a one-line error."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"{what} config {path}: no such file")
    raw = path.read_bytes()
    try:
        config = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"{what} config {path}: not valid TOML ({exc})") from None
    config.update({k: v for k, v in (overrides or {}).items() if v is not None})
    for setting in settings:
        apply_setting(config, setting)
    digest = hashlib.sha256(raw)
    for setting in settings:  # a config changed on the command line is another config
        digest.update(f"\n--set {setting}".encode())
    return config, digest.hexdigest()


def setting_value(text: str):
    """A ``--set`` value as TOML reads it (``20``, ``0.5``, ``true``, ``[1, 2]``, ``"a"``), else the bare text."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def apply_setting(config: dict, setting: str) -> None:
    """``KEY=VALUE`` into ``config``: KEY is a dotted path of tables (``screen.confidence``), with a
    number picking an element of an array of tables (``targets.0.episodes``)."""
    key, sep, text = setting.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"--set {setting}: expected KEY=VALUE, e.g. episodes=20 or screen.confidence=0.9")
    parts = key.strip().split(".")
    node = config
    for i, part in enumerate(parts[:-1]):
        where = ".".join(parts[:i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ValueError(f"--set {key}: {'.'.join(parts[:i]) or 'config'} is an array of {len(node)}; "
                                 f"{part!r} is not an index in [0, {len(node) - 1}]")
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ValueError(f"--set {key}: {where} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise ValueError(f"--set {key}: {'.'.join(parts[:-1])} is an array; name a field of one element")
    node[last] = setting_value(text.strip())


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
