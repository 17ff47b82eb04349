"""Sweep analysis: bootstrap, Holm, effect sizes, paired/unpaired tests, trends, Pareto, advice."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from saps_mjx import analysis

K_VALUES = (2.0, 6.0, 11.0, 12.0)
EPS_VALUES = (0.001, 0.01, 0.1)
TYPES = ("expert", "novice")
VARIANTS = (("nominal", 0.0), ("d0.05", 0.05), ("d0.10", 0.10))


def cosine_success_p(k: float, eps: float) -> float:
    """Success rises with k; eps helps a little (0.01 a bit, 0.1 most but is over budget)."""
    return 0.25 + 0.05 * k + {0.001: 0.0, 0.01: 0.06, 0.1: 0.1}[eps]


def cosine_intervention(eps: float) -> float:
    return 0.05 + 3.0 * eps  # 0.053, 0.08, 0.35: eps = 0.1 breaks a 0.3 budget


def arm_specs() -> list[dict]:
    """(label, method_name, k, eps, alpha, success p, mean intervention) of the synthetic sweep."""
    specs = [dict(method=f"cosine_k{k:g}_eps{eps:g}", method_name="cosine", k=k, eps=eps, alpha=0.5,
                  p=cosine_success_p(k, eps), inter=cosine_intervention(eps))
             for k in K_VALUES for eps in EPS_VALUES]
    specs.append(dict(method="takeover", method_name="takeover", k=6.0, eps=1e-3, alpha=0.5, p=0.88, inter=0.55))
    specs.append(dict(method="policy", method_name="policy", k=6.0, eps=1e-3, alpha=0.5, p=0.2, inter=0.0))
    return specs


def synthetic_sweep(episodes: int = 30, seed: int = 0, types=TYPES, novice_penalty: float = 0.1) -> list[dict]:
    """Episode rows with common random numbers: one uniform per (scene, variant, episode, type).

    An arm succeeds when a uniform falls below its success probability; the uniform is the shared
    one in 90% of episodes and the arm's own otherwise, so arms are correlated on common
    episodes (as common random numbers make them) without being strictly nested.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for vi, (variant, d) in enumerate(VARIANTS):
        for op_type in types:
            u = rng.uniform(size=episodes)
            noise = rng.normal(size=(episodes, 3))
            for spec in arm_specs():
                p = spec["p"] - 2.0 * d - (novice_penalty if op_type == "novice" else 0.0)
                own = np.where(rng.uniform(size=episodes) < 0.9, u, rng.uniform(size=episodes))
                for ep in range(episodes):
                    success = bool(own[ep] < p)
                    rows.append({
                        "scene": "lift", "variant": variant, "variant_index": vi, "distance_m": d,
                        "method": spec["method"], "method_name": spec["method_name"], "k": spec["k"],
                        "eps": spec["eps"], "alpha": spec["alpha"], "interface": "", "operator_type": op_type,
                        "episode": ep, "seed": 7, "success": success, "diverged": False,
                        "stages_done": 2 if success else 1, "n_stages": 2,
                        "completion_time_s": 6.0 - 0.1 * spec["k"] + 0.3 * noise[ep, 0],
                        # Policy-only never hands over: exactly zero, no noise.
                        "intervention_rate": (float(np.clip(spec["inter"] + 0.02 * noise[ep, 1], 0, 1))
                                              if spec["inter"] else 0.0),
                        "ee_path_m": 1.0 + 0.1 * noise[ep, 2], "mean_alpha": 0.8, "steps": 200,
                    })
    return rows


def rows_of(rows, method):
    return [r for r in rows if r["method"] == method]


# ---------------------------------------------------------------- Holm


def test_holm_matches_hand_computation():
    # Sorted: 0.01, 0.03, 0.04, 0.5 with m = 4 -> 0.04, 0.09, max(0.09, 0.08), max(0.09, 0.5).
    adjusted = analysis.holm([0.04, 0.01, 0.5, math.nan, 0.03])
    assert adjusted[:3] == pytest.approx([0.09, 0.04, 0.5])
    assert math.isnan(adjusted[3])
    assert adjusted[4] == pytest.approx(0.09)


def test_holm_caps_at_one_and_handles_empty():
    assert analysis.holm([0.6, 0.7]) == [1.0, 1.0]
    assert analysis.holm([]) == []
    assert all(math.isnan(p) for p in analysis.holm([math.nan, math.nan]))
    with pytest.raises(ValueError, match="holm"):
        analysis.holm([1.5])


# ---------------------------------------------------------------- bootstrap


def test_bootstrap_is_seeded():
    x = np.random.default_rng(1).normal(size=50)
    assert analysis.bootstrap_ci(x, seed=3) == analysis.bootstrap_ci(x, seed=3)
    assert analysis.bootstrap_ci(x, seed=3) != analysis.bootstrap_ci(x, seed=4)
    low, high = analysis.bootstrap_ci(x)
    assert low < float(np.mean(x)) < high


def test_bootstrap_coverage_near_nominal():
    rng = np.random.default_rng(2)
    hits = 0
    trials = 200
    for t in range(trials):
        low, high = analysis.bootstrap_ci(rng.exponential(2.0, size=40), n_boot=400, seed=t)
        hits += low <= 2.0 <= high
    assert 0.85 <= hits / trials <= 0.99  # percentile bootstrap runs a little under 95% at n = 40


def test_bootstrap_degenerate_and_nan_safe():
    assert all(math.isnan(v) for v in analysis.bootstrap_ci([]))
    assert all(math.isnan(v) for v in analysis.bootstrap_ci([math.nan, math.inf]))
    assert analysis.bootstrap_ci([3.0]) == (3.0, 3.0)
    assert analysis.bootstrap_ci([1.0, math.nan, 1.0]) == (1.0, 1.0)
    with pytest.raises(ValueError, match="confidence"):
        analysis.bootstrap_ci([1.0, 2.0], confidence=1.5)
    with pytest.raises(ValueError, match="n_boot"):
        analysis.bootstrap_ci([1.0, 2.0], n_boot=0)


# ---------------------------------------------------------------- effect sizes


def test_cohens_h():
    assert analysis.cohens_h(0.5, 0.5) == 0.0
    assert analysis.cohens_h(1.0, 0.0) == pytest.approx(math.pi)
    assert analysis.cohens_h(0.2, 0.8) == pytest.approx(-analysis.cohens_h(0.8, 0.2))
    assert math.isnan(analysis.cohens_h(math.nan, 0.3))
    with pytest.raises(ValueError, match="cohens_h"):
        analysis.cohens_h(1.2, 0.3)


def test_rank_biserial_effects():
    assert analysis.matched_pairs_rank_biserial([1.0, 2.0, 3.0]) == 1.0
    assert analysis.matched_pairs_rank_biserial([-1.0, -2.0, 0.0]) == -1.0
    # Ranks of |d|: 1, 2, 3 -> (3 - 1 - 2) / 6 = 0.
    assert analysis.matched_pairs_rank_biserial([1.0, -2.0, 3.0]) == pytest.approx((1 + 3 - 2) / 6)
    assert math.isnan(analysis.matched_pairs_rank_biserial([0.0, 0.0]))
    assert analysis.mann_whitney_rank_biserial([5, 6, 7], [1, 2]) == 1.0
    assert analysis.mann_whitney_rank_biserial([1, 2], [5, 6, 7]) == -1.0
    assert math.isnan(analysis.mann_whitney_rank_biserial([], [1.0]))


# ---------------------------------------------------------------- comparisons


def test_paired_comparisons_against_named_baseline():
    rows = synthetic_sweep()
    out = analysis.paired_comparisons(rows, baseline="policy")
    assert len(out) == len(arm_specs()) - 1 and all(c["baseline"] == "policy" for c in out)
    best = next(c for c in out if c["arm"] == "cosine_k12_eps0.01")
    assert best["test"] == "paired" and best["n_pairs"] == 30 * len(VARIANTS) * len(TYPES)
    # Nested successes: the better arm never fails where policy-only succeeds.
    assert best["mcnemar_c"] == 0 and best["mcnemar_b"] > 20
    assert best["success_p_holm"] < 1e-6 and best["cohens_h"] > 0.8
    # Intervention is higher than policy-only's zero on every pair.
    assert best["intervention_median_diff"] > 0 and best["intervention_effect"] == 1.0
    # Holm never lowers a p-value.
    for c in out:
        for m in ("success", "time", "path", "intervention"):
            assert c[f"{m}_p_holm"] >= c[f"{m}_p"] or math.isnan(c[f"{m}_p"])


def test_paired_comparisons_best_baseline_and_errors():
    rows = synthetic_sweep()
    out = analysis.paired_comparisons(rows)  # default: vs the best arm
    assert {c["baseline"] for c in out} == {"cosine_k12_eps0.1"}  # highest success, budget aside
    assert all(c["success_diff"] <= 0 for c in out)
    with pytest.raises(ValueError, match="baseline"):
        analysis.paired_comparisons(rows, baseline="nope")
    assert analysis.paired_comparisons([]) == []
    dup = rows_of(rows, "policy")[:2]
    dup[1] = {**dup[0]}
    with pytest.raises(ValueError, match="twice"):
        analysis.paired_comparisons(dup + rows_of(rows, "takeover"), baseline="takeover")


def test_unpaired_fallback_when_no_common_episodes():
    rows = synthetic_sweep()
    shifted = [{**r, "seed": 8} for r in rows_of(rows, "takeover")]  # other seed: no common random numbers
    out = analysis.paired_comparisons(rows_of(rows, "policy") + shifted, baseline="policy")
    assert out[0]["test"] == "unpaired" and out[0]["n_pairs"] == 0
    direct = analysis.unpaired_comparison(shifted, rows_of(rows, "policy"))
    assert direct["success_p"] == pytest.approx(out[0]["success_p"]) and direct["success_p"] < 1e-6
    assert direct["intervention_effect"] == 1.0  # takeover always intervenes more
    empty = analysis.unpaired_comparison([], rows_of(rows, "policy"))
    assert math.isnan(empty["success_p"]) and math.isnan(empty["time_p"])


def test_operator_sweeps_get_distinct_arms():
    rows = [{**r, "op.delay_steps": d} for d in (0, 4) for r in rows_of(synthetic_sweep(episodes=5), "takeover")]
    arms = {r["arm"] for r in analysis.with_arms(rows)}
    assert arms == {"takeover [delay_steps=0]", "takeover [delay_steps=4]"}
    assert len(analysis.paired_comparisons(rows)) == 1  # no duplicate-episode error
    assert analysis.swept_columns(rows) == ["op.delay_steps"]


def test_exact_correlation_p_matches_permutation_count():
    # x = 0..5 vs y = 3, 1, 2, 5, 4, 6: 74 of the 720 orderings have |r| >= the observed 0.771.
    rows = [{"scene": "s", "variant": f"v{i}", "distance_m": float(i), "method": "m", "episode": e,
             "success": e < y} for i, y in enumerate((3, 1, 2, 5, 4, 6)) for e in range(6)]
    (t,) = analysis.distance_trends(rows)
    assert t["pearson_r"] == pytest.approx(0.7714, abs=1e-4) and t["pearson_p"] == pytest.approx(74 / 720)


def test_distance_trends():
    rows = synthetic_sweep()
    trends = {t["arm"]: t for t in analysis.distance_trends(rows)}
    t = trends["cosine_k12_eps0.01"]
    assert t["n_variants"] == 3 and t["pearson_r"] < -0.9 and t["spearman_rho"] == pytest.approx(-1.0)
    # Exact permutation p: 2 of the 3! orderings are as extreme, not the t approximation's 0.
    assert t["spearman_p"] == pytest.approx(1 / 3)
    assert t["pearson_p_holm"] >= t["pearson_p"]
    one_variant = [r for r in rows if r["variant"] == "nominal"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        flat = analysis.distance_trends(one_variant)
    assert all(math.isnan(t["pearson_r"]) and math.isnan(t["spearman_p"]) for t in flat)


# ---------------------------------------------------------------- summaries and the front


def test_cell_summary():
    rows = synthetic_sweep()
    cells = {s["arm"]: s for s in analysis.cell_summary(rows)}
    c = cells["cosine_k6_eps0.01"]
    assert c["episodes"] == 180 and c["k"] == 6.0 and c["eps"] == 0.01 and c["method_name"] == "cosine"
    assert c["success_ci_low"] < c["success_rate"] < c["success_ci_high"]
    assert c["intervention_rate_ci_low"] < c["intervention_rate"] < c["intervention_rate_ci_high"]
    assert c["intervention_rate"] == pytest.approx(0.08, abs=0.01)
    by_type = analysis.cell_summary(rows, by=("operator_type", "method_name"))
    assert len(by_type) == len(TYPES) * 3
    assert math.isnan(by_type[0]["k"])  # the cosine group mixes k values
    assert analysis.cell_summary([]) == []


def test_pareto_front_small_example():
    pts = [
        {"arm": "a", "success_rate": 0.9, "intervention_rate": 0.5},
        {"arm": "b", "success_rate": 0.8, "intervention_rate": 0.2},
        {"arm": "c", "success_rate": 0.7, "intervention_rate": 0.3},  # dominated by b
        {"arm": "d", "success_rate": 0.5, "intervention_rate": 0.0},
        {"arm": "e", "success_rate": 0.5, "intervention_rate": 0.1},  # dominated by d (tie on success)
        {"arm": "f", "success_rate": math.nan, "intervention_rate": 0.0},  # undefined: left out
    ]
    assert [p["arm"] for p in analysis.pareto_front(pts)] == ["d", "b", "a"]
    # With time as a third objective, c survives by being fastest.
    for p, t in zip(pts, (5.0, 5.0, 1.0, 5.0, 5.0, 5.0)):
        p["completion_time_s"] = t
    front = analysis.pareto_front(pts, minimise=("intervention_rate", "completion_time_s"))
    assert [p["arm"] for p in front] == ["d", "b", "c", "a"]
    assert analysis.pareto_front([]) == []
    with pytest.raises(ValueError, match="objective"):
        analysis.pareto_front(pts, maximise=(), minimise=())


# ---------------------------------------------------------------- recommendation


def test_recommend_picks_known_best_within_budget():
    rows = synthetic_sweep()
    rec = analysis.recommend(rows, budget=0.3)
    assert rec["best"]["arm"] == "cosine_k12_eps0.01"
    assert set(rec["over_budget"]) == {"takeover", *(f"cosine_k{k:g}_eps0.1" for k in K_VALUES)}
    assert not set(rec["over_budget"]) & {d["arm"] for d in rec["indistinguishable"]}
    lo, hi = rec["best"]["success_ci_low"], rec["best"]["success_ci_high"]
    assert lo < rec["best"]["success_rate"] < hi
    names = [d["arm"] for d in rec["indistinguishable"]]
    assert names[0] == "cosine_k12_eps0.01" and "policy" not in names and "cosine_k2_eps0.001" not in names
    assert all(d["is_best"] or d["success_p_holm"] >= 0.05 for d in rec["indistinguishable"])


def test_recommend_ranges_cover_indistinguishable_arms():
    rows = synthetic_sweep()
    rec = analysis.recommend(rows, budget=0.3)
    spec = {s["method"]: s for s in arm_specs()}
    for d in rec["indistinguishable"]:
        r = rec["ranges"][d["method_name"]]
        for p in ("k", "eps", "alpha"):
            assert r[p]["min"] <= spec[d["arm"]][p] <= r[p]["max"]
            assert spec[d["arm"]][p] in r[p]["values"]
    assert len(rec["indistinguishable"]) >= 2  # the example must exercise a real range
    assert rec["ranges"]["cosine"]["k"]["min"] == 11.0 and rec["ranges"]["cosine"]["k"]["max"] == 12.0
    assert rec["ranges"]["cosine"]["eps"]["max"] <= 0.01  # over-budget eps never enters the range


def test_recommend_bigger_budget_admits_more():
    rows = synthetic_sweep()
    rec = analysis.recommend(rows, budget=0.6)
    assert rec["best"]["arm"] == "cosine_k12_eps0.1" and rec["over_budget"] == []
    rec0 = analysis.recommend(rows, budget=0.0)
    assert rec0["within_budget"] == ["policy"] and rec0["best"]["arm"] == "policy"


def test_recommend_robustness_across_operator_types():
    rows = synthetic_sweep()
    rec = analysis.recommend(rows, budget=0.3)
    assert [t["operator_type"] for t in rec["by_operator_type"]] == list(TYPES)
    assert all(t["overall_best_indistinguishable"] for t in rec["by_operator_type"])
    assert rec["robust"] is True
    # Make the recommended arm hand over too often for novices only: it is over budget there.
    skewed = [{**r, "intervention_rate": 0.5} if r["method"] == "cosine_k12_eps0.01" and r["operator_type"] == "novice"
              else r for r in rows]
    rec = analysis.recommend(skewed, budget=0.3)
    novice = next(t for t in rec["by_operator_type"] if t["operator_type"] == "novice")
    assert not novice["overall_best_within_budget"] and not novice["overall_best_indistinguishable"]
    assert rec["robust"] is False


def test_recommend_degenerate_inputs_give_nan_not_exceptions():
    empty = analysis.recommend([], budget=0.3)
    assert empty["best"] is None and empty["indistinguishable"] == [] and empty["robust"] is None
    rows = synthetic_sweep(episodes=3)
    none_fit = analysis.recommend([r for r in rows if r["method"] == "takeover"], budget=0.1)
    assert none_fit["best"] is None and none_fit["over_budget"] == ["takeover"]
    one = analysis.recommend(rows_of(rows, "policy")[:1], budget=0.3)
    assert one["best"]["arm"] == "policy" and math.isnan(one["indistinguishable"][0]["success_p_holm"])
    nan_inter = [{**r, "intervention_rate": math.nan} for r in rows_of(rows, "policy")]
    assert analysis.recommend(nan_inter, budget=1.0)["best"] is None


@pytest.mark.parametrize("budget", [-0.1, 1.5, math.nan, "0.3", None])
def test_bad_budget_is_a_one_line_value_error(budget):
    with pytest.raises(ValueError, match=r"^budget: .*\[0, 1\]") as err:
        analysis.recommend(synthetic_sweep(episodes=2), budget=budget)
    assert "\n" not in str(err.value)
