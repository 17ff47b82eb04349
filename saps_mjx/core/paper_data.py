"""Where saps-mjx's numbers come from, as data: the scripted stand-in's constants that were set from
the SAPS paper, and the paper's reported results (``saps_mjx/data/*.toml``).

- :func:`standin_constants`: ``{scene: {group: {parameter: value}}}``, what ``scenes/`` build their
  variants from (``group`` is a variant name, or ``"D"`` / ``"chains"`` for CALVIN).
- :func:`paper_results`: the paper's numbers as nested dicts, as the file holds them.
- :func:`paper_values`: every reported number as a :class:`PaperValue`, with its role: an *input* a
  user measures without a shared-autonomy study (policy alone, a teleoperation pilot) or an
  *outcome* saps-mjx must predict and never fit.
- :func:`equivalence_margins`: how close a prediction must come to a study's cell to count as
  equivalent (saps-mjx's choice, with its reason), also the input gate's practical margin.
- :func:`policy_assumptions`: the policy stand-in's declared assumptions (its speed, steerability,
  confidence, ...: the fields of its parameters that say their source) with the values a run uses;
- :func:`provenance`: every constant a run uses that came from the paper (or is a choice made beside
  it) as :class:`Provenance` entries (name, value, kind, source, what), for report.md and manifest.json.

A malformed file is refused with a one-line ``ValueError`` naming the file, the entry and the problem.
The data lives in the core package (beside ``weights/``) because ``scenes/`` read it and must not
import ``experiments/``, which sits above them.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import pathlib
from typing import Any

from saps_mjx.io.config_files import read_data_file
from saps_mjx.io.results import METRIC_COLUMNS
from saps_mjx.core.errors import UserError
from saps_mjx.core.parameters import declared

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"
STANDIN_FILE = DATA / "scripted_standin.toml"
PAPER_FILE = DATA / "saps_paper_results.toml"

KINDS = {
    "calibrated-policy-only": "calibrated to the policy's autonomous success (no human data)",
    "choice": "a choice",
    "paper-setup": "copied from the paper's setup (a condition, not a result)",
    "setup-not-stated": "a condition the paper does not state: the simulation's choice",
}
ROLES = {
    "input-policy-only": "measured with the policy alone (no human)",
    "input-teleop-pilot": "measured with teleoperation alone (a short pilot)",
    "outcome": "a shared-autonomy result: predicted, never fitted",
    "reference": "another method the paper compares; not modelled",
}
# Allowed range of a reported number, by its unit.
UNIT_RANGES = {"percent": (0.0, 100.0), "s": (0.0, math.inf), "m": (0.0, math.inf),
               "timesteps": (0.0, math.inf), "subtasks": (0.0, 5.0), "pearson r": (-1.0, 1.0),
               "p-value": (0.0, 1.0)}
BLOCK_KEYS = {"source", "label", "unit", "n", "note", "rows", "values", "mean", "se", "sd"}
SETUP_KEYS = {"value", "what", "source", "label", "scenes", "stated", "simulation"}
MARGIN_KEYS = {"value", "unit", "reason"}
NOT_STUDIES = ("roles", "setup", "margins")  # top-level tables that hold no study's numbers
STANDIN_KINDS = ("calibrated-policy-only", "choice")


@dataclasses.dataclass(frozen=True)
class Provenance:
    """One constant a run uses: ``name`` (e.g. ``libero-pro.task_mugs.confusion``), its value, its
    kind (a key of :data:`KINDS`), where it comes from and what it is."""
    name: str
    value: Any
    kind: str
    source: str
    what: str


@dataclasses.dataclass(frozen=True)
class PaperValue:
    """One number the paper reports: ``row`` is a task/subtask/column name, ``"mean"`` for the
    paper's own mean over rows, or None for a single number; ``se`` its standard error if given (from
    the standard deviation ``sd`` over its ``n`` episodes where the paper gives that)."""
    study: str
    block: str
    method: str
    row: str | None
    value: float
    se: float | None
    unit: str
    n: int | None
    role: str
    source: str
    label: str
    sd: float | None = None


class _Checker:
    """One-line errors that name the file and the entry."""

    def __init__(self, path: pathlib.Path):
        self.file = path.name

    def fail(self, where: str, problem: str):
        raise UserError(f"{self.file}: {where}: {problem}")

    def table(self, where: str, value) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"must be a table, got {type(value).__name__}")
        return value

    def keys(self, where: str, table: dict, required: set, allowed: set):
        if missing := sorted(required - set(table)):
            self.fail(where, f"missing field {missing[0]!r}")
        if unknown := sorted(set(table) - allowed):
            self.fail(where, f"unknown field {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")

    def text(self, where: str, value) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(where, "must be a non-empty string")
        return value

    def number(self, where: str, value, low: float, high: float) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            self.fail(where, f"must be a number, got {value!r}")
        if not low <= value <= high:
            self.fail(where, f"value {value} outside [{low:g}, {high:g}]")
        return float(value)

    def choice(self, where: str, value, allowed) -> str:
        if value not in allowed:
            self.fail(where, f"{value!r} is not one of {', '.join(allowed)}")
        return value


# ---- the scripted stand-in's constants ---------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _standin(path: pathlib.Path) -> tuple[dict, tuple[Provenance, ...]]:
    data, check = read_data_file(path), _Checker(path)
    params = check.table("parameters", data.pop("parameters", None))
    for name, spec in params.items():
        check.keys(f"parameters.{name}", check.table(f"parameters.{name}", spec), {"what", "low", "high"},
                   {"what", "low", "high"})
        for bound in ("low", "high"):
            check.number(f"parameters.{name}.{bound}", spec[bound], -math.inf, math.inf)
    values, entries = {}, []
    for scene, groups in data.items():
        for group, constants in check.table(scene, groups).items():
            for param, entry in check.table(f"{scene}.{group}", constants).items():
                where = f"{scene}.{group}.{param}"
                spec = params.get(param) or check.fail(where, f"unknown parameter (known: {', '.join(params)})")
                check.keys(where, check.table(where, entry), {"value", "kind", "source"}, {"value", "kind", "source"})
                value = check.number(f"{where}.value", entry["value"], spec["low"], spec["high"])
                kind = check.choice(f"{where}.kind", entry["kind"], STANDIN_KINDS)
                source = check.text(f"{where}.source", entry["source"])
                values.setdefault(scene, {}).setdefault(group, {})[param] = value
                entries.append(Provenance(where, value, kind, source, spec["what"]))
    return values, tuple(entries)


def standin_constants(path: str | pathlib.Path | None = None) -> dict[str, dict[str, dict[str, float]]]:
    """``{scene: {group: {parameter: value}}}`` from the stand-in's data file (validated)."""
    return copy.deepcopy(_standin(pathlib.Path(path or STANDIN_FILE))[0])


# ---- the paper's reported numbers --------------------------------------------------------------
def _check_series(check: _Checker, where: str, value, rows, low: float, high: float) -> None:
    """A per-method value: one number without rows, a list as long as the rows with them."""
    if rows is None:
        check.number(where, value, low, high)
        return
    if not isinstance(value, list) or len(value) != len(rows):
        check.fail(where, f"must be a list of {len(rows)} numbers (one per row)")
    for row, v in zip(rows, value):
        check.number(f"{where}[{row}]", v, low, high)


def _check_block(check: _Checker, where: str, block: dict, roles: dict) -> None:
    check.keys(where, block, {"source", "label", "unit", "values"}, BLOCK_KEYS)
    check.text(f"{where}.source", block["source"])
    check.text(f"{where}.label", block["label"])
    low, high = UNIT_RANGES[check.choice(f"{where}.unit", block["unit"], tuple(UNIT_RANGES))]
    if "n" in block and (isinstance(block["n"], bool) or not isinstance(block["n"], int) or block["n"] < 1):
        check.fail(f"{where}.n", f"must be a positive integer, got {block['n']!r}")
    rows = block.get("rows")
    if rows is not None and (not isinstance(rows, list) or not rows or not all(isinstance(r, str) for r in rows)):
        check.fail(f"{where}.rows", "must be a non-empty list of names")
    if "sd" in block and "n" not in block:
        check.fail(f"{where}.sd", "needs the block's n (a standard error is sd / sqrt(n))")
    for part, part_rows, part_high in (("values", rows, high), ("mean", None, high), ("se", rows, math.inf),
                                       ("sd", rows, math.inf)):
        for method, value in check.table(f"{where}.{part}", block.get(part, {})).items():
            check.choice(f"{where}.{part}.{method}", method, tuple(roles))
            _check_series(check, f"{where}.{part}.{method}", value, part_rows,
                          0.0 if part in ("se", "sd") else low, part_high)
            if part != "values" and method not in block["values"]:
                check.fail(f"{where}.{part}.{method}", "has no values")


@functools.lru_cache(maxsize=None)
def _paper(path: pathlib.Path) -> dict:
    data, check = read_data_file(path), _Checker(path)
    roles = check.table("roles", data.get("roles"))
    for method, role in roles.items():
        check.choice(f"roles.{method}", role, tuple(ROLES))
    for name, entry in check.table("setup", data.get("setup")).items():
        check.keys(f"setup.{name}", check.table(f"setup.{name}", entry), {"value", "what", "source"}, SETUP_KEYS)
        check.text(f"setup.{name}.source", entry["source"])
        check.text(f"setup.{name}.what", entry["what"])
        if not isinstance(entry.get("stated", True), bool):
            check.fail(f"setup.{name}.stated", "must be true or false")
        if "simulation" in entry:
            check.text(f"setup.{name}.simulation", entry["simulation"])
        scenes = entry.get("scenes", [])
        if not isinstance(scenes, list) or not all(isinstance(x, str) for x in scenes):
            check.fail(f"setup.{name}.scenes", "must be a list of scene names")
    for metric, entry in check.table("margins", data.get("margins", {})).items():
        where = f"margins.{metric}"
        check.keys(where, check.table(where, entry), MARGIN_KEYS, MARGIN_KEYS)
        check.choice(where, metric, tuple(METRIC_COLUMNS))
        low, high = UNIT_RANGES[check.choice(f"{where}.unit", entry["unit"], tuple(UNIT_RANGES))]
        check.number(f"{where}.value", entry["value"], low, high)
        check.text(f"{where}.reason", entry["reason"])
    for study, blocks in data.items():
        if study not in NOT_STUDIES:
            for name, block in check.table(study, blocks).items():
                _check_block(check, f"{study}.{name}", check.table(f"{study}.{name}", block), roles)
    return data


def paper_results(path: str | pathlib.Path | None = None) -> dict:
    """The paper's numbers as nested dicts: ``roles``, ``setup``, ``margins`` and one table per study of blocks
    (``source``, ``label``, ``unit``, ``n``, ``rows``, ``values``, ``mean``, ``se``, ``note``)."""
    return copy.deepcopy(_paper(pathlib.Path(path or PAPER_FILE)))


def paper_values(role: str | None = None, path: str | pathlib.Path | None = None) -> list[PaperValue]:
    """Every reported number (``role`` given: only those of that role, a key of :data:`ROLES`)."""
    if role is not None and role not in ROLES:
        raise UserError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    data = _paper(pathlib.Path(path or PAPER_FILE))
    return [PaperValue(study, name, method, row, float(v), _standard_error(b, e, sd), b["unit"], b.get("n"),
                       data["roles"][method], b["source"], b["label"], None if sd is None else float(sd))
            for study, blocks in data.items() if study not in NOT_STUDIES
            for name, b in blocks.items()
            for method in b["values"] if role is None or data["roles"][method] == role
            for row, v, e, sd in _series(b, method)]


def _standard_error(block: dict, se, sd) -> float | None:
    if se is not None:
        return float(se)
    return None if sd is None else float(sd) / math.sqrt(block["n"])


def _series(block: dict, method: str) -> list[tuple]:
    """(row, value, se, sd) of one method in one block, then ("mean", mean, None, None) where the paper
    gives its own mean."""
    rows, values = block.get("rows"), block["values"][method]
    errors, spreads = block.get("se", {}).get(method), block.get("sd", {}).get(method)
    if rows is None:
        rows, values, errors, spreads = [None], [values], [errors], [spreads]
    none = [None] * len(rows)
    out = list(zip(rows, values, errors if errors is not None else none, spreads if spreads is not None else none))
    return out + ([("mean", block["mean"][method], None, None)] if method in block.get("mean", {}) else [])


def _with_departure(entry: dict) -> str:
    """A setup entry's source, and where the simulation departs from it."""
    return entry["source"] + (f"; the simulation: {entry['simulation']}" if "simulation" in entry else "")


def paper_setup(name: str, path: str | pathlib.Path | None = None):
    """The value of one ``[setup.NAME]`` entry (e.g. ``"distance_offsets"``)."""
    setup = _paper(pathlib.Path(path or PAPER_FILE))["setup"]
    if name not in setup:
        raise UserError(f"setup: unknown entry {name!r} (known: {', '.join(setup)})")
    return copy.deepcopy(setup[name]["value"])


def equivalence_margins(path: str | pathlib.Path | None = None) -> dict[str, dict]:
    """``{metric: {"value": margin, "reason": why}}`` from ``[margins]``, the margin as a fraction for
    rates: how close a prediction must come to count as equivalent, and the input gate's margin."""
    margins = _paper(pathlib.Path(path or PAPER_FILE)).get("margins", {})
    return {m: {"value": e["value"] / 100 if e["unit"] == "percent" else float(e["value"]), "reason": e["reason"]}
            for m, e in margins.items()}


# ---- the policy stand-in's assumptions ---------------------------------------------------------
def policy_assumptions(policy: str, params, given: dict, fixed) -> list[Provenance]:
    """``policy.NAME.FIELD`` for every parameter of ``params`` whose declaration
    (:func:`saps_mjx.core.parameters.param`) says its source, noting the ones the study set (``given``),
    then the policy's ``fixed`` assumptions as ``(field, value, what, source)``."""
    out = []
    for name, p in declared(params).items():
        if not p.source:
            continue
        if p.kind not in STANDIN_KINDS:
            raise UserError(f"policy.{policy}.{name}: kind must be one of {', '.join(STANDIN_KINDS)}, "
                            f"got {p.kind!r}")
        source = p.source if name not in given else \
            f"set by the study's policy_params (default {p.default:g}: {p.source})"
        out.append(Provenance(f"policy.{policy}.{name}", getattr(params, name), p.kind, source, p.what))
    out += [Provenance(f"policy.{policy}.{field}", value, "choice", source, what)
            for field, value, what, source in fixed]
    return out


# ---- provenance --------------------------------------------------------------------------------
def provenance(scene: str | None = None, *, assumptions: tuple[Provenance, ...] | list[Provenance] = (),
               standin_path: str | pathlib.Path | None = None,
               paper_path: str | pathlib.Path | None = None) -> list[Provenance]:
    """The paper's setup values a run copies (kind ``paper-setup``), the stand-in's constants
    (``calibrated-policy-only`` or ``choice``); ``scene`` given: only those that apply to it), then the
    policy's declared ``assumptions`` (from :func:`saps_mjx.policies.declared_assumptions`)."""
    setup = _paper(pathlib.Path(paper_path or PAPER_FILE))["setup"]
    out = [Provenance(f"setup.{name}", copy.deepcopy(e["value"]), "paper-setup" if e.get("stated", True)
                      else "setup-not-stated", _with_departure(e), e["what"])
           for name, e in setup.items() if scene is None or scene in e.get("scenes", [scene])]
    standin = _standin(pathlib.Path(standin_path or STANDIN_FILE))[1]
    return out + [e for e in standin if scene is None or e.name.split(".")[0] == scene] + list(assumptions)


# ---- the paper's claims -------------------------------------------------------------------------
CLAIM_KINDS = ("greater", "less", "similar", "falls_with_distance")


@dataclasses.dataclass(frozen=True)
class Claim:
    """One qualitative statement of the paper about shared-autonomy outcomes.

    ``a`` is ``kind`` than ``b`` on ``metric`` (method labels of the study), over the variants at least
    ``min_distance_m`` away (0: all); ``falls_with_distance`` needs only ``a``; ``similar`` holds
    within ``margin`` (a fraction for rates). ``paper_a``/``paper_b`` are the paper's values, as
    fractions for rates and seconds for times.
    """
    id: str
    text: str
    metric: str
    kind: str
    a: str
    b: str = ""
    paper_a: float = math.nan
    paper_b: float = math.nan
    source: str = ""
    min_distance_m: float = 0.0
    margin: float = 0.0

    def __post_init__(self):
        if self.kind not in CLAIM_KINDS or self.metric not in METRIC_COLUMNS:
            raise UserError(f"claim {self.id}: kind must be one of {CLAIM_KINDS} and metric one of {tuple(METRIC_COLUMNS)}")


@dataclasses.dataclass(frozen=True)
class StudyCell:
    """One cell of a human study a pre-screen is checked against: ``method`` (a study's label) on
    ``variants`` (one task, or the far offsets pooled), ``metric`` (a key of METRIC_COLUMNS), the
    study's ``value`` (a fraction for rates) over its ``n`` episodes and, for means, their ``sd``;
    ``role`` says whether it is a calibration input or an outcome to predict."""
    task: str
    variants: tuple[str, ...]
    method: str
    metric: str
    value: float
    n: int
    role: str
    source: str
    sd: float | None = None
