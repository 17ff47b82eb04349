"""The episode grid: a study's (variant x method) cells x episodes, as batches of EpisodeSpecs.

The grid is flattened into one batch axis: element ``i`` is episode ``i % N`` of cell ``i // N``,
and a cell is one (variant, method). Every element carries its own variant, method, policy and
operator parameters, so one compiled program serves the whole grid and chunks are fixed-size.

Common random numbers: an episode's key is ``fold_in(fold_in(key(seed), variant_index), episode)``
-- independent of the method and of how the grid is chunked -- so all methods see the same initial
states and the same operator noise, and results do not depend on the batch size. What each purpose
draws from that key is :class:`saps_mjx.sim.controller.KeyStream`.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.operators import OPERATORS, operator_params
from saps_mjx.sim.controller import EpisodeSpec, KeyStream
from saps_mjx.policies import policy_params
from saps_mjx.rollout.setup import scaled_limit
from saps_mjx.sim.study import Study


def episode_key(base_key, variant_index, episode):
    """An episode's key from the study's ``jax.random.PRNGKey(seed)``."""
    return jax.random.fold_in(jax.random.fold_in(base_key, variant_index), episode)


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def build_cells(study: Study, scene):
    """Per-cell parameter pytree (leading axis = cell) and the per-cell metadata for result rows."""
    variants = scene.select_variants(study.variants)
    index_of = {v.name: i for i, v in enumerate(scene.variants)}
    pol = policy_params(study.policy, **study.policy_params)
    cells, meta = [], []
    swept_fields = sorted({f for m in study.methods for f in m.operator_params})
    scale = {f: jnp.float32(x) for f, x in sorted(study.operator_scale.items())}
    for v in variants:
        params = {**v.params, **{f: np.float32(x) for f, x in study.variant_params.get(v.name, {}).items()}}
        if study.time_limit_scale != 1.0:
            params.update({f: np.int32(scaled_limit(params[f], study.time_limit_scale))
                           for f in ("time_limit", "stage_limit")})
        for m in study.methods:
            op, fixed = cell_operator(study, m)
            swept = {f: m.operator_params.get(f, study.operator_params.get(f, "")) for f in swept_fields}
            cells.append({"variant": jax.tree.map(jnp.asarray, params), "operator_scale": scale,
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
    if OPERATORS.get(study.operator).takes_populations:
        from saps_mjx.operators.composable import canonical
        op = canonical(op)
    fixed = op.replace(**{f.name: f.name in overrides for f in dataclasses.fields(op)})
    return op, fixed


def fixed_or_drawn(cell_ops, drawn, fixed):
    """Per-episode operators: the fields the study or method fixed keep the cell's value, the
    others take the population's draw."""
    keep = lambda f, c: jnp.reshape(f, jnp.shape(f) + (1,) * (jnp.ndim(c) - jnp.ndim(f)))  # (B,) -> (B, 3)
    return jax.tree.map(lambda d, c, f: jnp.where(keep(f, c), c, d), drawn, cell_ops, fixed)


def scale_operators(ops, scale: dict):
    """Each operator field named in ``scale`` (field -> per-episode factor) multiplied by its factor:
    a calibration scales the drawn population, keeping its spread. A count (a delay or a pause in
    control steps) is rounded to the nearest whole step, so it stays a count."""
    def scaled(x, factor):
        x = jnp.asarray(x)
        y = x * factor
        return jnp.round(y).astype(x.dtype) if jnp.issubdtype(x.dtype, jnp.integer) else y

    return ops.replace(**{f: scaled(getattr(ops, f), factor) for f, factor in scale.items()}) if scale else ops


def chunk_specs(cells, seed: int, episodes: int, start: int, size: int, total: int,
                population: str | None = None, flat: np.ndarray | None = None) -> EpisodeSpec:
    """Specs for flat grid elements [start, start + size), padded by repeating the last element; or
    for the elements ``flat`` (then ``start`` and ``size`` are ignored)."""
    if flat is None:
        flat = np.minimum(np.arange(start, start + size), total - 1)
    cell_idx, episode = np.asarray(flat // episodes, np.int32), np.asarray(flat % episodes, np.int32)
    per, keys, index, spreads = elements(cells, jax.random.PRNGKey(seed), cell_idx, episode, population)
    ops, types = operators_of(per["operator"], per["operator_fixed"], per["operator_scale"], index, spreads,
                              population)
    return EpisodeSpec(key=keys, variant=per["variant"], method=per["method"], policy=per["policy"],
                       operator=ops, operator_type=types)


# Two compiled programs rather than one: the population's draws are a spread (a multiply) and a
# place (an add), and in one program the compiler fuses them into one rounding, which would give
# other operators than the same draws made op by op (see operators.populations.place_spreads).
@functools.partial(jax.jit, static_argnames=("population",))
def elements(cells, base_key, cell_idx, episode, population):
    """Each element's cell, episode key and, with a population, the random half of its operator's draw."""
    per = jax.tree.map(lambda x: x[cell_idx], cells)
    keys = jax.vmap(lambda v, e: episode_key(base_key, v, e))(per["variant_index"], episode)
    if population is None:
        return per, keys, None, None
    from saps_mjx.operators.populations import sample_spreads

    index, spreads = jax.vmap(lambda k: sample_spreads(population, jax.random.fold_in(k, KeyStream.POPULATION)))(keys)
    return per, keys, index, spreads


@functools.partial(jax.jit, static_argnames=("population",))
def operators_of(cell_ops, fixed, scale, index, spreads, population):
    """Each element's operator (its cell's, or drawn from the population) scaled by its calibration."""
    ops, types = cell_ops, jnp.zeros(len(jax.tree.leaves(cell_ops)[0]), jnp.int32)
    if population is not None:
        from saps_mjx.operators.populations import place_spreads

        drawn = jax.vmap(lambda i, s: place_spreads(population, i, s))(index, spreads)
        ops, types = fixed_or_drawn(cell_ops, drawn, fixed), index
    return scale_operators(ops, scale), types
