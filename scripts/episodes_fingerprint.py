"""A sha256 of the episodes table of a few registered studies, each run small on the C engine (with and
without shared physics, and two C engines sharing one grid), the host backend (environments stepped in
this process) and MJX on the CPU: run before and after a change to the backends, the lines must match.

    .venv/bin/python scripts/episodes_fingerprint.py [--only NAME,...]

One line per run: ``NAME sha256 rows``. Runs in a few minutes on two cores (MJX's compile is most of it).
"""

from __future__ import annotations

import argparse
import hashlib
import pathlib
import sys
import tempfile

import mujoco
import numpy as np

from saps_mjx.backends.host_backend import HostBackend
from saps_mjx.backends.mujoco_backend import MuJoCoBackend
from saps_mjx.reports.dataframes import EPISODES_CSV, write_episodes
from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import run_study
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.scenes import get_scene, register_scene
from saps_mjx.scenes.pick_place import PickPlaceScene
from saps_mjx.sim.study import MethodSpec

EPISODES = 2  # per cell: a small grid, enough for every slot to be refilled at the batch sizes below


class InProcessAdapter:
    """The pick scene's own MJCF stepped in Python, the host backend's environment contract."""

    def __init__(self, model_path: str, n_substeps: int):
        self.model_path, self.n_substeps = model_path, n_substeps

    def make(self, task):
        model = mujoco.MjModel.from_xml_path(self.model_path)
        return {"model": model, "data": mujoco.MjData(model)}

    def reset(self, env, start):
        m, d = env["model"], env["data"]
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:], d.ctrl[:] = start["qpos"], start["qvel"], start["ctrl"]
        d.mocap_pos[:], d.mocap_quat[:] = start["mocap_pos"], start["mocap_quat"]
        mujoco.mj_forward(m, d)
        return np.array(d.sensordata)

    def step(self, env, controls):
        m, d = env["model"], env["data"]
        nu, nmocap = m.nu, m.nmocap
        d.ctrl[:] = controls[:nu]
        d.mocap_pos[:] = np.reshape(controls[nu:nu + 3 * nmocap], (nmocap, 3))
        d.mocap_quat[:] = np.reshape(controls[nu + 3 * nmocap:], (nmocap, 4))
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        return np.array(d.sensordata)

    def close(self, env):
        pass


@register_scene("fingerprint-host-pick")
class HostPickScene(PickPlaceScene):
    """The pick scene for the host backend."""

    name = "fingerprint-host-pick"
    n_sensordata = property(lambda self: self.model.nsensordata)

    def host_adapter(self):
        return InProcessAdapter(self.asset, self.n_substeps)

    def reset(self, key, variant) -> dict:
        start = super().reset(key, variant)
        return {"task": 0, "qpos": start.qpos, "qvel": start.qvel, "mocap_pos": start.mocap_pos,
                "mocap_quat": start.mocap_quat, "ctrl": start.ctrl}


def small(name: str, **kw):
    return get_study(name).replace(episodes=EPISODES, **kw)


def runs():
    """``name -> () -> rows``: each run made only when it is asked for."""
    pick = lambda **kw: MuJoCoBackend(get_scene("pick"), **kw)
    host_study = small("libero-distance-proxy", scene="fingerprint-host-pick", calibration="",
                       variants=("nominal", "d0.29_dx-0.08_dy-0.28"), methods=(MethodSpec("policy"), MethodSpec("cosine")),
                       time_limit_scale=0.2)
    return {
        "mujoco/libero-distance": lambda: run_study(small("libero-distance"), RunSettings("mujoco", 16)),
        "mujoco/libero-distance-proxy": lambda: run_study(small("libero-distance-proxy"), RunSettings("mujoco", 7)),
        "mujoco-unshared/libero-distance-proxy": lambda: run_study(
            small("libero-distance-proxy"), RunSettings(pick(share_physics=False), 7)),
        "mujoco+mujoco/libero-distance-proxy": lambda: run_study(
            small("libero-distance-proxy"), RunSettings((pick(nthread=1), pick(nthread=1, share_physics=False)), 5, 6)),
        "mujoco/cosine-k": lambda: run_study(small("cosine-k"), RunSettings("mujoco", 32)),
        "mujoco/rules": lambda: run_study(small("rules"), RunSettings("mujoco")),
        "mujoco/steerability": lambda: run_study(small("steerability"), RunSettings("mujoco")),
        "mujoco/libero-pro-proxy": lambda: run_study(small("libero-pro-proxy"), RunSettings("mujoco", 24)),
        "mujoco/calvin-chains-proxy": lambda: run_study(small("calvin-chains-proxy"), RunSettings("mujoco")),
        "host/fingerprint-host-pick": lambda: run_study(
            host_study, RunSettings(HostBackend(get_scene("fingerprint-host-pick"), n_workers=0), 3)),
        "mjx/libero-distance-proxy": lambda: run_study(small("libero-distance-proxy"), RunSettings("mjx", 25)),
    }


def fingerprint(rows: list[dict]) -> str:
    with tempfile.TemporaryDirectory() as folder:
        write_episodes(folder, rows)
        return hashlib.sha256((pathlib.Path(folder) / EPISODES_CSV).read_bytes()).hexdigest()


def main(argv=None) -> int:
    table = runs()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", help=f"comma-separated runs of: {', '.join(table)}")
    args = parser.parse_args(argv)
    names = args.only.split(",") if args.only else list(table)
    for name in names:
        if name not in table:
            print(f"--only: unknown run {name!r}; choose of {', '.join(table)}", file=sys.stderr)
            return 2
        rows, _ = table[name]()
        print(f"{name} {fingerprint(rows)} {len(rows)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
