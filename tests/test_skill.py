"""A score that can fail: proper scores, skill against null models, equivalence, the corrected gate's
false-failure rate and decisions under resampling (synthetic numbers and the paper's tables, no physics)."""

import math
import pathlib

import numpy as np
import pytest
from scipy import stats

from saps_mjx.analyses import claims_check as cc
from saps_mjx.experiments.claims import libero_pro_cells
from saps_mjx.core.errors import UserError
from saps_mjx.statistics import skill as sk
from saps_mjx.statistics.accuracy import Cell, decision_agreement
from saps_mjx.statistics.significance import holm

ROOT = pathlib.Path(__file__).resolve().parents[1]
FITTED = ROOT / "experiments/calibrations/fitted"


# ---- proper scores ---------------------------------------------------------------------------------
@pytest.mark.parametrize("n, a, b", [(25, 1, 1), (25, 24.5, 1.5), (50, 3.2, 40.0), (1, 2, 2)])
def test_the_beta_binomial_is_a_normalised_pmf(n, a, b):
    pmf = np.exp(sk.beta_binomial_log_pmf(np.arange(n + 1), n, a, b))
    assert pmf.sum() == pytest.approx(1.0, abs=1e-12) and (pmf >= 0).all()
    # the uniform prior updated by 0 episodes predicts every count alike
    assert np.exp(sk.beta_binomial_log_pmf(np.arange(n + 1), n, 1, 1)) == pytest.approx(np.full(n + 1, 1 / (n + 1)))


def test_the_intervention_score_is_a_probability_over_the_printed_values():
    # every value the study could print (0.1-point steps) gets a probability; together they are all of it
    grid = np.round(np.arange(0, 1.0005, 0.001), 3)
    mass = np.exp([sk.mean_log_probability(y, 25, 0.3, 0.1, 25, decimals=1) for y in grid])
    assert mass.sum() == pytest.approx(1.0, abs=1e-3) and mass.max() < 1
    assert sk.mean_log_probability(0.30, 25, 0.30, 0.1, 25) > sk.mean_log_probability(0.30, 25, 0.45, 0.1, 25)


def test_a_reported_rate_is_scored_over_the_counts_it_can_stand_for():
    assert sk.consistent_counts(0.96, 25) == (24,) and sk.consistent_counts(0.34, 25) == ()
    assert sk.study_counts(0.34, 25) == (8, 9) and sk.consistent_counts(0.879, 140) == (123,)
    table_a3 = [c.value for c in libero_pro_cells() if c.metric == "success_rate"]
    assert sk.implied_n(table_a3, 25) == 50      # every value a multiple of 2%: n = 25 cannot give them
    assert sk.implied_n([0.229, 0.879, 0.90], 140) == 140
    assert sk.table_decimals([0.06, 0.281]) == 1   # Table A4's 6.0% prints its trailing zero


# ---- skill against the nulls -------------------------------------------------------------------------
def paper_cells(predict, n_predicted: int = 25):
    """Table A3/A4's outcome cells with ``predict(study cell)`` as the simulation's value."""
    study = libero_pro_cells()
    cells = [Cell(s.task, s.method, s.metric, predict(s), n_predicted, s.value, s.n, 0.1, s.sd or math.nan)
             for s in study if s.role == "outcome"]
    return cells, cc.teleop_inputs(study)


def test_the_nulls_beat_a_broken_simulator_and_lose_to_a_right_one():
    broken, teleop = paper_cells(lambda s: 1 - s.value)          # success and intervention turned inside out
    acc = cc.score_cells(broken, [], teleop, 0.3)
    for metric in ("success_rate", "intervention_rate"):
        assert acc["skill"][metric]["mae"]["skill"] < 0 and acc["skill"][metric]["log_score"]["skill"] < 0
    right, _ = paper_cells(lambda s: s.value, n_predicted=250)   # the study's own numbers, well measured
    acc = cc.score_cells(right, [], teleop, 0.3)
    for metric in ("success_rate", "intervention_rate"):
        assert acc["skill"][metric]["mae"]["skill"] == pytest.approx(1.0)
        assert acc["skill"][metric]["log_score"]["skill"] > 0
    assert acc["skill"]["success_rate"]["mae"]["best_null"] in ("teleop_task", "teleop_pooled")
    row = acc["cells"][0]
    assert {"null_teleop_task", "null_teleop_pooled", "skill_mae", "equivalent", "inside_study_interval"} <= set(row)


def test_a_study_without_teleoperation_takes_its_operators_other_study():
    policy_only = [c for c in libero_pro_cells() if c.method == "policy"]
    assert cc.teleop_inputs(policy_only)["pooled"] is None  # no teleoperation, and no other study of its operator
    from saps_mjx.experiments.claims import libero_distance_cells

    teleop = cc.teleop_inputs(libero_distance_cells(("a", "b")))
    assert teleop["carried_from"] == "libero_pro.success.teleop" and teleop["pooled"] == pytest.approx((0.988, 25))


def test_skill_is_against_the_best_null():
    assert sk.skill(0.2, {"a": 0.05, "b": 0.4}) == (pytest.approx(-3.0), "a")
    assert sk.skill(0.0, {"a": 0.0}) == (0.0, "a") and sk.skill(0.1, {"a": 0.0})[0] == -math.inf
    assert math.isnan(sk.skill(0.1, {})[0])


# ---- agreement that can fail --------------------------------------------------------------------------
def test_tost_rejects_a_far_prediction_and_accepts_a_close_one_with_large_n():
    assert sk.rate_equivalence(0.60, 2000, 0.90, 2000, 0.10)[1] is False
    assert sk.rate_equivalence(0.91, 2000, 0.90, 2000, 0.10)[1] is True
    assert sk.rate_equivalence(0.91, 25, 0.90, 25, 0.10)[1] is False   # too few episodes to show it
    assert sk.mean_equivalence(0.31, 0.1, 500, 0.30, 0.1, 500, 0.10)[1] is True
    assert sk.mean_equivalence(0.55, 0.1, 500, 0.30, 0.1, 500, 0.10)[1] is False
    # "the interval holds 0" rewards noise: a far-off prediction from few episodes is not rejected
    far = Cell("t", "m", "success_rate", 0.75, 4, 0.96, 25)
    assert far.covered and not sk.rate_equivalence(0.75, 4, 0.96, 25, 0.10)[1]


def test_inside_the_studys_interval():
    assert sk.inside_rate_interval(1.0, 1.0, 25) and not sk.inside_rate_interval(0.5, 0.96, 25)
    assert sk.inside_mean_interval(0.31, 0.30, 0.1, 25) and not sk.inside_mean_interval(0.45, 0.30, 0.1, 25)


# ---- the gate ---------------------------------------------------------------------------------------
def test_holm_rejections_are_holms_adjusted_p_values():
    p = np.random.default_rng(1).uniform(0, 0.1, (50, 8))
    assert (sk.holm_reject(p) == (np.array([holm(row) for row in p]) <= 0.05)).all()


def test_a_perfect_simulator_passes_the_corrected_gate_and_fails_the_old_one():
    rates, n = [0.5] * 20, [200] * 20  # 20 inputs, as LIBERO-PRO's
    passes = 1 - sk.gate_false_failure_rate(rates, n, n, 0.10, draws=2000, seed=7)
    assert 0.9 <= passes <= 1.0
    assert 0.55 <= sk.gate_false_failure_rate(rates, n, n, 0.10, corrected=False, draws=2000, seed=7) <= 0.75
    # the paper's own inputs (Table A3's policy and teleoperation) at n = 25
    inputs = [c.value for c in libero_pro_cells() if c.role.startswith("input-") and c.metric == "success_rate"]
    assert 1 - sk.gate_false_failure_rate(inputs, [25] * 20, [25] * 20, 0.10, draws=2000, seed=7) >= 0.9


def test_the_gate_fails_only_significant_differences_beyond_the_margin():
    row = lambda task, sim, study, n: {"task": task, "method": "policy", "metric": "success_rate",
                                       "simulated": sim, "n": n, "study": study, "n_study": n}
    gate = cc.gate_verdict([row("far", 0.70, 0.30, 400), row("small", 0.35, 0.30, 4000), row("ok", 0.30, 0.30, 400)])
    assert gate["failed"] == ["policy success_rate on far"] and not gate["passed"]
    assert gate["failures"][0]["beyond_margin"] == pytest.approx(0.30)
    assert gate["failed_uncorrected"] == ["policy success_rate on far", "policy success_rate on small"]
    assert gate["false_failure_rate"]["corrected"] <= gate["false_failure_rate"]["uncorrected"]


# ---- decisions --------------------------------------------------------------------------------------
def decision_cells(sim: dict, study: dict, n: int = 25, tasks=("t",)):
    return [Cell(t, m, metric, sim[m][i], n, study[m][i], n, 0.05, 0.05)
            for t in tasks for m in study for i, metric in enumerate(("success_rate", "intervention_rate"))]


def test_none_vs_none_is_not_agreement():
    d = decision_agreement({"a": 0.9}, {"a": 0.5}, {"a": 0.9}, {"a": 0.6}, 25, 0.3)
    assert (d["recommended"], d["study_best"], d["agrees"], d["same_pick"], d["none_both"]) == (None, None, False,
                                                                                                False, True)
    summary = cc.decision_summary(decision_cells({"a": (0.9, 0.5)}, {"a": (0.9, 0.6)}, tasks=("t", "u")), 0.3,
                                  budgets=())
    assert (summary["tasks_agreeing"], summary["tasks_same_pick"], summary["tasks_none_both"]) == (0, 0, 2)


def test_a_decision_has_a_probability_and_the_always_x_nulls_beside_it():
    clear = {"takeover": (0.95, 0.10), "cosine": (0.50, 0.10)}
    d = cc.decision_summary(decision_cells(clear, clear, n=400), 0.3, budgets=(1.0,))
    assert d["pooled"]["same_pick"] and d["pooled"]["p_agree"] > 0.99
    assert d["nulls"]["always takeover"]["p_pooled_agree"] > 0.99 and d["nulls"]["always cosine"]["p_pooled_agree"] < 0.01
    assert d["by_budget"][0]["budget"] == 1.0


def test_a_pick_that_rests_on_noise_at_the_budget_says_so():
    # the paper's LIBERO-PRO means: Cosine's 30.01% is one hundredth of a point over the 30% budget
    study = {"takeover": (0.932, 0.117), "blending": (0.926, 0.108), "cosine": (0.974, 0.3001)}
    d = cc.decision_summary(decision_cells(study, study, tasks=("a", "b")), 0.3, budgets=())
    assert d["pooled"]["study_best"] == "takeover" and d["pooled"]["study_best_within_noise"] == ["cosine", "takeover"]
    assert 0.2 < d["pooled"]["p_study"]["cosine"] < 0.8


# ---- re-scoring a shipped folder ----------------------------------------------------------------------
def test_rescoring_a_shipped_folder_keeps_its_old_numbers_and_adds_the_new():
    import csv

    folder = FITTED / "libero-pro-human"
    result = cc.rescore(folder, libero_pro_cells())
    with open(folder / "cells.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for metric in ("success_rate", "intervention_rate"):
        mine = [r for r in rows if r["metric"] == metric]
        assert result["old"]["not_rejected"][metric] == sum(r["covered"] in ("1", "True") for r in mine)
        assert result["old"]["mae"][metric] == pytest.approx(np.mean([abs(float(r["predicted"]) - float(r["study"]))
                                                                      for r in mine]))
    acc = result["accuracy"]
    assert set(acc["skill"]) == {"success_rate", "intervention_rate"} and len(acc["readings"]) == 2
    assert result["gate"]["inputs"] and len(result["gate_readings"]) == 2
    assert acc["readings"][1]["label"].startswith("n = 50")


# ---- what a perfect simulator would score --------------------------------------------------------
@pytest.mark.parametrize("study,n,m", [(0.96, 25, 25), (0.98, 25, 25), (0.5, 50, 100), (1.0, 25, 40)])
def test_the_log_scores_of_every_count_at_once_are_the_scalar_scores(study, n, m):
    many = sk.rate_log_probabilities(study, n, np.arange(m + 1), m)
    one = [sk.rate_log_probability(study, n, k / m, m) for k in range(m + 1)]
    np.testing.assert_allclose(many, one, rtol=0, atol=1e-10)


def test_a_perfect_simulators_expected_error_is_the_exact_sum_over_its_counts():
    # one cell, 1 of 2 reported, 3 simulated episodes: the count is beta-binomial(3, 1.5, 1.5)
    r = sk.perfect_simulator([0.5], 2, [3], null_mae=0.5, null_log_loss=10.0)
    pmf = stats.betabinom.pmf(np.arange(4), 3, 1.5, 1.5)
    assert r["mae"] == pytest.approx(float(pmf @ np.abs(np.arange(4) / 3 - 0.5)))
    # its error is at most 0.5 here, so it never loses to a null of 0.5 and the loss of a null of 10
    assert r["beats_null_log_score"] == 1.0 and r["n_predicted"] == [3]


def test_more_simulated_episodes_bring_a_perfect_simulator_closer_to_the_study():
    study = [0.96, 0.9, 0.88, 1.0, 0.94, 0.92] * 5
    few, many = (sk.perfect_simulator(study, 50, [m] * 30, null_mae=0.045, null_log_loss=2.0) for m in (25, 400))
    assert many["mae"] < few["mae"]
    assert many["beats_null_mae"] > few["beats_null_mae"]
    assert many["mae_range"][1] - many["mae_range"][0] < few["mae_range"][1] - few["mae_range"][0]


def test_a_model_far_from_the_study_is_told_from_a_perfect_one_and_one_near_it_is_not():
    study = [0.96, 0.9, 0.88, 1.0, 0.94, 0.92] * 5
    perfect = sk.perfect_simulator(study, 25, [25] * 30, 0.05, 2.0)
    far = sk.perfect_simulator(study, 25, [25] * 30, 0.05, 2.0, model_mae=0.15)
    near = sk.perfect_simulator(study, 25, [25] * 30, 0.05, 2.0, model_mae=perfect["mae"])
    assert far["p_model_mae"] < 0.01 < 0.3 < near["p_model_mae"]
    assert math.isnan(perfect["p_model_mae"])
    assert sk.perfect_simulator(study, 25, [25] * 30, 0.05, 2.0, seed=3) == \
        sk.perfect_simulator(study, 25, [25] * 30, 0.05, 2.0, seed=3)


def test_a_perfect_simulator_needs_one_count_per_cell():
    with pytest.raises(UserError, match="n_predicted"):
        sk.perfect_simulator([0.5, 0.6], 25, [25], 0.05, 2.0)
    with pytest.raises(UserError, match="n_predicted: must be positive"):
        sk.perfect_simulator([0.5], 25, [0], 0.05, 2.0)


def test_the_shipped_libero_pro_scores_say_what_a_perfect_simulator_would_score():
    from saps_mjx.experiments.claims import study_cells_of

    scores = {name: cc.rescore(FITTED / name, study_cells_of(FITTED / name))["accuracy"]["skill"]["success_rate"]
              for name in ("libero-pro-human", "libero-pro-human-goal-choice-5")}
    scripted, g5 = (scores[k]["perfect_simulator"] for k in ("libero-pro-human", "libero-pro-human-goal-choice-5"))
    # the same cells and nulls, so the same reach; at 25 episodes a cell it beats the rule of thumb about half the time
    assert scripted["mae"] == g5["mae"] and 0.2 < g5["beats_null_mae"] < 0.8
    assert scripted["p_model_mae"] < 0.01 < g5["p_model_mae"]
    from saps_mjx.reports.claims_report import skill_markdown

    g5_report = skill_markdown(cc.rescore(FITTED / "libero-pro-human-goal-choice-5",
                                          study_cells_of(FITTED / "libero-pro-human-goal-choice-5"))["accuracy"])
    assert f"errs at least as much as this model with chance {g5['p_model_mae']:.2f}" in g5_report
