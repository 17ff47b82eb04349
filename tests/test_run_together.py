"""Several backends on one grid (``--backend warp+mujoco``): every episode once, each with the numbers
its backend gives alone, and the row saying which backend ran it."""

import pytest

from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import SharedChunks, run_study
from saps_mjx.core.run_settings import RunSettings

STUDY = get_study("libero-distance-proxy").replace(episodes=3, variants=("nominal", "d0.18_dx+0.00_dy-0.18"))
# Warp's CPU path steps slowly: four short episodes (a tenth of the time limit) of two methods, enough
# for a chunk on each backend and for the engines' numbers to part.
SHORT = STUDY.replace(episodes=2, variants=("nominal",), methods=STUDY.methods[:2], time_limit_scale=0.1)
NUMBERS = ("success", "steps", "completion_time_s", "intervention_rate", "ee_path_m", "mean_alpha", "stages_done")


def key(row):
    return row["variant"], row["method"], row["episode"]


@pytest.fixture(scope="module")
def alone():
    """STUDY's rows on one C engine at 4 slots (the slow member's slots in the combination sized by
    rate): what every combination of C engines here must give."""
    return run_study(STUDY, RunSettings(backend="mujoco", batch_per_device=4))[0]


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


def test_two_c_engines_run_every_episode_once_with_the_numbers_of_one(alone):
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend
    from saps_mjx.scenes import get_scene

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


# ---- a combination sized by each backend's measured episodes/s -------------------------------------

@pytest.mark.parametrize("defaults, rates, resizable, lower, sized", [
    ([16384, 8192], [2358.0, 260.0], [True, True], 64, [16384, 1807]),  # the GPU's seconds of work in flight
    ([8192, 16384], [260.0, 2358.0], [True, True], 64, [1807, 16384]),  # the fastest need not come first
    ([100, 100], [5.0, 5.0], [True, True], 64, [100, 100]),  # equal rates: each keeps its own
    ([100, 50], [5.0, 5.0], [True, True], 1, [100, 50]),  # never more than a member's own slots
    ([16384, 8192], [1000.0, 1.0], [True, True], 64, [16384, 64]),  # far slower: the floor
    ([6, 6], [10.0, 1.0], [True, True], 64, [6, 6]),  # a tiny grid: no member below its own under the floor
    ([16384, 8192], [2358.0, 260.0], [True, False], 64, [16384, 8192]),  # rows that depend on the batch
])
def test_slots_are_sized_so_each_member_holds_the_same_seconds_of_work(defaults, rates, resizable, lower, sized):
    from saps_mjx.rollout.run import rate_sized_slots

    assert rate_sized_slots(defaults, rates, resizable, lower) == sized


@pytest.mark.parametrize("rates", [[1.0, 0.0], [1.0, float("nan")], [1.0]])
def test_a_rate_that_is_no_positive_rate_per_member_is_refused(rates):
    from saps_mjx.rollout.run import rate_sized_slots

    with pytest.raises(ValueError, match="^rates: "):
        rate_sized_slots([10, 10], rates, [True, True])


def test_a_slow_backend_takes_no_chunk_it_would_finish_after_the_others_finish_the_grid():
    from saps_mjx.rollout.run import Pace

    pace = Pace(slots=(16384, 1807), rates=(2358.0, 260.0))
    assert pace.fastest == 0 and not pace.holds_one_chunk(0) and pace.holds_one_chunk(1)
    assert pace.worth_taking(0, 1807, 1807)  # the fastest takes the last chunk too
    assert pace.worth_taking(1, 1807, 50_000)  # (2 x 1807) / 260 = 13.9 s against (16384 + 50000) / 2358 = 28.2 s
    assert not pace.worth_taking(1, 1807, 10_000)  # 13.9 s against 11.2 s: the GPU would finish it all first
    assert not pace.worth_taking(1, 1807, 50_000, seen=100.0)  # slower here than measured: 36 s against 28.2 s
    assert pace.worth_taking(1, 1807, 50_000, seen=1000.0)  # faster here: its measured rate still
    shared = SharedChunks(total=20, chunk=5, n_backends=2, pace=Pace(slots=(5, 5), rates=(10.0, 1.0)))
    slow, fast = shared.take(1), shared.take(0)
    assert next(slow, None) is None and shared.declined == {1: 20}  # 10 s for a chunk against 2.5 s for everything
    assert list(fast) == [(0, 5), (5, 5), (10, 5), (15, 5)]  # none reserved: every chunk still runs once
    even = SharedChunks(total=20, chunk=5, n_backends=2, pace=Pace(slots=(5, 5), rates=(1.0, 1.0)))
    first, second = even.take(0), even.take(1)
    assert [next(first), next(second), next(first), next(second)] == [(0, 5), (5, 5), (10, 5), (15, 5)]
    assert next(second, None) is None and next(first, None) is None and even.declined == {}


def test_a_backend_slower_in_the_run_than_measured_stops_taking_chunks_sooner():
    from saps_mjx.rollout.run import Pace

    now = [0.0]
    shared = SharedChunks(total=40, chunk=5, n_backends=2, pace=Pace(slots=(5, 5), rates=(1.0, 1.0)),
                          clock=lambda: now[0])
    fast, slow = shared.take(0), shared.take(1)
    assert next(slow) == (0, 5) and shared.seen_rate(1) is None  # none finished yet: the measured rate
    now[0] = 50.0
    shared.finished(1, 5)  # 5 episodes in 50 s: a tenth of its measured rate
    assert shared.seen_rate(1) == 0.1
    assert next(slow, None) is None and shared.declined == {1: 35}  # (5 + 5) / 0.1 = 100 s against 40 s
    assert len(list(fast)) == 7


def test_a_slow_backend_judges_the_others_by_what_they_have_shown_when_that_is_faster():
    from saps_mjx.rollout.run import Pace

    pace = Pace(slots=(16384, 1807), rates=(491.0, 285.0))  # the GPU measured at a fifth of its slots
    assert pace.worth_taking(1, 1807, 10_000)  # (2 x 1807) / 285 = 12.7 s against (16384 + 10000) / 491 = 53.7 s
    assert not pace.worth_taking(1, 1807, 10_000, others_seen={0: 2400.0})  # against 11.0 s: too slow for it
    assert pace.worth_taking(1, 1807, 10_000, others_seen={0: 100.0})  # slower shown: the measured rate still
    now = [0.0]
    shared = SharedChunks(total=40, chunk=5, n_backends=2, pace=Pace(slots=(5, 5), rates=(1.0, 1.0)),
                          clock=lambda: now[0])
    fast, slow = shared.take(0), shared.take(1)
    assert next(fast) == (0, 5) and next(slow) == (5, 5)
    now[0] = 1.0
    shared.finished(0, 5)  # the fast one has shown 5 episodes/s, five times its measured rate
    assert next(slow, None) is None and shared.declined == {1: 30}  # (5 + 5) / 1 = 10 s against 35 / 5 = 7 s
    assert len(list(fast)) == 6


@pytest.mark.parametrize("rates, measured_at, slots, sized_by", [
    ([491.0, 285.0], [2432, 5000], [16384, 8192], [491.0 * 16384 / 2432, 285.0]),  # only the fastest, scaled up
    ([491.0, 285.0], [16384, 5000], [16384, 8192], [491.0, 285.0]),  # measured at its own slots: as measured
    ([491.0, 285.0], [None, None], [16384, 8192], [491.0, 285.0]),  # kept with no batch: as measured
    ([285.0, 491.0], [5000, 32768], [8192, 16384], [285.0, 491.0]),  # measured at more slots: as measured
])
def test_the_fastest_rate_measured_at_fewer_slots_sizes_the_run_by_its_upper_bound(rates, measured_at, slots,
                                                                                    sized_by):
    from saps_mjx.rollout.run import rates_for_sizing, rate_sized_slots

    assert rates_for_sizing(rates, measured_at, slots) == pytest.approx(sized_by)
    if measured_at[0] == 2432:  # the slow member's share comes out smaller than by the rates as measured
        assert rate_sized_slots(slots, sized_by, [True, True]) < rate_sized_slots(slots, rates, [True, True])


def test_measured_rates_of_named_backends_or_none(tmp_path, monkeypatch):
    from saps_mjx.backends import measured_choice
    from saps_mjx.rollout.run import member_rates

    monkeypatch.setenv("SAPS_MJX_CACHE_DIR", str(tmp_path))
    assert measured_choice.rates(["mujoco"]) is None  # nothing measured here
    measured_choice.record("libero-distance-proxy", [{"backend": "mujoco", "episodes_per_s": 30.0},
                                                     {"backend": "mjx", "episodes_per_s": 3.0}])
    rates, source = member_rates(["mjx", "mujoco", "mjx"])
    assert rates == [3.0, 30.0, 3.0] and source.startswith("bench --study libero-distance-proxy on ")
    assert measured_choice.rates(["mujoco", "warp"]) is None  # one not measured: none at all


def test_a_combination_sized_by_rate_gives_the_rows_of_one_backend_and_says_how(alone, monkeypatch):
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend
    from saps_mjx.rollout import run
    from saps_mjx.scenes import get_scene

    monkeypatch.setattr(run, "member_rates", lambda names: ([7.5, 1.0], "rates given by the test"))
    monkeypatch.setattr(run, "MIN_MEMBER_SLOTS", 1)  # this grid is smaller than the floor of a real one
    scene = get_scene(STUDY.scene)
    pair = (MuJoCoBackend(scene, nthread=1), MuJoCoBackend(scene, nthread=1))
    rows, info = run_study(STUDY, RunSettings(backend=pair))
    total = len(alone)
    fast, slow = info["backends"].values()
    assert fast["own_slots"] == slow["own_slots"] == total  # the grid is smaller than a CPU's default slots
    assert fast["slots"] == total and slow["slots"] == total / 7.5 == 4  # the slots in proportion to the rates
    assert info["chunk_size"] == slow["slots"]
    assert (fast["episodes_per_s_measured"], slow["episodes_per_s_measured"]) == (7.5, 1.0)
    assert info["combination_sizing"] == "slots by measured episodes/s (rates given by the test)"
    assert fast["episodes"] + slow["episodes"] == total and fast["declined_with_left"] is None
    assert [key(r) for r in rows] == [key(r) for r in alone]
    assert [{f: r[f] for f in NUMBERS} for r in rows] == [{f: r[f] for f in NUMBERS} for r in alone]
    assert slow["episodes"] > 0 and slow["physics_rows_shared"] > 0  # its chunk held one episode's methods


def test_the_grid_is_handed_out_with_each_episodes_methods_side_by_side():
    from saps_mjx.rollout.run import episode_order

    variant_of_cell = [0, 0, 0, 1, 1]  # three methods of one variant, two of another
    order = episode_order(variant_of_cell, episodes=2)  # flat element: cell x 2 + episode
    assert order.tolist() == [0, 2, 4, 1, 3, 5, 6, 8, 7, 9]
    assert sorted(order.tolist()) == list(range(10))


def test_a_combination_without_measured_rates_keeps_each_backends_own_slots_and_says_so(monkeypatch):
    from saps_mjx.rollout import run

    defaults, total = [128, 128], 1000
    monkeypatch.setattr(run, "member_rates", lambda names: None)
    slots, chunk, pace, rates, how = run.combination_sizing([None, None], ["mujoco", "mjx"], defaults, total,
                                                            RunSettings())
    assert (slots, chunk, pace, rates) == (defaults, 125, None, [None, None])  # today's: a quarter of each share
    assert how.startswith("each backend's own slots: no episodes/s measured on this machine for mjx, mujoco")
    given = run.combination_sizing([None, None], ["mujoco", "mjx"], defaults, total, RunSettings(batch_per_device=128))
    assert given[2] is None and given[4] == "batch_size given: every backend's slots"


def test_bench_all_keeps_the_rates_before_it_times_the_combination_they_size(tmp_path, monkeypatch):
    from saps_mjx.analyses import bench
    from saps_mjx.backends import measured_choice
    from saps_mjx.cli import bench as bench_command
    from saps_mjx.cli import main

    monkeypatch.setenv("SAPS_MJX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(bench_command, "jax_platform", lambda: "gpu")  # where bench all times a combination
    kept_when_timed = {}

    def timed(backends, study, batches, steps, log):  # no run: each backend's rate, from its name's length
        for name in backends:
            if "+" in name:
                kept_when_timed[name] = measured_choice.rates(name.split("+"))
        return [{"backend": name, "episodes_per_s": float(len(name)), "batch": 1} for name in backends]

    monkeypatch.setattr(bench, "study_rows", timed)
    monkeypatch.setattr(bench, "format_study_rows", lambda rows: "")
    assert main(["bench", "--study", "oracle", "--episodes", "1", "--backend", "all"]) == 0
    (together, kept), = kept_when_timed.items()
    gpu = together.split("+")[0]
    assert together.endswith("+mujoco") and kept[0] == {gpu: float(len(gpu)), "mujoco": 6.0}
    assert measured_choice.kept_here()["episodes_per_s"][together] == float(len(together))  # then kept too
    assert measured_choice.batches([gpu, "mujoco", "none"]) == {gpu: 1, "mujoco": 1}  # the slots of each rate
