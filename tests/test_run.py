import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.backends import xla_cache
from saps_mjx.sim.controller import Metrics, observe
from saps_mjx.scenes.base import task_init
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.scenes import get_scene
from tests.helpers import BATCH_STUDY, run, small_study

RESULT_KEYS = ("success", "diverged", "stages_done", "completion_time_s", "intervention_rate", "ee_path_m", "mean_alpha", "steps")


def _key(row):
    return (row["variant"], row["method"], row["episode"])


@pytest.fixture(scope="module")
def one_batch():
    """The 12 episodes of BATCH_STUDY in one call of 12 slots (no slot is ever refilled)."""
    return run(BATCH_STUDY, batch_size=12)


def test_results_do_not_depend_on_batch_size(one_batch):
    """On the C engine an episode's numbers do not depend on the batch, nor on the slot it ran in or
    when: with 5 slots the scheduler refills slots from later blocks of the grid."""
    rows_a, info_a = one_batch
    rows_b, info = run(BATCH_STUDY, batch_size=5)
    assert info["batch_size"] == 5 and info_a["batch_size"] == 12
    a = {_key(r): r for r in rows_a}
    b = {_key(r): r for r in rows_b}
    assert a.keys() == b.keys() and len(a) == 12
    for k in a:
        for f in RESULT_KEYS:
            assert a[k][f] == b[k][f], (k, f)
    assert rows_a == rows_b  # the same rows in the same order
    # the session's own compilation cache (tests/conftest.py), never the user's
    assert info["cache_dir"] == xla_cache.active_dir() and isinstance(info["cache_hit"], bool)


def test_chunks_stream_through_the_slots_in_order(one_batch):
    """Chunks smaller than the slots and not aligned with them: every chunk (of this host's share,
    less the skipped ones) arrives whole and in order, with the rows of a one-call run."""
    rows_a, _ = one_batch
    seen = []
    rows, info = run(BATCH_STUDY, batch_size=4, chunk_size=2, share=(0, 2), skip_chunks=[2],
                     on_chunk=lambda i, chunk_rows: seen.append((i, chunk_rows)))
    assert rows == [] and info["chunks_run"] == 2
    assert seen == [(0, rows_a[0:2]), (4, rows_a[8:10])]


def test_an_episodes_methods_share_physics_whatever_the_chunking(one_batch):
    """Fewer slots than a variant's cells x episodes, in chunks of 2: blocks are cut from the grid in
    (variant, episode, method) order, so the methods of one episode still take slots together and
    share physics on the C engine; every chunk's rows are those of a one-call run, in order."""
    rows_a, info_a = one_batch
    rows, info = run(BATCH_STUDY, batch_size=4, chunk_size=2)
    assert rows == rows_a
    live_steps = sum(r["steps"] for r in rows)
    assert info["physics_rows_stepped"] + info["physics_rows_shared"] == live_steps
    assert info["physics_rows_shared"] > 0.1 * live_steps, info  # 6.5% when blocks were cut in grid order


def test_same_seed_same_numbers_other_seed_other_numbers():
    study = small_study(methods=("takeover",), variants=("d0.18_dx+0.00_dy-0.18",), episodes=4)
    r1, _ = run(study)
    r2, _ = run(study)
    r3, _ = run(study.replace(seed=1))
    assert [x["ee_path_m"] for x in r1] == [x["ee_path_m"] for x in r2]
    assert [x["ee_path_m"] for x in r1] != [x["ee_path_m"] for x in r3]


def test_common_random_numbers_across_methods():
    """Every method sees the same episode keys (initial states and operator noise)."""
    scene = get_scene("pick")
    study = small_study(methods=("policy", "teleop", "cosine"), variants=("nominal", "d0.08_dx+0.00_dy-0.08"),
                        episodes=3)
    cells, meta = build_cells(study, scene)
    total = len(meta) * 3
    specs = chunk_specs(cells, study.seed, 3, 0, total, total)
    keys = np.asarray(jax.random.key_data(specs.key) if hasattr(jax.random, "key_data") else specs.key)
    by = {}
    for i in range(total):
        m = meta[i // 3]
        by.setdefault((m["variant"], i % 3), set()).add(tuple(keys[i].ravel().tolist()))
    assert all(len(v) == 1 for v in by.values())  # one key per (variant, episode), whatever the method
    assert len({next(iter(v)) for v in by.values()}) == len(by)  # and distinct across episodes


def test_metrics_have_paper_definitions():
    rows, _ = run(small_study(methods=("policy", "teleop", "takeover"), variants=("nominal",), episodes=3))
    for r in rows:
        assert 0.0 <= r["intervention_rate"] <= 1.0 and 0.0 <= r["mean_alpha"] <= 1.0
        if not r["success"]:
            assert r["completion_time_s"] == pytest.approx(get_scene("pick").horizon * 0.05)
        assert r["ee_path_m"] > 0.1
    teleop = [r for r in rows if r["method"] == "teleop"]
    assert all(r["mean_alpha"] == 0.0 and r["intervention_rate"] > 0.8 for r in teleop)


def test_diverged_physics_is_never_a_success():
    scene = get_scene("pick")
    m0 = Metrics.start(jnp.zeros(3))
    sensordata = jnp.full((scene.model.nsensordata,), jnp.nan)
    variant = scene.variants[0].params
    obs = scene.observe(sensordata)
    task0 = task_init(scene, variant, obs)
    task, m = observe(scene, variant, task0, m0, obs, jnp.int32(5), jnp.zeros(3))
    assert bool(m.diverged) and bool(m.done) and int(task.stage) == 0
    assert np.isfinite(float(m.path))
