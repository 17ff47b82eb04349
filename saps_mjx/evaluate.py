"""Run a study: build the (variant x method x episode) grid, roll it out in chunks, return rows.

The grid is flattened into one batch axis: element ``i`` is episode ``i % N`` of cell ``i // N``,
and a cell is one (variant, method). Every element carries its own variant, method, policy and
operator parameters, so one compiled program serves the whole grid and chunks are fixed-size.

Common random numbers: an episode's key is ``fold_in(fold_in(key(seed), variant_index), episode)``
-- independent of the method and of how the grid is chunked -- so all methods see the same initial
states and the same operator noise, and results do not depend on the batch size.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Iterable

import jax
import jax.numpy as jnp
import numpy as np

from operators import get_operator, operator_params
from saps_mjx.controller import Controller, EpisodeSpec
from saps_mjx.policies import get_policy, policy_params
from saps_mjx.study import Study
from scenes import get_scene

RESULT_FIELDS = ("success", "diverged", "stages_done", "n_stages", "completion_time_s", "intervention_rate",
                 "ee_path_m", "mean_alpha", "steps")


def default_backend_name() -> str:
    """The C engine on CPUs (an order of magnitude faster there), MJX on GPUs and TPUs."""
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


def make_backend(name: str, scene):
    if name == "auto":
        name = default_backend_name()
    if name == "mjx":
        from saps_mjx.backends.mjx_backend import MJXBackend
        return MJXBackend(scene)
    if name == "mujoco":
        from saps_mjx.backends.mujoco_backend import MuJoCoBackend
        return MuJoCoBackend(scene)
    raise ValueError(f"backend: unknown backend {name!r}; choose auto, mjx or mujoco")


def default_batch_size(backend_name: str) -> int:
    if jax.default_backend() != "cpu":
        return 8192
    return 500 if backend_name == "mujoco" else 128


def episode_key(seed: int, variant_index, episode):
    return jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed), variant_index), episode)


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def build_cells(study: Study, scene):
    """Per-cell parameter pytree (leading axis = cell) and the per-cell metadata for result rows."""
    variants = scene.select_variants(list(study.variants) if study.variants is not None else None)
    index_of = {v.name: i for i, v in enumerate(scene.variants)}
    pol = policy_params(study.policy, **study.policy_params)
    cells, meta = [], []
    swept_fields = sorted({f for m in study.methods for f in m.operator_params})
    for v in variants:
        for m in study.methods:
            op, fixed = cell_operator(study, m)
            swept = {f: m.operator_params.get(f, study.operator_params.get(f, "")) for f in swept_fields}
            cells.append({"variant": jax.tree.map(jnp.asarray, v.params),
                          "variant_index": jnp.int32(index_of[v.name]),
                          "method": m.to_method(), "policy": pol, "operator": op, "operator_fixed": fixed})
            offset = np.asarray(v.params.get("offset", np.zeros(3)))
            meta.append({"scene": scene.name, "variant": v.name, "variant_index": index_of[v.name],
                         "distance_m": v.distance_m, "dx_m": float(offset[0]), "dy_m": float(offset[1]),
                         "method": m.display, "method_name": m.name, **m.values(),
                         "interface": m.interface or study.operator_params.get("interface", ""),
                         **{f"op.{f}": v for f, v in swept.items()}})
    return _stack(cells), meta


def cell_operator(study: Study, method):
    """A cell's operator params and, per field, whether it is fixed (not drawn from the population)."""
    overrides = {**study.operator_params, **method.operator_params}
    if method.interface:
        overrides["interface"] = method.interface
    op = operator_params(study.operator, **overrides)
    if study.operator == "composable":
        from operators.composable import canonical
        op = canonical(op)
    fixed = op.replace(**{f.name: f.name in overrides for f in dataclasses.fields(op)})
    return op, fixed


def sample_operators(population: str, keys, cell_ops, fixed):
    """Per-episode operators drawn from ``population`` (from the episode key, so every method of an
    episode meets the same person); fields the study or method fixed keep the cell's value."""
    from operators.populations import sample

    drawn, types = jax.vmap(lambda k: sample(population, jax.random.fold_in(k, 3)))(keys)
    keep = lambda f, c: jnp.reshape(f, jnp.shape(f) + (1,) * (jnp.ndim(c) - jnp.ndim(f)))  # (B,) -> (B, 3)
    ops = jax.tree.map(lambda d, c, f: jnp.where(keep(f, c), c, d), drawn, cell_ops, fixed)
    return ops, types


def chunk_specs(cells, seed: int, episodes: int, start: int, size: int, total: int,
                population: str | None = None) -> EpisodeSpec:
    """Specs for flat grid elements [start, start + size), padded by repeating the last element."""
    flat = np.minimum(np.arange(start, start + size), total - 1)
    cell_idx, episode = flat // episodes, flat % episodes
    take = lambda x: x[cell_idx]
    per = jax.tree.map(take, cells)
    keys = jax.vmap(lambda v, e: episode_key(seed, v, e))(per["variant_index"], jnp.asarray(episode))
    ops, types = per["operator"], jnp.zeros(size, jnp.int32)
    if population is not None:
        ops, types = sample_operators(population, keys, ops, per["operator_fixed"])
    return EpisodeSpec(key=keys, variant=per["variant"], method=per["method"], policy=per["policy"],
                       operator=ops, operator_type=types)


def run_study(study: Study, *, backend: str = "auto", batch_size: int | None = None,
              chunk_size: int | None = None, on_progress: Callable[[int, int], None] | None = None,
              skip_chunks: Iterable[int] = (), chunk_filter: Callable[[int], bool] | None = None,
              on_chunk: Callable[[int, list[dict]], None] | None = None) -> tuple[list[dict], dict]:
    """Roll out every episode of ``study``; returns (one row per episode, run info).

    ``batch_size`` is what one device steps at once (the compiled program is ``batch_size`` x the
    number of devices); an episode's numbers depend only on the seed and on that per-device batch --
    not on the number of devices, nor on how the grid is chunked (on the C engine not even on the
    batch). The flat grid is cut into chunks of ``chunk_size`` episodes (default: one call's worth;
    chunk ``i`` holds elements ``[i * chunk, (i + 1) * chunk)``); chunks in ``skip_chunks`` or refused
    by ``chunk_filter`` are not run (a resumed sweep, another host's share), and ``on_chunk(i, rows)``
    sees each chunk's rows as soon as it is done (a results store appends them).
    """
    study = study.validated()
    scene = get_scene(study.scene)
    be = make_backend(backend, scene) if isinstance(backend, str) else backend  # or a ready backend
    controller = Controller(scene, get_policy(study.policy, scene), get_operator(study.operator, scene))
    cells, meta = build_cells(study, scene)
    type_names = None
    if study.population is not None:
        from operators.populations import type_names as population_types
        type_names = population_types(study.population)
    total = len(meta) * study.episodes
    per_device = int(batch_size or default_batch_size(be.name))
    if per_device <= 0:
        raise ValueError(f"batch_size: must be a positive integer, got {per_device}")
    n_devices = getattr(be, "n_devices", 1)
    per_device = min(per_device, -(-total // n_devices))
    compiled = per_device * n_devices  # sharded: every device steps exactly per_device episodes
    chunk = min(int(chunk_size or compiled), total)
    if chunk <= 0:
        raise ValueError(f"chunk_size: must be a positive integer, got {chunk}")

    # The scan runs as long as the longest time limit among the chosen variants, not the scene's.
    horizon = min(scene.horizon, max(int(v.params["time_limit"]) for v in
                                     scene.select_variants(list(study.variants) if study.variants is not None else None)))
    specs_at = lambda start: chunk_specs(cells, study.seed, study.episodes, start, compiled, total, study.population)
    place = getattr(be, "place", lambda x: x)
    t0 = time.perf_counter()
    rollout = be.make_rollout(controller, horizon=horizon)
    first = place(specs_at(0))
    rollout = be.compile(rollout, first) if hasattr(be, "compile") else rollout
    compile_s = time.perf_counter() - t0

    def episode_rows(start: int, n: int) -> list[dict]:
        """Rows of flat elements [start, start + n), in calls of ``compiled`` (padded past the end)."""
        out_rows = []
        for call_start in range(start, start + n, compiled):
            specs = first if call_start == 0 else place(specs_at(call_start))
            out = jax.device_get(rollout(specs))
            op_types = np.asarray(specs.operator_type)
            for j in range(min(compiled, start + n - call_start)):
                flat = call_start + j
                row = dict(meta[flat // study.episodes])
                row["episode"] = flat % study.episodes
                row["seed"] = study.seed
                row["operator_type"] = type_names[op_types[j]] if type_names else study.operator
                for f in RESULT_FIELDS:
                    v = np.asarray(out[f][j]).item()
                    row[f] = bool(v) if f in ("success", "diverged") else v
                out_rows.append(row)
        return out_rows

    rows: list[dict] = []
    skip = set(skip_chunks)
    todo = [i for i in range(-(-total // chunk)) if i not in skip and (chunk_filter is None or chunk_filter(i))]
    done_before = total - sum(min(chunk, total - i * chunk) for i in todo)
    if on_progress:
        on_progress(done_before, total)
    for index in todo:
        start = index * chunk
        n = min(chunk, total - start)
        chunk_rows = episode_rows(start, n)
        rows.extend(chunk_rows)
        if on_chunk:
            on_chunk(index, chunk_rows)
        done_before += n
        if on_progress:
            on_progress(done_before, total)
    wall_s = time.perf_counter() - t0
    if hasattr(be, "close"):
        be.close()
    info = {"backend": be.name, "devices": n_devices, "batch_size": per_device, "chunk_size": chunk,
            "episodes_total": total, "chunks_run": len(todo), "compile_s": round(compile_s, 3),
            "wall_s": round(wall_s, 3), "horizon": horizon, "physics_steps_max": total * horizon * scene.n_substeps}
    return rows, info
