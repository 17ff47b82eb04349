"""Every method (run report) or arm (sweep report) against a baseline, paired where possible.

Episodes with equal :func:`~saps_mjx.statistics.rows.pair_key` share initial state and operator
noise (common random numbers), so comparisons are paired on that key: exact McNemar for success,
Wilcoxon signed-rank for the continuous metrics, and a one-sided Wilcoxon over per-variant
success-rate differences (the SAPS paper's test across task setups). A label with no common
episodes falls back to unpaired tests (Fisher exact, Mann-Whitney U). Each metric's p-values are
Holm-adjusted across the labels compared with one baseline; effect sizes sit beside them (Cohen's
h for success, rank-biserial correlations for the rank tests).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from saps_mjx.statistics.rows import (ARM, NAN, constant_value, group_rows, index_episodes, is_finite,
                                      metric_array, success_array, with_arms)
from saps_mjx.statistics.significance import (cohens_h, fisher_exact, holm, mann_whitney_p,
                                              mann_whitney_rank_biserial, matched_pairs_rank_biserial,
                                              mcnemar_exact, median, wilcoxon_p)
from saps_mjx.statistics.summaries import METRICS, summarize


def rank_key(s: dict) -> tuple:
    """Sort key of a summary for "best": higher success, then lower intervention, then lower time."""
    inter = s["intervention_rate"] if is_finite(s["intervention_rate"]) else math.inf
    time = s["completion_time_s"] if is_finite(s["completion_time_s"]) else math.inf
    return (-s["success_rate"], inter, time)


def best_label(rows: list[dict], label: str = ARM) -> str | None:
    """The ``label`` value whose episodes rank best (see :func:`rank_key`); None for no rows."""
    summaries = summarize(rows, (label,), means=METRICS.values())
    return min(summaries, key=rank_key)[label] if summaries else None


def _rates(a: np.ndarray, b: np.ndarray) -> dict:
    ra = float(a.mean()) if a.size else NAN
    rb = float(b.mean()) if b.size else NAN
    return {"success_rate": ra, "baseline_success_rate": rb, "success_diff": ra - rb, "cohens_h": cohens_h(ra, rb)}


def paired_comparison(arm: dict[tuple, dict], base: dict[tuple, dict], metrics: Mapping[str, str] = METRICS,
                      by_variant: bool = False) -> dict:
    """Paired statistics of one label's episodes against the baseline's, over their common keys.

    Both are :func:`~saps_mjx.statistics.rows.index_episodes` maps; unpaired episodes are ignored.
    ``by_variant`` adds the test across variants (scipy runs it as a permutation test: slow enough
    to matter over hundreds of sweep arms).
    """
    keys = [k for k in arm if k in base]
    sa, sb = success_array(arm[k] for k in keys), success_array(base[k] for k in keys)
    b, c = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
    p_two, p_one = mcnemar_exact(b, c)
    out = {"test": "paired", "n": len(arm), "n_baseline": len(base), "n_pairs": len(keys), **_rates(sa, sb),
           "mcnemar_b": b, "mcnemar_c": c, "success_p": p_two, "success_p_greater": p_one}
    notes, same = [], None
    for name, field in metrics.items():
        # Label minus baseline: negative = it needs less time / path / intervention.
        d = metric_array((arm[k] for k in keys), field) - metric_array((base[k] for k in keys), field)
        out[f"{name}_median_diff"] = median(d)
        out[f"{name}_p"], why = wilcoxon_p(d, "two-sided")
        out[f"{name}_effect"] = matched_pairs_rank_biserial(d)
        notes += [f"{name} test: {why}"] if why else []
        same = d == 0 if same is None else same & (d == 0)
    if same is not None and 0 < same.sum() < len(keys):
        # Pairs that are the same episode (the human never acted, so nothing was blended) make a median
        # difference 0 while the signed-rank tests, which drop ties, compare the others.
        n_same = int(same.sum())
        notes.append(f"{n_same} of {len(keys)} pairs identical in {', '.join(metrics)} (typically the human "
                     f"never acted): the tests compare the other {len(keys) - n_same}")
    if by_variant:  # each (scene, variant) gives one success-rate difference over its pairs
        variants = group_rows(keys, lambda k: k[:2]).values()
        dv = np.array([success_array(arm[k] for k in ks).mean() - success_array(base[k] for k in ks).mean()
                       for ks in variants])
        out["n_variants"] = len(variants)
        out["variant_p_greater"], why = wilcoxon_p(dv, "greater", min_n=2)
        notes += [f"variant test: {why}"] if why else []
    out["note"] = "; ".join(notes)
    return out


def unpaired_comparison(a_rows: list[dict], b_rows: list[dict], metrics: Mapping[str, str] = METRICS,
                        by_variant: bool = False) -> dict:
    """Label ``a`` against baseline ``b`` without common random numbers.

    Success: Fisher exact test and Cohen's h. Each metric: Mann-Whitney U p-value, rank-biserial
    effect (positive = ``a`` larger) and the difference of medians (a - b).
    """
    sa, sb = success_array(a_rows), success_array(b_rows)
    p_two, p_one = fisher_exact(int(sa.sum()), sa.size, int(sb.sum()), sb.size)
    out = {"test": "unpaired", "n": int(sa.size), "n_baseline": int(sb.size), "n_pairs": 0, **_rates(sa, sb),
           "mcnemar_b": 0, "mcnemar_c": 0, "success_p": p_two, "success_p_greater": p_one}
    for name, field in metrics.items():
        xa, xb = metric_array(a_rows, field), metric_array(b_rows, field)
        out[f"{name}_median_diff"] = median(xa) - median(xb)
        out[f"{name}_p"] = mann_whitney_p(xa, xb)
        out[f"{name}_effect"] = mann_whitney_rank_biserial(xa, xb)
    out.update({"n_variants": 0, "variant_p_greater": NAN} if by_variant else {})
    out["note"] = "unpaired: no common episodes"
    return out


def compare_with_baseline(rows: list[dict], baseline: str = "best", *, label: str = ARM,
                          within: Sequence[str] = (), metrics: Mapping[str, str] = METRICS,
                          by_variant: bool = False) -> list[dict]:
    """Every ``label`` value against ``baseline`` (a label value, or "best": see :func:`best_label`),
    separately within each group of equal ``within`` columns (e.g. per scene).

    Groups without the baseline give no rows. ``label="arm"`` derives arms first. One dict per
    non-baseline label with: the ``within`` columns, the label, method_name, baseline, test
    ("paired" on common episodes, else "unpaired"), n, n_baseline, n_pairs, success_rate,
    baseline_success_rate, success_diff, cohens_h, mcnemar_b / mcnemar_c (label-only /
    baseline-only successes), success_p (McNemar exact, or Fisher when unpaired) and
    success_p_greater (one-sided, label better); per metric ``<m>_median_diff`` (label -
    baseline), ``<m>_p`` (Wilcoxon, or Mann-Whitney), ``<m>_effect`` (rank-biserial);
    with ``by_variant``, n_variants and variant_p_greater (one-sided Wilcoxon over per-variant
    success-rate differences); note (why a statistic is NaN). Every ``success_p`` and ``<m>_p`` has a
    ``*_p_holm``: Holm-adjusted across the labels compared within the group.
    """
    if label == ARM:
        rows = with_arms(rows)
    out = []
    for key, scope in group_rows(rows, lambda r: tuple(r[w] for w in within)).items():
        by_label = group_rows(scope, lambda r: r[label])
        base_name = best_label(scope, label) if baseline == "best" else baseline
        if base_name not in by_label:
            continue
        base_rows = by_label[base_name]
        base = index_episodes(base_rows, base_name)
        results = []
        for name, group in by_label.items():
            if name == base_name:
                continue
            index = index_episodes(group, name)
            stats = (paired_comparison(index, base, metrics, by_variant) if any(k in base for k in index)
                     else unpaired_comparison(group, base_rows, metrics, by_variant))
            results.append({**dict(zip(within, key)), label: name,
                            "method_name": constant_value([r.get("method_name") for r in group]),
                            "baseline": base_name, **stats})
        for name in ["success", *metrics]:
            for r, p in zip(results, holm([r[f"{name}_p"] for r in results])):
                r[f"{name}_p_holm"] = p
        out += results
    return out
