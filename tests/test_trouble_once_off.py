"""C6's ``trouble_once_off`` (experiments/revision-log.md): renewed trouble ends a test release only once
the operator's hand is off at the robot, ``settle_steps`` into the test; off, the block is as it was.

The block alone (:func:`saps_mjx.operators.blocks.progress_hysteresis`), on hand-made states: no rollout."""

import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.operators import blocks as m
from saps_mjx.operators.composable import ComposableParams

SETTLE = 4  # the operator's reaction delay, control steps
KW = dict(rate=1.0, on_threshold=0.6, min_active_steps=3, test_steps=4, release_speed=0.02, region_m=0.04,
          tolerance=0.0, dt=0.05, settle_steps=SETTLE)
TARGET = jnp.zeros(3)
FAR = jnp.asarray([0.5, 0.0, 0.0])


def engaged_state(test_steps: int, *, evidence=0.0, failed=False) -> m.TriggerState:
    """An engaged operator ``test_steps`` steps into a test release (0: engaged, not testing)."""
    return m.trigger_init().replace(evidence=jnp.float32(evidence), active=jnp.bool_(True),
                                    active_steps=jnp.int32(12), test_steps=jnp.int32(test_steps),
                                    test_start=jnp.asarray([0.5, 0.0, 0.0]), test_failed=jnp.bool_(failed))


def step(state, evidence_now, pos=FAR, **extra):
    return m.progress_hysteresis(state, jnp.float32(evidence_now), target=TARGET, pos=jnp.asarray(pos),
                                 **KW, **extra)


def same(a, b):
    for x, y in zip(jnp.atleast_1d(a[1]).tolist() + jnp.atleast_1d(a[2]).tolist(),
                    jnp.atleast_1d(b[1]).tolist() + jnp.atleast_1d(b[2]).tolist()):
        assert x == y
    for f in ("evidence", "active", "active_steps", "still_steps", "test_steps", "test_start", "test_failed"):
        np.testing.assert_array_equal(np.asarray(getattr(a[0], f)), np.asarray(getattr(b[0], f)), err_msg=f)


STATES = [
    (m.trigger_init(), 0.9, FAR, {}),                           # onset
    (engaged_state(0), 0.0, FAR, {"can_test": True}),           # a test begins
    (engaged_state(2, evidence=0.9), 0.9, FAR, {}),             # trouble within the settle
    (engaged_state(SETTLE), 0.9, FAR, {}),                      # trouble at the hand-off step
    (engaged_state(SETTLE + 2, evidence=0.9), 0.9, FAR, {}),    # trouble while it watches
    (engaged_state(SETTLE + 4), 0.0, [0.49, 0.0, 0.0], {}),     # a test's end, no progress
    (engaged_state(SETTLE + 4), 0.0, [0.45, 0.0, 0.0], {}),     # a test's end, progress: released
    (engaged_state(2, evidence=0.9), 0.9, FAR, {"force": True}),  # teleoperation
    (engaged_state(0, failed=True), 0.0, FAR, {"moved_on": True}),
]


@pytest.mark.parametrize("state, e, pos, extra", STATES)
def test_off_the_block_is_as_it_was(state, e, pos, extra):
    absent = step(state, e, pos, **extra)
    same(absent, step(state, e, pos, trouble_once_off=False, **extra))
    same(absent, step(state, e, pos, trouble_once_off=jnp.bool_(False), **extra))


@pytest.mark.parametrize("k", range(1, SETTLE + 1))
def test_on_trouble_before_the_hand_is_off_does_not_end_the_test(k):
    """Trouble on test steps 1..settle_steps (the hand still on at the robot): it keeps watching; off, it
    is back in at once."""
    state = engaged_state(k, evidence=0.9)
    new, active, testing = step(state, 0.9, trouble_once_off=True)
    assert bool(active) and bool(testing) and int(new.test_steps) == k + 1 and not bool(new.test_failed)
    new, active, testing = step(state, 0.9)
    assert bool(active) and not bool(testing) and int(new.test_steps) == 0 and bool(new.test_failed)


@pytest.mark.parametrize("k", range(SETTLE + 1, SETTLE + 4))
def test_on_trouble_once_the_hand_is_off_ends_the_test(k):
    state = engaged_state(k, evidence=0.9)
    on, off = step(state, 0.9, trouble_once_off=True), step(state, 0.9)
    same(on, off)
    new, active, testing = on
    assert bool(active) and not bool(testing) and int(new.test_steps) == 0 and bool(new.test_failed)
    assert int(new.active_steps) == 1


def test_on_trouble_that_lasts_past_the_settle_ends_the_test_on_the_first_step_after_it():
    state, seen = engaged_state(1, evidence=0.9), []
    for _ in range(SETTLE + 2):
        state, active, testing = step(state, 0.9, trouble_once_off=True)
        seen.append(bool(testing))
    assert seen == [True] * SETTLE + [False, False]  # test steps 1..SETTLE watched, then back in


def test_the_field_is_off_by_default():
    assert ComposableParams().trouble_once_off is False


def _skills(success, human):
    return {"success": {"mae": {"skill": success}}, "human": {"mae": {"skill": human}}}


@pytest.mark.parametrize("c6, gate, pick", [
    ((0.70, -0.50), True, "c6"),      # success 0.03 below, human share 0.16 ahead: switch
    ((0.66, -0.50), True, "c5"),      # success 0.07 below: keep
    ((0.90, -0.64), True, "c5"),      # human share only 0.02 ahead: keep, however far success is ahead
    ((0.70, -0.50), False, "c5"),     # the input gate fails: keep
])
def test_c6s_rule_switches_only_on_the_human_share_with_success_held(c6, gate, pick):
    from saps_mjx.statistics import chains
    skills = {"c5": _skills(0.73, -0.66), "c6": _skills(*c6)}
    out = chains.chain_default(skills, incumbent="c5", rule="human-share", gate_passed={"c5": True, "c6": gate})
    assert out["default"] == pick and out["rule"] == "human-share"


def test_c6s_protocol_is_c5s_set_up_with_the_flag_on():
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS
    protocol = CHAIN_PROTOCOLS["calvin-chains-trouble-once-off"]
    c6, c5 = get_study("calvin-chains-trouble-once-off"), get_study(protocol["comparison"])
    assert c5.name == "calvin-chains-offset-while-steering" and protocol["rule"] == "human-share"
    assert dict(c6.operator_params) == {**c5.operator_params, "trouble_once_off": True}
    assert c6.replace(name=c5.name, description=c5.description, operator_params=c5.operator_params) == c5


# The kept run (experiments/chains/calvin-chains-trouble-once-off/): read from its files, nothing re-run.
import csv  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDY, COMPARISON = "calvin-chains-trouble-once-off", "calvin-chains-offset-while-steering"
KEPT = ROOT / "experiments" / "chains" / STUDY


def test_the_protocol_is_pre_registered_as_planned():
    from tests.chain_helpers import assert_one_operator_field_more_and_pre_registered

    found = assert_one_operator_field_more_and_pre_registered(STUDY, COMPARISON, "trouble_once_off", COMPARISON)
    assert found["rule"] == "human-share" and found["seed"] == 413209672


def test_the_kept_run_held_its_registration_and_calvin_chains_runs_what_its_rule_picked():
    from saps_mjx.experiments import get_study
    from tests.chain_helpers import assert_the_chain_table_carries_the_run

    recorded = json.loads((KEPT / "chains.json").read_text())
    plan = recorded["preregistration"]
    assert plan["held"] and plan["seed"] == 413209672 and plan["binding"]["changed_since"] == []
    assert recorded["decision"]["rule"] == "human-share" and recorded["decision"]["default"] == STUDY
    without = lambda s: {k: v for k, v in s.to_dict().items() if k not in ("name", "description")}
    assert without(get_study("calvin-chains").validated()) == without(get_study(STUDY).validated())
    assert_the_chain_table_carries_the_run(recorded, (("C6", STUDY), ("C5 on C6's seed", COMPARISON)),
                                           human_share=True)


def test_the_kept_run_has_the_policy_alone_and_teleoperation_the_same_in_both_versions():
    def episodes(study):
        with open(KEPT / study / "episodes.csv", newline="") as f:
            return {(r["method"], r["variant"], r["episode"]): r for r in csv.DictReader(f)}

    ours, theirs = episodes(STUDY), episodes(COMPARISON)
    assert ours.keys() == theirs.keys() and len(ours) == 90
    numbers = ("success", "stages_done", "intervention_rate", "ee_path_m", "mean_alpha", "steps", "completion_time_s")
    for key, row in ours.items():
        if key[0] in ("policy", "teleop"):
            assert all(row[f] == theirs[key][f] for f in numbers), key
    changed = [k for k in ours if k[0] == "cosine" and ours[k]["stages_done"] != theirs[k]["stages_done"]]
    assert changed == [("cosine", "chain_06", "1")]  # 5 subtasks under C5, 2 under C6
