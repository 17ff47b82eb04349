"""scripts/chain_human_share.py: its splits sum to the run's human share, on hand-made steps and on one
re-rolled Cosine chain episode of C5's kept run (which it must reproduce)."""

import importlib.util
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def share():
    spec = importlib.util.spec_from_file_location("chain_human_share", ROOT / "scripts" / "chain_human_share.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def made_up_episode(n=60, delay=2):
    """Engaged 10-38 (a test release at 20-24 that fails, one at 34-38 that releases), input delayed."""
    engaged = np.zeros(n, bool); engaged[10:39] = True
    testing = np.zeros(n, bool); testing[20:25] = True; testing[34:39] = True
    failed = np.zeros(n, bool); failed[25:34] = True
    on = engaged & ~testing
    active = np.concatenate([np.zeros(delay, bool), on[:-delay]])
    a_human = np.where(active[:, None], 1.0, 0.0) * np.ones((n, 7))
    return {"active": active, "engaged": engaged, "testing": testing, "test_failed": failed,
            "held_steps": np.cumsum(engaged), "a_human": a_human, "a_policy": -a_human, "alpha": np.zeros(n),
            "op_phase": np.zeros(n, int), "pol_phase": np.ones(n, int), "stage": np.zeros(n, int)}


def test_labels_sum_and_place_input_in_its_hold(share):
    s = made_up_episode()
    assert share.delay_of(s) == (2, 1.0)
    s["evidence"] = np.where(np.arange(60) == 25, 0.9, 0.1)  # the first test cut short by renewed trouble
    s["action"] = np.zeros((60, 7))  # the robot still through both tests
    s["op_stage"] = np.zeros(60, int)
    assert share.test_outcomes(s, 0.6, 0.02)[0] == {"renewed trouble, robot still (operator/policy approach/descend)": 1,
                                                 "renewed trouble, began where its subgoal moved on: no": 1,
                                                 "began where its subgoal moved on: no": 2,
                                                 "released, began where its subgoal moved on: no": 1,
                                                 "released": 1}
    labels = share.step_labels(s, 2, 10)
    parts = share.split([{"active": s["active"], "labels": labels}], "hold_part")
    assert sum(parts.values()) == pytest.approx(100 * s["active"].mean(), abs=0.05)
    # 10 steps of the minimum hold, 9 after the failed test, none in a test release or unengaged
    assert parts["first min_active_steps after onset"] == pytest.approx(100 * 10 / 60, abs=0.01)
    assert parts["after a failed test (waits for its subgoal to move on)"] == pytest.approx(100 * 9 / 60, abs=0.01)
    assert "test release" not in parts or parts["test release"] == 0
    assert share.split([{"active": s["active"], "labels": labels}], "cosine_policy_vs_operator") == \
        {"cos < 0 (opposing)": pytest.approx(100 * 19 / 60, abs=0.01)}


def test_one_rerolled_episode_reproduces_the_kept_run_and_its_splits_sum(share, monkeypatch):
    from saps_mjx.backends import mujoco_backend

    # the script widens the C engine's per-step record for its own process; give the next test the plain one
    monkeypatch.setattr(mujoco_backend, "trace_step", mujoco_backend.trace_step)
    out = share.decompose("calvin-chains-offset-while-steering", ["chain_01"], [0])
    assert out["matches_kept_run"], out["per_episode"]
    one = out["per_episode"][0]
    assert one["delay_steps_read_off"] == one["delay_steps"] and 8 <= one["min_active_steps"] <= 12
    assert out["human_share_pct"] == pytest.approx(out["kept_human_share_pct_of_these_episodes"], abs=0.01)
    for name, parts in out["splits"].items():
        assert sum(parts.values()) == pytest.approx(out["human_share_pct"], abs=0.1), name
