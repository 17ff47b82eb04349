"""scripts/steered_episode_steps.py: the per-step readings its task_mugs mechanisms and intervention
numbers rest on, on hand-made episodes (no physics)."""

import numpy as np
import pytest

from tests.helpers import load_script

steps = load_script("steered_episode_steps")


def test_stretches_are_the_runs_of_true_with_their_start_and_length():
    assert steps.stretches(np.array([0, 1, 1, 0, 1, 0, 0, 1, 1, 1], bool)) == [(1, 2), (4, 1), (7, 3)]
    assert steps.stretches(np.zeros(4, bool)) == []
    assert steps.stretches(np.ones(3, bool)) == [(0, 3)]


def test_the_operator_restores_only_when_it_works_on_an_earlier_stage_than_the_one_it_was_given():
    # step 3: the task moved on to stage 1 at the end of step 2's physics, and the operator's stage
    # of step 3 is that stage; at step 5 it goes back to stage 0 while the task is at stage 1
    ep = {"stage": np.array([0, 0, 1, 1, 1, 1, 1]), "op_stage": np.array([0, 0, 0, 1, 1, 0, 0])}
    np.testing.assert_array_equal(steps.restoring_steps(ep), [False, False, False, False, False, True, True])


def test_an_object_rests_on_a_place_inside_its_region_and_low_only():
    target, half = np.array([0.56, -0.06, 0.01]), np.array([0.035, 0.035])
    positions = np.array([[0.56, -0.06, 0.045], [0.56, -0.10, 0.045], [0.56, -0.06, 0.12], [0.59, -0.03, 0.05]])
    np.testing.assert_array_equal(steps.resting_on(positions, target, half, 0.035), [True, False, False, True])


def test_cosine_is_zero_where_either_command_is_zero_as_the_rule_defines_it():
    a = np.array([[1.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]])
    b = np.array([[2.0, 0, 0], [-1.0, 1.0, 0], [1.0, 0, 0]])
    np.testing.assert_allclose(steps.cosine(a, b), [1.0, -np.sqrt(0.5), 0.0])


def _summary(**kw):
    base = {"success": False, "first_stage_done_at": 150, "first_undone_at": 300, "yellow_on_first_plate_at_end": False,
            "first_holds_at_end": False, "end_operator_stage": 1}
    return base | kw


@pytest.mark.parametrize("summary, mechanism", [
    (_summary(success=True), "success"),
    (_summary(first_stage_done_at=None), "stage 0 never finished"),
    (_summary(yellow_on_first_plate_at_end=True, first_holds_at_end=True),
     "both mugs on the first mug's plate at the end (the yellow one where the memorised row puts it)"),
    (_summary(yellow_on_first_plate_at_end=True, first_holds_at_end=True, first_undone_at=None),
     "both mugs on the first mug's plate at the end (the yellow one where the memorised row puts it)"),
    (_summary(end_operator_stage=0), "the first mug off its plate at the end, the operator restoring it"),
    (_summary(first_undone_at=None), "stage 1 not finished, the first mug in place throughout"),
    (_summary(), "other"),
])
def test_each_failed_task_mugs_episode_gets_the_mechanism_its_summary_shows(summary, mechanism):
    assert steps.mugs_mechanism(summary) == mechanism


def _episode(n, input_steps, success):
    inp = np.zeros(n, bool)
    inp[:input_steps] = True
    return {"input": inp, "engaged": inp.copy(), "testing": np.zeros(n, bool),
            "a_human": np.tile([0.1, 0, 0, 0, 0, 0, 0], (n, 1)), "a_policy": np.tile([0.1, 0, 0, 0, 0, 0, 0], (n, 1)),
            "alpha": np.ones(n), "op_stage": np.zeros(n), "op_phase": np.zeros(n), "memorised": np.zeros(n, bool),
            "stage": np.full(n, 1 if success else 0)}


def test_the_operators_input_is_the_papers_activity_test_on_its_delivered_command():
    a_human = np.zeros((3, 7))
    a_human[0, 2], a_human[1, 2], a_human[2, 6] = 0.1, 0.0005, 1.0  # a push, below eps, the gripper alone
    np.testing.assert_array_equal(steps.human_input(a_human), [True, False, False])


def test_the_intervention_rate_is_the_mean_of_each_episodes_share_over_the_steps_it_acted():
    # a finished episode's last recorded step saw its success and did not act (the controller's live steps)
    eps = [_episode(100, 10, True), _episode(400, 200, False)]
    numbers = steps.intervention_numbers(eps, 1, np.array([False]))
    assert numbers["all"]["intervention_rate"] == pytest.approx((10 / 99 + 0.5) / 2, abs=1e-3)
    assert numbers["all"]["input_share_of_steps"] == pytest.approx(210 / 499, abs=1e-3)
    assert numbers["successes"]["episodes"] == 1 and numbers["failures"]["intervention_rate"] == pytest.approx(0.5)
    assert numbers["all"]["hands_on_onsets_per_episode"] == 1 and numbers["all"]["cos_mean"] == pytest.approx(1.0)
