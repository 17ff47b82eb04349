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
SESSION_CACHE = os.environ.setdefault("SAPS_MJX_CACHE_DIR", tempfile.mkdtemp(prefix="saps-mjx-test-cache-"))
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


def pytest_terminal_summary(terminalreporter):
    counts = xla_cache.counts()
    terminalreporter.write_line(f"compilation cache: {counts['hits']} programs served from the session cache, "
                                f"{counts['misses']} compiled ({SESSION_CACHE})")


@pytest.hookimpl(trylast=True)  # after -m / -k deselection
def pytest_collection_modifyitems(config, items):
    """Start the MJX device runs in the background when their tests are selected (tests/mjx_runs.py)."""
    if not config.option.collectonly and any("test_mjx_devices.py::" in item.nodeid for item in items):
        from tests import mjx_runs

        mjx_runs.start()


def pytest_sessionfinish(session):
    from tests import mjx_runs

    mjx_runs.stop()  # runs whose tests never came (-x, an interrupt) do not outlive the session


def pytest_unconfigure(config):
    """Leave nothing behind: the session's compilation cache, and a MuJoCo log the tests wrote."""
    if OWN_CACHE:
        shutil.rmtree(SESSION_CACHE, ignore_errors=True)
    if not LOG_WAS_THERE:
        MUJOCO_LOG.unlink(missing_ok=True)
