"""The MuJoCo Warp backend on the CPU (Warp's LLVM path): the physics of a row depends only on its
state and command, never on the world it is given or its neighbours, and one control step lands
where the C engine's does up to float32 physics. Its GPU figures and the paired check against the C
engine on whole studies are in docs/benchmarks.md (scripts/gpu_backends.sh)."""

import numpy as np
import pytest

pytest.importorskip("warp", reason="the warp extra (warp-lang) is not installed")

from saps_mjx.backends.mujoco_backend import MuJoCoBackend  # noqa: E402
from saps_mjx.backends.warp_backend import WarpBackend  # noqa: E402
from saps_mjx.scenes import get_scene  # noqa: E402
from tests.helpers import start_states  # noqa: E402


@pytest.fixture(scope="module")
def pick():
    """The pick scene, six start states and distinct commands (a push of the mocap target each)."""
    scene = get_scene("pick")
    c_engine = MuJoCoBackend(scene, nthread=1)
    n = 6
    states, controls = start_states(c_engine, n)
    mocap_x = scene.model.nu  # first column of the mocap position
    controls[:, mocap_x:mocap_x + 2] += np.linspace(-0.05, 0.05, n)[:, None]
    yield scene, c_engine, WarpBackend(scene, device="cpu"), states, controls
    c_engine.close()


def steps(backend, states, controls, order_per_step, nworld):
    """Control steps of the rows, given to the worlds in ``order_per_step[t]`` at step t."""
    buffers = backend._buffers(nworld)
    s = states.copy()
    for order in order_per_step:
        out, _ = backend.physics_step(s[order], controls[order], *buffers)
        s[order] = out
    return s


def test_a_rows_physics_does_not_depend_on_its_world(pick):
    _, _, warp, states, controls = pick
    fixed = steps(warp, states[:2], controls[:2], [[0, 1]] * 6, nworld=4)
    swapped = steps(warp, states[:2], controls[:2], [[0, 1], [1, 0]] * 3, nworld=4)
    np.testing.assert_array_equal(swapped, fixed)  # rows exchanged worlds every other step
    alone = steps(warp, states[:1], controls[:1], [[0]] * 6, nworld=8)
    np.testing.assert_array_equal(alone[0], fixed[0])  # other worlds, other neighbours


def test_one_control_step_agrees_with_the_c_engine(pick):
    scene, c_engine, warp, states, controls = pick
    c_state, c_sensors = c_engine.physics_step(states, controls, *c_engine._buffers(len(states)))
    w_state, w_sensors = warp.physics_step(states, controls, *warp._buffers(len(states)))
    assert np.isfinite(w_state).all() and np.isfinite(w_sensors).all()
    moved = np.abs(c_state - states).max()
    assert moved > 1e-3  # the step did something to compare
    # float32 against float64, Warp's contacts and solver against the C engine's: close, not equal
    assert np.abs(w_state - c_state).max() < 0.02 * max(1.0, moved)
    assert np.abs(w_sensors - c_sensors).max() < 0.02
    assert warp.deterministic and warp.name == "warp"  # on a CPU its kernels run one world after another


def test_overflows_are_counted_not_printed(pick, capfd):
    _, _, warp, states, controls = pick
    before = dict(warp.overflows)
    steps(warp, states, controls, [list(range(len(states)))] * 3, nworld=len(states))
    stats = warp.physics_stats()
    assert stats["warp_buffer_overflow_row_steps"] == before["capacity"] == 0  # default buffers suffice here
    assert stats["warp_solver_cap_row_steps"] >= before["solver_cap"]
    assert "limit reached" not in capfd.readouterr().out
