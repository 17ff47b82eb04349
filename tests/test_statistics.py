"""The statistics stack: rows and arms, intervals, tests, summaries, comparisons and trends.

Known values are textbook numbers or hand computations; the run report's and the sweep report's
uses (per scene against policy-only, pooled against the best arm) are both exercised.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats as sps

from saps_mjx.sim.arbitration import method_param_names
from saps_mjx.statistics import comparisons, intervals, rows, significance, summaries, trends
from tests.sweep_helpers import TYPES, VARIANTS, arm_specs, rows_of, synthetic_sweep

TIME = {"time": "completion_time_s"}


def episode(method="policy", variant="nominal", episode=0, success=True, scene="lift", distance=0.0,
            time=5.0, **extra):
    """One episode row with every key the simulator writes."""
    row = {
        "scene": scene, "variant": variant, "variant_index": 0, "distance_m": distance, "dx_m": distance,
        "dy_m": 0.0, "method": method, "k": 6.0, "eps": 1e-3, "alpha": 0.5, "episode": episode,
        "seed": 1234, "success": success, "diverged": False, "completion_time_s": time,
        "intervention_rate": 0.0, "ee_path_m": 1.0, "mean_alpha": 1.0, "steps": 100,
    }
    row.update(extra)
    return row


def paired_table(outcomes: dict[str, list[bool]], variant="nominal", scene="lift"):
    """Rows for several methods over the same episode indices."""
    return [episode(m, variant, i, s, scene=scene) for m, succ in outcomes.items() for i, s in enumerate(succ)]


def vs_policy(episode_rows):
    """The run report's comparisons: every method against policy-only, per scene."""
    return comparisons.compare_with_baseline(episode_rows, "policy", label="method", within=("scene",),
                                             metrics=TIME, by_variant=True)


# ---------------------------------------------------------------- rows and arms


def test_parameter_columns_come_from_the_method_registry():
    assert rows.param_columns([{"op.delay_steps": 2, "k": 1.0}]) == [*method_param_names(), "op.delay_steps"]


def test_operator_sweeps_get_distinct_arms():
    sweep = [{**r, "op.delay_steps": d} for d in (0, 4) for r in rows_of(synthetic_sweep(episodes=5), "takeover")]
    assert {r["arm"] for r in rows.with_arms(sweep)} == {"takeover [delay_steps=0]", "takeover [delay_steps=4]"}
    assert len(comparisons.compare_with_baseline(sweep)) == 1  # no duplicate-episode error
    assert rows.swept_columns(sweep) == ["op.delay_steps"]


def test_constant_value_is_nan_aware():
    assert rows.constant_value([0.5, 0.5]) == 0.5
    assert math.isnan(rows.constant_value([0.3, 0.7]))
    assert math.isnan(rows.constant_value([math.nan, math.nan]))
    assert rows.constant_value(["fast", "fast"]) == "fast"
    assert math.isnan(rows.constant_value([None, None]))


# ---------------------------------------------------------------- Wilson and bootstrap intervals


def test_wilson_known_values():
    # Wilson 95% for 8/10: 0.4902 to 0.9433 (Newcombe 1998, method 3); 0/10: 0 to 0.2775.
    low, high = intervals.wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)
    assert intervals.wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert intervals.wilson_interval(10, 10)[1] == 1.0
    lo99, hi99 = intervals.wilson_interval(8, 10, confidence=0.99)
    assert lo99 < low and hi99 > high  # wider at higher confidence


def test_wilson_empty_and_invalid():
    assert all(math.isnan(v) for v in intervals.wilson_interval(0, 0))
    with pytest.raises(ValueError):
        intervals.wilson_interval(11, 10)


@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_contains_estimate(kn):
    k, n = kn
    low, high = intervals.wilson_interval(k, n)
    assert 0.0 <= low <= k / n <= high <= 1.0


def test_bootstrap_is_seeded():
    x = np.random.default_rng(1).normal(size=50)
    assert intervals.bootstrap_ci(x, seed=3) == intervals.bootstrap_ci(x, seed=3)
    assert intervals.bootstrap_ci(x, seed=3) != intervals.bootstrap_ci(x, seed=4)
    low, high = intervals.bootstrap_ci(x)
    assert low < float(np.mean(x)) < high


def test_bootstrap_is_the_percentile_of_resampled_means():
    # The same resamples by hand: seeded draws of indices, then the 2.5% and 97.5% quantiles.
    x = np.random.default_rng(5).exponential(size=30)
    idx = np.random.default_rng(0).integers(0, x.size, size=(1000, x.size))
    expected = np.quantile(x[idx].mean(axis=1), [0.025, 0.975])
    assert intervals.bootstrap_ci(x, n_boot=1000, seed=0) == pytest.approx(tuple(expected), rel=1e-12)


def test_bootstrap_coverage_near_nominal():
    rng = np.random.default_rng(2)
    trials = 200
    hits = sum(low <= 2.0 <= high for low, high in
               (intervals.bootstrap_ci(rng.exponential(2.0, size=40), n_boot=400, seed=t) for t in range(trials)))
    assert 0.85 <= hits / trials <= 0.99  # percentile bootstrap runs a little under 95% at n = 40


def test_bootstrap_degenerate_and_nan_safe():
    assert all(math.isnan(v) for v in intervals.bootstrap_ci([]))
    assert all(math.isnan(v) for v in intervals.bootstrap_ci([math.nan, math.inf]))
    assert intervals.bootstrap_ci([3.0]) == (3.0, 3.0)
    assert intervals.bootstrap_ci([1.0, math.nan, 1.0]) == (1.0, 1.0)
    with pytest.raises(ValueError, match="confidence"):
        intervals.bootstrap_ci([1.0, 2.0], confidence=1.5)
    with pytest.raises(ValueError, match="n_boot"):
        intervals.bootstrap_ci([1.0, 2.0], n_boot=0)


# ---------------------------------------------------------------- tests and effect sizes


def test_mcnemar_exact_values():
    # b = 1, c = 9: two-sided exact p = 2 * (1 + 10) / 2^10 = 22/1024; "better" p = 1 - 1/1024.
    assert significance.mcnemar_exact(1, 9) == (pytest.approx(22 / 1024), pytest.approx(1023 / 1024))
    two, one = significance.mcnemar_exact(8, 1)
    assert two == pytest.approx(0.0390625) and one == pytest.approx(0.01953125)
    assert significance.mcnemar_exact(0, 0) == (1.0, 1.0)


def test_fisher_exact_values():
    # 3/3 vs 0/3: the one table as extreme of C(6, 3) = 20 has p = 1/20 one-sided, 2/20 two-sided.
    assert significance.fisher_exact(3, 3, 0, 3) == (pytest.approx(0.1), pytest.approx(0.05))
    assert all(math.isnan(p) for p in significance.fisher_exact(0, 0, 1, 2))


def test_holm_matches_hand_computation():
    # Sorted: 0.01, 0.03, 0.04, 0.5 with m = 4 -> 0.04, 0.09, max(0.09, 0.08), max(0.09, 0.5).
    adjusted = significance.holm([0.04, 0.01, 0.5, math.nan, 0.03])
    assert adjusted[:3] == pytest.approx([0.09, 0.04, 0.5])
    assert math.isnan(adjusted[3])
    assert adjusted[4] == pytest.approx(0.09)


def test_holm_caps_at_one_and_handles_empty():
    assert significance.holm([0.6, 0.7]) == [1.0, 1.0]
    assert significance.holm([]) == []
    assert all(math.isnan(p) for p in significance.holm([math.nan, math.nan]))
    with pytest.raises(ValueError, match="holm"):
        significance.holm([1.5])


def test_cohens_h():
    assert significance.cohens_h(0.5, 0.5) == 0.0
    assert significance.cohens_h(1.0, 0.0) == pytest.approx(math.pi)
    assert significance.cohens_h(0.2, 0.8) == pytest.approx(-significance.cohens_h(0.8, 0.2))
    assert math.isnan(significance.cohens_h(math.nan, 0.3))
    with pytest.raises(ValueError, match="cohens_h"):
        significance.cohens_h(1.2, 0.3)


def test_rank_biserial_effects():
    assert significance.matched_pairs_rank_biserial([1.0, 2.0, 3.0]) == 1.0
    assert significance.matched_pairs_rank_biserial([-1.0, -2.0, 0.0]) == -1.0
    # Ranks of |d|: 1, 2, 3 -> (1 + 3 - 2) / 6.
    assert significance.matched_pairs_rank_biserial([1.0, -2.0, 3.0]) == pytest.approx((1 + 3 - 2) / 6)
    assert math.isnan(significance.matched_pairs_rank_biserial([0.0, 0.0]))
    assert significance.mann_whitney_rank_biserial([5, 6, 7], [1, 2]) == 1.0
    assert significance.mann_whitney_rank_biserial([1, 2], [5, 6, 7]) == -1.0
    assert math.isnan(significance.mann_whitney_rank_biserial([], [1.0]))


# ---------------------------------------------------------------- summaries


def hand_table():
    return [
        episode("policy", "nominal", 0, True, time=4.0, intervention_rate=0.0),
        episode("policy", "nominal", 1, False, time=6.0, intervention_rate=0.0),
        episode("takeover", "nominal", 0, True, time=3.0, intervention_rate=0.2),
        episode("takeover", "nominal", 1, True, time=5.0, intervention_rate=0.4),
        episode("policy", "d0.08", 0, False, distance=0.08, variant_index=1, diverged=True),
    ]


def test_run_summary_counts_and_means():
    summary = summaries.summarize_variants(hand_table())
    assert [(s["variant"], s["method"]) for s in summary] == [
        ("nominal", "policy"), ("nominal", "takeover"), ("d0.08", "policy")]  # first appearance
    pol, tko, far = summary
    assert (pol["episodes"], pol["successes"], pol["success_rate"]) == (2, 1, 0.5)
    assert pol["completion_time_s"] == 5.0
    assert tko["success_rate"] == 1.0 and tko["success_ci_high"] == 1.0
    assert tko["intervention_rate"] == pytest.approx(0.3)
    assert (far["diverged"], far["distance_m"], far["variant_index"]) == (1, 0.08, 1)
    # summary.csv's columns after its lead columns follow this order.
    assert list(pol) == ["scene", "variant", "variant_index", "distance_m", "method", *method_param_names(),
                         "episodes", "successes", "success_rate", "success_ci_low", "success_ci_high", "diverged",
                         *summaries.RUN_MEANS]


def test_summarize_methods_pools_variants():
    pooled = summaries.summarize_methods(hand_table())
    assert [p["method"] for p in pooled] == ["policy", "takeover"]
    pol = pooled[0]
    assert (pol["episodes"], pol["successes"], pol["diverged"], pol["variant"]) == (3, 1, 1, "all")
    assert math.isnan(pol["distance_m"])


def test_mixed_parameters_in_a_group_are_nan():
    mixed = [episode("blending", alpha=0.3), episode("blending", episode=1, alpha=0.7)]
    assert math.isnan(summaries.summarize_variants(mixed)[0]["alpha"])


def test_nan_times_do_not_leak():
    s = summaries.summarize_variants([episode(time=math.nan), episode(episode=1, time=4.0, success=False)])[0]
    assert s["completion_time_s"] == 4.0 and s["success_rate"] == 0.5


@given(st.lists(st.tuples(st.sampled_from(["a", "b"]), st.sampled_from(["v0", "v1", "v2"]), st.booleans()),
                min_size=1, max_size=40))
def test_success_rate_never_nan(cells):
    table = [episode(m, v, i, s) for i, (m, v, s) in enumerate(cells)]
    for s in summaries.summarize_variants(table) + summaries.summarize_methods(table):
        assert 0.0 <= s["success_rate"] <= 1.0
        assert s["success_ci_low"] <= s["success_rate"] <= s["success_ci_high"]


def test_arm_summary():
    sweep = synthetic_sweep()
    cells = {s["arm"]: s for s in summaries.summarize_arms(sweep)}
    c = cells["cosine_k6_eps0.01"]
    assert c["episodes"] == 180 and c["k"] == 6.0 and c["eps"] == 0.01 and c["method_name"] == "cosine"
    assert c["success_ci_low"] < c["success_rate"] < c["success_ci_high"]
    assert c["intervention_rate_ci_low"] < c["intervention_rate"] < c["intervention_rate_ci_high"]
    assert c["intervention_rate"] == pytest.approx(0.08, abs=0.01)
    by_type = summaries.summarize_arms(sweep, by=("operator_type", "method_name"))
    assert len(by_type) == len(TYPES) * 3
    assert math.isnan(by_type[0]["k"])  # the cosine group mixes k values
    assert summaries.summarize_arms([]) == []


# ---------------------------------------------------------------- comparisons: per scene vs policy-only


def test_paired_hand_table():
    # 8 episodes where only the method succeeds, 1 where only policy does, 3 concordant.
    method = [True] * 8 + [False] + [True, True, False]
    policy = [False] * 8 + [True] + [True, True, False]
    (t,) = vs_policy(paired_table({"policy": policy, "cosine": method}))
    assert (t["method"], t["baseline"], t["test"], t["n_pairs"]) == ("cosine", "policy", "paired", 12)
    assert (t["mcnemar_b"], t["mcnemar_c"]) == (8, 1)
    assert t["success_p"] == pytest.approx(0.0390625)
    assert t["success_p_greater"] == pytest.approx(0.01953125)
    assert t["success_diff"] == pytest.approx(7 / 12)
    # Equal times everywhere: the time test is undefined, and says why.
    assert math.isnan(t["time_p"]) and "time test: all differences zero" in t["note"]
    assert t["time_median_diff"] == 0.0
    # One variant only: no across-variant test.
    assert math.isnan(t["variant_p_greater"]) and "variant test: n=1 < 2" in t["note"]


def test_identical_pairs_are_counted_in_the_note():
    # 7 of 10 pairs are the same episode (equal in every metric); 3 differ in time.
    table = paired_table({"policy": [True] * 10, "cosine": [True] * 10})
    for r in table:
        if r["method"] == "cosine" and r["episode"] < 3:
            r["completion_time_s"] -= 1.0
    (t,) = vs_policy(table)
    assert t["time_median_diff"] == 0.0 and not math.isnan(t["time_p"])
    assert "7 of 10 pairs identical in time (typically the human never acted)" in t["note"]
    assert "the tests compare the other 3" in t["note"]


def test_pairing_ignores_unpaired_episodes():
    table = paired_table({"policy": [False] * 5, "takeover": [True] * 5})
    table += [episode("takeover", episode=99, success=False)]  # no policy partner
    table += [episode("policy", episode=50, success=True)]  # no takeover partner
    (t,) = vs_policy(table)
    assert t["n_pairs"] == 5 and (t["n"], t["n_baseline"]) == (6, 6)
    assert (t["mcnemar_b"], t["mcnemar_c"]) == (5, 0)
    assert (t["success_rate"], t["baseline_success_rate"]) == (1.0, 0.0)


def test_pairing_is_per_variant_and_falls_back_to_unpaired():
    # Same episode index in different variants must not pair: no common episodes, so Fisher.
    (t,) = vs_policy([episode("policy", "v0", 0), episode("teleop", "v1", 0)])
    assert (t["test"], t["n_pairs"], t["success_p"]) == ("unpaired", 0, 1.0)
    assert "unpaired" in t["note"]


def test_every_non_baseline_method_is_tested_per_scene():
    table = paired_table({"policy": [True], "teleop": [True], "mine": [False]}, scene="a")
    table += paired_table({"policy": [True], "cosine": [True]}, scene="b")
    table += paired_table({"teleop": [True]}, scene="no-baseline")
    assert [(t["scene"], t["method"]) for t in vs_policy(table)] == [("a", "teleop"), ("a", "mine"), ("b", "cosine")]


def test_time_and_variant_wilcoxon():
    table = []
    for v in range(4):
        for i in range(10):
            table.append(episode("policy", f"v{v}", i, success=i < 3, time=6.0 + 0.1 * i))
            table.append(episode("blending", f"v{v}", i, success=i < 3 + v + 1, time=5.0 + 0.1 * i))
    (t,) = vs_policy(table)
    assert t["n_variants"] == 4
    assert t["time_median_diff"] == pytest.approx(-1.0)
    assert t["time_p"] < 1e-6
    # Exact one-sided signed-rank with 4 positive differences: 1/16.
    assert t["variant_p_greater"] == pytest.approx(1 / 16)
    assert t["note"] == ""


@pytest.mark.parametrize("diffs", [
    [0.1, 0.2, 0.2, -0.1, 0.0, 0.3, 0.1, -0.2],  # ties and a zero: scipy's permutation test
    [0.0, 0.0, 0.5, 0.5, 0.5],                   # zeros and one tied group
    [-0.3, -0.3, 0.1, -0.2, 0.0, -0.1, -0.1],
    [1.0, 2.0],                                  # no ties or zeros: still scipy's own exact test
    [0.4, -0.1, 0.3, 0.2, 0.2, 0.2, -0.4, 0.1, 0.0],
])
def test_signed_rank_p_matches_scipy_with_ties_and_zeros(diffs):
    d = np.array(diffs)
    for alternative in ("two-sided", "less", "greater"):
        p, why = significance.wilcoxon_p(d, alternative)
        expected = sps.wilcoxon(d, zero_method="wilcox", alternative=alternative).pvalue
        assert p == pytest.approx(expected, rel=1e-12, abs=0) and why == "", (alternative, p, expected)


def test_signed_rank_p_by_hand_and_bad_alternative():
    # |d| ranks 1.5, 1.5, 3 (two tied), all positive: only 1 of 8 sign patterns reaches the sum 6.
    assert significance.wilcoxon_p(np.array([0.1, 0.1, 0.2]), "greater") == (1 / 8, "")
    with pytest.raises(ValueError, match="alternative"):
        significance.sign_flip_p(np.array([0.1, 0.1]), "bigger")


def test_duplicate_episode_in_one_arm_is_an_error():
    table = [episode("policy"), episode("blending", alpha=0.3), episode("blending", alpha=0.7)]
    with pytest.raises(ValueError, match="twice"):
        vs_policy(table)


# ---------------------------------------------------------------- comparisons: arms vs the best arm


def test_comparisons_against_named_baseline():
    sweep = synthetic_sweep()
    out = comparisons.compare_with_baseline(sweep, baseline="policy")
    assert len(out) == len(arm_specs()) - 1 and all(c["baseline"] == "policy" for c in out)
    best = next(c for c in out if c["arm"] == "cosine_k12_eps0.01")
    assert best["test"] == "paired" and best["n_pairs"] == 30 * len(VARIANTS) * len(TYPES)
    # Nested successes: the better arm never fails where policy-only succeeds.
    assert best["mcnemar_c"] == 0 and best["mcnemar_b"] > 20
    assert best["success_p_holm"] < 1e-6 and best["cohens_h"] > 0.8
    # Intervention is higher than policy-only's zero on every pair.
    assert best["intervention_median_diff"] > 0 and best["intervention_effect"] == 1.0
    assert "variant_p_greater" not in best  # asked for by the run report only
    for c in out:  # Holm never lowers a p-value
        for m in ("success", "time", "path", "intervention"):
            assert c[f"{m}_p_holm"] >= c[f"{m}_p"] or math.isnan(c[f"{m}_p"])


def test_comparisons_best_baseline_and_errors():
    sweep = synthetic_sweep()
    out = comparisons.compare_with_baseline(sweep)  # default: vs the best arm
    assert {c["baseline"] for c in out} == {"cosine_k12_eps0.1"}  # highest success, budget aside
    assert all(c["success_diff"] <= 0 for c in out)
    assert comparisons.compare_with_baseline(sweep, baseline="nope") == []  # no group has it
    assert comparisons.compare_with_baseline([]) == []
    dup = rows_of(sweep, "policy")[:2]
    dup[1] = {**dup[0]}
    with pytest.raises(ValueError, match="twice"):
        comparisons.compare_with_baseline(dup + rows_of(sweep, "takeover"), baseline="takeover")


def test_unpaired_fallback_when_no_common_episodes():
    sweep = synthetic_sweep()
    shifted = [{**r, "seed": 8} for r in rows_of(sweep, "takeover")]  # other seed: no common random numbers
    out = comparisons.compare_with_baseline(rows_of(sweep, "policy") + shifted, baseline="policy")
    assert out[0]["test"] == "unpaired" and out[0]["n_pairs"] == 0
    direct = comparisons.unpaired_comparison(shifted, rows_of(sweep, "policy"))
    assert direct["success_p"] == pytest.approx(out[0]["success_p"]) and direct["success_p"] < 1e-6
    assert direct["intervention_effect"] == 1.0  # takeover always intervenes more
    empty = comparisons.unpaired_comparison([], rows_of(sweep, "policy"))
    assert math.isnan(empty["success_p"]) and math.isnan(empty["time_p"])


# ---------------------------------------------------------------- trends


def trend_rows(rates, method="policy", scene="lift", episodes=10):
    """Per-variant success rates at distances 0, 0.02, 0.04, ... as episode rows."""
    return [episode(method, f"v{i}", e, e < round(r * episodes), scene=scene, distance=0.02 * i)
            for i, r in enumerate(rates) for e in range(episodes)]


def per_scene(table):
    return trends.distance_trends(table, label="method", within=("scene",))


def test_trend_decreasing_with_t_approximation_beyond_eight_variants():
    rates = [0.9, 0.9, 0.8, 0.8, 0.7, 0.5, 0.6, 0.4, 0.3, 0.2]
    table = trend_rows(rates) + trend_rows([0.5, 0.4, 0.6, 0.5] * 2 + [0.5, 0.5], "other")
    t = {t["method"]: t for t in per_scene(table)}["policy"]
    expected = sps.pearsonr(0.02 * np.arange(10), rates)
    assert t["n_variants"] == 10 and t["pearson_r"] == pytest.approx(expected.statistic)
    assert t["pearson_p"] == pytest.approx(expected.pvalue) and t["pearson_p"] < 1e-3


def test_exact_correlation_p_matches_permutation_count():
    # x = 0..5 vs y = 3, 1, 2, 5, 4, 6: 74 of the 720 orderings have |r| >= the observed 0.771.
    table = [{"scene": "s", "variant": f"v{i}", "distance_m": float(i), "method": "m", "episode": e,
              "success": e < y} for i, y in enumerate((3, 1, 2, 5, 4, 6)) for e in range(6)]
    (t,) = trends.distance_trends(table)
    assert t["pearson_r"] == pytest.approx(0.7714, abs=1e-4) and t["pearson_p"] == pytest.approx(74 / 720)


def test_arm_trends():
    by_arm = {t["arm"]: t for t in trends.distance_trends(synthetic_sweep())}
    t = by_arm["cosine_k12_eps0.01"]
    assert t["n_variants"] == 3 and t["pearson_r"] < -0.9 and t["spearman_rho"] == pytest.approx(-1.0)
    # Exact permutation p: 2 of the 3! orderings are as extreme, not the t approximation's 0.
    assert t["spearman_p"] == pytest.approx(1 / 3)
    assert t["pearson_p_holm"] >= t["pearson_p"]


def test_trend_degenerate_is_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for table in [trend_rows([0.9, 0.8]), trend_rows([0.5, 0.5, 0.5]), []]:
            assert all(math.isnan(t["pearson_r"]) and math.isnan(t["pearson_p"]) for t in per_scene(table))
        flat = trends.distance_trends([r for r in synthetic_sweep() if r["variant"] == "nominal"])
    assert flat and all(math.isnan(t["pearson_r"]) and math.isnan(t["spearman_p"]) for t in flat)
    # Each n/a says why.
    assert [t["note"] for t in per_scene(trend_rows([0.9, 0.8]))] == ["2 variant(s) with a distance: a correlation needs 3"]
    assert "no trend to correlate" in per_scene(trend_rows([0.5, 0.5, 0.5]))[0]["note"]
    assert all(t["note"] == "1 variant(s) with a distance: a correlation needs 3" for t in flat)


def test_trends_are_per_scene():
    table = trend_rows([0.9, 0.8, 0.5]) + trend_rows([0.0, 0.1, 0.2], scene="other")
    by_scene = {t["scene"]: t for t in per_scene(table)}
    assert by_scene["lift"]["pearson_r"] < 0 < by_scene["other"]["pearson_r"]


def test_one_arms_bootstrap_interval_is_the_same_in_every_summary():
    # The report's table, its CSV and the recommendation summarise the same arm: one interval.
    from saps_mjx.statistics.recommendation import recommend
    from tests.sweep_helpers import synthetic_sweep

    rows = synthetic_sweep(episodes=6)
    table = {s["arm"]: s for s in summaries.summarize_arms(rows)}
    best = recommend(rows, budget=0.3)["best"]
    same = table[best["arm"]]
    assert (same["intervention_rate_ci_low"], same["intervention_rate_ci_high"]) == \
        (best["intervention_rate_ci_low"], best["intervention_rate_ci_high"])
