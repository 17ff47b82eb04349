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

The store (``--out DIR``) holds ``sweep.json`` (the expanded config and its fingerprint, the chunk
size) and ``chunks/chunk_NNNNNN.csv``, each written atomically when its chunk finishes. Started again
with the same config, a sweep runs only the missing chunks -- none lost, none twice, since chunk
``i`` always holds the same episodes -- and it refuses a store written by a different config. When
every chunk is there it writes ``episodes.csv``, the report and ``manifest.json`` (last).
Across hosts (``jax.distributed``), process ``p`` of ``P`` runs the chunks ``i`` with ``i % P == p``
into a shared store; within a host, MJX shards each chunk over the local devices.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import pathlib
import tomllib
from typing import Any

import numpy as np

from saps_mjx.arbitration import METHODS
from saps_mjx.study import MethodSpec, Study

SWEEP_JSON = "sweep.json"
CHUNKS = "chunks"
TOP_FIELDS = {"name", "scene", "variants", "episodes", "seed", "policy", "policy_params", "operator",
              "operator_params", "operator_grid", "population", "methods", "description", "budget"}
METHOD_FIELDS = {"name", "interface", "label"}  # besides the method's own parameters (its grid axes)


def values(field: str, spec) -> list:
    """A grid axis: a scalar, a list, ``{range = [lo, hi, n]}`` or ``{log = [lo, hi, n]}``."""
    if isinstance(spec, dict):
        if len(spec) != 1 or next(iter(spec)) not in ("range", "log"):
            raise ValueError(f"{field}: a table must be {{range = [lo, hi, n]}} or {{log = [lo, hi, n]}}, got {spec}")
        kind, args = next(iter(spec.items()))
        if not (isinstance(args, list) and len(args) == 3 and all(isinstance(a, (int, float)) for a in args)
                and isinstance(args[2], int) and args[2] >= 1):
            raise ValueError(f"{field}.{kind}: must be [lo, hi, n] with numbers and an integer n >= 1, got {args}")
        lo, hi, n = args
        if kind == "log":
            if lo <= 0 or hi <= 0:
                raise ValueError(f"{field}.log: bounds must be > 0, got [{lo}, {hi}]")
            out = np.geomspace(lo, hi, n)
        else:
            out = np.linspace(lo, hi, n)
        return [float(f"{x:.6g}") for x in out]
    if isinstance(spec, list):
        if not spec:
            raise ValueError(f"{field}: an empty list gives an empty grid")
        return list(spec)
    return [spec]


def _check_keys(where: str, table: dict, allowed: set) -> None:
    for k in table:
        if k not in allowed:
            raise ValueError(f"{where}{k}: unknown field; allowed: {', '.join(sorted(allowed))}")


def _label(name: str, params: dict) -> str:
    return "_".join([name] + [f"{k}{v:.3g}" if isinstance(v, (int, float)) else f"{k}{v}" for k, v in params.items()])


def expand(config: dict) -> Study:
    """The study a sweep config describes (validated; one-line errors name the field)."""
    if not isinstance(config, dict):
        raise ValueError("sweep config: must be a table of fields")
    _check_keys("", config, TOP_FIELDS)
    for required in ("name", "scene", "methods"):
        if required not in config:
            raise ValueError(f"{required}: required field is missing")
    if not isinstance(config["methods"], list) or not config["methods"]:
        raise ValueError("methods: must be a non-empty list of [[methods]] tables")
    budget = config.get("budget", 0.3)
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not 0 <= budget <= 1:
        raise ValueError(f"budget: must be a number in [0, 1] (a fraction of steps), got {budget!r}")
    op_grid = config.get("operator_grid", {})
    if not isinstance(op_grid, dict):
        raise ValueError("operator_grid: must be a table of operator parameter -> values")
    op_axes = {f: values(f"operator_grid.{f}", v) for f, v in op_grid.items()}
    arms = []
    for i, m in enumerate(config["methods"]):
        if not isinstance(m, dict) or "name" not in m:
            raise ValueError(f"methods[{i}]: each method needs a name")
        if not isinstance(m["name"], str) or m["name"] not in METHODS:
            raise ValueError(f"methods[{i}].name: {METHODS.unknown(m['name'])}")
        params = METHODS.get(m["name"]).params
        _check_keys(f"methods[{i}].", m, METHOD_FIELDS | set(params))
        axes = {f: values(f"methods[{i}].{f}", m[f]) for f in params if f in m}
        swept = {f: v for f, v in axes.items() if len(v) > 1}
        for point in itertools.product(*axes.values(), *op_axes.values()):
            method_point = dict(zip(axes, point[:len(axes)]))
            op_point = dict(zip(op_axes, point[len(axes):]))
            shown = {**{f: method_point[f] for f in swept}, **{f: v for f, v in op_point.items() if len(op_axes[f]) > 1}}
            label = _label(m.get("label", m["name"]), shown)
            arms.append(MethodSpec(m["name"], label=label, interface=m.get("interface", ""),
                                   operator_params=op_point, **method_point))
    study = Study(name=config["name"], scene=config["scene"], methods=tuple(arms),
                  episodes=config.get("episodes", 20), seed=config.get("seed", 0),
                  variants=tuple(config["variants"]) if "variants" in config else None,
                  policy=config.get("policy", "scripted"), policy_params=config.get("policy_params", {}),
                  operator=config.get("operator", "goal-directed"),
                  operator_params=config.get("operator_params", {}), population=config.get("population"),
                  description=config.get("description", ""))
    return study.validated()


def load(path) -> tuple[dict, Study]:
    """Read and expand a TOML sweep config."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"sweep config {path}: no such file")
    try:
        config = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep config {path}: not valid TOML ({exc})") from None
    return config, expand(config)


def fingerprint(study: Study) -> str:
    """What identifies a sweep's episodes: everything but the free-text description."""
    d = study.to_dict()
    d.pop("description", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ---------------------------------------------------------------- the results store


@dataclasses.dataclass
class Store:
    root: pathlib.Path

    @property
    def chunk_dir(self) -> pathlib.Path:
        return self.root / CHUNKS

    def chunk_path(self, index: int) -> pathlib.Path:
        return self.chunk_dir / f"chunk_{index:06d}.csv"

    def done_chunks(self) -> set[int]:
        if not self.chunk_dir.is_dir():
            return set()
        return {int(p.stem.split("_")[1]) for p in self.chunk_dir.glob("chunk_*.csv")}

    def open(self, study: Study, batch_size: int, chunk_size: int, total: int) -> dict:
        """Create the store, or check that an existing one holds this very sweep; returns its header."""
        from saps_mjx.files import check_writable_dir, write_json

        check_writable_dir(self.root)
        header = {"fingerprint": fingerprint(study), "batch_size": batch_size, "chunk_size": chunk_size,
                  "episodes_total": total,
                  "study": study.to_dict()}
        path = self.root / SWEEP_JSON
        if path.exists():
            old = json.loads(path.read_text())
            if old.get("fingerprint") != header["fingerprint"]:
                raise ValueError(f"--out {self.root}: holds results of a different sweep config "
                                 f"(fingerprint {old.get('fingerprint')} != {header['fingerprint']}); "
                                 f"use another folder")
            return old
        self.chunk_dir.mkdir(parents=True, exist_ok=True)
        write_json(path, header)
        return header

    def write_chunk(self, index: int, rows: list[dict]) -> None:
        from saps_mjx.files import write_csv

        write_csv(self.chunk_path(index), rows)  # atomic: a chunk file is complete or absent

    def rows(self) -> list[dict]:
        from saps_mjx.files import read_csv

        out = []
        for index in sorted(self.done_chunks()):
            for row in read_csv(self.chunk_path(index)):
                row["success"], row["diverged"] = bool(row["success"]), bool(row["diverged"])
                out.append(row)
        return out


def chunk_count(total: int, chunk: int) -> int:
    return math.ceil(total / chunk)


def _local_devices(backend_name: str) -> int:
    """Devices one chunk is spread over: every local device for MJX, one thread pool for the C engine."""
    if backend_name != "mjx":
        return 1
    import jax
    return jax.local_device_count()


def run(study: Study, out, *, backend: str = "auto", batch_size: int | None = None, on_progress=None,
        process_index: int = 0, process_count: int = 1) -> dict[str, Any]:
    """Run (or resume) a sweep into the store at ``out``; returns a status dict.

    ``complete`` is True when every chunk is in the store (then the caller writes the report).
    """
    from saps_mjx.backends import backend_class, resolve_backend_name
    from saps_mjx.evaluate import run_study

    store = Store(pathlib.Path(out))
    n_arms = len(study.methods)
    from scenes import get_scene
    n_variants = len(get_scene(study.scene).select_variants(list(study.variants) if study.variants is not None else None))
    total = n_arms * n_variants * study.episodes
    name = resolve_backend_name(backend)
    batch = min(int(batch_size or backend_class(name).default_batch_size()), total)
    header = store.open(study, batch, batch * _local_devices(name), total)
    # A resumed sweep keeps its chunking (chunk i means the same episodes) and its per-device batch
    # (the same numbers), whatever devices it resumes on.
    batch, chunk = int(header["batch_size"]), min(int(header["chunk_size"]), total)
    done = store.done_chunks()
    n_chunks = chunk_count(total, chunk)
    mine = lambda i: i % process_count == process_index
    if all(i in done for i in range(n_chunks) if mine(i)):
        info = {"chunks_run": 0}
    else:
        _, info = run_study(study, backend=backend, batch_size=batch, chunk_size=chunk, on_progress=on_progress,
                            skip_chunks=done, chunk_filter=mine, on_chunk=store.write_chunk)
    done = store.done_chunks()
    return {"complete": len(done) == n_chunks, "chunks_done": len(done), "chunks_total": n_chunks,
            "resumed_from": len(done) - info.get("chunks_run", 0), "batch_size": batch, "chunk_size": chunk,
            "episodes_total": total, **info}


def write_reports(root, rows: list[dict], manifest: dict, budget: float) -> dict:
    """The per-variant run report (``per-variant/``) and the sweep report with its recommendation."""
    from saps_mjx.reports.run_report import write_report
    from saps_mjx.reports.sweep_report import write_sweep_report

    write_report(pathlib.Path(root) / "per-variant", rows, manifest)
    return write_sweep_report(root, rows, manifest, budget=budget)


def finish(out, manifest: dict, budget: float) -> dict:
    """A complete store's results folder: episodes.csv, the reports, and manifest.json last."""
    from saps_mjx.files import write_csv, write_json

    out = pathlib.Path(out)
    rows = Store(out).rows()
    (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    write_csv(out / "episodes.csv", rows)
    result = write_reports(out, rows, manifest, budget)
    write_json(out / "manifest.json", manifest)  # last: its presence marks a complete folder
    return {**result, "episodes": len(rows)}
