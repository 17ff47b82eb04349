"""Statistics over per-episode rows: success intervals, summaries and paired method tests.

Rows are dicts, one per episode (see the keys in :func:`summarize`). Episodes with the same
(scene, variant, episode) share their initial state and operator noise across methods (common
random numbers), so method comparisons are *paired* on that key: McNemar for success and
Wilcoxon signed-rank for completion time.

Everything here is pure and returns plain Python floats; undefined statistics are NaN, never a
warning or an exception.
"""

from __future__ import annotations

import math
import warnings
from typing import Callable, Hashable, Iterable

import numpy as np
from scipy import stats as sps

NAN = float("nan")

# Per-episode quantities averaged into a summary row.
MEAN_FIELDS = ("intervention_rate", "completion_time_s", "ee_path_m", "mean_alpha", "stages_done")
# Method parameters: reported when constant within a group, else NaN (a mixed group).
PARAM_FIELDS = ("k", "eps", "alpha")


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; ``(nan, nan)`` when ``n == 0``.

    Chosen over the normal (Wald) interval because it stays inside [0, 1] and keeps sensible
    width at 0 % and 100 % success, which small simulated cells hit often.
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return NAN, NAN
    z = sps.norm.ppf(0.5 + confidence / 2.0)
    p = successes / n
    z2n = z * z / n
    centre = (p + z2n / 2.0) / (1.0 + z2n)
    half = z * math.sqrt(p * (1.0 - p) / n + z2n / (4.0 * n)) / (1.0 + z2n)
    # Pin the ends exactly: rounding would otherwise give e.g. low = 1e-17 at 0 successes.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return float(low), float(high)


def _quiet(fn: Callable, *args, **kwargs):
    """Call a scipy routine with its warnings (small samples, ties, constant input) muted."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


def _group(rows: Iterable[dict], key: Callable[[dict], Hashable]) -> dict[Hashable, list[dict]]:
    """Group rows by ``key``; dicts keep first-appearance order."""
    groups: dict[Hashable, list[dict]] = {}
    for row in rows:
        groups.setdefault(key(row), []).append(row)
    return groups


def _finite_mean(values: Iterable[float]) -> float:
    """Mean of the finite values; NaN if there are none (no empty-slice warning)."""
    arr = np.asarray([float(v) for v in values], dtype=float)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else NAN


def _constant_or_nan(values: list) -> float:
    """The common value of a parameter in a group, or NaN when the group mixes values."""
    first = float(values[0])
    same = all(float(v) == first or (math.isnan(first) and math.isnan(float(v))) for v in values)
    return first if same else NAN


def _summary_row(group: list[dict], **labels) -> dict:
    """Counts, Wilson interval and means for one group of episode rows."""
    n = len(group)
    successes = sum(bool(r["success"]) for r in group)
    low, high = wilson_interval(successes, n)
    out = dict(labels)
    for p in PARAM_FIELDS:
        out[p] = _constant_or_nan([r[p] for r in group])
    out.update(
        episodes=n,
        successes=successes,
        success_rate=successes / n,  # groups are never empty, so never NaN
        success_ci_low=low,
        success_ci_high=high,
        diverged=sum(bool(r["diverged"]) for r in group),
    )
    for f in MEAN_FIELDS:
        out[f] = _finite_mean(r.get(f, NAN) for r in group)  # rows of older runs may lack a field
    return out


def summarize(rows: list[dict]) -> list[dict]:
    """One summary dict per (scene, variant, method), in first-appearance order."""
    out = []
    for (scene, variant, method), group in _group(rows, lambda r: (r["scene"], r["variant"], r["method"])).items():
        first = group[0]
        out.append(
            _summary_row(
                group,
                scene=scene,
                variant=variant,
                variant_index=int(first["variant_index"]),
                distance_m=float(first["distance_m"]),
                method=method,
            )
        )
    return out


def summarize_methods(rows: list[dict]) -> list[dict]:
    """Like :func:`summarize` but per (scene, method), pooling all variants.

    The pooled row has variant ``"all"``, variant_index -1 and distance_m NaN.
    """
    return [
        _summary_row(group, scene=scene, variant="all", variant_index=-1, distance_m=NAN, method=method)
        for (scene, method), group in _group(rows, lambda r: (r["scene"], r["method"])).items()
    ]


def mcnemar_exact(b: int, c: int) -> tuple[float, float]:
    """Exact McNemar p-values from the discordant counts.

    ``b`` = pairs where the method succeeded and the baseline failed, ``c`` the reverse.
    Returns ``(two_sided, one_sided)``; one-sided tests "method better" (b > c). Both are 1.0
    when there are no discordant pairs (no evidence either way).
    """
    if b + c == 0:
        return 1.0, 1.0
    two = sps.binomtest(b, b + c, 0.5).pvalue
    one = sps.binomtest(b, b + c, 0.5, alternative="greater").pvalue
    return float(two), float(one)


def _wilcoxon_p(diffs: np.ndarray, alternative: str, min_n: int = 1) -> tuple[float, str]:
    """Wilcoxon signed-rank p-value, or ``(nan, reason)`` when the test is undefined."""
    diffs = diffs[np.isfinite(diffs)]
    if diffs.size < min_n:
        return NAN, f"n={diffs.size} < {min_n}"
    if not np.any(diffs != 0):
        return NAN, "all differences zero"
    res = _quiet(sps.wilcoxon, diffs, zero_method="wilcox", alternative=alternative)
    return float(res.pvalue), ""


def _index_arm(group: list[dict], scene, method) -> dict[tuple, dict]:
    """Map (variant, episode) -> row for one method in one scene.

    A repeated key means two runs share a method name (e.g. a parameter sweep without distinct
    names); pairing those would be ambiguous, so it is an error rather than a silent pick.
    """
    arm: dict[tuple, dict] = {}
    for r in group:
        key = (r["variant"], int(r["episode"]))
        if key in arm:
            raise ValueError(
                f"paired_tests: scene {scene!r} method {method!r} has episode {key[1]} of variant "
                f"{key[0]!r} twice; give each parameter setting its own method name"
            )
        arm[key] = r
    return arm


def _paired_row(scene, method: str, baseline: str, arm: dict, base: dict) -> dict:
    """All paired statistics of one method against the baseline within one scene."""
    keys = [k for k in arm if k in base]  # unpaired episodes are ignored
    m_succ = np.array([bool(arm[k]["success"]) for k in keys], dtype=bool)
    b_succ = np.array([bool(base[k]["success"]) for k in keys], dtype=bool)
    n = len(keys)
    notes = []

    b = int(np.sum(m_succ & ~b_succ))
    c = int(np.sum(~m_succ & b_succ))
    p_two, p_one = mcnemar_exact(b, c)

    # Time: method minus baseline, so negative = the method finishes faster.
    dt = np.array([float(arm[k]["completion_time_s"]) - float(base[k]["completion_time_s"]) for k in keys])
    p_time, why = _wilcoxon_p(dt, "two-sided")
    if why:
        notes.append(f"time test: {why}")
    finite_dt = dt[np.isfinite(dt)]
    median_dt = float(np.median(finite_dt)) if finite_dt.size else NAN

    # Across variants (the paper's test over task setups): each variant contributes one
    # success-rate difference, computed over its paired episodes only.
    variant_of = np.array([k[0] for k in keys], dtype=object)
    variants = list(dict.fromkeys(variant_of))
    dv = np.array([m_succ[variant_of == v].mean() - b_succ[variant_of == v].mean() for v in variants])
    p_var, why = _wilcoxon_p(dv, "greater", min_n=2)
    if why:
        notes.append(f"variant test: {why}")

    rate = float(m_succ.mean()) if n else NAN
    base_rate = float(b_succ.mean()) if n else NAN
    return {
        "scene": scene,
        "method": method,
        "baseline": baseline,
        "n_pairs": n,
        "n_variants": len(variants),
        "success_rate": rate,
        "baseline_success_rate": base_rate,
        "success_diff": rate - base_rate,
        "mcnemar_b": b,
        "mcnemar_c": c,
        "mcnemar_p": p_two,
        "mcnemar_p_greater": p_one,
        "time_median_diff_s": median_dt,
        "time_wilcoxon_p": p_time,
        "variant_wilcoxon_p_greater": p_var,
        "note": "; ".join(notes),
    }


def paired_tests(rows: list[dict], baseline: str = "policy") -> list[dict]:
    """Paired tests of every method against ``baseline``, per scene, pooled over variants.

    Pairs are episodes sharing (scene, variant, episode). Scenes without the baseline yield no
    rows. Keys per result: scene, method, baseline, n_pairs, n_variants, success_rate,
    baseline_success_rate, success_diff, mcnemar_b, mcnemar_c, mcnemar_p (two-sided),
    mcnemar_p_greater (one-sided, method better), time_median_diff_s (method - baseline),
    time_wilcoxon_p (two-sided), variant_wilcoxon_p_greater (one-sided over per-variant
    success-rate differences) and note (why a statistic is NaN, if one is).
    """
    out = []
    for scene, scene_rows in _group(rows, lambda r: r["scene"]).items():
        by_method = _group(scene_rows, lambda r: r["method"])
        if baseline not in by_method:
            continue
        base = _index_arm(by_method[baseline], scene, baseline)
        for method, group in by_method.items():
            if method != baseline:
                out.append(_paired_row(scene, method, baseline, _index_arm(group, scene, method), base))
    return out


def distance_trend(summary_rows: list[dict], method: str, scene: str | None = None) -> dict:
    """Pearson correlation of success rate with perturbation distance for one method.

    Uses the method's per-variant summary rows (of one ``scene`` if given). ``r`` and ``p``
    (two-sided) are NaN with fewer than 3 variants or when either series is constant.
    """
    pts = [
        (float(s["distance_m"]), float(s["success_rate"]))
        for s in summary_rows
        if s["method"] == method and (scene is None or s["scene"] == scene)
    ]
    pts = [(d, y) for d, y in pts if math.isfinite(d) and math.isfinite(y)]
    out = {"method": method, "scene": scene, "n_variants": len(pts), "r": NAN, "p": NAN}
    if len(pts) < 3:
        return out
    d, y = np.array(pts).T
    if np.ptp(d) == 0 or np.ptp(y) == 0:
        return out
    res = _quiet(sps.pearsonr, d, y)
    out.update(r=float(res.statistic), p=float(res.pvalue))
    return out
