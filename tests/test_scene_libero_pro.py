"""The LIBERO-PRO scene: names and limits as in the paper, success tests on hand-made states, and small
studies on the C engine (the oracle operator solves every variant; the policy alone drops under the
perturbations)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import saps_mjx.scenes.libero_pro as lp  # registers "libero-pro"
from saps_mjx.experiments.libero_pro import STUDIES
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Obs
from tests.helpers import ORACLE_OVERRIDES as ORACLE, rates, run
from saps_mjx.sim.study import MethodSpec, Study

PAPER_TASKS = ("task_soup_butter", "swap_soup_cheese", "swap_cheese_butter", "task_mugs", "swap_mugs",
               "task_choco", "swap_juice", "task_bowl", "swap_bowl", "task_drwr_cheese")


@pytest.fixture(scope="module")
def scene():
    return get_scene("libero-pro")


def _rows(v):
    n = int(v.params["n_stages"])
    return [jax.tree.map(lambda x: jnp.asarray(x[i]), v.params["task"]) for i in range(n)]


def test_variants_are_the_papers_tasks_and_their_originals(scene):
    names = [v.name for v in scene.variants]
    assert tuple(n for n in names if not n.startswith("orig_")) == PAPER_TASKS
    assert len([n for n in names if n.startswith("orig_")]) == 6
    assert all(v.description for v in scene.variants)
    limits = {v.name: int(v.params["time_limit"]) for v in scene.variants}
    assert limits["task_soup_butter"] == limits["task_mugs"] == 520 and limits["task_choco"] == 280
    assert limits["task_bowl"] == 220 and limits["task_drwr_cheese"] == 300 and scene.horizon == 520
    two = {v.name for v in scene.variants if int(v.params["n_stages"]) == 2}
    assert {"task_soup_butter", "swap_soup_cheese", "swap_cheese_butter", "task_mugs", "swap_mugs",
            "task_drwr_cheese"} <= two and not {"task_choco", "swap_juice", "task_bowl", "swap_bowl"} & two
    # Task perturbations: the policy's binding differs from the instruction; swaps: the layout moved.
    for v in scene.variants:
        if v.name.startswith("task_"):
            assert float(v.params["confusion"]) >= 0.6
            assert not np.array_equal(v.params["task"]["object"], v.params["policy_task"]["object"]) or \
                not np.array_equal(v.params["task"]["target"], v.params["policy_task"]["target"])
        if v.name.startswith("swap_"):
            assert v.distance_m > 0.1 and float(v.params["policy_pull"]) > 1.0
        if v.name.startswith("orig_"):
            assert v.distance_m == 0.0 and float(v.params["confusion"]) == 0.0


def test_one_model_with_an_explicit_short_pair_list(scene):
    m = scene.model
    assert all(m.geom_contype[i] == 0 and m.geom_conaffinity[i] == 0 for i in range(m.ngeom))
    assert 0 < m.npair <= 50 and m.nu == 2 and m.nmocap == 1
    assert scene.n_substeps == 10 and scene.ctrl_dt == pytest.approx(0.05)
    # Variants are data of one pytree structure (they stack).
    stacked = scene.variant_params()
    assert stacked["start"].shape == (16, 9, 3) and stacked["train_objects"].shape == (16, 10, 3)


def _state(scene, v, upto, q=None, fingers=(0.04, 0.04), tcp=(0.40, 0.0, 0.30)):
    """Hand-made observation: rows [0, upto) done (objects placed at rest, drawer open), the rest at start."""
    objects = np.asarray(v.params["start"], np.float32).copy()
    opening = 0.0
    for row in _rows(v)[:upto]:
        if int(row["skill"]) == lp.OPEN_DRAWER:
            opening = lp.Q_GOAL
    opening = opening if q is None else q
    handle = scene.handle_closed - np.array([opening, 0, 0], np.float32)
    obs = _obs(objects, handle, opening, fingers, tcp)
    for row in _rows(v)[:upto]:
        if int(row["skill"]) == lp.PICK_PLACE:
            o = int(row["object"])
            p = np.asarray(scene.place_point(row, obs))
            objects[o] = (p[0], p[1], p[2] + scene.half[o, 2])
    return _obs(objects, handle, opening, fingers, tcp)


def _obs(objects, handle, q, fingers, tcp):
    pts = np.concatenate([objects, handle[None]]).astype(np.float32)
    return Obs(tcp_pos=jnp.array(tcp, jnp.float32), tcp_quat=jnp.array([0, 0.7071, 0.7071, 0], jnp.float32),
               fingers=jnp.array(fingers, jnp.float32), objects=jnp.asarray(pts),
               object_vels=jnp.zeros_like(jnp.asarray(pts)), joints=jnp.array([q], jnp.float32),
               finite=jnp.bool_(True))


def _moved(obs, obj, delta):
    return obs.replace(objects=obs.objects.at[obj].add(jnp.asarray(delta, jnp.float32)))


def _success(scene, v, row, obs):
    return bool(scene.stage_success(v.params, row, jnp.zeros(()), obs))


@pytest.mark.parametrize("name", PAPER_TASKS + ("orig_libero_10_task_6", "orig_libero_goal_task_1"))
def test_success_tests_on_hand_made_states(scene, name):
    v = next(v for v in scene.variants if v.name == name)
    rows = _rows(v)
    last = rows[-1]
    done = _state(scene, v, len(rows))
    assert _success(scene, v, last, done)
    for i, row in enumerate(rows):
        assert _success(scene, v, row, _state(scene, v, i + 1)), f"stage {i}"
        assert not _success(scene, v, row, _state(scene, v, i)), f"stage {i} before it is done"
    if int(last["skill"]) == lp.PICK_PLACE:
        o = int(last["object"])
        half = np.asarray(last["half"])
        assert not _success(scene, v, last, _moved(done, o, (half[0] + 0.01, 0, 0)))   # outside the region
        assert not _success(scene, v, last, _moved(done, o, (0, -half[1] - 0.01, 0)))
        assert not _success(scene, v, last, _moved(done, o, (0, 0, 0.05)))            # above it, not resting
        w = float(scene.width[o])
        assert not _success(scene, v, last, done.replace(fingers=jnp.array([w / 2, w / 2])))  # still held
        assert not _success(scene, v, last, done.replace(object_vels=done.object_vels.at[o].set(
            jnp.array([0.2, 0.0, 0.0]))))                                               # still moving
        low_tcp = done.objects[o] + jnp.array([0.0, 0.0, 0.02])
        assert not _success(scene, v, last, done.replace(tcp_pos=low_tcp))             # hand not clear yet
    if len(rows) == 2:
        first = rows[0]
        if int(first["skill"]) == lp.PICK_PLACE:  # the first placement undone: the task is not done
            o = int(first["object"])
            undone = done.replace(objects=done.objects.at[o].set(jnp.asarray(v.params["start"][o])))
            assert not _success(scene, v, last, undone)
        else:  # drawer pushed (almost) closed again
            assert not _success(scene, v, last, _state(scene, v, 2, q=0.05))
            assert not _success(scene, v, first, _state(scene, v, 1, q=0.05))
            hooked = _state(scene, v, 1, tcp=tuple(np.asarray(done.objects[lp.HANDLE]) + [0.03, 0, 0]))
            assert not _success(scene, v, first, hooked)  # open, but the hand still on the handle
    if name.startswith("task_"):
        # What the confused policy does (the training-time binding) does not solve the perturbed task.
        confused = type(v)(v.name, v.distance_m, dict(v.params, task=v.params["policy_task"]))
        wrong_done = _state(scene, confused, len(rows))
        assert not _success(scene, v, last, wrong_done)


@pytest.fixture(scope="module")
def study_rows():
    """Oracle teleop and the policy alone on every variant (one compiled program, C engine)."""
    study = Study(name="test", scene="libero-pro", methods=(MethodSpec("teleop"), MethodSpec("policy")),
                  episodes=3, operator_params=ORACLE)
    rows, _ = run(study)
    return rows


@pytest.mark.slow
def test_oracle_solves_every_variant(study_rows):
    per_variant = rates(study_rows, "teleop")
    assert len(per_variant) == 16
    assert all(rate >= 0.95 for rate in per_variant.values()), per_variant
    assert not any(r["diverged"] for r in study_rows)


@pytest.mark.slow
def test_policy_alone_drops_under_the_perturbations(study_rows):
    per_variant = rates(study_rows, "policy")
    orig = np.mean([r for n, r in per_variant.items() if n.startswith("orig_")])
    perturbed = np.mean([r for n, r in per_variant.items() if not n.startswith("orig_")])
    # Qualitative: the perturbations hurt the stand-in a lot. How much is a calibration input (pi0.5's
    # autonomous success, Table A3); since the timer fix it is less than the paper's (seed 0, 3
    # episodes per task: 1.00 vs 0.47), which calibration is to fix.
    assert orig >= 0.8 and perturbed <= 0.6 and orig - perturbed >= 0.3, per_variant


def test_study_uses_the_paper_methods():
    study = STUDIES["libero-pro"].validated()
    assert study.scene == "libero-pro" and [m.name for m in study.methods] == \
        ["policy", "teleop", "takeover", "blending", "cosine"]
