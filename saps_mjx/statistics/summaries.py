"""Summaries: one row per group of episodes with counts, success and its interval, and means.

:func:`summarize` is the one summary; the run report calls it per (scene, variant, method) and per
(scene, method), the sweep report per arm (and per operator type and arm).
"""

from __future__ import annotations

from typing import Iterable, Sequence

from saps_mjx.sim.arbitration import method_param_names
from saps_mjx.statistics.intervals import BOOTSTRAP_RESAMPLES, bootstrap_ci, check_confidence, wilson_interval
from saps_mjx.statistics.rows import (ARM, NAN, constant_value, finite_array, group_rows, metric_array,
                                      param_columns, success_array, value_key, with_arms)

# Continuous per-episode metrics that the sweep compares between arms: short name -> row field.
METRICS = {"time": "completion_time_s", "path": "ee_path_m", "intervention": "intervention_rate"}
# Per-episode quantities a run's summary averages (no intervals: its tables show none).
RUN_MEANS = ("intervention_rate", "completion_time_s", "ee_path_m", "mean_alpha", "stages_done")


def summarize(rows: list[dict], by: Sequence[str], *, constants: Iterable[str] = (), counts: Iterable[str] = (),
              means: Iterable[str] = (), n_boot: int = 0, confidence: float = 0.95, seed: int = 0) -> list[dict]:
    """One dict per group of equal ``by`` values (NaN-aware), in first-appearance order.

    Keys, in order: the ``by`` columns (the group's first row's values), each of ``constants``
    (the group's common value, NaN when mixed or absent), episodes, successes, success_rate,
    success_ci_low/high (Wilson), each of ``counts`` (rows where it is true), then each of
    ``means`` (mean of the finite values), followed by ``<field>_ci_low/high`` (percentile
    bootstrap of ``n_boot`` resamples, seeded) when ``n_boot`` > 0.
    """
    check_confidence(confidence)
    constants = [c for c in constants if c not in by]
    out = []
    for group in group_rows(rows, lambda r: tuple(value_key(r.get(b, "")) for b in by)).values():
        succ = success_array(group)
        s = {b: group[0].get(b, "") for b in by}
        s.update({c: constant_value([r.get(c) for r in group]) for c in constants})
        low, high = wilson_interval(int(succ.sum()), succ.size, confidence)
        s.update(episodes=int(succ.size), successes=int(succ.sum()), success_rate=float(succ.mean()),
                 success_ci_low=low, success_ci_high=high)
        s.update({c: sum(bool(r[c]) for r in group) for c in counts})
        for field in means:
            x = finite_array(metric_array(group, field))
            s[field] = float(x.mean()) if x.size else NAN
            if n_boot:
                s[f"{field}_ci_low"], s[f"{field}_ci_high"] = bootstrap_ci(x, n_boot, seed, confidence)
        out.append(s)
    return out


def summarize_variants(rows: list[dict]) -> list[dict]:
    """A run's summary: one dict per (scene, variant, method), with method parameters, diverged
    episodes and the means of :data:`RUN_MEANS`."""
    return summarize(rows, ("scene", "variant", "variant_index", "distance_m", "method"),
                     constants=method_param_names(), counts=("diverged",), means=RUN_MEANS)


def summarize_methods(rows: list[dict]) -> list[dict]:
    """Like :func:`summarize_variants` but per (scene, method), pooling all variants.

    The pooled row has variant ``"all"``, variant_index -1 and distance_m NaN.
    """
    pooled = summarize(rows, ("scene", "method"), constants=method_param_names(), counts=("diverged",),
                       means=RUN_MEANS)
    return [{"scene": s["scene"], "variant": "all", "variant_index": -1, "distance_m": NAN, **s} for s in pooled]


def summarize_arms(rows: list[dict], by: Sequence[str] = (ARM,), confidence: float = 0.95,
                   n_boot: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> list[dict]:
    """A sweep's summary: one dict per group of ``by`` (``"arm"`` is derived), with method_name,
    every parameter column (k, eps, alpha, op.*), diverged episodes and the :data:`METRICS` means
    with bootstrap intervals."""
    rows = with_arms(rows)
    return summarize(rows, by, constants=("method_name", *param_columns(rows)), counts=("diverged",),
                     means=METRICS.values(),
                     n_boot=n_boot, confidence=confidence, seed=seed)
