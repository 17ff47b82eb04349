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
from saps_mjx.core.errors import UserError


def read_toml(path, what: str, overrides: dict | None = None, settings: Sequence[str] = ()) -> tuple[dict, str]:
    """A ``what`` config file's table, with ``overrides`` (those not None) replacing its top-level
    fields and then each ``--set KEY=VALUE`` of ``settings`` applied, and the sha256 of what was read
    (the file's bytes, then the settings); a missing or malformed file is a one-line error."""
    path = pathlib.Path(path)
    raw = read_input_bytes(path, f"{what} config")
    config = parse_toml(raw, f"{what} config {path}")
    config.update({k: v for k, v in (overrides or {}).items() if v is not None})
    for setting in settings:
        apply_setting(config, setting)
    check_depth(f"{what} config {path}", config)
    digest = hashlib.sha256(raw)
    for setting in settings:  # a config changed on the command line is another config
        digest.update(f"\n--set {setting}".encode())
    return config, digest.hexdigest()


# A choice: the deepest config the project ships nests 4 tables; 32 leaves room for any real one while
# keeping every recursive reader (TOML, pydantic, JSON) far below Python's recursion limit.
MAX_DEPTH = 32


def read_input_bytes(path: pathlib.Path, what: str) -> bytes:
    """A file's bytes, or a one-line ValueError: missing, a folder, unreadable."""
    if not path.is_file():
        raise UserError(f"{what} {path}: no such file")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise UserError(f"{what} {path}: cannot read ({exc.strerror or exc})") from None


def nesting_depth(text: str) -> int:
    """How deep ``[``/``{`` brackets nest in TOML or JSON text, outside strings, without parsing it
    (a parser's recursion is what a hostile depth attacks)."""
    depth = deepest = 0
    quote = None
    escaped = False
    for c in text:
        if quote:
            if escaped:
                escaped = False
            elif c == "\\" and quote == '"':
                escaped = True
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth -= 1
        elif c == "\n":
            quote = None  # TOML's plain strings end at a line's end; a stray quote must not hide brackets
    return deepest


def parse_toml(raw: bytes, where: str) -> dict:
    """TOML bytes as a table, or a one-line ValueError (not UTF-8, not TOML, nested too deeply)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{where}: not valid TOML ({exc})") from None
    if nesting_depth(text) > MAX_DEPTH:
        raise UserError(f"{where}: nested more than {MAX_DEPTH} arrays or tables deep")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:  # a depth the bracket count cannot see (dotted keys, table headers)
        raise UserError(f"{where}: nested more than {MAX_DEPTH} arrays or tables deep") from None


def check_depth(where: str, value, limit: int = MAX_DEPTH) -> None:
    """Refuse (one line) a parsed value nested deeper than ``limit`` (dotted keys nest without brackets)."""
    level = [value]
    for _ in range(limit + 1):
        level = [v for x in level for v in (x.values() if isinstance(x, dict) else x if isinstance(x, list) else ())]
        if not level:
            return
    raise UserError(f"{where}: nested more than {limit} arrays or tables deep")


def setting_value(text: str):
    """A ``--set`` value as TOML reads it (``20``, ``0.5``, ``true``, ``[1, 2]``, ``"a"``), else the bare text."""
    try:
        return parse_toml(f"value = {text}".encode(), "--set")["value"]
    except ValueError as exc:
        if "nested" in str(exc):
            raise UserError(f"--set {text[:40]}...: nested more than {MAX_DEPTH} arrays or tables deep") from None
        return text


def apply_setting(config: dict, setting: str) -> None:
    """``KEY=VALUE`` into ``config``: KEY is a dotted path of tables (``screen.confidence``), with a
    number picking an element of an array of tables (``targets.0.episodes``)."""
    if not setting.isprintable():  # a newline or escape would break the one-line error, and no field needs one
        raise UserError(f"--set {setting[:40]!r}: holds a control character; write it as a TOML escape (\\n)")
    key, sep, text = setting.partition("=")
    if not sep or not key.strip():
        raise UserError(f"--set {setting}: expected KEY=VALUE, e.g. episodes=20 or screen.confidence=0.9")
    parts = key.strip().split(".")
    if len(parts) > MAX_DEPTH:
        raise UserError(f"--set {key[:40]}...: more than {MAX_DEPTH} dotted parts")
    node = config
    for i, part in enumerate(parts[:-1]):
        where = ".".join(parts[:i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise UserError(f"--set {key}: {'.'.join(parts[:i]) or 'config'} is an array of {len(node)}; "
                                f"{part!r} is not an index in [0, {len(node) - 1}]")
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise UserError(f"--set {key}: {where} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise UserError(f"--set {key}: {'.'.join(parts[:-1])} is an array; name a field of one element")
    node[last] = setting_value(text.strip())


def read_data_file(path: pathlib.Path) -> dict:
    """A data file shipped with the package (the paper's numbers, the stand-in's constants)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise UserError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise UserError(f"{path.name}: not valid TOML ({e})") from None


def field(where: str, name: str) -> str:
    """The dotted name of field ``name`` inside ``where`` (``""`` for the top level)."""
    return f"{where}.{name}" if where else name


def check_keys(where: str, table, allowed: set) -> None:
    """Refuse a table that is not a table, or holds a field not in ``allowed``."""
    if not isinstance(table, dict):
        raise UserError(f"{where or 'config'}: must be a table")
    extra = sorted(set(table) - allowed)
    if extra:
        raise UserError(f"{field(where, extra[0])}: unknown field; allowed: {', '.join(sorted(allowed))}")


def is_number(x) -> bool:
    """A finite int or float (TOML's booleans are not numbers here)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def positive_int(where: str, x, high: int = 2**31) -> int:
    if not isinstance(x, int) or isinstance(x, bool) or not 0 < x < high:
        raise UserError(f"{where}: must be a positive integer, got {x!r}")
    return x
