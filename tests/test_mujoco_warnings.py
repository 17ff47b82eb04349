"""MuJoCo's warnings become counts in the run info and the report, never lines in the terminal or a
MUJOCO_LOG.TXT in the working folder."""

import mujoco

from saps_mjx.backends.mujoco_backend import MuJoCoBackend
from saps_mjx.reports.run_report import _run_description
from saps_mjx.scenes import get_scene
from tests.helpers import start_states


def test_unstable_states_are_counted_by_kind_not_printed(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)  # where MuJoCo would write MUJOCO_LOG.TXT
    scene = get_scene("pick")
    hook_before = mujoco.get_mju_user_warning()  # another backend's, when one is alive in this process
    backend = MuJoCoBackend(scene, nthread=2)
    n = 4
    states, controls = start_states(backend, n)
    qvel = 1 + scene.model.nq  # the state vector: time, qpos, qvel, ...
    states[1:3, qvel:qvel + 3] = 1e12  # two rows MuJoCo will call unstable
    backend.physics_step(states, controls, *backend._buffers(n))
    counts = backend.physics_stats()["mujoco_warnings"]
    backend.close()
    assert counts == {"Nan, Inf or huge value in QVEL": 2}
    assert "unstable" not in capfd.readouterr().err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert mujoco.get_mju_user_warning() == hook_before  # the process's hook is given back


def test_the_report_says_what_mujoco_warned():
    summary = [{"scene": "pick", "method": "policy", "variant": "nominal", "episodes": 1}]
    text = _run_description({"wall_s": 1.0, "mujoco_warnings": {"Nan, Inf or huge value in QACC": 3}}, summary, 1)
    assert 'MuJoCo warned 3 x "Nan, Inf or huge value in QACC"' in text
    assert "warned" not in _run_description({"wall_s": 1.0, "mujoco_warnings": {}}, summary, 1)
