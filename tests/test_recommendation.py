"""The Pareto front and the pre-screening recommendation on a sweep with known answers."""

from __future__ import annotations

import math

import pytest

from saps_mjx.statistics import recommendation
from tests.sweep_helpers import K_VALUES, TYPES, arm_specs, rows_of, synthetic_sweep


def test_pareto_front_small_example():
    pts = [
        {"arm": "a", "success_rate": 0.9, "intervention_rate": 0.5},
        {"arm": "b", "success_rate": 0.8, "intervention_rate": 0.2},
        {"arm": "c", "success_rate": 0.7, "intervention_rate": 0.3},  # dominated by b
        {"arm": "d", "success_rate": 0.5, "intervention_rate": 0.0},
        {"arm": "e", "success_rate": 0.5, "intervention_rate": 0.1},  # dominated by d (tie on success)
        {"arm": "f", "success_rate": math.nan, "intervention_rate": 0.0},  # undefined: left out
    ]
    assert [p["arm"] for p in recommendation.pareto_front(pts)] == ["d", "b", "a"]
    # With time as a third objective, c survives by being fastest.
    for p, t in zip(pts, (5.0, 5.0, 1.0, 5.0, 5.0, 5.0)):
        p["completion_time_s"] = t
    front = recommendation.pareto_front(pts, minimise=("intervention_rate", "completion_time_s"))
    assert [p["arm"] for p in front] == ["d", "b", "c", "a"]
    assert recommendation.pareto_front([]) == []
    with pytest.raises(ValueError, match="objective"):
        recommendation.pareto_front(pts, maximise=(), minimise=())


# ---------------------------------------------------------------- recommendation


def test_recommend_picks_known_best_within_budget():
    rows = synthetic_sweep()
    rec = recommendation.recommend(rows, budget=0.3)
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
    rec = recommendation.recommend(rows, budget=0.3)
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
    rec = recommendation.recommend(rows, budget=0.6)
    assert rec["best"]["arm"] == "cosine_k12_eps0.1" and rec["over_budget"] == []
    rec0 = recommendation.recommend(rows, budget=0.0)
    assert rec0["within_budget"] == ["policy"] and rec0["best"]["arm"] == "policy"


def test_recommend_robustness_across_operator_types():
    rows = synthetic_sweep()
    rec = recommendation.recommend(rows, budget=0.3)
    assert [t["operator_type"] for t in rec["by_operator_type"]] == list(TYPES)
    assert all(t["overall_best_indistinguishable"] for t in rec["by_operator_type"])
    assert rec["robust"] is True
    # Make the recommended arm hand over too often for novices only: it is over budget there.
    skewed = [{**r, "intervention_rate": 0.5} if r["method"] == "cosine_k12_eps0.01" and r["operator_type"] == "novice"
              else r for r in rows]
    rec = recommendation.recommend(skewed, budget=0.3)
    novice = next(t for t in rec["by_operator_type"] if t["operator_type"] == "novice")
    assert not novice["overall_best_within_budget"] and not novice["overall_best_indistinguishable"]
    assert rec["robust"] is False


def test_recommend_degenerate_inputs_give_nan_not_exceptions():
    empty = recommendation.recommend([], budget=0.3)
    assert empty["best"] is None and empty["indistinguishable"] == [] and empty["robust"] is None
    rows = synthetic_sweep(episodes=3)
    none_fit = recommendation.recommend([r for r in rows if r["method"] == "takeover"], budget=0.1)
    assert none_fit["best"] is None and none_fit["over_budget"] == ["takeover"]
    one = recommendation.recommend(rows_of(rows, "policy")[:1], budget=0.3)
    assert one["best"]["arm"] == "policy" and math.isnan(one["indistinguishable"][0]["success_p_holm"])
    nan_inter = [{**r, "intervention_rate": math.nan} for r in rows_of(rows, "policy")]
    assert recommendation.recommend(nan_inter, budget=1.0)["best"] is None


@pytest.mark.parametrize("budget", [-0.1, 1.5, math.nan, "0.3", None])
def test_bad_budget_is_a_one_line_value_error(budget):
    with pytest.raises(ValueError, match=r"^budget: .*\[0, 1\]") as err:
        recommendation.recommend(synthetic_sweep(episodes=2), budget=budget)
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------- what the episodes decide


def test_episodes_to_separate_matches_the_textbook_and_grows_as_the_gap_shrinks():
    from saps_mjx.statistics.power import episodes_to_separate

    assert episodes_to_separate(0.6, 0.4) == 97  # Fleiss' table: 0.6 vs 0.4, two-sided 5%, 80% power
    assert episodes_to_separate(0.9, 0.85) > episodes_to_separate(0.9, 0.7) > 0
    assert episodes_to_separate(0.5, 0.5) is None
    # at the extremes, never fewer than the exact paired test can decide on: 6 discordant pairs at 5%
    assert episodes_to_separate(1.0, 0.0) == 6 and episodes_to_separate(1.0, 0.5) == 12
    with pytest.raises(ValueError, match="alpha and power"):
        episodes_to_separate(0.5, 0.6, alpha=0.0)


def test_a_conclusion_that_cannot_decide_says_so_and_how_many_episodes_would():
    from saps_mjx.reports.conclusion import conclusion

    few = recommendation.recommend(synthetic_sweep(episodes=3, types=("expert",)), budget=0.3)
    assert len(few["indistinguishable"]) > 1 and few["separation"]["runner_up"]["episodes_needed"] > 3
    text = conclusion(few)
    assert text.startswith(f"These {len(few['indistinguishable'])} arms cannot be told apart at 9 episodes per arm")  # 3 variants x 3
    assert "episodes per arm would separate it from" in text and "Try" not in text
    many = recommendation.recommend(synthetic_sweep(episodes=3, types=("expert",)), budget=0.0)
    assert conclusion(many).startswith("Try `policy`")  # only the policy alone stays within a zero budget
    none = {**few, "best": None}
    assert "recommend nothing" in conclusion(none)


def test_the_policy_alone_among_the_indistinguishable_is_named():
    from saps_mjx.reports.conclusion import conclusion

    rows = [r for r in synthetic_sweep(episodes=2, types=("expert",)) if r["variant"] == "nominal"]
    rec = recommendation.recommend(rows, budget=0.3)
    assert any(d["arm"] == "policy" for d in rec["indistinguishable"])
    assert not rec["separation"]["policy"]["distinguishable"]
    assert "It cannot be told from the policy alone." in conclusion(rec)
