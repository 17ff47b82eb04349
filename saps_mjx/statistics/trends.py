"""Success against perturbation distance: Pearson and Spearman correlation per method or arm."""

from __future__ import annotations

import itertools
import math
from typing import Sequence

import numpy as np
from scipy import stats as sps

from saps_mjx.statistics.rows import ARM, NAN, constant_value, group_rows, quiet, success_array, with_arms
from saps_mjx.statistics.significance import holm

EXACT_MAX_N = 8  # up to 8! = 40320 orderings: enumerate them for an exact permutation p-value


def _permutation_p(d: np.ndarray, y: np.ndarray, r: float, rank: bool) -> float:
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


def correlations(d: np.ndarray, y: np.ndarray) -> dict:
    """Pearson and Spearman correlation with two-sided p-values: exact (permutation) with up to
    :data:`EXACT_MAX_N` points, else scipy's t approximation. Needs 3+ points, neither constant."""
    pr, sr = quiet(sps.pearsonr, d, y), quiet(sps.spearmanr, d, y)
    out = {"pearson_r": float(pr.statistic), "pearson_p": float(pr.pvalue),
           "spearman_rho": float(sr.statistic), "spearman_p": float(sr.pvalue)}
    if d.size <= EXACT_MAX_N:
        out["pearson_p"] = _permutation_p(d, y, out["pearson_r"], rank=False)
        out["spearman_p"] = _permutation_p(d, y, out["spearman_rho"], rank=True)
    return out


def distance_trends(rows: list[dict], *, label: str = ARM, within: Sequence[str] = ()) -> list[dict]:
    """Per ``label`` value (within each group of equal ``within`` columns): correlation of the
    per-variant success rate with distance_m.

    Each (scene, variant) is one point; variants with a non-finite distance are left out. Keys:
    the ``within`` columns, the label, method_name, n_variants, pearson_r, pearson_p,
    spearman_rho, spearman_p (see :func:`correlations`) and their ``*_p_holm`` across all rows
    returned. NaN with fewer than 3 variants or a constant series, and ``note`` says which.
    ``label="arm"`` derives arms.
    """
    if label == ARM:
        rows = with_arms(rows)
    out = []
    for key, scope in group_rows(rows, lambda r: tuple(r[w] for w in within)).items():
        for name, group in group_rows(scope, lambda r: r[label]).items():
            pts = []
            for variant_rows in group_rows(group, lambda r: (r["scene"], r["variant"])).values():
                d = float(variant_rows[0]["distance_m"])
                if math.isfinite(d):
                    pts.append((d, float(success_array(variant_rows).mean())))
            res = {**dict(zip(within, key)), label: name,
                   "method_name": constant_value([r.get("method_name") for r in group]), "n_variants": len(pts),
                   "pearson_r": NAN, "pearson_p": NAN, "spearman_rho": NAN, "spearman_p": NAN, "note": ""}
            if len(pts) < 3:
                res["note"] = f"{len(pts)} variant(s) with a distance: a correlation needs 3"
            else:
                d, y = np.array(pts).T
                if np.ptp(d) == 0:
                    res["note"] = "every variant at the same distance"
                elif np.ptp(y) == 0:
                    res["note"] = f"success is {y[0]:.0%} at every distance: no trend to correlate"
                else:
                    res.update(correlations(d, y))
            out.append(res)
    for name in ("pearson", "spearman"):
        for r, p in zip(out, holm([r[f"{name}_p"] for r in out])):
            r[f"{name}_p_holm"] = p
    return out
