"""``saps-mjx sweep CONFIG``: a parameter grid, run in chunks into a resumable results store.

A sweep config (TOML) names a scene and its variants, the methods with parameter grids for k, eps and
alpha, grids over operator parameters, the operator population, episodes per cell and the seed::

    name = "cosine-k-eps"
    scene = "pick"
    episodes = 20
    seed = 0
    operator = "composable"          # needed for populations and interfaces
    population = "mixed"             # optional: sample the operator per episode
    [operator_grid]                  # optional: a grid axis per operator parameter
    delay_steps = [2, 4, 6]
    [[methods]]
    name = "cosine"
    k = { log = [0.5, 20, 6] }       # 6 log-spaced values; or { range = [lo, hi, n] }; or a list
    eps = [0.001, 0.01]
    [[methods]]
    name = "policy"

The grid expands into one :class:`~saps_mjx.study.Study` whose arms (methods x their parameter grids
x the operator grid) are labelled uniquely, so one compiled program runs the whole grid.

The store (``--out DIR``) holds ``sweep.json`` (the store's identity -- the expanded config, backend,
per-device batch, chunk size and the versions that change results -- and its fingerprint, a hash of
all of it, so a hand-edited ``sweep.json`` is refused) and ``chunks/chunk_NNNNNN.json``, each written
atomically when its chunk finishes and carrying what proves it whole: its index, row count, a
checksum of its rows and the fingerprint. Every chunk is verified whenever the store is opened; a
damaged one is set aside (``.bad``) and run again, a file that is no chunk of the sweep is refused.
Started again with the same config, a sweep runs only the missing chunks -- none lost, none twice,
since chunk ``i`` always holds the same episodes -- and it refuses a store whose episodes would
differ (another config, backend, batch or versions). A lock (``.lock``, per process share) refuses a
second run into the same store. When every chunk index is there it writes ``episodes.csv``, the
report and ``manifest.json`` (last).
Across hosts (``jax.distributed``), process ``p`` of ``P`` runs the chunks ``i`` with ``i % P == p``
into a shared store; within a host, MJX shards each chunk over the local devices.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
import pathlib
import re
from typing import Any, Sequence

import numpy as np

from saps_mjx.arbitration import METHODS
from saps_mjx.config_files import check_keys, read_toml
from saps_mjx.config_schema import LinearRange, LogRange, MethodTable, SweepFile, grid_axis, validated
from saps_mjx.study import MethodSpec, Study
from saps_mjx.run_settings import RunSettings

SWEEP_JSON = "sweep.json"
CHUNKS = "chunks"


def axis_values(axis) -> list:
    """The values of a parsed grid axis (see :data:`saps_mjx.config_schema.GridAxis`); a range's to 6
    significant digits, so that labels and stores read the same numbers."""
    if isinstance(axis, LinearRange):
        out = np.linspace(*axis.range)
    elif isinstance(axis, LogRange):
        out = np.geomspace(*axis.log)
    else:
        return list(axis) if isinstance(axis, list) else [axis]
    return [float(f"{x:.6g}") for x in out]


def values(field: str, spec) -> list:
    """A grid axis from its TOML value: a scalar, a list, ``{range = [lo, hi, n]}`` or ``{log = [lo, hi, n]}``."""
    return axis_values(grid_axis(field, spec))


def _label(name: str, params: dict) -> str:
    return "_".join([name] + [f"{k}{v:.3g}" if isinstance(v, (int, float)) else f"{k}{v}" for k, v in params.items()])


def method_axes(where: str, method: MethodTable) -> dict[str, list]:
    """A [[methods]] table's grid axes, one per parameter its registered method declares."""
    if method.name not in METHODS:
        raise ValueError(f"{where}.name: unknown method {method.name!r}; choose one of {', '.join(METHODS.names())}")
    params = METHODS.get(method.name).params
    check_keys(where, method.given(), set(MethodTable.model_fields) | set(params))
    return {f: axis_values(method.model_extra[f]) for f in params if f in method.model_extra}


def expand(config: dict) -> Study:
    """The study a sweep config describes (validated; one-line errors name the field)."""
    sweep = validated(SweepFile, config)
    op_axes = {f: axis_values(axis) for f, axis in sweep.operator_grid.items()}
    arms, made_by = [], {}
    for i, m in enumerate(sweep.methods):
        axes = method_axes(f"methods.{i}", m)
        swept = {f: v for f, v in axes.items() if len(v) > 1}
        for point in itertools.product(*axes.values(), *op_axes.values()):
            method_point = dict(zip(axes, point[:len(axes)]))
            op_point = dict(zip(op_axes, point[len(axes):]))
            shown = {**{f: method_point[f] for f in swept}, **{f: v for f, v in op_point.items() if len(op_axes[f]) > 1}}
            label = _label(m.name if m.label is None else m.label, shown)
            if label in made_by:  # the same arm twice would be run twice and reported as one
                raise ValueError(f"methods.{i}: arm {label!r} again (already from methods.{made_by[label]}); "
                                 f"give each [[methods]] its own label or other values")
            made_by[label] = i
            try:  # a parameter's own range (its message starts with the parameter's name)
                arms.append(MethodSpec(m.name, label=label, interface=m.interface, operator_params=op_point,
                                       **method_point))
            except ValueError as exc:
                raise ValueError(f"methods.{i}.{exc}") from None
    study = Study(name=sweep.name, scene=sweep.scene, methods=tuple(arms), episodes=sweep.episodes, seed=sweep.seed,
                  variants=None if sweep.variants is None else tuple(sweep.variants),
                  policy=sweep.policy, policy_params=dict(sweep.policy_params), operator=sweep.operator,
                  operator_params=dict(sweep.operator_params), population=sweep.population,
                  description=sweep.description)
    return study.validated()


def load(path, settings: Sequence[str] = ()) -> tuple[dict, Study]:
    """Read and expand a TOML sweep config, with ``--set KEY=VALUE`` ``settings`` applied."""
    config, _ = read_toml(path, "sweep", settings=settings)
    return config, expand(config)


# ---------------------------------------------------------------- the results store

STORE_FORMAT = 2  # 1: unverified CSV chunks
RESULT_VERSIONS = ("saps-mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx")  # packages whose version changes numbers
CHUNK_NAME = re.compile(r"chunk_(\d{6,})\.json")


def result_versions() -> dict[str, str]:
    from saps_mjx.run_metadata import versions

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


def _canonical(value):
    """``value`` as it reads back from JSON (tuples are lists), so a fresh identity compares with a stored one."""
    return json.loads(json.dumps(value, default=str))


def chunk_count(total: int, chunk: int) -> int:
    return math.ceil(total / chunk)


def rows_digest(rows: list[dict], columns: list[str]) -> str:
    from saps_mjx.files import csv_text

    return hashlib.sha256(csv_text(rows, columns).encode()).hexdigest()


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
        return self.chunk_dir / f"chunk_{index:06d}.json"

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
            raise ValueError(f"{where}: damaged (not JSON: {exc}); use another folder") from None
        if not isinstance(header, dict) or header.get("format") != STORE_FORMAT:
            raise ValueError(f"{where}: not a store of this saps-mjx (format {STORE_FORMAT}); use another folder")
        content = {k: v for k, v in header.items() if k != "fingerprint"}
        if header.get("fingerprint") != fingerprint(content):
            raise ValueError(f"{where}: its fingerprint does not match its contents (edited by hand or damaged); "
                             f"a store's identity cannot be changed: use another folder")
        return header

    def new_header(self, ident: dict, total: int) -> dict:
        content = {"format": STORE_FORMAT, "identity": _canonical(ident), "episodes_total": total,
                   "chunks_total": chunk_count(total, ident["chunk_size"])}
        return {**content, "fingerprint": fingerprint(content)}

    def keep_header(self, header: dict) -> None:
        """Write ``sweep.json`` unless it is there: with the first chunk kept, so a failed start leaves no
        store behind."""
        from saps_mjx.files import write_json

        if not self.header_path.is_file():
            self.chunk_dir.mkdir(parents=True, exist_ok=True)
            write_json(self.header_path, header)

    # ---- chunks
    def write_chunk(self, header: dict, index: int, rows: list[dict]) -> None:
        """Write chunk ``index`` with what proves it whole; atomic, so a chunk file is complete or absent."""
        from saps_mjx.files import write_json

        self.keep_header(header)
        columns = list(rows[0])
        write_json(self.chunk_path(index), {
            "index": index, "fingerprint": header["fingerprint"], "rows": len(rows),
            "sha256": rows_digest(rows, columns), "columns": columns,
            "values": [[row[c] for c in columns] for row in rows]})

    def read_chunk(self, header: dict, index: int) -> list[dict]:
        """Chunk ``index``'s rows, or a one-line ValueError saying why it is not whole."""
        path = self.chunk_path(index)
        chunk = header["identity"]["chunk_size"]
        expected = min(chunk, header["episodes_total"] - index * chunk)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            columns, values = data["columns"], data["values"]
            rows = [dict(zip(columns, v, strict=True)) for v in values]
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path.name}: unreadable ({type(exc).__name__})") from None
        for field, want in (("index", index), ("fingerprint", header["fingerprint"]), ("rows", expected)):
            if data.get(field) != want:
                raise ValueError(f"{path.name}: {field} is {data.get(field)!r}, this store needs {want!r}")
        if len(rows) != expected or data.get("sha256") != rows_digest(rows, columns):
            raise ValueError(f"{path.name}: its rows do not match its checksum")
        for row in rows:
            row["success"], row["diverged"] = bool(row["success"]), bool(row["diverged"])
        return rows

    def foreign(self, header: dict) -> list[pathlib.Path]:
        """Files named like chunks that are no chunk of this sweep (an index past its last chunk)."""
        if not self.chunk_dir.is_dir():
            return []
        n_chunks = header["chunks_total"]
        return sorted(p for p in self.chunk_dir.iterdir() if p.name.startswith("chunk_") and p.suffix == ".json"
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
        path.replace(path.with_name(path.name + ".bad"))

    def rows(self) -> list[dict]:
        """The rows of every chunk there, in grid order, each chunk verified; damage is a one-line error."""
        header = self.header()
        if header is None:
            raise ValueError(f"{self.root}: no {SWEEP_JSON}, so its chunks cannot be verified")
        foreign = self.foreign(header)
        if foreign:
            raise ValueError(f"{self.root}: {foreign[0].name} is not a chunk of this sweep; remove it")
        out = []
        try:
            for index in sorted(i for i in self.done_chunks() if i < header["chunks_total"]):
                out.extend(self.read_chunk(header, index))
        except ValueError as exc:
            raise ValueError(f"{self.root}: {exc}; run the sweep again to repair it") from None
        return out

    @contextlib.contextmanager
    def locked(self, process_index: int = 0, process_count: int = 1):
        """Hold this process's share of the store, so a second run into it is refused, not run twice.
        The kernel drops the lock with the process, however it ends."""
        import fcntl

        self.root.mkdir(parents=True, exist_ok=True)
        share = "" if process_count == 1 else f".p{process_index}of{process_count}"
        with open(self.root / f".lock{share}", "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                raise ValueError(f"--out {self.root}: {holder} is running this sweep into it; wait for it to "
                                 f"finish (then run again) or use another folder") from None
            f.truncate(0)
            f.write(f"saps-mjx sweep pid {os.getpid()}")
            f.flush()
            yield


def _local_devices(backend_name: str) -> int:
    """Devices one chunk is spread over: every local device for MJX, one thread pool for the C engine."""
    if backend_name != "mjx":
        return 1
    import jax
    return jax.local_device_count()


def _resumed(header: dict, study: Study, backend: str, batch: int | None) -> None:
    """Refuse to resume a store whose episodes would not match the ones asked for (one-line errors)."""
    stored, here = header["identity"], _canonical(identity(study, backend, batch or 0, 0))
    if stored["study"] != here["study"]:
        raise ValueError("--out: holds results of a different sweep config; use another folder")
    if stored["versions"] != here["versions"]:
        changed = [f"{p} {stored['versions'].get(p)} -> {v}" for p, v in here["versions"].items()
                   if stored["versions"].get(p) != v]
        raise ValueError(f"--out: written with other versions ({', '.join(changed)}), which change results; "
                         f"finish it with those or use another folder")
    for option, asked, was in (("--backend", backend, stored["backend"]),
                               ("--batch-size", batch, stored["batch_size"])):
        if asked is not None and asked != was:
            raise ValueError(f"{option}: this store was run with {was} (results depend on it); resume with "
                             f"{option} {was}, or leave it out, or use another folder")


def run(study: Study, out, settings: RunSettings = RunSettings(), *, on_progress=None,
        process_index: int = 0, process_count: int = 1) -> dict[str, Any]:
    """Run (or resume) a sweep into the store at ``out``; returns a status dict.

    A resumed store keeps its engine, per-device batch and chunking (``auto`` and a missing
    ``settings.batch_per_device`` take the store's; other values are refused). Every chunk is verified first; damaged
    ones are set aside (``.bad``) and run again, files that are no chunk of this sweep are refused.
    ``complete`` is True when the store holds every chunk index (then the caller writes the report).
    """
    from saps_mjx.backends import backend_class, resolve_backend_name
    from saps_mjx.run import run_study
    from saps_mjx.files import check_writable_dir
    from saps_mjx.scenes import get_scene

    backend, batch_size = settings.backend, settings.batch_per_device
    store = Store(out)
    check_writable_dir(store.root)
    variants = get_scene(study.scene).select_variants(study.variants)
    total = len(study.methods) * len(variants) * study.episodes
    with store.locked(process_index, process_count):
        header = store.header()
        if header is None and store.done_chunks():
            raise ValueError(f"--out {store.root}: has chunks but no {SWEEP_JSON}, so they cannot be verified; "
                             f"use another folder")
        if header is None:
            name = resolve_backend_name(backend)
            batch = min(int(batch_size or backend_class(name).default_batch_size()), total)
            header = store.new_header(identity(study, name, batch, batch * _local_devices(name)), total)
        else:
            _resumed(header, study, None if backend == "auto" else resolve_backend_name(backend),
                     None if batch_size is None else min(int(batch_size), total))
        ident, n_chunks = header["identity"], header["chunks_total"]
        found = store.check(header)
        if found.foreign:
            raise ValueError(f"--out: {found.foreign[0]} is not a chunk of this sweep ({n_chunks} chunks, "
                             f"chunk_000000.json .. chunk_{n_chunks - 1:06d}.json); remove it and run again")
        for index in found.damaged:
            store.set_aside(index)
        mine = range(process_index, n_chunks, process_count)
        info, written = {"chunks_run": 0}, set()

        def keep(index: int, rows: list[dict]) -> None:
            store.write_chunk(header, index, rows)
            written.add(index)

        if sum(i in mine for i in found.valid) < len(mine):
            stored = RunSettings(backend=ident["backend"], batch_per_device=ident["batch_size"],
                                 chunk_size=ident["chunk_size"])
            _, info = run_study(study, stored, on_progress=on_progress, skip_chunks=found.valid,
                                share=(process_index, process_count), on_chunk=keep)
        done = store.check(header, trusted=found.valid | written).valid  # and other processes' new chunks
    # done holds indices below n_chunks only, so its size says whether it is the whole set
    return {"complete": len(done) == n_chunks, "chunks_done": len(done), "chunks_total": n_chunks,
            "resumed_from": len(found.valid), "repaired": found.damaged, "batch_size": ident["batch_size"],
            "chunk_size": ident["chunk_size"], "episodes_total": total, "fingerprint": header["fingerprint"],
            "backend": ident["backend"], **info}


def write_reports(root, rows: list[dict], manifest: dict, budget: float) -> dict:
    """The per-variant run report (``per-variant/``) and the sweep report with its recommendation."""
    from saps_mjx.reports.run_report import write_report
    from saps_mjx.reports.sweep_report import write_sweep_report

    write_report(pathlib.Path(root) / "per-variant", rows, manifest)
    return write_sweep_report(root, rows, manifest, budget=budget)


def finish(out, manifest: dict, budget: float) -> dict:
    """A complete store's results folder: the episodes (CSV and Parquet), the reports, and manifest.json last."""
    from saps_mjx.dataframes import write_episodes
    from saps_mjx.files import write_json

    out = pathlib.Path(out)
    rows = Store(out).rows()
    (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    write_episodes(out, rows)
    result = write_reports(out, rows, manifest, budget)
    write_json(out / "manifest.json", manifest)  # last: its presence marks a complete folder
    return {**result, "episodes": len(rows)}
