"""Statistics: Wilson intervals, summaries, paired McNemar/Wilcoxon tests and distance trends."""

from __future__ import annotations

import math
import warnings

import pytest
from hypothesis import given
from hypothesis import strategies as st

from saps_mjx import stats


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


# ---------------------------------------------------------------- Wilson


def test_wilson_known_values():
    low, high = stats.wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)
    assert stats.wilson_interval(0, 10)[0] == 0.0
    assert stats.wilson_interval(10, 10)[1] == 1.0
    # Wider at higher confidence.
    lo99, hi99 = stats.wilson_interval(8, 10, confidence=0.99)
    assert lo99 < low and hi99 > high


def test_wilson_empty_and_invalid():
    assert all(math.isnan(v) for v in stats.wilson_interval(0, 0))
    with pytest.raises(ValueError):
        stats.wilson_interval(11, 10)


@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_contains_estimate(kn):
    k, n = kn
    low, high = stats.wilson_interval(k, n)
    assert 0.0 <= low <= k / n <= high <= 1.0


# ---------------------------------------------------------------- summarize


def hand_table():
    rows = [
        episode("policy", "nominal", 0, True, time=4.0, intervention_rate=0.0),
        episode("policy", "nominal", 1, False, time=6.0, intervention_rate=0.0),
        episode("takeover", "nominal", 0, True, time=3.0, intervention_rate=0.2),
        episode("takeover", "nominal", 1, True, time=5.0, intervention_rate=0.4),
        episode("policy", "d0.08", 0, False, distance=0.08, variant_index=1, diverged=True),
    ]
    return rows


def test_summarize_counts_and_means():
    summary = stats.summarize(hand_table())
    assert [(s["variant"], s["method"]) for s in summary] == [
        ("nominal", "policy"), ("nominal", "takeover"), ("d0.08", "policy")]  # first appearance
    pol, tko, far = summary
    assert (pol["episodes"], pol["successes"], pol["success_rate"]) == (2, 1, 0.5)
    assert pol["completion_time_s"] == 5.0
    assert tko["success_rate"] == 1.0 and tko["success_ci_high"] == 1.0
    assert tko["intervention_rate"] == pytest.approx(0.3)
    assert (far["diverged"], far["distance_m"], far["variant_index"]) == (1, 0.08, 1)
    assert set(pol) >= {"scene", "variant", "variant_index", "distance_m", "method", "k", "eps", "alpha",
                        "episodes", "successes", "success_rate", "success_ci_low", "success_ci_high",
                        "diverged", "intervention_rate", "completion_time_s", "ee_path_m", "mean_alpha"}


def test_summarize_methods_pools_variants():
    pooled = stats.summarize_methods(hand_table())
    assert [p["method"] for p in pooled] == ["policy", "takeover"]
    pol = pooled[0]
    assert (pol["episodes"], pol["successes"], pol["diverged"], pol["variant"]) == (3, 1, 1, "all")
    assert math.isnan(pol["distance_m"])


def test_mixed_parameters_in_a_group_are_nan():
    rows = [episode("blending", alpha=0.3), episode("blending", episode=1, alpha=0.7)]
    assert math.isnan(stats.summarize(rows)[0]["alpha"])


def test_nan_times_do_not_leak():
    rows = [episode(time=float("nan")), episode(episode=1, time=4.0, success=False)]
    s = stats.summarize(rows)[0]
    assert s["completion_time_s"] == 4.0 and s["success_rate"] == 0.5


@given(st.lists(st.tuples(st.sampled_from(["a", "b"]), st.sampled_from(["v0", "v1", "v2"]), st.booleans()),
                min_size=1, max_size=40))
def test_success_rate_never_nan(cells):
    rows = [episode(m, v, i, s) for i, (m, v, s) in enumerate(cells)]
    for s in stats.summarize(rows) + stats.summarize_methods(rows):
        assert 0.0 <= s["success_rate"] <= 1.0
        assert s["success_ci_low"] <= s["success_rate"] <= s["success_ci_high"]


# ---------------------------------------------------------------- paired tests


def test_mcnemar_exact_values():
    two, one = stats.mcnemar_exact(8, 1)
    assert two == pytest.approx(0.0390625) and one == pytest.approx(0.01953125)
    assert stats.mcnemar_exact(0, 0) == (1.0, 1.0)


def test_paired_tests_hand_table():
    # 8 episodes where only the method succeeds, 1 where only policy does, 3 concordant.
    method = [True] * 8 + [False] + [True, True, False]
    policy = [False] * 8 + [True] + [True, True, False]
    (t,) = stats.paired_tests(paired_table({"policy": policy, "cosine": method}))
    assert (t["method"], t["baseline"], t["n_pairs"]) == ("cosine", "policy", 12)
    assert (t["mcnemar_b"], t["mcnemar_c"]) == (8, 1)
    assert t["mcnemar_p"] == pytest.approx(0.0390625)
    assert t["mcnemar_p_greater"] == pytest.approx(0.01953125)
    assert t["success_diff"] == pytest.approx(7 / 12)
    # Equal times everywhere: the time test is undefined, and says why.
    assert math.isnan(t["time_wilcoxon_p"]) and "zero" in t["note"]
    assert t["time_median_diff_s"] == 0.0
    # One variant only: no across-variant test.
    assert math.isnan(t["variant_wilcoxon_p_greater"])


def test_pairing_ignores_unpaired_episodes():
    rows = paired_table({"policy": [False] * 5, "takeover": [True] * 5})
    rows += [episode("takeover", episode=99, success=False)]  # no policy partner
    rows += [episode("policy", episode=50, success=True)]  # no takeover partner
    (t,) = stats.paired_tests(rows)
    assert t["n_pairs"] == 5
    assert (t["mcnemar_b"], t["mcnemar_c"]) == (5, 0)
    assert (t["success_rate"], t["baseline_success_rate"]) == (1.0, 0.0)


def test_pairing_is_per_variant():
    # Same episode index in different variants must not pair.
    rows = [episode("policy", "v0", 0), episode("teleop", "v1", 0)]
    (t,) = stats.paired_tests(rows)
    assert t["n_pairs"] == 0 and t["mcnemar_p"] == 1.0


def test_every_non_baseline_method_is_tested_per_scene():
    rows = paired_table({"policy": [True], "teleop": [True], "mine": [False]}, scene="a")
    rows += paired_table({"policy": [True], "cosine": [True]}, scene="b")
    rows += paired_table({"teleop": [True]}, scene="no-baseline")
    assert [(t["scene"], t["method"]) for t in stats.paired_tests(rows)] == [
        ("a", "teleop"), ("a", "mine"), ("b", "cosine")]


def test_time_and_variant_wilcoxon():
    rows = []
    for v in range(4):
        for i in range(10):
            rows.append(episode("policy", f"v{v}", i, success=i < 3, time=6.0 + 0.1 * i))
            rows.append(episode("blending", f"v{v}", i, success=i < 3 + v + 1, time=5.0 + 0.1 * i))
    (t,) = stats.paired_tests(rows)
    assert t["n_variants"] == 4
    assert t["time_median_diff_s"] == pytest.approx(-1.0)
    assert t["time_wilcoxon_p"] < 1e-6
    # Exact one-sided signed-rank with 4 positive differences: 1/16.
    assert t["variant_wilcoxon_p_greater"] == pytest.approx(1 / 16)
    assert t["note"] == ""


def test_duplicate_episode_in_one_arm_is_an_error():
    rows = [episode("policy"), episode("blending", alpha=0.3), episode("blending", alpha=0.7)]
    with pytest.raises(ValueError, match="twice"):
        stats.paired_tests(rows)


# ---------------------------------------------------------------- distance trend


def trend_summary(rates, method="policy"):
    return [{"scene": "lift", "method": method, "distance_m": 0.02 * i, "success_rate": r}
            for i, r in enumerate(rates)]


def test_distance_trend_decreasing():
    summary = trend_summary([0.9, 0.8, 0.5, 0.2]) + trend_summary([0.5, 0.5, 0.6, 0.5], "other")
    t = stats.distance_trend(summary, "policy")
    assert t["n_variants"] == 4 and t["r"] < -0.9 and 0.0 < t["p"] < 0.1


def test_distance_trend_degenerate_is_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for summary in [trend_summary([0.9, 0.8]), trend_summary([0.5, 0.5, 0.5]), []]:
            t = stats.distance_trend(summary, "policy")
            assert math.isnan(t["r"]) and math.isnan(t["p"])


def test_distance_trend_filters_scene():
    summary = trend_summary([0.9, 0.8, 0.5]) + [dict(s, scene="other", success_rate=0.1 * i)
                                               for i, s in enumerate(trend_summary([0, 0, 0]))]
    assert stats.distance_trend(summary, "policy", scene="lift")["r"] < 0
    assert stats.distance_trend(summary, "policy", scene="other")["r"] > 0
