"""Statistics over a parameter sweep's episode rows: intervals, paired tests, trends, Pareto, advice.

An *arm* is one method with one parameter setting. Its label is the row's ``method``, extended
with the ``op.*`` values only when one method label covers several operator settings (a sweep of
operator parameters keeps the method's label); a row that already has an ``arm`` key keeps it.

Episodes sharing (scene, variant, episode, operator_type, seed) share initial state and operator
noise across arms (common random numbers), so arm comparisons are paired on that key: exact
McNemar for success, Wilcoxon signed-rank for time, path and intervention. Arms with no common
episodes fall back to unpaired tests (Fisher exact, Mann-Whitney U). Each metric's p-values are
Holm-adjusted across the arms compared; effect sizes sit beside them (Cohen's h for success,
rank-biserial correlations for the rank tests).

Everything is pure and returns plain Python values; undefined statistics are NaN (never a warning
or an exception), and bad arguments raise a one-line ValueError.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Iterable, Sequence

import numpy as np
from scipy import stats as sps

from saps_mjx.stats import _group, _quiet, _wilcoxon_p, mcnemar_exact, wilson_interval

NAN = float("nan")
ARM = "arm"

# Continuous per-episode metrics compared between arms: short name -> row field.
METRICS = {"time": "completion_time_s", "path": "ee_path_m", "intervention": "intervention_rate"}
# Method parameters whose ranges the recommendation reports (op.* columns are added per data set).
METHOD_PARAMS = ("k", "eps", "alpha")


# ---------------------------------------------------------------- small helpers


def _check_confidence(confidence: float) -> None:
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")


def _finite_array(values: Iterable) -> np.ndarray:
    arr = np.asarray([float(v) for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)


def _finite(x: Any) -> bool:
    return _is_number(x) and math.isfinite(float(x))


def op_columns(rows: Iterable[dict]) -> list[str]:
    """The ``op.*`` columns present in any row, sorted."""
    return sorted({k for r in rows for k in r if k.startswith("op.")})


def swept_columns(rows: list[dict]) -> list[str]:
    """Parameter columns (k, eps, alpha, op.*) taking more than one value over ``rows``."""
    out = []
    for col in [*METHOD_PARAMS, *op_columns(rows)]:
        values = {_value_key(r.get(col)) for r in rows if r.get(col) is not None}
        values.discard(("nan",))
        if len(values) > 1:
            out.append(col)
    return out


def _value_key(v: Any) -> tuple:
    """Hashable, NaN-aware identity of a parameter value (NaN == NaN here)."""
    if _is_number(v):
        return ("nan",) if math.isnan(float(v)) else ("num", float(v))
    return ("str", str(v))


def _fmt_value(v: Any) -> str:
    return f"{float(v):g}" if _is_number(v) else str(v)


def with_arms(rows: list[dict]) -> list[dict]:
    """Rows with an ``arm`` key (shallow copies where one is added); see the module docstring."""
    if all(ARM in r for r in rows):
        return rows
    ops = op_columns(rows)
    settings: dict[str, set] = {}
    for r in rows:
        settings.setdefault(r["method"], set()).add(tuple(_value_key(r.get(c)) for c in ops))
    out = []
    for r in rows:
        if ARM in r:
            out.append(r)
            continue
        label = str(r["method"])
        if len(settings[r["method"]]) > 1:
            label += " [" + ", ".join(f"{c[3:]}={_fmt_value(r.get(c))}" for c in ops if c in r) + "]"
        out.append({**r, ARM: label})
    return out


def pair_key(row: dict) -> tuple:
    """The common-random-numbers key: rows of different arms with equal keys are paired."""
    return (row["scene"], row["variant"], int(row["episode"]), str(row.get("operator_type", "")),
            int(row.get("seed", 0)))


def _index(rows: list[dict], arm: str) -> dict[tuple, dict]:
    index: dict[tuple, dict] = {}
    for r in rows:
        key = pair_key(r)
        if key in index:
            raise ValueError(f"arm {arm!r} has episode {key} twice; give each parameter setting its own method label")
        index[key] = r
    return index


def _success(rows: Iterable[dict]) -> np.ndarray:
    return np.array([bool(r["success"]) for r in rows], dtype=bool)


def _metric(rows: Iterable[dict], field: str) -> np.ndarray:
    return np.array([float(r.get(field, NAN)) for r in rows], dtype=float)


# ---------------------------------------------------------------- intervals and effect sizes


def bootstrap_ci(values: Iterable[float], n_boot: int = 2000, seed: int = 0,
                 confidence: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of the finite ``values``; ``(nan, nan)`` if none.

    Seeded, so the same input gives the same interval. A constant sample (or a single value)
    gives a zero-width interval at that value.
    """
    _check_confidence(confidence)
    if not (isinstance(n_boot, (int, np.integer)) and n_boot >= 1):
        raise ValueError(f"n_boot: must be a positive integer, got {n_boot!r}")
    x = _finite_array(values)
    if x.size == 0:
        return NAN, NAN
    if np.ptp(x) == 0:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = np.empty(n_boot)
    chunk = max(1, 2_000_000 // x.size)  # bound the resample matrix to ~16 MB for big cells
    for start in range(0, n_boot, chunk):
        m = min(chunk, n_boot - start)
        means[start:start + m] = x[rng.integers(0, x.size, size=(m, x.size))].mean(axis=1)
    low, high = np.quantile(means, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(low), float(high)


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in input order; NaNs stay NaN and are not counted."""
    p = np.asarray([float(v) for v in pvalues], dtype=float)
    finite = np.isfinite(p)
    if np.any((p[finite] < 0) | (p[finite] > 1)):
        raise ValueError(f"holm: p-values must lie in [0, 1], got {p[finite & ((p < 0) | (p > 1))].tolist()}")
    out = np.full(p.shape, NAN)
    idx = np.flatnonzero(finite)
    m = idx.size
    running = 0.0
    # Step-down: the i-th smallest is scaled by (m - i) and never falls below an earlier one.
    for rank, i in enumerate(idx[np.argsort(p[idx], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return [float(v) for v in out]


def cohens_h(p1: float, p2: float) -> float:
    """Cohen's h = 2 asin(sqrt(p1)) - 2 asin(sqrt(p2)); NaN if either proportion is NaN."""
    p1, p2 = float(p1), float(p2)
    if math.isnan(p1) or math.isnan(p2):
        return NAN
    if not (0 <= p1 <= 1 and 0 <= p2 <= 1):
        raise ValueError(f"cohens_h: proportions must lie in [0, 1], got {p1}, {p2}")
    return 2 * math.asin(math.sqrt(p1)) - 2 * math.asin(math.sqrt(p2))


def matched_pairs_rank_biserial(diffs: Iterable[float]) -> float:
    """Matched-pairs rank-biserial correlation of paired differences, in [-1, 1].

    (positive rank sum - negative rank sum) / total rank sum over the non-zero differences (the
    same zeros the Wilcoxon test drops); NaN when no difference is non-zero.
    """
    d = _finite_array(diffs)
    d = d[d != 0]
    if d.size == 0:
        return NAN
    ranks = sps.rankdata(np.abs(d))
    return float((ranks[d > 0].sum() - ranks[d < 0].sum()) / ranks.sum())


def mann_whitney_rank_biserial(a: Iterable[float], b: Iterable[float]) -> float:
    """Rank-biserial correlation P(a > b) - P(a < b) of two independent samples; NaN if one is empty."""
    x, y = _finite_array(a), _finite_array(b)
    if x.size == 0 or y.size == 0:
        return NAN
    u = _quiet(sps.mannwhitneyu, x, y, alternative="two-sided").statistic
    return float(2 * u / (x.size * y.size) - 1)


def _median_diff(d: np.ndarray) -> float:
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else NAN


def _mann_whitney_p(a: np.ndarray, b: np.ndarray) -> float:
    x, y = a[np.isfinite(a)], b[np.isfinite(b)]
    if x.size == 0 or y.size == 0 or (np.ptp(np.concatenate([x, y])) == 0):
        return NAN
    return float(_quiet(sps.mannwhitneyu, x, y, alternative="two-sided").pvalue)


# ---------------------------------------------------------------- comparisons


def unpaired_comparison(a_rows: list[dict], b_rows: list[dict]) -> dict:
    """Arm ``a`` vs arm ``b`` without common random numbers.

    Success: Fisher exact test and Cohen's h. Time, path, intervention: Mann-Whitney U p-value,
    rank-biserial effect (positive = ``a`` larger) and the difference of medians (a - b).
    """
    sa, sb = _success(a_rows), _success(b_rows)
    ra = float(sa.mean()) if sa.size else NAN
    rb = float(sb.mean()) if sb.size else NAN
    p_success = NAN
    if sa.size and sb.size:
        table = [[int(sa.sum()), int(sa.size - sa.sum())], [int(sb.sum()), int(sb.size - sb.sum())]]
        p_success = float(sps.fisher_exact(table).pvalue)
    out = {"test": "unpaired", "n": int(sa.size), "n_baseline": int(sb.size), "n_pairs": 0,
           "success_rate": ra, "baseline_success_rate": rb, "success_diff": ra - rb,
           "cohens_h": cohens_h(ra, rb), "mcnemar_b": 0, "mcnemar_c": 0, "success_p": p_success}
    for name, field in METRICS.items():
        xa, xb = _metric(a_rows, field), _metric(b_rows, field)
        fa, fb = xa[np.isfinite(xa)], xb[np.isfinite(xb)]
        out[f"{name}_median_diff"] = float(np.median(fa) - np.median(fb)) if fa.size and fb.size else NAN
        out[f"{name}_p"] = _mann_whitney_p(xa, xb)
        out[f"{name}_effect"] = mann_whitney_rank_biserial(xa, xb)
    return out


def _paired(arm: dict[tuple, dict], base: dict[tuple, dict]) -> dict:
    """Paired statistics of one arm against the baseline over their common episodes."""
    keys = [k for k in arm if k in base]
    sa, sb = _success(arm[k] for k in keys), _success(base[k] for k in keys)
    b, c = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
    ra = float(sa.mean()) if keys else NAN
    rb = float(sb.mean()) if keys else NAN
    out = {"test": "paired", "n": len(arm), "n_baseline": len(base), "n_pairs": len(keys),
           "success_rate": ra, "baseline_success_rate": rb, "success_diff": ra - rb,
           "cohens_h": cohens_h(ra, rb), "mcnemar_b": b, "mcnemar_c": c,
           "success_p": mcnemar_exact(b, c)[0]}
    for name, field in METRICS.items():
        # Arm minus baseline: negative = the arm needs less time / path / intervention.
        d = _metric((arm[k] for k in keys), field) - _metric((base[k] for k in keys), field)
        out[f"{name}_median_diff"] = _median_diff(d)
        out[f"{name}_p"] = _wilcoxon_p(d, "two-sided")[0]
        out[f"{name}_effect"] = matched_pairs_rank_biserial(d)
    return out


def _rank_key(s: dict) -> tuple:
    """Sort key for "best": higher success, then lower intervention, then lower time."""
    inter = s["intervention_rate"] if _finite(s["intervention_rate"]) else math.inf
    time = s["completion_time_s"] if _finite(s["completion_time_s"]) else math.inf
    return (-s["success_rate"], inter, time)


def best_arm(summaries: list[dict]) -> str | None:
    """The arm of the best per-arm summary (see :func:`_rank_key`); None for no summaries."""
    return min(summaries, key=_rank_key)[ARM] if summaries else None


def paired_comparisons(rows: list[dict], baseline: str = "best") -> list[dict]:
    """Every arm against ``baseline`` (an arm label, or "best" = the highest success rate).

    One dict per non-baseline arm with: arm, method_name, baseline, test ("paired" on common
    episodes, else "unpaired"), n, n_baseline, n_pairs, success_rate, baseline_success_rate,
    success_diff, cohens_h, mcnemar_b / mcnemar_c (arm-only / baseline-only successes),
    success_p (McNemar exact, or Fisher when unpaired), and for time, path and intervention:
    ``<m>_median_diff`` (arm - baseline), ``<m>_p`` (Wilcoxon, or Mann-Whitney), ``<m>_effect``
    (rank-biserial). Every ``*_p`` has a ``*_p_holm``: Holm-adjusted across the arms compared.
    """
    rows = with_arms(rows)
    by_arm = _group(rows, lambda r: r[ARM])
    if not by_arm:
        return []
    if baseline == "best":
        baseline = best_arm(cell_summary(rows, n_boot=1))
    elif baseline not in by_arm:
        raise ValueError(f"baseline: no arm {baseline!r}; arms are {list(by_arm)[:10]}")
    base_rows = by_arm[baseline]
    base = _index(base_rows, baseline)
    out = []
    for arm, group in by_arm.items():
        if arm == baseline:
            continue
        index = _index(group, arm)
        if any(k in base for k in index):
            result = _paired(index, base)
        else:
            result = unpaired_comparison(group, base_rows)
        out.append({ARM: arm, "method_name": _method_name(group), "baseline": baseline, **result})
    for name in ["success", *METRICS]:
        for r, p in zip(out, holm([r[f"{name}_p"] for r in out])):
            r[f"{name}_p_holm"] = p
    return out


EXACT_MAX_N = 8  # up to 8! = 40320 orderings: enumerate them for an exact permutation p-value


def _correlation_p(d: np.ndarray, y: np.ndarray, r: float, rank: bool) -> float:
    """Two-sided exact permutation p-value of a correlation for few variants.

    The t approximation gives p = 0 for any perfect fit, e.g. three variants in decreasing order,
    which would overstate a trend over a handful of distances.
    """
    if rank:
        d, y = sps.rankdata(d), sps.rankdata(y)
    dc, yc = d - d.mean(), y - y.mean()
    perms = np.array(list(itertools.permutations(yc)))
    rs = perms @ dc / (np.linalg.norm(dc) * np.linalg.norm(yc))
    return float(np.mean(np.abs(rs) >= abs(r) - 1e-12))


def _correlations(d: np.ndarray, y: np.ndarray) -> dict:
    pr, sr = _quiet(sps.pearsonr, d, y), _quiet(sps.spearmanr, d, y)
    out = {"pearson_r": float(pr.statistic), "pearson_p": float(pr.pvalue),
           "spearman_rho": float(sr.statistic), "spearman_p": float(sr.pvalue)}
    if d.size <= EXACT_MAX_N:
        out["pearson_p"] = _correlation_p(d, y, out["pearson_r"], rank=False)
        out["spearman_p"] = _correlation_p(d, y, out["spearman_rho"], rank=True)
    return out


def distance_trends(rows: list[dict]) -> list[dict]:
    """Per arm: Pearson and Spearman correlation of per-variant success rate with distance_m.

    p-values are exact (permutation) with up to 8 variants, else scipy's t approximation.
    Keys: arm, method_name, n_variants, pearson_r, pearson_p, spearman_rho, spearman_p
    (two-sided) and their ``*_p_holm`` across arms. NaN with fewer than 3 variants or a
    constant series.
    """
    out = []
    for arm, group in _group(with_arms(rows), lambda r: r[ARM]).items():
        pts = []
        for variant_rows in _group(group, lambda r: (r["scene"], r["variant"])).values():
            d = float(variant_rows[0]["distance_m"])
            if math.isfinite(d):
                pts.append((d, float(_success(variant_rows).mean())))
        res = {ARM: arm, "method_name": _method_name(group), "n_variants": len(pts),
               "pearson_r": NAN, "pearson_p": NAN, "spearman_rho": NAN, "spearman_p": NAN}
        if len(pts) >= 3:
            d, y = np.array(pts).T
            if np.ptp(d) > 0 and np.ptp(y) > 0:
                res.update(_correlations(d, y))
        out.append(res)
    for name in ("pearson", "spearman"):
        for r, p in zip(out, holm([r[f"{name}_p"] for r in out])):
            r[f"{name}_p_holm"] = p
    return out


# ---------------------------------------------------------------- summaries and the front


def _method_name(group: list[dict]) -> str:
    names = {str(r.get("method_name", r.get("method", ""))) for r in group}
    return names.pop() if len(names) == 1 else "mixed"


def _constant(values: list) -> Any:
    """The common value of a column in a group, else NaN (a mixed or absent column)."""
    keys = {_value_key(v) for v in values}
    if len(keys) != 1 or values[0] is None:
        return NAN
    return float(values[0]) if _is_number(values[0]) else values[0]


def cell_summary(rows: list[dict], by: Sequence[str] = (ARM,), confidence: float = 0.95,
                 n_boot: int = 2000, seed: int = 0) -> list[dict]:
    """One dict per group of ``by`` values (``"arm"`` is derived), in first-appearance order.

    Keys: the ``by`` columns, method_name, k, eps, alpha and op.* (the group's value, NaN when
    mixed), episodes, successes, success_rate with Wilson success_ci_low/high, and for time,
    path and intervention the mean with bootstrap ``<field>_ci_low/high``.
    """
    _check_confidence(confidence)
    rows = with_arms(rows)
    params = [*METHOD_PARAMS, *op_columns(rows)]
    out = []
    for key, group in _group(rows, lambda r: tuple(r.get(b, "") for b in by)).items():
        succ = _success(group)
        low, high = wilson_interval(int(succ.sum()), succ.size, confidence)
        s = dict(zip(by, key))
        s["method_name"] = _method_name(group)
        s.update({p: _constant([r.get(p) for r in group]) for p in params})
        s.update(episodes=int(succ.size), successes=int(succ.sum()), success_rate=float(succ.mean()),
                 success_ci_low=low, success_ci_high=high)
        for field in METRICS.values():
            x = _finite_array(_metric(group, field))
            s[field] = float(x.mean()) if x.size else NAN
            s[f"{field}_ci_low"], s[f"{field}_ci_high"] = bootstrap_ci(x, n_boot, seed, confidence)
        out.append(s)
    return out


def pareto_front(points: list[dict], maximise: Sequence[str] = ("success_rate",),
                 minimise: Sequence[str] = ("intervention_rate",)) -> list[dict]:
    """The non-dominated points, sorted by the first minimised objective (then the first maximised).

    A point is dominated when another is at least as good on every objective and strictly better
    on one. Points with a non-finite objective are left out; equal points all stay.
    """
    objectives = [*maximise, *minimise]
    if not objectives:
        raise ValueError("pareto_front: need at least one objective")
    pts = [p for p in points if all(_finite(p.get(o)) for o in objectives)]
    # Flip minimised objectives so "larger is better" everywhere.
    vals = np.array([[float(p[o]) for o in maximise] + [-float(p[o]) for o in minimise] for p in pts])
    front = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(vals >= vals[i], axis=1) & np.any(vals > vals[i], axis=1))
        if not dominated:
            front.append(p)
    sort_keys = [*minimise[:1], *maximise[:1]]
    return sorted(front, key=lambda p: tuple(float(p[o]) for o in sort_keys))


# ---------------------------------------------------------------- recommendation


def _param_ranges(rows: list[dict], arms: list[str]) -> dict[str, dict[str, dict]]:
    """Per method_name of the given arms: per parameter, min, max and the distinct values."""
    chosen = [r for r in rows if r[ARM] in set(arms)]
    params = [*METHOD_PARAMS, *op_columns(rows)]
    out: dict[str, dict[str, dict]] = {}
    for name, group in _group(chosen, lambda r: str(r.get("method_name", r["method"]))).items():
        ranges = {}
        for p in params:
            present = [r[p] for r in group if r.get(p) is not None]
            nums = sorted({float(v) for v in present if _finite(v)})
            if nums:
                ranges[p] = {"min": nums[0], "max": nums[-1], "values": nums}
            elif present and not all(_is_number(v) for v in present):
                labels = sorted({str(v) for v in present})
                ranges[p] = {"min": labels[0], "max": labels[-1], "values": labels}
        out[name] = ranges
    return out


def _select(rows: list[dict], budget: float, confidence: float) -> dict:
    """Within-budget arms, the best of them and the arms indistinguishable from it."""
    summaries = cell_summary(rows, confidence=confidence, n_boot=500)
    within = [s for s in summaries if _finite(s["intervention_rate"]) and s["intervention_rate"] <= budget]
    best = min(within, key=_rank_key) if within else None
    indistinct: list[dict] = []
    if best is not None:
        eligible = {s[ARM] for s in within}
        tests = paired_comparisons([r for r in rows if r[ARM] in eligible], baseline=best[ARM])
        indistinct = [{ARM: best[ARM], "success_p_holm": NAN, "success_diff": 0.0, "is_best": True}]
        indistinct += [
            {ARM: t[ARM], "success_p_holm": t["success_p_holm"], "success_diff": t["success_diff"], "is_best": False}
            for t in tests if not t["success_p_holm"] < 1 - confidence  # NaN (no test) counts as not shown worse
        ]
    return {"summaries": summaries, "within": within, "best": best, "indistinct": indistinct}


def _arm_brief(s: dict) -> dict:
    """The numbers the recommendation quotes for one arm."""
    keys = ("arm", "method_name", "episodes", "success_rate", "success_ci_low", "success_ci_high",
            "intervention_rate", "intervention_rate_ci_low", "intervention_rate_ci_high", "completion_time_s")
    return {k: s[k] for k in keys}


def recommend(rows: list[dict], budget: float, confidence: float = 0.95) -> dict:
    """Pre-screening advice for an intervention budget (max mean intervention rate, in [0, 1]).

    Returns a dict with: budget, confidence, n_arms, within_budget and over_budget (arm labels),
    best (its success with Wilson interval, intervention with bootstrap interval; None when no
    arm fits the budget), indistinguishable (the best and every within-budget arm whose paired
    McNemar test against it has Holm-adjusted p >= 1 - confidence), ranges (per method_name, the
    min / max / values of k, eps, alpha and op.* over the indistinguishable arms),
    by_operator_type (per type: that type's best within-budget arm, and whether the overall best
    is within budget and indistinguishable from it there) and robust (the overall best is
    indistinguishable from the best for every type; None when undefined).
    """
    if not (_is_number(budget) and 0.0 <= float(budget) <= 1.0):
        raise ValueError(f"budget: intervention budget must be a number in [0, 1], got {budget!r}")
    _check_confidence(confidence)
    rows = with_arms(rows)
    overall = _select(rows, budget, confidence)
    within = {s[ARM] for s in overall["within"]}
    best = overall["best"]
    by_type = []
    for op_type, group in _group(rows, lambda r: str(r.get("operator_type", ""))).items():
        sel = _select(group, budget, confidence)
        in_set = best is not None and any(d[ARM] == best[ARM] for d in sel["indistinct"])
        by_type.append({
            "operator_type": op_type,
            "best": _arm_brief(sel["best"]) if sel["best"] else None,
            "overall_best": next((_arm_brief(s) for s in sel["summaries"] if best and s[ARM] == best[ARM]), None),
            "overall_best_within_budget": best is not None and best[ARM] in {s[ARM] for s in sel["within"]},
            "overall_best_indistinguishable": in_set,
            "n_indistinguishable": len(sel["indistinct"]),
        })
    summaries = {s[ARM]: s for s in overall["summaries"]}
    indistinct = [{**_arm_brief(summaries[d[ARM]]), **d} for d in overall["indistinct"]]
    return {
        "budget": float(budget),
        "confidence": confidence,
        "n_arms": len(summaries),
        "within_budget": [a for a in summaries if a in within],
        "over_budget": [a for a in summaries if a not in within],
        "best": _arm_brief(best) if best else None,
        "indistinguishable": indistinct,
        "ranges": _param_ranges(rows, [d[ARM] for d in indistinct]),
        "by_operator_type": by_type,
        "robust": all(t["overall_best_indistinguishable"] for t in by_type) if best and by_type else None,
    }


__all__ = [
    "bootstrap_ci", "holm", "cohens_h", "matched_pairs_rank_biserial", "mann_whitney_rank_biserial",
    "paired_comparisons", "unpaired_comparison", "distance_trends", "cell_summary", "pareto_front",
    "recommend", "best_arm", "with_arms", "pair_key", "op_columns", "swept_columns", "METRICS",
]
