"""The MJX runs behind tests/test_mjx_devices.py, started in the background as soon as the suite is
collected (tests/conftest.py): their minutes of XLA compiles run on one core each and overlap the
rest of the suite instead of adding to it. The process that starts them (pytest's own, or under
pytest-xdist its controller) is the one that stops them; each run writes its output, and last its
exit status, into one folder (RUNS_DIR), so whichever process runs the test reads them there."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
EPISODES = 2  # per cell: 5 methods x 10 variants x 2 = 100 episodes
DEVICE_COUNTS = (1, 4)

MJX_RUNS = f"""
import json
import sys
import jax
from saps_mjx.experiments import get_study
from saps_mjx.backends import xla_cache
from saps_mjx.backends.mjx_backend import MJXBackend, StreamedRollout
from saps_mjx.rollout.run import run_study
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.rollout.setup import set_up_study
from saps_mjx.scenes import get_scene
from saps_mjx.core.run_settings import RunSettings
assert jax.device_count() == 4, jax.devices()
study = get_study("libero-distance-proxy").replace(episodes={EPISODES})
n = int(sys.argv[1])
# 25 slots per device: on one device refilled from the whole grid, on four all 100 episodes at once
backend = MJXBackend(get_scene("pick"), devices=jax.devices()[:n])
xla_cache.enable()  # the session's cache (SAPS_MJX_CACHE_DIR)
rows, info = run_study(study, settings=RunSettings(backend=backend, batch_per_device=25))
assert info["devices"] == n and info["backend"] == "mjx" and info["batch_size"] == 25
again = None
if n == 1:  # after another program was traced (raw physics, as bench --study does), the same program again:
    jax.jit(backend.raw_physics(25, 1)).lower(jax.random.split(jax.random.PRNGKey(0), 25))
    setup = set_up_study(study, backend)
    cells, meta = build_cells(study, setup.scene)
    spec = jax.tree.map(lambda x: x[0], chunk_specs(cells, study.seed, study.episodes, 0, 1, len(meta) * study.episodes))
    before = xla_cache.counts()
    StreamedRollout(backend, setup.controller, setup.horizon).compile_for(25, spec)  # traced again, not kept
    traced_hit = xla_cache.counts()["hits"] > before["hits"]
    # The kept program is found by its key (the slots and the episodes' structure), not by the number of
    # episodes: the grid's first episode of every cell (50, enough for the 25 slots) takes it; an episode's
    # key is its variant's and its index's, so these rows are the first run's rows of episode 0. The
    # same cells keep the grid's small programs (the specs') in memory, so only the kept one is compiled.
    rows_again, info_again = run_study(study.replace(episodes=1), settings=RunSettings(backend=backend, batch_per_device=25))
    rows_first = [r for r in rows if r["episode"] == 0]
    again = dict(traced_hit=traced_hit, kept=info["program_kept"], kept_again=info_again["program_kept"],
                 hit_again=info_again["cache_hit"], rows_identical=len(rows_first) == 50 and rows_again == rows_first,
                 compile_s=[info["compile_s"], info_again["compile_s"]])
print(json.dumps({{"rows": rows, "again": again}}))
"""

_runs: dict = {}
# The folder the runs write to: named by tests/conftest.py before any pytest-xdist worker starts, so
# the workers and their controller share it.
RUNS_DIR_VARIABLE = "SAPS_MJX_TEST_MJX_RUNS_DIR"
# Each run's exit status is written last, and whole (moved into place), so its presence means done.
RUN_IN_SHELL = '"$0" -c "$1" "$2" >"$3/$2.out" 2>"$3/$2.err"; echo $? >"$3/$2.rc.part" && mv "$3/$2.rc.part" "$3/$2.rc"'


def runs_dir() -> pathlib.Path:
    return pathlib.Path(os.environ[RUNS_DIR_VARIABLE])


def start() -> dict:
    """Start the 1- and 4-device runs once (4 forced host devices); ``{n: process}``."""
    if not _runs:
        env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu",
                   XLA_FLAGS="--xla_force_host_platform_device_count=4")
        for n in DEVICE_COUNTS:
            # a session of its own, so that stop() ends the shell and the run together
            _runs[n] = subprocess.Popen(["sh", "-c", RUN_IN_SHELL, sys.executable, MJX_RUNS, str(n), str(runs_dir())],
                                        cwd=ROOT, env=env, start_new_session=True)
        (runs_dir() / "started").touch()
    return _runs


def results(timeout: float = 1500) -> dict:
    """``{n: {"rows": result rows, "again": ...}}`` of the runs, once both have finished (``again``,
    the 1-device run's: the study's program traced again, and the study run again). Started now if
    this is the process that starts them and it has not (a test file run on its own)."""
    if "PYTEST_XDIST_WORKER" not in os.environ:
        start()
    folder, deadline = runs_dir(), time.monotonic() + timeout
    assert (folder / "started").exists(), "the MJX runs were never started (tests/conftest.py starts them)"
    out_results = {}
    for n in DEVICE_COUNTS:
        status = folder / f"{n}.rc"
        while not status.exists():
            assert time.monotonic() < deadline, f"the {n}-device MJX run did not finish in {timeout:.0f} s"
            time.sleep(1)
        assert status.read_text().strip() == "0", (folder / f"{n}.err").read_text()[-3000:]
        out_results[n] = json.loads((folder / f"{n}.out").read_text().strip().splitlines()[-1])
    return out_results


def stop() -> None:
    """Kill the runs still going (the session ends without their tests)."""
    for proc in _runs.values():
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
