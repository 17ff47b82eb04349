"""Run a study: roll its episode grid out in chunks and return one row per episode.

See :mod:`saps_mjx.rollout.grid` for how the grid is laid out and why results do not depend on the batch.
Every backend batches continuously: all the chunks a run owns stream through one set of slots
(:meth:`GridRoller.stream`), a chunk's rows are handed over, in chunk order, as soon as its last
episode ends, and only the run's last episodes leave slots idle. On a backend that shares physics
(the C engine), slots are filled in (variant, episode, method) order within windows of the grid, so
the methods of one episode run side by side whatever the chunking.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import queue
import threading
import time
from typing import Callable, Iterable, Iterator

import jax
import numpy as np

from saps_mjx.backends import xla_cache
from saps_mjx.backends.base import CPU_THREADS, resolve_choice
from saps_mjx.core.faults import EpisodeFault, describe_episodes
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.io.results import FLAG_FIELDS, RESULT_FIELDS
from saps_mjx.core.run_settings import COMBINE, BackendChoice, RunSettings
from saps_mjx.rollout.setup import set_up_study
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

# A choice: with shared physics, blocks are cut from windows of up to this many blocks of ranges (a
# variant's cells x episodes when smaller), reordered so that the cells of one episode run together.
WINDOW_BLOCKS = 16


class GridRoller:
    """A grid of cells (:func:`~saps_mjx.rollout.grid.build_cells`) rolled out by one compiled program of
    ``compiled`` slots, refilled from the whole grid; ``cells`` may be swapped for another grid of
    the same study shape (calibration rolls many candidates' grids through one program)."""

    def __init__(self, setup, cells, meta, study: Study, compiled: int, window_cap: int | None = None):
        self.setup, self.study, self.compiled = setup, study, compiled
        self.window_cap = window_cap  # most episodes one window of shared physics takes in (a combination's chunk)
        self.type_names = None
        if study.population is not None:
            from saps_mjx.operators.populations import type_names as population_types
            self.type_names = population_types(study.population)
        self.use(cells, meta)
        self.first = self.specs_at(0)
        try:  # compiling runs a step of the first episodes, where a user's policy may fail already
            self.rollout, self.compile_s = setup.compile(self.first)
        except EpisodeFault as fault:
            raise self.located(fault) from None

    def use(self, cells, meta) -> None:
        """Roll this grid from now on (same per-cell structure as the one compiled for)."""
        self.cells, self.meta, self.first = cells, meta, None
        self.total = len(meta) * self.study.episodes
        self.variant_of_cell = np.array([m["variant_index"] for m in meta], np.int64)
        # a window of ranges spans every cell of a variant, so that an episode's cells can run together,
        # but at most WINDOW_BLOCKS blocks, so that rows keep coming out of a grid of any size
        per_variant = int(np.bincount(self.variant_of_cell).max()) * self.study.episodes if meta else 0
        self.window = max(1, min(per_variant, WINDOW_BLOCKS * self.compiled, self.window_cap or per_variant))
        self.shares_physics = self.setup.backend.capabilities.shares_physics

    def specs_at(self, start: int):
        return chunk_specs(self.cells, self.study.seed, self.study.episodes, start, self.compiled, self.total,
                           self.study.population)

    def specs_of(self, ids: np.ndarray):
        """One block's specs for flat elements ``ids`` (padded by repeating the last to the slots)."""
        flat = np.concatenate([ids, np.repeat(ids[-1:], self.compiled - len(ids))])
        return chunk_specs(self.cells, self.study.seed, self.study.episodes, 0, len(flat), self.total,
                           self.study.population, flat=flat)

    def _block(self, call_start: int):
        """One block's specs from flat element ``call_start`` (the compile-time ones for element 0)."""
        if self.first is not None and call_start == 0:
            return self.first
        return self.specs_at(call_start)

    def row(self, flat: int, results: dict, j: int, op_type: int) -> dict:
        """The result row of flat element ``flat``, whose numbers are element ``j`` of ``results``."""
        study = self.study
        row = dict(self.meta[flat // study.episodes])
        row["episode"] = flat % study.episodes
        row["seed"] = study.seed
        row["operator_type"] = self.type_names[op_type] if self.type_names else study.operator
        for f in RESULT_FIELDS:
            v = np.asarray(results[f][j]).item()
            row[f] = bool(v) if f in FLAG_FIELDS else v
        return row

    def rows(self, start: int = 0, n: int | None = None) -> list[dict]:
        """Rows of flat elements [start, start + n) (default: all)."""
        n = self.total - start if n is None else n
        return next(rows for _, rows in self.stream([(start, n)]))

    def stream(self, ranges: Iterable[tuple[int, int]],
               order: np.ndarray | None = None) -> Iterator[tuple[int, list[dict]]]:
        """``(start, rows)`` for each flat range ``(start, n)`` of ``ranges``, in their order: blocks of
        ``compiled`` specs go through the backend's slots as slots free up; a range's rows come out once
        its last episode is back and every earlier range is out. With ``order`` (a permutation of the
        grid's flat elements, such as :func:`episode_order`), a range holds the elements
        ``order[start:start + n]``, and its rows come in that order."""
        pending: collections.deque[RangeRows] = collections.deque()
        owner: dict[int, tuple[RangeRows, int]] = {}  # flat element -> its range and place there, while in flight
        elements = (lambda lo, hi: np.arange(lo, hi)) if order is None else (lambda lo, hi: order[lo:hi])

        def blocks():
            if self.shares_physics:
                yield from shared_blocks()
                return
            for start, n in ranges:
                r = RangeRows(start, n)
                pending.append(r)
                for call_start in range(start, start + n, self.compiled):
                    ids = elements(call_start, min(call_start + self.compiled, start + n))
                    specs = self._block(call_start) if order is None else self.specs_of(ids)
                    at = call_start - start
                    r.op_types[at:at + len(ids)] = np.asarray(specs.operator_type)[:len(ids)]
                    owner.update((int(flat), (r, k)) for k, flat in enumerate(ids.tolist(), at))
                    yield specs, ids

        def shared_blocks():
            """Blocks cut from windows of (pieces of) ranges in (variant, episode, cell) order: the cells
            of one episode next to each other, whatever the chunking (a range's rows still come out whole)."""
            window, size = [], 0
            for start, n in ranges:
                r = RangeRows(start, n)
                pending.append(r)
                lo, end = start, start + n
                while lo < end:  # a range longer than a window is taken a window's worth at a time
                    piece = elements(lo, min(end, lo + self.window - size))
                    owner.update((int(flat), (r, k)) for k, flat in enumerate(piece.tolist(), lo - start))
                    window.append(piece)
                    lo, size = lo + piece.size, size + piece.size
                    if size == self.window:
                        yield from window_blocks(np.concatenate(window))
                        window, size = [], 0
            if window:
                yield from window_blocks(np.concatenate(window))

        def window_blocks(flats):
            episodes, cell = flats % self.study.episodes, flats // self.study.episodes
            order = flats[np.lexsort((cell, episodes, self.variant_of_cell[cell]))]
            for s in range(0, len(order), self.compiled):
                ids = order[s:s + self.compiled]
                specs = self.specs_of(ids)
                types = np.asarray(specs.operator_type)
                for j, flat in enumerate(ids.tolist()):
                    r, k = owner[flat]
                    r.op_types[k] = types[j]
                yield specs, ids

        try:
            for ids, out in self.rollout.stream(blocks()):
                for j, flat in enumerate(ids.tolist()):
                    r, k = owner.pop(flat)
                    r.put(k, self.row(flat, out, j, r.op_types[k]))
                while pending and pending[0].complete():
                    yield pending[0].start, pending.popleft().rows
        except EpisodeFault as fault:
            raise self.located(fault) from None
        for r in pending:  # only empty ranges can be left
            yield r.start, r.rows

    def located(self, fault: EpisodeFault) -> EpisodeFault:
        """``fault`` saying where it happened: the first episode it hit by name, and how many more."""
        flats = np.unique(fault.episodes[fault.episodes < self.total])  # a block's padding is no episode
        if fault.where or not flats.size:
            return fault
        flat = int(flats[0])
        meta = self.meta[flat // self.study.episodes]
        first = {"scene": meta["scene"], "variant": meta["variant"], "method": meta["method"],
                 "episode": flat % self.study.episodes, "seed": self.study.seed}
        return EpisodeFault(fault.reason, flats, describe_episodes(first, len(flats) - 1))


class RangeRows:
    """The rows of a range's ``n`` elements (from ``start``) as their episodes finish, in any order."""

    def __init__(self, start: int, n: int):
        self.start, self.rows, self.missing = start, [None] * n, n
        self.op_types = np.zeros(n, np.int64)

    def put(self, k: int, row: dict) -> None:
        """The row of the range's ``k``-th element."""
        self.rows[k] = row
        self.missing -= 1

    def complete(self) -> bool:
        return self.missing == 0


def compile_cache_info(before: dict, after: dict) -> dict:
    """What the persistent compilation cache did for one compile: ``cache_hit`` when every program
    came from it (none was compiled and written), with the counts and the folder."""
    hits, misses = after["hits"] - before["hits"], after["misses"] - before["misses"]
    return {"cache_hit": hits > 0 and misses == 0, "cache_hits": hits, "cache_writes": misses,
            "cache_dir": xla_cache.active_dir() or ""}


def per_device_batch(setup, study: Study, cells, total: int, batch_size: int | None = None) -> int:
    """Slots per device: ``batch_size``, else the backend's choice (on an accelerator, as many as its
    memory holds); never more than the grid's episodes per device."""
    be = setup.backend
    work_left = -(-total // be.n_devices)
    if batch_size:
        per_device = int(batch_size)
    else:
        # one episode's shapes (traced, not compiled): what a slot holds
        one = jax.eval_shape(lambda: jax.tree.map(lambda x: x[0], chunk_specs(cells, study.seed, study.episodes, 0, 1,
                                                                             total, study.population)))
        per_device = be.auto_batch_size(setup.controller, one, work_left)
    if per_device <= 0:
        raise UserError(f"batch_size: must be a positive integer, got {per_device}")
    return min(per_device, work_left)


def combination(backend) -> tuple | None:
    """The backends of a combination (``"warp+mujoco"``, a tuple of names or backends, or a
    :class:`~saps_mjx.core.run_settings.BackendChoice` of several), else None."""
    choice = BackendChoice.of(backend)
    return choice.parts if choice.is_combination else None


def run_study(study: Study, settings: RunSettings = RunSettings(), *,
              on_progress: Callable[[int, int], None] | None = None,
              skip_chunks: Iterable[int] = (), share: tuple[int, int] = (0, 1),
              on_chunk: Callable[[int, list[dict]], None] | None = None) -> tuple[list[dict], dict]:
    """Roll out every episode of ``study``; returns (one row per episode, run info).

    ``settings.batch_per_device`` is the slots one device steps at once (the compiled program has that
    x the number of devices; default :func:`per_device_batch`); an episode's numbers depend only on
    the seed and on that per-device batch -- not on the number of devices, nor on how the grid is
    chunked, nor on the slot an episode ran in or when (on the C engine not even on the batch). The flat grid is cut into chunks of ``settings.chunk_size`` episodes (default: one call's worth;
    chunk ``i`` holds elements ``[i * chunk, (i + 1) * chunk)``); only the chunks ``i`` with
    ``i % count == index`` for ``share = (index, count)`` are run (a host's share), none of those in
    ``skip_chunks`` (a resumed sweep), and ``on_chunk(i, rows)``
    sees each chunk's rows as soon as it is done (a results store keeps them; they are then not also
    returned, so a huge grid is never held in memory). The run info says whether the persistent
    compilation cache served the compile (``cache_hit``; see :mod:`saps_mjx.backends.xla_cache`).
    """
    study = study.validated()
    choice = resolve_choice(settings.backend)  # auto resolved here, once; run_together is given the result
    settings = dataclasses.replace(settings, backend=choice)
    if choice.is_combination:
        if tuple(skip_chunks) or share != (0, 1):
            raise UserError("backend: a combination of backends runs a whole grid in one process (saps-mjx run), "
                            "not a share of a results store")
        return run_together(study, settings, on_progress=on_progress, on_chunk=on_chunk)
    setup = set_up_study(study, choice.single)
    try:  # a run stopped by a fault lets its backend's workers and threads go too
        scene, be = setup.scene, setup.backend
        cells, meta = build_cells(study, scene)
        total = len(meta) * study.episodes
        per_device = per_device_batch(setup, study, cells, total, settings.batch_per_device)
        compiled = per_device * be.n_devices  # sharded: every device steps exactly per_device episodes
        chunk = min(int(settings.chunk_size or compiled), total)
        if chunk <= 0:
            raise UserError(f"chunk_size: must be a positive integer, got {chunk}")

        t0 = time.perf_counter()
        xla_cache.listen()  # counts hits of the cache, whoever turned it on
        cache_before = xla_cache.counts()
        grid = GridRoller(setup, cells, meta, study, compiled)
        compile_s = grid.compile_s
        cache = compile_cache_info(cache_before, xla_cache.counts())

        rows: list[dict] = []
        skip = set(skip_chunks)
        n_chunks = -(-total // chunk)
        size = lambda i: min(chunk, total - i * chunk)
        mine = range(share[0], n_chunks, share[1])
        # Counted, not listed (ranges are lazy): a huge grid has more chunk indices than are worth holding.
        todo_episodes = len(mine) * chunk - (chunk - size(n_chunks - 1)) * ((n_chunks - 1) in mine) \
            - sum(size(i) for i in skip if i in mine)
        done_before = total - todo_episodes
        if on_progress:
            on_progress(done_before, total)
        chunks_run = 0
        todo = ((i * chunk, size(i)) for i in mine if i not in skip)
        for start, chunk_rows in grid.stream(todo):
            if on_chunk:
                on_chunk(start // chunk, chunk_rows)
            else:
                rows.extend(chunk_rows)
            done_before += len(chunk_rows)
            chunks_run += 1
            if on_progress:
                on_progress(done_before, total)
        wall_s = time.perf_counter() - t0
    finally:
        setup.close()
    info = {"backend": be.name, "devices": be.n_devices, "batch_size": per_device, "chunk_size": chunk,
            "episodes_total": total, "chunks_run": chunks_run, "compile_s": round(compile_s, 3), **cache,
            "wall_s": round(wall_s, 3), "horizon": setup.horizon,
            "physics_steps_max": total * setup.horizon * scene.n_substeps,
            "deterministic_kernels": be.capabilities.deterministic}
    if choice.why is not None:
        info["backend_chosen"] = "auto: " + choice.why
    if be.physics_s is not None:
        info["physics_s"] = round(be.physics_s, 3)
    info.update(grid.rollout.stats())  # what a rollout says of its own scheduling
    return rows, info


class SharedChunks:
    """The grid's chunks handed out to several backends, each taking the next when its slots free up.
    Unpaced, the first ``len(backends)`` chunks go one to each, so that every backend runs some of the
    grid. Paced (:class:`Pace`), a backend takes a chunk only where it would finish it no later than
    the others would finish the grid, judged by the lower of its measured rate and the rate it has
    shown in this run (:meth:`finished`), so that a slow one is never left with the run's tail; its
    stream then ends (a roller cannot wait for a later chunk) and ``declined[b]`` says how many
    episodes were left."""

    def __init__(self, total: int, chunk: int, n_backends: int, pace: "Pace | None" = None,
                 clock: Callable[[], float] = time.perf_counter):
        self.ranges = [(s, min(chunk, total - s)) for s in range(0, total, chunk)]
        self.total, self.pace, self.clock = total, pace, clock
        reserved = n_backends if pace is None else 0
        self.first = {b: [self.ranges[b]] if b < min(reserved, len(self.ranges)) else [] for b in range(n_backends)}
        self.next, self.lock, self.stopped = min(reserved, len(self.ranges)), threading.Lock(), False
        self.declined: dict[int, int] = {}
        self.started: dict[int, float] = {}  # when each backend took its first chunk
        self.done = [0] * n_backends          # episodes each has finished

    def take(self, backend: int) -> Iterator[tuple[int, int]]:
        yield from self.first[backend]
        while True:
            with self.lock:
                if self.stopped or self.next >= len(self.ranges):
                    return
                r = self.ranges[self.next]
                others_seen = {b: self.seen_rate(b) for b in range(len(self.done)) if b != backend}
                if self.pace is not None and not self.pace.worth_taking(backend, r[1], self.total - r[0],
                                                                        self.seen_rate(backend), others_seen):
                    self.declined[backend] = self.total - r[0]
                    return
                self.next += 1
                self.started.setdefault(backend, self.clock())
            yield r

    def finished(self, backend: int, episodes: int) -> None:
        """``backend`` has finished ``episodes`` more."""
        with self.lock:
            self.done[backend] += episodes

    def seen_rate(self, backend: int) -> float | None:
        """Episodes/s ``backend`` has finished since its first chunk, once it has finished some."""
        if not self.done[backend] or backend not in self.started:
            return None
        return self.done[backend] / max(self.clock() - self.started[backend], 1e-9)

    def stop(self) -> None:
        """Hand out no more chunks (a backend failed: the others finish what they hold)."""
        with self.lock:
            self.stopped = True


@dataclasses.dataclass(frozen=True)
class Pace:
    """Each backend's slots and measured episodes/s, for :class:`SharedChunks` to hand chunks by."""

    slots: tuple[int, ...]
    rates: tuple[float, ...]

    @property
    def fastest(self) -> int:
        return self.rates.index(max(self.rates))

    def holds_one_chunk(self, backend: int) -> bool:
        """Whether ``backend``'s window of shared physics is kept to one chunk: all but the fastest, so
        that a slow one never takes in more than it can finish in time."""
        return backend != self.fastest

    def worth_taking(self, backend: int, chunk: int, rest: int, seen: float | None = None,
                     others_seen: dict[int, float] | None = None) -> bool:
        """Whether ``backend`` should take a chunk of ``chunk`` episodes of the ``rest`` not yet handed
        out: the fastest always does, another where it would finish the chunk behind a full set of its
        slots no later than the others would finish all the rest, this chunk too, behind theirs. Its own
        rate is the lower of the measured one and ``seen`` (what it has shown in this run: its physics
        may share less here than when measured); each other's the higher of its measured one and what
        it has shown (``others_seen``: a rate measured at fewer slots understates a device), so that
        every error leaves the slow one with less, never with the run's tail."""
        if backend == self.fastest:
            return True
        others = [i for i in range(len(self.rates)) if i != backend]
        shown = others_seen or {}
        own_rate = self.rates[backend] if seen is None else min(self.rates[backend], seen)
        own_s = (self.slots[backend] + chunk) / own_rate
        others_rate = sum(max(self.rates[i], shown.get(i) or 0.0) for i in others)
        others_s = (sum(self.slots[i] for i in others) + rest) / others_rate
        return own_s <= others_s


# A choice: a resized member of a combination keeps at least this many slots (the chunk every member
# takes is the smallest member's slots, and much smaller chunks cost a fast member a call each).
MIN_MEMBER_SLOTS = 64


def rate_sized_slots(defaults: list[int], rates: list[float], resizable: list[bool],
                     lower: int = MIN_MEMBER_SLOTS) -> list[int]:
    """Each member's slots, sized so that every one holds about the seconds of work the fastest holds
    at its own slots: ``default_fastest * rate / rate_fastest``, within ``[lower, default]`` (never
    more than a member's own default, which is what its memory or the grid allows); a member that may
    not be resized (its rows depend on its batch) keeps its default."""
    if len(defaults) != len(rates) or len(rates) != len(resizable) or not rates:
        raise UserError("rates: one positive episodes/s per backend of the combination")
    if any(not r > 0 for r in rates):
        raise UserError(f"rates: every backend's episodes/s must be positive, got {list(rates)}")
    fastest = rates.index(max(rates))
    seconds = defaults[fastest] / rates[fastest]
    return [min(d, max(min(lower, d), round(seconds * r))) if ok else d
            for d, r, ok in zip(defaults, rates, resizable)]


def rates_for_sizing(rates: list[float], measured_at: list[int | None], slots: list[int]) -> list[float]:
    """The rates a combination is sized by: as measured, except the fastest member's where it was
    measured at fewer slots than it holds here, scaled up by ``slots / measured_at``. A step of more
    slots never takes less time than one of fewer, so that is an upper bound of its rate here, and
    the slower members' shares err small rather than leave them the run's tail."""
    fastest = rates.index(max(rates))
    scaled = list(rates)
    at = measured_at[fastest]
    if at and at < slots[fastest]:
        scaled[fastest] = rates[fastest] * slots[fastest] / at
    return scaled


def member_rates(names: list[str]) -> tuple[list[float], str] | None:
    """The measured episodes/s of each member (in order), and where they come from; None where any
    member was not measured on this machine."""
    from saps_mjx.backends import measured_choice

    measured = measured_choice.rates(names)
    if measured is None:
        return None
    by_name, source = measured
    return [by_name[n] for n in names], source


def combination_sizing(setups, names: list[str], defaults: list[int], total: int,
                       settings: RunSettings) -> tuple[list[int], int, Pace | None, list, str]:
    """``(slots, chunk, pace, rates, how)`` of a combination: slots sized by measured rates where
    every member was measured here (no ``batch_size`` given), else each member's own; ``how`` is said
    in the manifest."""
    chunk_cap = -(-total // (4 * len(setups)))  # at most a quarter of each backend's share of a small grid
    measured = None if settings.batch_per_device else member_rates(names)
    if measured is None:
        why = ("batch_size given: every backend's slots" if settings.batch_per_device else
               "each backend's own slots: no episodes/s measured on this machine for "
               + ", ".join(sorted(set(names))) + " (saps-mjx bench --study STUDY --backend all)")
        chunk = min(int(settings.chunk_size or min(min(defaults), chunk_cap)), total)
        return defaults, chunk, None, [None] * len(setups), why
    measured_rates, source = measured
    from saps_mjx.backends import measured_choice

    measured_at = measured_choice.batches(names)
    rates = rates_for_sizing(measured_rates, [measured_at.get(n) for n in names], defaults)
    if rates != measured_rates:
        fastest = measured_rates.index(max(measured_rates))
        source += (f"; {names[fastest]}'s {measured_rates[fastest]:,.1f} measured at {measured_at[names[fastest]]:,} "
                   f"slots, taken as at most {rates[fastest]:,.1f} at its {defaults[fastest]:,}")
    resizable = [not s.backend.capabilities.rows_depend_on_batch for s in setups]
    sized = rate_sized_slots(defaults, rates, resizable, lower=MIN_MEMBER_SLOTS)
    per_device = [-(-n // s.backend.n_devices) for n, s in zip(sized, setups)]
    slots = [p * s.backend.n_devices for p, s in zip(per_device, setups)]
    chunk = min(int(settings.chunk_size or min(min(slots), chunk_cap)), total)
    return slots, chunk, Pace(tuple(slots), tuple(rates)), measured_rates, f"slots by measured episodes/s ({source})"


def episode_order(variant_of_cell: np.ndarray, episodes: int) -> np.ndarray:
    """The grid's flat elements in (variant, episode, cell) order: cut into chunks of any size, each
    chunk holds every method of its episodes side by side (what shared physics steps once)."""
    flats = np.arange(len(variant_of_cell) * episodes)
    cell, episode = flats // episodes, flats % episodes
    return flats[np.lexsort((cell, episode, np.asarray(variant_of_cell)[cell]))]


FINISHED = None  # a backend's last message on the queue: its stream ended (or the error that ended it)


def run_together(study: Study, settings: RunSettings, *, on_progress=None, on_chunk=None) -> tuple[list[dict], dict]:
    """:func:`run_study` on several backends at once: one grid, a slot pool per backend, each backend
    taking the next chunk when it has room. An episode's numbers are those its backend gives alone
    (they depend on its key and the backend); its row's ``backend`` says which ran it. Which backend
    runs which chunk depends on their speeds, so each row repeats exactly, the assignment need not.
    Where every backend's episodes/s was measured here (``bench --study --backend all``) and no
    ``batch_size`` is given, each holds slots in proportion to its rate (:func:`rate_sized_slots`), a
    chunk is the smallest pool's slots, and a slow backend takes no chunk it would finish after the
    others finish the grid (:class:`Pace`); else every backend keeps its own slots. The grid is handed
    out in (variant, episode, method) order (:func:`episode_order`), so that a chunk of any size keeps
    an episode's methods side by side; ``on_chunk(i, rows)`` sees the ``i``-th chunk of that order, and
    the rows returned are in grid order. The first backend runs in the calling thread (where a GPU's
    context was made), the others in threads of their own (the C engine steps outside the GIL)."""
    choice = resolve_choice(settings.backend)
    setups, threads = [], []
    shared = None
    try:
        for b in choice.parts:
            setups.append(set_up_study(study, b))
        names = [s.backend.name for s in setups]
        cells, meta = build_cells(study, setups[0].scene)
        total = len(meta) * study.episodes
        defaults = [per_device_batch(s, study, cells, total, settings.batch_per_device) * s.backend.n_devices
                    for s in setups]
        compiled, chunk, pace, rates, sizing = combination_sizing(setups, names, defaults, total, settings)
        t0 = time.perf_counter()
        xla_cache.listen()
        cache_before = xla_cache.counts()
        places = [controller_place(s.backend) for s in setups]

        def roller(i: int) -> GridRoller:
            cap = chunk if pace is not None and pace.holds_one_chunk(i) else None
            with places[i]():
                return GridRoller(setups[i], cells, meta, study, compiled[i], window_cap=cap)

        # the members compile side by side (the C engine's controller while the GPU builds its program),
        # so that a combination starts after its slowest member's compile, not after their sum
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(setups) - 1)) as pool:
            others = [pool.submit(roller, i) for i in range(1, len(setups))]
            rollers = [roller(0)] + [f.result() for f in others]
        compile_s = time.perf_counter() - t0
        cache = compile_cache_info(cache_before, xla_cache.counts())
        shared = SharedChunks(total, chunk, len(rollers), pace)
        order = episode_order(rollers[0].variant_of_cell, study.episodes)  # a chunk keeps an episode's methods together
        done: queue.Queue = queue.Queue()

        def chunks_of(i: int) -> Iterator[tuple[int, int, list[dict]]]:
            for start, rows in rollers[i].stream(shared.take(i), order):
                shared.finished(i, len(rows))
                for r in rows:
                    r["backend"] = names[i]
                yield i, start, rows

        def roll(i: int) -> None:
            try:
                with places[i]():  # jax's default device is per thread
                    for item in chunks_of(i):
                        done.put(item)
                done.put((i, FINISHED, None))
            except BaseException as error:  # handed to the calling thread, which raises it
                done.put((i, FINISHED, error))

        threads = [threading.Thread(target=roll, args=(i,), daemon=True) for i in range(1, len(rollers))]
        for t in threads:
            t.start()
        by_start: dict[int, list[dict]] = {}
        ran, got, open_streams = [0] * len(rollers), 0, len(rollers)
        if on_progress:
            on_progress(0, total)
        own = chunks_of(0)
        while open_streams:
            with places[0]():
                item = next(own, None) if own is not None else done.get()
            if own is not None and item is None:
                own, item = None, (0, FINISHED, None)
            arrived = [item] + ([] if own is None else drain(done))
            for i, start, rows in arrived:
                if start is FINISHED:
                    if rows is not None:
                        raise rows
                    open_streams -= 1
                    continue
                ran[i], got = ran[i] + len(rows), got + len(rows)
                if on_chunk:
                    on_chunk(start // chunk, rows)
                else:
                    by_start[start] = rows
                if on_progress:
                    on_progress(got, total)
        wall_s = time.perf_counter() - t0
    finally:
        if shared is not None:
            shared.stop()
        for t in threads:
            t.join()
        for s in reversed(setups):  # the last set up holds MuJoCo's warning hook first
            s.close()
    info = {"backend": COMBINE.join(names),
            "backends": {(n if names.count(n) == 1 else f"{n}:{i}"):
                         {"episodes": ran[i], "slots": compiled[i], "own_slots": defaults[i],
                          "episodes_per_s_measured": rates[i], "declined_with_left": shared.declined.get(i),
                          "compile_s": round(rollers[i].compile_s, 3), **rollers[i].rollout.stats()}
                         for i, n in enumerate(names)},
            "combination_sizing": sizing,
            "devices": sum(s.backend.n_devices for s in setups), "batch_size": sum(compiled), "chunk_size": chunk,
            "episodes_total": total, "chunks_run": len(shared.ranges), "compile_s": round(compile_s, 3), **cache,
            "wall_s": round(wall_s, 3), "horizon": setups[0].horizon,
            "physics_steps_max": total * setups[0].horizon * setups[0].scene.n_substeps,
            "deterministic_kernels": all(s.backend.capabilities.deterministic for s in setups)}
    if choice.why is not None:
        info["backend_chosen"] = "auto: " + choice.why
    in_order = [r for start in sorted(by_start) for r in by_start[start]]
    return ([in_order[k] for k in np.argsort(order)] if in_order else []), info  # back in grid order


def controller_place(backend):
    """Where a combined backend's controller runs: the C engine's on the CPU (its physics is there;
    a GPU beside it belongs to the other backend), any other where JAX puts it."""
    import contextlib

    if backend.capabilities.physics_on == CPU_THREADS and jax.default_backend() != "cpu":
        return lambda: jax.default_device(jax.devices("cpu")[0])
    return contextlib.nullcontext


def drain(q: queue.Queue) -> list:
    """Everything waiting in ``q`` now."""
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out
