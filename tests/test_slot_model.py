"""scripts/slot_model.py: the streamed schedule it replays, and its prediction's two ends (more
slots: cheaper waves, a longer drain)."""

import numpy as np

from tests.helpers import load_script

slot_model = load_script("slot_model")


def test_equal_episodes_take_whole_waves_of_calls():
    slots, segment = 4, 12
    calls, live = slot_model.streamed_segments(np.full(3 * slots, 24), slots, segment)
    assert (calls, live) == (3 * 2, 3 * slots * 24)  # three waves of two calls, every step live
    # an episode one step over a segment holds its slot to the end of the next call
    assert slot_model.streamed_segments(np.array([13]), 1, segment) == (2, 13)


def test_a_freed_slot_takes_the_next_episode_at_once():
    # slot 0 runs 12 + 12 steps while slot 1 runs one episode of 24: two calls, not three
    assert slot_model.streamed_segments(np.array([12, 24, 12]), 2, 12) == (2, 48)


def test_the_drain_outweighs_cheaper_waves_at_too_many_slots():
    lengths = np.full(1000, 120)
    cost = lambda slots: slot_model.predicted_rollout(lengths, slots, 240, 10, fixed_ms=4.0, per_slot_ms=0.001)
    few, some, all_at_once, too_many = cost(10), cost(100), cost(1000), cost(4000)
    assert few["seconds"] > some["seconds"] > all_at_once["seconds"]  # the fixed cost shared by more slots
    assert too_many["seconds"] > all_at_once["seconds"]  # idle slots cost their share
    assert all_at_once["live_share"] == 1.0 and too_many["live_share"] == 0.25


def test_lengths_come_in_grid_order():
    rows = [{"variant_index": v, "method": m, "episode": e, "steps": s}
            for v, m, e, s in [(1, "a", 0, 5), (0, "b", 1, 4), (0, "b", 0, 3), (0, "a", 0, 2)]]
    assert slot_model.grid_order_lengths(rows).tolist() == [2, 3, 4, 5]
