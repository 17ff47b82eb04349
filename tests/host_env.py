"""A small host environment for the host backend's tests: a scene's own MuJoCo model stepped in Python,
in the worker process, whose step can be told (by files) to kill its worker, hang or raise, once each.

It imports only NumPy and MuJoCo, so that a worker starts quickly."""

import os
import signal
import time

import mujoco
import numpy as np

FAULT_AT_STEP = 5  # a choice: after the warm-up's single step, early in every episode


class MuJoCoAdapter:
    """``make/reset/step/close`` over the MJCF at ``model_path``; controls are (ctrl, mocap pos, mocap quat).

    As an episode's step FAULT_AT_STEP comes, the one worker that removes a file from the folder
    ``fault_dir`` does what it says: ``kill`` (SIGKILL, as a segfault ends a process), ``hang`` or
    ``raise``."""

    def __init__(self, model_path: str, n_substeps: int, fault_dir: str | None = None):
        self.model_path, self.n_substeps, self.fault_dir = model_path, n_substeps, fault_dir

    def make(self, task):
        model = mujoco.MjModel.from_xml_path(self.model_path)
        return {"model": model, "data": mujoco.MjData(model), "steps": 0}

    def reset(self, env, start):
        m, d = env["model"], env["data"]
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = start["qpos"], start["qvel"], start["ctrl"]
        d.mocap_pos[:], d.mocap_quat[:] = start["mocap_pos"], start["mocap_quat"]
        mujoco.mj_forward(m, d)
        env["steps"] = 0
        return np.array(d.sensordata)

    def step(self, env, controls):
        m, d = env["model"], env["data"]
        env["steps"] += 1
        if env["steps"] == FAULT_AT_STEP:
            self.maybe_fail()
        nu, nmocap = m.nu, m.nmocap
        d.ctrl[:] = controls[:nu]
        d.mocap_pos[:] = np.reshape(controls[nu:nu + 3 * nmocap], (nmocap, 3))
        d.mocap_quat[:] = np.reshape(controls[nu + 3 * nmocap:], (nmocap, 4))
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        return np.array(d.sensordata)

    def maybe_fail(self):
        """Do what the first fault file left in the folder ``fault_dir`` says (in name order), once."""
        if not self.fault_dir:
            return
        for name in sorted(os.listdir(self.fault_dir)):
            path = os.path.join(self.fault_dir, name)
            try:
                with open(path) as f:
                    what = f.read().strip()
                os.remove(path)  # only one worker gets to remove it: each fault happens once
            except FileNotFoundError:
                continue
            if what == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            elif what == "raise":
                raise RuntimeError("the simulator lost its model")
            time.sleep(3600)  # "hang"

    def close(self, env):
        pass
