"""A host worker that dies or hangs is restarted and its episodes run again from their keys: the rows
are an undisturbed run's, and the run info counts the restarts."""

import jax
import numpy as np
import pytest

from saps_mjx.backends.host_backend import MAX_EPISODE_RESTARTS, HostBackend, HostEnvironmentError, Workers
from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import run_study
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.scenes import get_scene, register_scene
from saps_mjx.scenes.pick_place import PickPlaceScene
from saps_mjx.sim.study import MethodSpec
from host_env import FAULT_AT_STEP, MuJoCoAdapter

HANG_TIMEOUT_S = 3.0  # a choice for the test: far above a step of this small scene, short to wait for


@register_scene("test-host-pick")
class HostPickScene(PickPlaceScene):
    """The pick scene, stepped in Python by host workers (:class:`host_env.MuJoCoAdapter`)."""

    name = "test-host-pick"
    fault_dir = None  # set by a test: where the adapter looks for its faults
    n_sensordata = property(lambda self: self.model.nsensordata)

    def host_adapter(self):
        return MuJoCoAdapter(self.asset, self.n_substeps, None if self.fault_dir is None else str(self.fault_dir))

    def reset(self, key, variant) -> dict:
        start = super().reset(key, variant)
        return {"task": 0, "qpos": start.qpos, "qvel": start.qvel, "mocap_pos": start.mocap_pos,
                "mocap_quat": start.mocap_quat, "ctrl": start.ctrl}


STUDY = get_study("libero-distance-proxy").replace(
    scene="test-host-pick", episodes=2, variants=("nominal", "d0.29_dx-0.08_dy-0.28"), calibration="",
    methods=(MethodSpec("policy"), MethodSpec("cosine")), time_limit_scale=0.1)


def run_with(faults: tuple[str, ...], tmp_path):
    """The study's rows and run info on two host workers, with ``faults`` told to step-5 calls in turn."""
    scene = get_scene("test-host-pick")
    HostPickScene.fault_dir = tmp_path / "faults"
    HostPickScene.fault_dir.mkdir(exist_ok=True)
    for i, fault in enumerate(faults):
        (HostPickScene.fault_dir / f"{i}").write_text(fault)
    backend = HostBackend(scene, n_workers=2, reply_timeout_s=HANG_TIMEOUT_S)
    try:
        return run_study(STUDY, RunSettings(backend=backend, batch_per_device=3))
    finally:
        HostPickScene.fault_dir = None


def test_a_worker_that_dies_or_hangs_is_restarted_and_its_episodes_give_the_same_rows(tmp_path):
    rows, info = run_with((), tmp_path)
    assert len(rows) == 8 and info["host_worker_restarts"] == 0 and info["host_episodes_rerun"] == 0
    # every episode step happens on a lockstep step, and three slots step at most three at a time
    steps = sum(int(r["steps"]) for r in rows)
    assert steps / 3 <= info["host_control_steps"] <= steps, info
    again, info = run_with(("kill", "hang"), tmp_path)
    assert not list((tmp_path / "faults").iterdir())  # both faults happened
    assert info["host_worker_restarts"] == 2 and info["host_episodes_rerun"] >= 2, info
    assert again == rows  # nothing in a row tells of it


def test_an_environment_that_raises_is_one_line_for_its_slots_not_a_restart(tmp_path):
    scene = get_scene("test-host-pick")
    (tmp_path / "0").write_text("raise")
    workers = Workers(MuJoCoAdapter(scene.asset, scene.n_substeps, str(tmp_path)), 2)
    try:
        start = jax.device_get(scene.reset(jax.random.PRNGKey(0), scene.variants[0].params))
        hold = np.concatenate([start["ctrl"], np.ravel(start["mocap_pos"]), np.ravel(start["mocap_quat"])])
        workers.call("reset", {0: start, 1: start, 2: start})
        for _ in range(FAULT_AT_STEP - 1):
            workers.call("step", {0: hold, 1: hold, 2: hold})
        with pytest.raises(HostEnvironmentError) as caught:
            workers.call("step", {0: hold, 1: hold, 2: hold})
        assert caught.value.reason == "RuntimeError: the simulator lost its model"
        assert caught.value.slots in ([0, 2], [1])  # the slots of the worker that raised
        assert workers.restarts == 0 and MAX_EPISODE_RESTARTS >= 1
    finally:
        workers.close()
