"""Episode rows: grouping, parameter columns, arms and the common-random-numbers pairing key.

Rows are dicts, one per episode (the columns of ``episodes.csv``). An *arm* is one method with one
parameter setting: its label is the row's ``method``, extended with the ``op.*`` values only when
one method label covers several operator settings (a sweep of operator parameters keeps the
method's label); a row that already has an ``arm`` key keeps it.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Callable, Hashable, Iterable

import numpy as np

from saps_mjx.sim.arbitration import method_param_names
from saps_mjx.core.errors import UserError

NAN = float("nan")
ARM = "arm"


def quiet(fn: Callable, *args, **kwargs):
    """Call a scipy routine with its warnings (small samples, ties, constant input) muted."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


def is_number(x: Any) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def is_finite(x: Any) -> bool:
    return is_number(x) and math.isfinite(float(x))


def finite_array(values: Iterable) -> np.ndarray:
    """The finite values as a float array."""
    arr = np.asarray([float(v) for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def success_array(rows: Iterable[dict]) -> np.ndarray:
    return np.array([bool(r["success"]) for r in rows], dtype=bool)


def metric_array(rows: Iterable[dict], field: str) -> np.ndarray:
    """One float per row; NaN where a row lacks the field (rows of older runs may)."""
    return np.array([float(r.get(field, NAN)) for r in rows], dtype=float)


def value_key(v: Any) -> tuple:
    """Hashable, NaN-aware identity of a cell value (NaN == NaN here)."""
    kind = type(v)  # the two common kinds first: a 50,000-episode report calls this millions of times
    if kind is str:
        return ("str", v)
    if kind is float:
        return ("nan",) if v != v else ("num", v)
    if is_number(v):
        return ("nan",) if math.isnan(float(v)) else ("num", float(v))
    return ("str", str(v))


def fmt_value(v: Any) -> str:
    """A parameter value as a short label: ``0.001``, ``12``, ``fast``."""
    return f"{float(v):g}" if is_number(v) else str(v)


def group_rows(rows: Iterable[dict], key: Callable[[dict], Hashable]) -> dict[Hashable, list[dict]]:
    """Group rows by ``key``; dicts keep first-appearance order."""
    groups: dict[Hashable, list[dict]] = {}
    for row in rows:
        groups.setdefault(key(row), []).append(row)
    return groups


def constant_value(values: list) -> Any:
    """The common value of a column in a group (a float for numbers), else NaN (mixed or absent)."""
    if not values or values[0] is None:
        return NAN
    first, kind = values[0], type(values[0])
    same = all(type(v) is kind and v == first for v in values)  # fast; NaN or mixed kinds fall through
    if not same and len({value_key(v) for v in values}) != 1:
        return NAN
    return float(values[0]) if is_number(values[0]) else values[0]


def method_name(row: dict) -> str:
    """The registered method a row ran (``method`` is its label, e.g. ``cosine_k6``)."""
    return str(row.get("method_name", row["method"]))


def op_columns(rows: Iterable[dict]) -> list[str]:
    """The ``op.*`` columns present in any row, sorted."""
    return sorted({k for r in rows for k in r if k.startswith("op.")})


def param_columns(rows: Iterable[dict]) -> list[str]:
    """Every method parameter column, then the ``op.*`` columns of these rows."""
    return [*method_param_names(), *op_columns(rows)]


def swept_columns(rows: list[dict]) -> list[str]:
    """Parameter columns taking more than one value over ``rows``."""
    out = []
    for col in param_columns(rows):
        values = {value_key(r.get(col)) for r in rows if r.get(col) is not None}
        values.discard(("nan",))
        if len(values) > 1:
            out.append(col)
    return out


def with_arms(rows: list[dict]) -> list[dict]:
    """Rows with ``arm`` and ``method_name`` keys (shallow copies where one is added); see the
    module docstring."""
    if all(ARM in r and "method_name" in r for r in rows):
        return rows
    ops = op_columns(rows)
    settings: dict[str, set] = {}
    for r in rows:
        settings.setdefault(r["method"], set()).add(tuple(value_key(r.get(c)) for c in ops))
    out = []
    for r in rows:
        label = str(r["method"])
        if len(settings[r["method"]]) > 1:
            label += " [" + ", ".join(f"{c[3:]}={fmt_value(r.get(c))}" for c in ops if c in r) + "]"
        out.append({**r, ARM: r.get(ARM, label), "method_name": method_name(r)})
    return out


def pair_key(row: dict) -> tuple:
    """The common-random-numbers key: rows of different arms with equal keys share initial state
    and operator noise, so they are paired."""
    return (row["scene"], row["variant"], int(row["episode"]), str(row.get("operator_type", "")),
            int(row.get("seed", 0)))


def index_episodes(rows: list[dict], label: str) -> dict[tuple, dict]:
    """Map pair key -> row for the rows of one method or arm.

    A repeated key means two settings share a label (e.g. a parameter sweep without distinct
    names); pairing those would be ambiguous, so it is an error rather than a silent pick.
    """
    index: dict[tuple, dict] = {}
    for r in rows:
        key = pair_key(r)
        if key in index:
            raise UserError(f"{label!r} has episode {key} twice; give each parameter setting its own method label")
        index[key] = r
    return index
