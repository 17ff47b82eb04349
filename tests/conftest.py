import os
import pathlib
import shutil
import tempfile

import pytest

# Tests run on the CPU with the fast C engine unless they ask for MJX explicitly.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The test session shares one fresh compilation cache (never the user's): tests that build the same
# program (the same scene, batch and horizon) compile it once. The CLI's commands use it too.
# A cache the session made is removed at its end (tens of MB a run); one a caller named is kept.
OWN_CACHE = "SAPS_MJX_CACHE_DIR" not in os.environ
if OWN_CACHE:  # made only when none is named: a pytest-xdist worker is given its controller's
    os.environ["SAPS_MJX_CACHE_DIR"] = tempfile.mkdtemp(prefix="saps-mjx-test-cache-")
SESSION_CACHE = os.environ["SAPS_MJX_CACHE_DIR"]
# Named before pytest-xdist starts its workers, which inherit both folders from the environment:
# they share one compilation cache, and the MJX runs' outputs (tests/mjx_runs.py).
OWN_RUNS_DIR = "SAPS_MJX_TEST_MJX_RUNS_DIR" not in os.environ
if OWN_RUNS_DIR:
    os.environ["SAPS_MJX_TEST_MJX_RUNS_DIR"] = tempfile.mkdtemp(prefix="saps-mjx-test-mjx-runs-")
RUNS_DIR = os.environ["SAPS_MJX_TEST_MJX_RUNS_DIR"]
# MuJoCo writes its warnings to MUJOCO_LOG.TXT in the current folder: one the tests made goes too.
MUJOCO_LOG = pathlib.Path("MUJOCO_LOG.TXT").resolve()
LOG_WAS_THERE = MUJOCO_LOG.exists()
# Offscreen rendering needs no display (Mesa or NVIDIA EGL): chosen before mujoco is imported.
import saps_mjx  # noqa: E402
from saps_mjx.cli.common import offscreen_gl  # noqa: E402

offscreen_gl()
# The test process asks for deterministic kernels before any JAX work, as the CLI's main does.
saps_mjx.use_deterministic_gpu_kernels()

from saps_mjx.backends import xla_cache  # noqa: E402

xla_cache.enable(SESSION_CACHE)


WORKERS_CACHE_COUNTS = {"hits": 0, "misses": 0}  # under pytest-xdist: what its workers reported


def pytest_terminal_summary(terminalreporter):
    counts = {k: v + WORKERS_CACHE_COUNTS[k] for k, v in xla_cache.counts().items() if k in WORKERS_CACHE_COUNTS}
    terminalreporter.write_line(f"compilation cache: {counts['hits']} programs served from the session cache, "
                                f"{counts['misses']} compiled ({SESSION_CACHE})")


# A choice: CI's machine has two cores; each worker holds its own JAX and compiled programs, and more
# workers than cores only contend for them.
MAX_WORKERS = 2


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_auto_num_workers(config):
    """pytest-xdist's ``-n auto`` (pyproject's addopts): up to MAX_WORKERS for the suite or a folder, none
    for one file, whose tests one worker would take whole (``--dist loadfile``) after the start-up of two."""
    one_file = len(config.args) == 1 and config.args[0].split("::")[0].endswith(".py")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return 0 if one_file else min(MAX_WORKERS, cores)


def start_mjx_runs_if_selected(config, nodeids) -> None:
    """Start the MJX device runs in the background when their tests are selected (tests/mjx_runs.py)."""
    if not config.option.collectonly and any("test_mjx_devices.py::" in nodeid for nodeid in nodeids):
        from tests import mjx_runs

        mjx_runs.start()


# The files that take longest on two workers, longest first. pytest-xdist hands whole files out in the
# order they are collected (--no-loadscope-reorder in pyproject's addopts; by default it would go by
# their number of tests), so these start first and the short files fill in around them: no worker
# starts a long file while the other is left with nothing to do. The two files that build MuJoCo Warp's
# kernels on a fresh machine (about two minutes, cached on disk after) do not start together: the
# second starts once the other worker has gone through files that need no Warp, and finds them built.
LONGEST_FIRST = (  # from --durations and per-file sums of a whole run
    "test_mjx_warp.py",
    "test_operator_blocks.py",
    "test_release.py",
    "test_backends.py",
    "test_run_together.py",
    "test_pilot.py",
    "test_decision_map.py",
    "test_readme_snippets.py",
    "test_calibration.py",
    "test_launch.py",
    "test_nothing_rewritten.py",
    "test_workers.py",
    "test_learned.py",
    "test_calibration_resume.py",
    "test_run.py",
    "test_cli.py",
    "test_calibration_fit.py",
    "test_goal_choice.py",
    "test_validate.py",
)
# Last: its tests read the MJX runs started at collection (tests/mjx_runs.py), and a worker that came
# to it early would wait for them while other files could run.
LAST = ("test_mjx_devices.py",)


def file_rank(item) -> int:
    name = item.path.name
    if name in LAST:
        return len(LONGEST_FIRST) + 1
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


@pytest.hookimpl(trylast=True)  # after -m / -k deselection
def pytest_collection_modifyitems(config, items):
    items.sort(key=file_rank)  # stable: a file's tests stay together and in their order
    if not hasattr(config, "workerinput"):  # a pytest-xdist worker leaves them to its controller
        start_mjx_runs_if_selected(config, [item.nodeid for item in items])


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_node_collection_finished(node, ids):
    """pytest-xdist's controller collects nothing itself: it starts the runs from a worker's selection."""
    start_mjx_runs_if_selected(node.config, ids)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    for key, value in getattr(node, "workeroutput", {}).get("xla_cache_counts", {}).items():
        WORKERS_CACHE_COUNTS[key] += value


def pytest_sessionfinish(session):
    from tests import mjx_runs

    mjx_runs.stop()  # runs whose tests never came (-x, an interrupt) do not outlive the session
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: its counts go to the controller
        session.config.workeroutput["xla_cache_counts"] = {k: xla_cache.counts()[k] for k in WORKERS_CACHE_COUNTS}


def pytest_unconfigure(config):
    """Leave nothing behind: the session's compilation cache, and a MuJoCo log the tests wrote."""
    if OWN_CACHE:
        shutil.rmtree(SESSION_CACHE, ignore_errors=True)
    if OWN_RUNS_DIR:
        shutil.rmtree(RUNS_DIR, ignore_errors=True)
    if not LOG_WAS_THERE:
        MUJOCO_LOG.unlink(missing_ok=True)
