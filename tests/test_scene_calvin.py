"""The CALVIN-style desk: model, variants, success tests on hand-made states, LED/bulb logic, and
small C-engine studies (the oracle solves every subtask and chain; the policy is worse in layout D)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import saps_mjx.scenes.calvin  # noqa: F401  (registers "calvin")
from saps_mjx.rollout.run import run_study
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Obs
from saps_mjx.scenes.calvin import (BLOCK_HALF, CHAINS, SKILL, SUBTASKS, chain_is_valid)
from saps_mjx.core.run_settings import RunSettings
from tests.helpers import ORACLE_OVERRIDES as ORACLE, rates

SINGLES = [f"{n}@{layout}" for layout in ("train", "D") for n in SUBTASKS]
CHAIN_NAMES = [f"chain_{i:02d}" for i in range(len(CHAINS))]


@pytest.fixture(scope="module")
def scene():
    return get_scene("calvin")


def _variant(scene, name):
    return next(v for v in scene.variants if v.name == name).params


def _obs(scene, joints=(0.0, 0.1, 0.01, 0.0), blocks=None, tcp=(0.40, 0.0, 0.30), fingers=(0.04, 0.04)):
    objects = scene.layout_objects("train").copy()
    if blocks is not None:
        objects[:3] = blocks
    return Obs(tcp_pos=jnp.array(tcp, jnp.float32), tcp_quat=jnp.array(scene.down_quat),
               fingers=jnp.array(fingers, jnp.float32), objects=jnp.asarray(objects),
               object_vels=jnp.zeros((7, 3)), joints=jnp.array(joints, jnp.float32), finite=jnp.bool_(True))


def _success(scene, name, memo, obs):
    return bool(scene.stage_success(None, {"skill": jnp.int32(SKILL[name])}, memo, obs))


def test_model_has_only_explicit_pairs(scene):
    m = scene.model
    assert all(m.geom_contype[i] == 0 and m.geom_conaffinity[i] == 0 for i in range(m.ngeom))
    assert m.npair == 17  # 3 blocks x (table + 2 pads) + 4 fixture parts x 2 pads
    assert m.nu == 2 and m.nmocap == 1
    assert scene.n_substeps == 10 and scene.ctrl_dt == pytest.approx(0.05)


def test_variants_are_data_of_one_structure(scene):
    names = [v.name for v in scene.variants]
    assert names == SINGLES + CHAIN_NAMES
    structures = {str(jax.tree.structure(v.params)) for v in scene.variants}
    assert len(structures) == 1
    for v in scene.variants:
        assert v.params["task"]["skill"].shape == (5,)
        single = "@" in v.name
        assert int(v.params["n_stages"]) == (1 if single else 5)
        assert int(v.params["stage_limit"]) == 240
        assert int(v.params["time_limit"]) == 240 * int(v.params["n_stages"])
    assert scene.horizon == 1200
    stacked = scene.variant_params()
    assert stacked["task"]["skill"].shape == (len(names), 5)
    # layout D moves the desk and the blocks; the policy remembers the training layout
    d, t = _variant(scene, "open_drawer@D"), _variant(scene, "open_drawer@train")
    assert np.linalg.norm(d["offset"]) > 0.03 and np.all(t["offset"] == 0)
    assert np.all(np.linalg.norm(d["blocks"] - t["blocks"], axis=1) > 0.04)
    np.testing.assert_allclose(d["train_objects"], t["train_objects"])
    assert float(t["confusion"]) == 0.0 and float(d["confusion"]) > 0.0


def test_chains_are_valid_from_their_start_states():
    assert 8 <= len(CHAINS) <= 10
    for start, subtasks, _wrong in CHAINS:
        assert len(subtasks) == 5 and chain_is_valid(start, subtasks)
    closed = (0.0, 0.1, 0.01, 0)
    assert not chain_is_valid(closed, ("close_drawer",))           # closing a closed drawer
    assert not chain_is_valid(closed, ("turn_on_led", "turn_on_led"))
    assert chain_is_valid(closed, ("turn_on_led", "turn_off_led"))


def test_articulated_success_tests(scene):
    v = _variant(scene, "open_drawer@train")

    def check(name, j0, j_true, j_false):
        memo = scene.memo_init(v, _obs(scene, joints=j0))
        assert _success(scene, name, memo, _obs(scene, joints=j_true)), name
        assert not _success(scene, name, memo, _obs(scene, joints=j_false)), name

    check("open_drawer", (0, .1, .01, 0), (0.13, .1, .01, 0), (0.11, .1, .01, 0))
    check("close_drawer", (0.2, .1, .01, 0), (0.07, .1, .01, 0), (0.09, .1, .01, 0))
    check("move_slider_left", (0, .1, .01, 0), (0, .26, .01, 0), (0, .24, .01, 0))
    check("move_slider_right", (0, .4, .01, 0), (0, .24, .01, 0), (0, .26, .01, 0))
    # the wrong direction never counts
    memo = scene.memo_init(v, _obs(scene, joints=(0.2, 0.4, .01, 0)))
    assert not _success(scene, "open_drawer", memo, _obs(scene, joints=(0.0, 0.4, .01, 0)))
    assert not _success(scene, "move_slider_left", memo, _obs(scene, joints=(0.2, 0.1, .01, 0)))


def test_led_toggles_on_the_press_edge(scene):
    v = _variant(scene, "turn_on_led@train")
    obs_at = lambda button: _obs(scene, joints=(0, .1, .01, button))
    memo = scene.memo_init(v, obs_at(0.0))
    assert not bool(memo["led"])
    leds = []
    for depth in (0.0, -0.005, -0.012, -0.014, -0.012, -0.006, -0.001, -0.013, 0.0):
        memo = scene.memo_update(v, memo, obs_at(depth), jnp.bool_(False))
        leds.append(bool(memo["led"]))
    # on at the first press; held down it stays; half-released (not re-armed) it stays; up and
    # pressed again it goes off
    assert leds == [False, False, True, True, True, True, True, False, False]
    memo = scene.memo_init(v, obs_at(0.0))
    memo = scene.memo_update(v, memo, obs_at(-0.012), jnp.bool_(False))
    assert _success(scene, "turn_on_led", memo, obs_at(-0.012))
    assert not _success(scene, "turn_off_led", memo, obs_at(-0.012))
    v_on = _variant(scene, "turn_off_led@train")  # starts with the LED on
    memo = scene.memo_init(v_on, obs_at(0.0))
    assert bool(memo["led"]) and not _success(scene, "turn_off_led", memo, obs_at(0.0))
    memo = scene.memo_update(v_on, memo, obs_at(-0.012), jnp.bool_(False))
    assert _success(scene, "turn_off_led", memo, obs_at(-0.012))


def test_lightbulb_follows_the_switch(scene):
    v = _variant(scene, "turn_on_lightbulb@train")
    obs_at = lambda switch: _obs(scene, joints=(0, .1, switch, 0))
    memo = scene.memo_init(v, obs_at(0.01))
    half = scene.memo_update(v, memo, obs_at(0.035), jnp.bool_(False))
    assert not bool(half["bulb"]) and not _success(scene, "turn_on_lightbulb", half, obs_at(0.035))
    on = scene.memo_update(v, memo, obs_at(0.05), jnp.bool_(False))
    assert bool(on["bulb"]) and _success(scene, "turn_on_lightbulb", on, obs_at(0.05))
    assert not _success(scene, "turn_off_lightbulb", on, obs_at(0.05))
    # a new stage takes a snapshot: the bulb that is on is the new start state
    snap = scene.memo_update(v, on, obs_at(0.05), jnp.bool_(True))
    assert not _success(scene, "turn_on_lightbulb", snap, obs_at(0.05))
    off = scene.memo_update(v, snap, obs_at(0.01), jnp.bool_(False))
    assert _success(scene, "turn_off_lightbulb", off, obs_at(0.01))


def test_lift_success_tests(scene):
    v = _variant(scene, "lift_red_block@train")
    table = scene.layout_objects("train")[:3].copy()
    memo = scene.memo_init(v, _obs(scene, blocks=table))
    for i, name in enumerate(("lift_red_block", "lift_pink_block", "lift_blue_block")):
        up = table.copy()
        up[i, 2] = BLOCK_HALF + 0.06
        grip = dict(blocks=up, tcp=tuple(up[i]), fingers=(0.025, 0.025))
        assert _success(scene, name, memo, _obs(scene, **grip)), name
        other = SUBTASKS[SKILL[name] + 1] if i < 2 else "lift_red_block"
        assert not _success(scene, other, memo, _obs(scene, **grip)), (name, other)  # another block
        low = table.copy()
        low[i, 2] = BLOCK_HALF + 0.04
        assert not _success(scene, name, memo, _obs(scene, blocks=low, tcp=tuple(low[i]), fingers=(0.025, 0.025)))
        # lifted but not in the hand (fingers open), or closed on nothing
        assert not _success(scene, name, memo, _obs(scene, blocks=up, tcp=tuple(up[i]), fingers=(0.04, 0.04)))
        assert not _success(scene, name, memo, _obs(scene, blocks=up, tcp=tuple(up[i]), fingers=(0.0, 0.0)))
    # the hand already held the red block when the stage began: lifting it further does not count
    holding = scene.memo_init(v, _obs(scene, blocks=table, tcp=tuple(table[0]), fingers=(0.025, 0.025)))
    up = table.copy()
    up[0, 2] = BLOCK_HALF + 0.06
    assert not _success(scene, "lift_red_block", holding, _obs(scene, blocks=up, tcp=tuple(up[0]),
                                                                  fingers=(0.025, 0.025)))


def _study(variants, methods, episodes, **kw):
    return Study(name="test-calvin", scene="calvin", methods=tuple(MethodSpec(m) for m in methods),
                 variants=tuple(variants), episodes=episodes, **kw)


@pytest.fixture(scope="module")
def single_rows():
    """The oracle operator and the policy alone on every single subtask, in both layouts."""
    rows, _ = run_study(_study(SINGLES, ("teleop", "policy"), 3, operator_params=ORACLE), settings=RunSettings(backend="mujoco"))
    return rows


@pytest.mark.slow
def test_oracle_solves_every_single_subtask(single_rows):
    per_variant = rates(single_rows, method="teleop")
    assert len(per_variant) == 22
    assert all(rate >= 0.95 for rate in per_variant.values()), per_variant
    assert not any(r["diverged"] for r in single_rows)


@pytest.mark.slow
def test_policy_is_worse_in_layout_d(single_rows):
    per_variant = rates(single_rows, method="policy")
    train = np.mean([per_variant[f"{n}@train"] for n in SUBTASKS])
    shifted = np.mean([per_variant[f"{n}@D"] for n in SUBTASKS])
    assert train >= 0.9, per_variant
    assert shifted <= train - 0.2, per_variant
    # failing costs time: the mean completion time grows in layout D
    steps = lambda layout: np.mean([r["steps"] for r in single_rows
                                    if r["method"] == "policy" and r["variant"].endswith(layout)])
    assert steps("@D") > steps("@train") + 20


@pytest.mark.slow
def test_oracle_completes_every_chain():
    rows, _ = run_study(_study(CHAIN_NAMES, ("teleop",), 2, operator_params=ORACLE), settings=RunSettings(backend="mujoco"))
    assert len(rows) == 2 * len(CHAIN_NAMES)
    assert all(r["stages_done"] == 5 and r["success"] for r in rows), [(r["variant"], r["stages_done"]) for r in rows]
    # each of the five subtasks fits its 240-step limit with room to spare
    assert all(r["steps"] < 5 * 120 for r in rows)
