"""MJX on CPU with 4 forced host devices (compiling MJX dominates, so both checks share the runs):
the default study gives the same numbers on 1 and 4 devices (with the same per-device batch, so on
one device its episodes stream through the slots in other slots and at other times), and
success intervals that overlap the C engine's. The two programs compile in two subprocesses,
started when the suite is collected (tests/mjx_runs.py), so their compiles overlap the other tests."""

import pytest

from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import run_study
from saps_mjx.statistics.summaries import summarize_methods
from saps_mjx.core.run_settings import RunSettings
from tests import mjx_runs


@pytest.fixture(scope="module")
def mjx_results():
    return mjx_runs.results()


@pytest.fixture(scope="module")
def mjx_rows(mjx_results):
    return mjx_results[1]["rows"], mjx_results[4]["rows"]


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_devices(mjx_rows):
    one, four = mjx_rows
    assert len(one) == len(four) == 100
    assert one == four  # same seed, same numbers, on 1 or 4 devices


@pytest.mark.slow
def test_default_study_success_intervals_overlap_between_backends(mjx_rows):
    """Same study, both engines: per-method success intervals (Wilson 95%) overlap."""
    mjx, _ = mjx_rows
    c_rows, info = run_study(get_study("libero-distance-proxy").replace(episodes=mjx_runs.EPISODES), settings=RunSettings(backend="mujoco", batch_per_device=100))
    assert info["backend"] == "mujoco"
    assert not any(r["diverged"] for r in c_rows + mjx)
    for r in mjx:
        r["success"] = bool(r["success"])
    c_engine = {s["method"]: s for s in summarize_methods(c_rows)}
    for method, m in {s["method"]: s for s in summarize_methods(mjx)}.items():
        c = c_engine[method]
        assert c["episodes"] == m["episodes"] == 10 * mjx_runs.EPISODES
        assert c["success_ci_low"] <= m["success_ci_high"] and m["success_ci_low"] <= c["success_ci_high"], \
            (method, c["success_rate"], m["success_rate"])


@pytest.mark.slow
def test_the_study_program_compiled_again_in_its_process_is_served_by_the_cache(mjx_results):
    """After another program was traced (raw physics, as bench --study does), the same MJX
    program used to lower to another text (JAX's per-process trace caches) and be compiled again in
    full; from empty trace caches it lowers the same and the persistent cache serves it."""
    assert mjx_results[1]["again"]["traced_hit"] is True


@pytest.mark.slow
def test_a_study_run_again_takes_its_kept_program_and_gives_the_same_rows(mjx_results):
    """The first run traced its program and kept it (traced_program_cache); the second, on the grid's
    first episode of every cell (the same slots), finds it by its key, skips MJX's trace, is served XLA's
    compile from the persistent cache, and gives those episodes' rows as the first run gave them."""
    again = mjx_results[1]["again"]
    assert (again["kept"], again["kept_again"], again["hit_again"]) == (False, True, True)
    assert again["rows_identical"] is True
