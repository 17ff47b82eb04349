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

The grid expands into one :class:`~saps_mjx.sim.study.Study` whose arms (methods x their parameter grids
x the operator grid) are labelled uniquely, so one compiled program runs the whole grid.

The sweep's episodes go into a chunk store (``--out DIR``, :mod:`saps_mjx.store.chunk_store`): verified
chunks that any number of workers fill by claims with leases, so a sweep resumes where it stopped
and refuses a store whose episodes would differ (another config, backend, batch or versions). The
worker that finds the store complete writes ``episodes.csv``, the report and ``manifest.json``
(last), holding ``chunks/report.claim`` so that two finishing together write it once; a worker that
ends with chunks (or the report) still with others says so (the command's exit status 75), or, with
``wait``, stays until they finish or their leases run out and takes them over. ``saps-mjx sweep
--workers N`` starts N workers on one machine; on a cluster, start the same command with ``--wait`` on
each node into a shared ``--out``. Within a worker, MJX shards each chunk over the local devices.
"""

from __future__ import annotations

import itertools
import math
import pathlib
import time
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from saps_mjx.sim.arbitration import METHODS
from saps_mjx.io.config_files import check_keys, read_toml
from saps_mjx.io.config_schema import LinearRange, LogRange, MethodTable, SweepFile, grid_axis, validated
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.store.chunk_store import CHUNK_SUFFIX, RENEW_S, SWEEP_JSON, ChunkCheck, Claims, Store, canonical, identity
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.core.errors import UserError



def axis_values(axis) -> list:
    """The values of a parsed grid axis (see :data:`saps_mjx.io.config_schema.GridAxis`); a range's to 6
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


# Limits a grid must stay within before anything is expanded or run (raised with --max-arms and
# --max-episodes). A choice: the built-in sweeps have at most a few hundred arms and 100,000 episodes;
# 10,000 arms and 10 million episodes (about an hour and a half on one H100 at the measured Warp rate)
# leave room for any real study and refuse a typo's million-arm grid at once.
MAX_ARMS = 10_000
MAX_EPISODES = 10_000_000
# Measured (tracemalloc): an episode's row read back as a dict of its 29 fields holds about 1.6 KB;
# rounded up for the copies a report makes. This times the episodes is the memory the rows need.
ROW_BYTES = 2_500


def axis_size(axis) -> int:
    """How many values a parsed grid axis holds, without making them (a range's n may be 2**31)."""
    if isinstance(axis, LinearRange):
        return axis.range[2]
    if isinstance(axis, LogRange):
        return axis.log[2]
    return len(axis) if isinstance(axis, list) else 1


def check_arms(sweep: SweepFile, max_arms: int) -> int:
    """The number of arms ``sweep`` expands to, or a one-line ValueError when it exceeds ``max_arms``."""
    op_points = math.prod(axis_size(axis) for axis in sweep.operator_grid.values())
    arms = sum(math.prod(axis_size(v) for v in (m.model_extra or {}).values()) * op_points for m in sweep.methods)
    if arms > max_arms:
        raise UserError(f"methods: the grid has {arms:,} arms, more than the limit of {max_arms:,}; "
                        f"make it smaller, or raise the limit with --max-arms {arms}")
    return arms


def check_episodes(study: Study, max_episodes: int) -> int:
    """The episodes ``study`` runs, or a one-line ValueError naming them and the memory their rows need
    when they exceed ``max_episodes``."""
    from saps_mjx.scenes import get_scene

    variants = len(get_scene(study.scene).select_variants(study.variants))
    total = len(study.methods) * variants * study.episodes
    if total > max_episodes:
        raise UserError(f"episodes: the grid runs {total:,} episodes ({len(study.methods):,} arms x {variants} "
                        f"variants x {study.episodes}; about {total * ROW_BYTES / 1e9:.1f} GB of rows), more than "
                        f"the limit of {max_episodes:,}; make it smaller, or raise the limit with "
                        f"--max-episodes {total}")
    return total


def _label(name: str, params: dict) -> str:
    return "_".join([name] + [f"{k}{v:.3g}" if isinstance(v, (int, float)) else f"{k}{v}" for k, v in params.items()])


def method_axes(where: str, method: MethodTable) -> dict[str, list]:
    """A [[methods]] table's grid axes, one per parameter its registered method declares."""
    if method.name not in METHODS:
        raise UserError(f"{where}.name: unknown method {method.name!r}; choose one of {', '.join(METHODS.names())}")
    params = METHODS.get(method.name).params
    check_keys(where, method.given(), set(MethodTable.model_fields) | set(params))
    return {f: axis_values(method.model_extra[f]) for f in params if f in method.model_extra}


def expand(config: dict, max_arms: int = MAX_ARMS) -> Study:
    """The study a sweep config describes (validated; one-line errors name the field), refused before
    it is expanded when it has more than ``max_arms`` arms."""
    sweep = validated(SweepFile, config)
    check_arms(sweep, max_arms)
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
                raise UserError(f"methods.{i}: arm {label!r} again (already from methods.{made_by[label]}); "
                                f"give each [[methods]] its own label or other values")
            made_by[label] = i
            try:  # a parameter's own range (its message starts with the parameter's name)
                arms.append(MethodSpec(m.name, label=label, interface=m.interface, operator_params=op_point,
                                       **method_point))
            except ValueError as exc:
                raise UserError(f"methods.{i}.{exc}") from None
    study = Study(name=sweep.name, scene=sweep.scene, methods=tuple(arms), episodes=sweep.episodes, seed=sweep.seed,
                  variants=None if sweep.variants is None else tuple(sweep.variants),
                  policy=sweep.policy, policy_params=dict(sweep.policy_params), operator=sweep.operator,
                  operator_params=dict(sweep.operator_params), population=sweep.population,
                  description=sweep.description)
    return study.validated()


def load(path, settings: Sequence[str] = (), max_arms: int = MAX_ARMS,
         max_episodes: int = MAX_EPISODES) -> tuple[dict, Study]:
    """Read and expand a TOML sweep config, with ``--set KEY=VALUE`` ``settings`` applied, within the
    size limits."""
    config, _ = read_toml(path, "sweep", settings=settings)
    study = expand(config, max_arms)
    check_episodes(study, max_episodes)
    return config, study


# ---------------------------------------------------------------- running a sweep


def _local_devices(backend_name: str) -> int:
    """Devices one chunk is spread over: every local device for MJX, one thread pool for the C engine."""
    from saps_mjx.backends.base import capabilities_of

    if not capabilities_of(backend_name).all_local_devices:
        return 1
    import jax
    return jax.local_device_count()


def _resumed(header: dict, study: Study, backend: str, batch: int | None) -> None:
    """Refuse to resume a store whose episodes would not match the ones asked for (one-line errors)."""
    stored, here = header["identity"], canonical(identity(study, backend, batch or 0, 0))
    if stored["study"] != here["study"]:
        raise UserError("--out: holds results of a different sweep config; use another folder")
    if stored["versions"] != here["versions"]:
        changed = [f"{p} {stored['versions'].get(p)} -> {v}" for p, v in here["versions"].items()
                   if stored["versions"].get(p) != v]
        raise UserError(f"--out: written with other versions ({', '.join(changed)}), which change results; "
                        f"finish it with those or use another folder")
    for option, asked, was in (("--backend", backend, stored["backend"]),
                               ("--batch-size", batch, stored["batch_size"])):
        if asked is not None and asked != was:
            raise UserError(f"{option}: this store was run with {was} (results depend on it); resume with "
                            f"{option} {was}, or leave it out, or use another folder")


# A choice: a waiting worker (``--wait``) looks for chunks (or the report) freed by a dead worker every
# RENEW_S / 6 s, a listing of the chunk folder that costs a shared filesystem little, yet notices a
# finished store within seconds of its last chunk.
WAIT_POLL_S = RENEW_S / 6


def claimed_chunks(store: Store, header: dict, skip: set[int], claims: Claims,
                   repaired: dict[int, str]) -> Iterator[int]:
    """The chunks this worker claims, in order, one as each is asked for: every chunk not in ``skip``
    (verified already) nor done by now nor claimed by a live worker. A damaged chunk file found under
    the claim is set aside (``.bad``; ``repaired`` says why) and its chunk run again.

    After a pass that claimed a chunk, the chunks still missing are tried again (a worker that died on
    this host meanwhile left its chunk free at once). It never waits: the engine may hold the chunks
    it was given until the claims run out (it fills windows of them), so waiting here would hold them."""
    known, first_pass = set(skip), True
    while True:
        claimed = False
        for index in range(header["chunks_total"]):  # a range: lazy, however many chunks
            if index in known or (not first_pass and store.chunk_path(index).exists()):
                continue  # a later pass leaves files to the final check, not re-reading every chunk
            if not claims.take(store.claim_path(index)):
                continue
            if store.chunk_path(index).exists():  # finished by another worker since this one looked
                try:
                    store.read_chunk(header, index)
                    claims.release(store.claim_path(index))
                    known.add(index)
                    continue
                except ValueError as exc:
                    repaired[index] = str(exc)
                    store.set_aside(index)
            known.add(index)
            claimed = True
            yield index
        first_pass = False
        if not claimed or all(store.chunk_path(i).exists() for i in range(header["chunks_total"])):
            return


def roll_chunks(study: Study, ident: dict, total: int, chunks: Iterator[int],
                on_chunk: Callable[[int, list[dict]], None]) -> dict:
    """Roll out the chunks ``chunks`` yields with the store's engine, batch and chunking, pulling each
    only when the engine has room for it (so it is claimed no earlier than needed); ``on_chunk(i, rows)``
    keeps each as it finishes. Returns the run info (compile and wall time, cache use)."""
    from saps_mjx.backends import xla_cache
    from saps_mjx.rollout.grid import build_cells
    from saps_mjx.rollout.run import GridRoller, compile_cache_info, per_device_batch
    from saps_mjx.rollout.setup import set_up_study

    t0 = time.perf_counter()
    setup = set_up_study(study, ident["backend"])
    try:
        cells, meta = build_cells(study, setup.scene)
        per_device = per_device_batch(setup, study, cells, total, ident["batch_size"])
        xla_cache.listen()  # counts hits of the cache, whoever turned it on
        cache_before = xla_cache.counts()
        grid = GridRoller(setup, cells, meta, study, per_device * setup.backend.n_devices)
        cache = compile_cache_info(cache_before, xla_cache.counts())
        chunk, chunks_run = ident["chunk_size"], 0
        for start, rows in grid.stream((i * chunk, min(chunk, total - i * chunk)) for i in chunks):
            on_chunk(start // chunk, rows)
            chunks_run += 1
    finally:
        setup.close()
    return {"devices": setup.backend.n_devices, "chunks_run": chunks_run, "compile_s": round(grid.compile_s, 3),
            **cache, "wall_s": round(time.perf_counter() - t0, 3), "horizon": setup.horizon,
            "deterministic_kernels": setup.backend.capabilities.deterministic}


def open_store(store: Store, study: Study, settings: RunSettings, total: int) -> dict:
    """The store's header: the one there (checked against what is asked: one-line errors), or a new one
    (kept only once a chunk is claimed)."""
    from saps_mjx.backends import backend_class, resolve_backend_name

    backend, batch_size = settings.backend, settings.batch_per_device
    header = store.header()
    if header is None and store.done_chunks():
        raise UserError(f"--out {store.root}: has chunks but no {SWEEP_JSON}, so they cannot be verified; "
                        f"use another folder")
    if header is None:
        name = resolve_backend_name(backend)
        batch = min(int(batch_size or backend_class(name).default_batch_size()), total)
        return store.new_header(identity(study, name, batch, batch * _local_devices(name)), total)
    _resumed(header, study, None if backend.is_auto else resolve_backend_name(backend),
             None if batch_size is None else min(int(batch_size), total))
    return header


def opened(study: Study, out, settings: RunSettings) -> tuple[Store, dict, int, ChunkCheck]:
    """The store at ``out`` opened for ``study``: the store, its header, the sweep's episodes and its
    verified chunks. Everything that would refuse the run is checked here, before any work."""
    from saps_mjx.io.files import check_writable_dir
    from saps_mjx.scenes import get_scene

    store = Store(out)
    check_writable_dir(store.root)
    variants = get_scene(study.scene).select_variants(study.variants)
    total = len(study.methods) * len(variants) * study.episodes
    header = open_store(store, study, settings, total)
    found = store.check(header)
    if found.foreign:
        n_chunks = header["chunks_total"]
        raise UserError(f"--out: {found.foreign[0]} is not a chunk of this sweep ({n_chunks} chunks, "
                        f"chunk_000000{CHUNK_SUFFIX} .. chunk_{n_chunks - 1:06d}{CHUNK_SUFFIX}); remove it "
                        f"and run again")
    return store, header, total, found


def run(study: Study, out, settings: RunSettings = RunSettings(), *, on_progress=None,
        wait: bool = False) -> dict[str, Any]:
    """Run (or resume, or join) a sweep into the store at ``out`` as one worker; returns a status dict.

    A resumed store keeps its engine, per-device batch and chunking (``auto`` and a missing
    ``settings.batch_per_device`` take the store's; other values are refused). Every chunk is verified
    first; files that are no chunk of this sweep are refused. The worker then claims the chunks left,
    in order (skipping those other workers hold), setting damaged ones aside (``.bad``) and running
    them again. ``complete`` is True when the store holds every chunk index (then the caller writes
    the report); ``chunks_missing`` counts the chunks not in the store yet (other workers hold them,
    or held them and died). With ``wait``, the worker looks again every WAIT_POLL_S until every chunk
    is there, so that a worker outliving a dead one (on another host: once its lease has expired)
    finishes the store.
    """
    store, header, total, found = opened(study, out, settings)
    n_chunks, chunk = header["chunks_total"], header["identity"]["chunk_size"]
    done = sum(min(chunk, total - i * chunk) for i in found.valid)  # episodes in the store, as it grows
    if on_progress:
        on_progress(done, total)

    def keep_progress(rows: int) -> None:
        nonlocal done
        done += rows
        if on_progress:
            on_progress(done, total)

    info, written, repaired = {"chunks_run": 0}, set(), {}
    store.chunk_dir.mkdir(parents=True, exist_ok=True)  # claims live there; sweep.json comes with the first chunk
    verified = set(found.valid)  # chunks known whole: never read again
    while True:
        ran = run_claimed(study, store, header, total, verified | written, written, repaired, keep_progress)
        info = {**ran, "chunks_run": info["chunks_run"] + ran["chunks_run"]} if ran else info
        final = store.check(header, trusted=verified | written).valid  # and other workers' new chunks
        verified |= final
        if not wait or len(final) == n_chunks:
            break
        time.sleep(WAIT_POLL_S)
    return {"complete": len(final) == n_chunks, "chunks_done": len(final), "chunks_total": n_chunks,
            "resumed_from": len(found.valid), "repaired": repaired, "batch_size": header["identity"]["batch_size"],
            "chunk_size": chunk, "episodes_total": total, "fingerprint": header["fingerprint"],
            "backend": header["identity"]["backend"], "chunks_missing": n_chunks - len(final),
            "found_complete": len(found.valid) == n_chunks, **info}


def run_claimed(study: Study, store: Store, header: dict, total: int, skip: set[int], written: set[int],
                repaired: dict[int, str], on_rows: Callable[[int], None]) -> dict | None:
    """Claim the chunks left (not in ``skip``) and run them, each kept as it finishes (added to
    ``written``; ``on_rows(n)`` told of its rows); the engine's run info, or None when none was left."""
    with Claims().renewing() as claims:

        def keep(index: int, rows: list[dict]) -> None:
            store.write_chunk(header, index, rows)
            claims.release(store.claim_path(index))  # after the chunk: a claim never hides a missing chunk
            written.add(index)
            on_rows(len(rows))

        mine = claimed_chunks(store, header, skip, claims, repaired)
        first = next(mine, None)  # claimed before the engine starts: a worker with nothing to do stops at once
        if first is None:
            return None
        return roll_chunks(study, header["identity"], total, itertools.chain([first], mine), keep)


def report_is_current(store: Store) -> bool:
    """Whether ``manifest.json`` was written after every chunk (so the report is of these very chunks).
    Both times are the filesystem's, so workers' clocks do not enter."""
    manifest = store.root / "manifest.json"
    if not manifest.is_file():
        return False
    chunks = [p.stat().st_mtime_ns for p in store.chunk_dir.glob(f"chunk_*{CHUNK_SUFFIX}")]
    return manifest.stat().st_mtime_ns >= max(chunks, default=0)


def write_reports(root, rows: list[dict], manifest: dict, budget: float) -> dict:
    """The per-variant run report (``per-variant/``) and the sweep report with its recommendation."""
    from saps_mjx.reports.run_report import write_report
    from saps_mjx.reports.sweep_report import write_sweep_report

    write_report(pathlib.Path(root) / "per-variant", rows, manifest)
    return write_sweep_report(root, rows, manifest, budget=budget)


def finish(out, manifest: dict, budget: float, *, rewrite: bool = False, wait: bool = False) -> dict | None:
    """A complete store's results folder: the episodes (CSV and Parquet), the reports, and manifest.json last.

    Written by one worker at a time (it holds the report's claim while it writes) and once for the same
    chunks: None when another worker is writing it, or wrote it after the last chunk came -- unless
    ``rewrite`` (a rerun of a store that was complete already writes it again, as asked). With ``wait``,
    a worker finding the report's claim held looks again every WAIT_POLL_S until that report is written
    (None) or its claim has gone stale (its writer died) and this worker writes it."""
    from saps_mjx.reports.dataframes import write_episodes
    from saps_mjx.io.files import write_json

    out = pathlib.Path(out)
    store = Store(out)
    with Claims().renewing() as claims:
        while not claims.take(store.report_claim_path):
            if not wait or report_is_current(store):
                return None
            time.sleep(WAIT_POLL_S)
        if not rewrite and report_is_current(store):
            return None
        rows = store.rows()
        (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
        write_episodes(out, rows)
        result = write_reports(out, rows, manifest, budget)
        write_json(out / "manifest.json", manifest)  # last: its presence marks a complete folder
    return {**result, "episodes": len(rows)}
