"""The MJX runs behind tests/test_mjx_devices.py, started in the background as soon as the suite is
collected (tests/conftest.py): their minutes of XLA compiles run on one core each and overlap the
rest of the suite instead of adding to it. One module holds them, so conftest and the test share the
same processes."""

import json
import os
import pathlib
import subprocess
import sys
import tempfile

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
    rows_again, info_again = run_study(study, settings=RunSettings(backend=backend, batch_per_device=25))  # the kept program
    again = dict(traced_hit=traced_hit, kept=info["program_kept"], kept_again=info_again["program_kept"],
                 hit_again=info_again["cache_hit"], rows_identical=rows_again == rows,
                 compile_s=[info["compile_s"], info_again["compile_s"]])
print(json.dumps({{"rows": rows, "again": again}}))
"""

_runs: dict = {}


def start() -> dict:
    """Start the 1- and 4-device runs once (4 forced host devices); ``{n: (process, stdout, stderr)}``."""
    if not _runs:
        env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu",
                   XLA_FLAGS="--xla_force_host_platform_device_count=4")
        for n in DEVICE_COUNTS:
            out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")  # files: a pipe could fill
            _runs[n] = (subprocess.Popen([sys.executable, "-c", MJX_RUNS, str(n)], cwd=ROOT, env=env, text=True,
                                         stdout=out, stderr=err), out, err)
    return _runs


def results(timeout: float = 1500) -> dict:
    """``{n: {"rows": result rows, "again": ...}}`` of the runs (started now if not yet), once both have
    finished (``again``, the 1-device run's: the study's program traced again, and the study run again)."""
    out_results = {}
    for n, (proc, out, err) in start().items():
        proc.wait(timeout=timeout)
        out.seek(0), err.seek(0)
        assert proc.returncode == 0, err.read()[-3000:]
        out_results[n] = json.loads(out.read().strip().splitlines()[-1])
    return out_results


def stop() -> None:
    """Kill the runs still going (the session ends without their tests)."""
    for proc, _, _ in _runs.values():
        if proc.poll() is None:
            proc.kill()
