"""MJX on CPU with 4 forced host devices (compiling MJX dominates, so both checks share the runs):
the default study gives the same numbers on 1 and 4 devices (with the same per-device batch, so on
one device its episodes stream through the slots in other slots and at other times), and
success intervals that overlap the C engine's. The two programs compile in two subprocesses at
once (XLA compiles on one core each)."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

from experiments import get_study
from saps_mjx.evaluate import run_study
from saps_mjx.statistics.summaries import summarize_methods

ROOT = pathlib.Path(__file__).resolve().parents[1]
EPISODES = 2  # per cell: 5 methods x 10 variants x 2 = 100 episodes

MJX_RUNS = f"""
import json
import sys
import jax
from experiments import get_study
from saps_mjx.backends.mjx_backend import MJXBackend
from saps_mjx.evaluate import run_study
from scenes import get_scene
assert jax.device_count() == 4, jax.devices()
study = get_study("libero-distance").replace(episodes={EPISODES})
n = int(sys.argv[1])
# 25 slots per device: on one device refilled from the whole grid, on four all 100 episodes at once
rows, info = run_study(study, backend=MJXBackend(get_scene("pick"), devices=jax.devices()[:n]), batch_size=25)
assert info["devices"] == n and info["backend"] == "mjx" and info["batch_size"] == 25
print(json.dumps(rows))
"""


@pytest.fixture(scope="module")
def mjx_rows():
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu",
               XLA_FLAGS="--xla_force_host_platform_device_count=4")
    procs = {n: subprocess.Popen([sys.executable, "-c", MJX_RUNS, str(n)], cwd=ROOT, env=env, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE) for n in (1, 4)}
    rows = {}
    for n, proc in procs.items():
        out, err = proc.communicate(timeout=1500)
        assert proc.returncode == 0, err[-3000:]
        rows[n] = json.loads(out.strip().splitlines()[-1])
    return rows[1], rows[4]


@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_devices(mjx_rows):
    one, four = mjx_rows
    assert len(one) == len(four) == 100
    assert one == four  # same seed, same numbers, on 1 or 4 devices


@pytest.mark.slow
def test_default_study_success_intervals_overlap_between_backends(mjx_rows):
    """Same study, both engines: per-method success intervals (Wilson 95%) overlap."""
    mjx, _ = mjx_rows
    c_rows, info = run_study(get_study("libero-distance").replace(episodes=EPISODES), backend="mujoco",
                             batch_size=100)
    assert info["backend"] == "mujoco"
    assert not any(r["diverged"] for r in c_rows + mjx)
    for r in mjx:
        r["success"] = bool(r["success"])
    c_engine = {s["method"]: s for s in summarize_methods(c_rows)}
    for method, m in {s["method"]: s for s in summarize_methods(mjx)}.items():
        c = c_engine[method]
        assert c["episodes"] == m["episodes"] == 10 * EPISODES
        assert c["success_ci_low"] <= m["success_ci_high"] and m["success_ci_low"] <= c["success_ci_high"], \
            (method, c["success_rate"], m["success_rate"])
