"""Several backends on one grid (``--backend warp+mujoco``): every episode once, each with the numbers
its backend gives alone, and the row saying which backend ran it."""

import pytest

from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import SharedChunks, run_study
from saps_mjx.core.run_settings import RunSettings

STUDY = get_study("libero-distance-proxy").replace(episodes=3, variants=("nominal", "d0.18_dx+0.00_dy-0.18"))
# Warp's CPU path steps slowly: a few short episodes (a quarter of the time limit) of three methods.
SHORT = STUDY.replace(episodes=2, variants=("nominal",), methods=STUDY.methods[:3], time_limit_scale=0.25)
NUMBERS = ("success", "steps", "completion_time_s", "intervention_rate", "ee_path_m", "mean_alpha", "stages_done")


def key(row):
    return row["variant"], row["method"], row["episode"]


def test_chunks_go_one_to_each_backend_first_then_to_whoever_asks():
    shared = SharedChunks(total=10, chunk=3, n_backends=2)
    assert shared.ranges == [(0, 3), (3, 3), (6, 3), (9, 1)]
    second, first = shared.take(1), shared.take(0)
    assert next(second) == (3, 3) and next(first) == (0, 3)
    assert next(second) == (6, 3) and next(second) == (9, 1)
    assert next(first, None) is None and next(second, None) is None
    stopped = SharedChunks(total=10, chunk=3, n_backends=1)
    it = stopped.take(0)
    assert next(it) == (0, 3)
    stopped.stop()
    assert next(it, None) is None


def test_two_c_engines_run_every_episode_once_with_the_numbers_of_one():
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend
    from saps_mjx.scenes import get_scene

    alone, _ = run_study(STUDY, RunSettings(backend="mujoco", batch_per_device=4))
    scene = get_scene(STUDY.scene)
    pair = (MuJoCoBackend(scene, nthread=1), MuJoCoBackend(scene, nthread=1, share_physics=False))
    rows, info = run_study(STUDY, RunSettings(backend=pair, batch_per_device=4, chunk_size=2))
    assert [key(r) for r in rows] == [key(r) for r in alone]  # grid order, every episode once
    assert all(r["backend"] == "mujoco" for r in rows)
    assert [{f: r[f] for f in NUMBERS} for r in rows] == [{f: r[f] for f in NUMBERS} for r in alone]
    ran = [b["episodes"] for b in info["backends"].values()]
    assert sum(ran) == len(alone) and min(ran) >= 2  # each took at least its first chunk
    assert info["backend"] == "mujoco+mujoco" and info["chunks_run"] == -(-len(alone) // 2)


def test_warp_and_the_c_engine_each_give_their_own_numbers():
    pytest.importorskip("warp", reason="the warp extra (warp-lang) is not installed")
    settings = dict(batch_per_device=4)
    alone = {b: {key(r): r for r in run_study(SHORT, RunSettings(backend=b, **settings))[0]}
             for b in ("warp", "mujoco")}
    rows, info = run_study(SHORT, RunSettings(backend="warp+mujoco", chunk_size=1, **settings))
    assert sorted(map(key, rows)) == sorted(alone["mujoco"])
    assert {r["backend"] for r in rows} == {"warp", "mujoco"}
    for r in rows:
        assert {f: r[f] for f in NUMBERS} == {f: alone[r["backend"]][key(r)][f] for f in NUMBERS}
    differ = [k for k in alone["warp"] if alone["warp"][k]["ee_path_m"] != alone["mujoco"][k]["ee_path_m"]]
    assert differ  # the two engines' numbers differ, so the rows above came from the backend named
    assert info["deterministic_kernels"] is True  # Warp on the CPU is reproducible


def test_a_combination_is_refused_where_a_store_holds_one_backend(tmp_path):
    with pytest.raises(ValueError, match="combination"):
        run_study(STUDY, RunSettings(backend="warp+mujoco"), share=(0, 2))


@pytest.mark.parametrize("text, ok", [("warp+mujoco", True), ("mjx+mujoco", True), ("mujoco+mujoco", False),
                                      ("host+mujoco", False), ("warp+", False), ("auto+mujoco", False)])
def test_run_takes_combinations_of_different_physics_backends(text, ok):
    import argparse

    from saps_mjx.cli.common import backend_name

    parse = backend_name(combinations=True)
    if ok:
        assert parse(text) == text
    else:
        with pytest.raises(argparse.ArgumentTypeError, match="combination joins different backends"):
            parse(text)
    with pytest.raises(argparse.ArgumentTypeError, match="choose one of"):  # other commands: one backend
        backend_name()(text)


def test_bench_times_a_combination_and_names_the_fastest():
    from saps_mjx.analyses import bench
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend
    from saps_mjx.scenes import get_scene

    scene = get_scene(STUDY.scene)
    pair = (MuJoCoBackend(scene, nthread=1), MuJoCoBackend(scene, nthread=1))
    row = bench.bench_together(STUDY, RunSettings(backend=pair, batch_per_device=4, chunk_size=3))
    assert row["backend"] == "mujoco+mujoco" and row["episodes"] == 30 and row["episodes_per_s"] > 0
    assert sum(int(part.split()[-1]) for part in row["episodes_by_backend"].split(", ")) == 30
    slower = {**row, "backend": "mujoco", "episodes_per_s": row["episodes_per_s"] / 2}
    assert bench.fastest([slower, row]).startswith("fastest here: --backend mujoco+mujoco")


def test_bench_refuses_a_combination_without_a_study(capsys):
    from saps_mjx.cli import main

    assert main(["bench", "--backend", "warp+mujoco"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--backend warp+mujoco" in err[0] and "--study" in err[0]
