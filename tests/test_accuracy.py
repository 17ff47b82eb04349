"""The accuracy a reviewer asks for: intervals of a difference that count both sides' n, coverage,
rank agreement and decision agreement (synthetic numbers, no physics)."""

import math

import pytest

from saps_mjx.statistics.accuracy import (Cell, best_within_budget, coverage, decision_agreement,
                                          mean_absolute_error, mean_difference_interval, rank_agreement,
                                          rate_difference_interval)


@pytest.mark.parametrize("counts, expected", [((56, 70, 48, 80), (0.0524, 0.3339)),   # Newcombe 1998, Table II (a)
                                              ((9, 10, 3, 10), (0.1705, 0.8090))])    # (b)
def test_the_rate_difference_interval_is_newcombes_method_10(counts, expected):
    lo, hi = rate_difference_interval(*counts)
    assert (round(lo, 4), round(hi, 4)) == expected


def test_both_sides_n_widen_the_interval():
    narrow = rate_difference_interval(230, 250, 232, 250)
    wide = rate_difference_interval(23, 25, 23, 25)
    assert wide[0] < narrow[0] and wide[1] > narrow[1]
    lo, hi = mean_difference_interval(0.3, 0.1, 25, 0.3, 0.1, 25)
    assert lo < 0 < hi and math.isclose(-lo, hi)


def test_coverage_counts_cells_inside_the_studys_interval():
    far_off = Cell("t", "blending", "success_rate", 0.25, 25, 0.926, 25)   # 25% against people's 92.6%
    close = Cell("t", "cosine", "success_rate", 0.92, 25, 0.974, 25)
    spread = Cell("t", "cosine", "intervention_rate", 0.35, 25, 0.30, 25, predicted_sd=0.1, study_sd=0.12)
    assert (far_off.covered, close.covered, spread.covered) == (False, True, True)
    assert coverage([far_off, close, spread]) == pytest.approx(2 / 3)
    assert mean_absolute_error([far_off, close]) == pytest.approx((0.676 + 0.054) / 2)
    assert math.isnan(coverage([]))


def test_rank_agreement_is_kendalls_tau_and_undefined_without_an_order():
    study = {"policy": 0.15, "blending": 0.926, "cosine": 0.974}
    assert rank_agreement({"policy": 0.1, "blending": 0.5, "cosine": 0.8}, study) == pytest.approx(1.0)
    assert rank_agreement({"policy": 0.8, "blending": 0.5, "cosine": 0.1}, study) == pytest.approx(-1.0)
    assert math.isnan(rank_agreement({"policy": 0.5, "blending": 0.5, "cosine": 0.5}, study))


def test_decision_agreement_accepts_a_method_the_study_cannot_tell_from_its_best():
    study_s, study_i = {"takeover": 0.932, "blending": 0.926, "cosine": 0.974}, \
        {"takeover": 0.117, "blending": 0.108, "cosine": 0.30}
    assert best_within_budget(study_s, study_i, 0.3) == "cosine"
    # the pre-screen picks takeover: 93.2% vs 97.4% at n = 25 each cannot be told apart
    d = decision_agreement({"takeover": 0.8, "blending": 0.3, "cosine": 0.6}, {"takeover": 0.2, "blending": 0.2,
                           "cosine": 0.5}, study_s, study_i, 25, 0.3)
    assert (d["recommended"], d["study_best"], d["agrees"], d["indistinguishable"]) == ("takeover", "cosine", True, True)
    # a pick the study separates from its best is a disagreement
    low = {"takeover": 0.5, "blending": 0.9, "cosine": 0.97}
    d = decision_agreement({"takeover": 0.1, "blending": 0.9, "cosine": 0.2}, {"takeover": 0.1, "blending": 0.1,
                           "cosine": 0.1}, low, study_i, 250, 0.3)
    assert not d["agrees"]


def test_the_pooled_decision_is_checked_at_every_budget():
    from saps_mjx.analyses.claims_check import DECISION_BUDGETS, pooled_decision

    # The study (the paper's LIBERO-PRO means) and a pre-screen that gets Cosine's success low.
    study = {"takeover": (0.932, 0.117), "blending": (0.926, 0.108), "cosine": (0.974, 0.3001)}  # just over 30%
    sim = {"takeover": (0.94, 0.24), "blending": (0.56, 0.54), "cosine": (0.87, 0.40)}
    cells = [Cell("t", m, metric, sim[m][i], 250, study[m][i], 250)
             for m in study for i, metric in enumerate(("success_rate", "intervention_rate"))]
    verdicts = {b: pooled_decision(cells, b) for b in DECISION_BUDGETS}
    assert (verdicts[0.3]["recommended"], verdicts[0.3]["agrees"]) == ("takeover", True)
    # With no budget the study's best is Cosine, which 250 episodes tell apart from Takeover.
    assert (verdicts[1.0]["recommended"], verdicts[1.0]["study_best"], verdicts[1.0]["agrees"]) == \
        ("takeover", "cosine", False)
