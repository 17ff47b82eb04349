"""What a substep of the C engine costs on the states a study really visits.

Runs a study on the C engine while sampling (physics state, command) pairs from its physics calls,
then replays each pair for one control step on one thread with MuJoCo's timers: microseconds per
substep in all and by stage, solver iterations and contacts, against the scene's resting arm (what
``bench``'s raw physics steps). Multiplied by the study's stepped rows (its manifest's
``physics_rows_stepped``) and divided by the threads, this is the floor under the study's physics.

    python scripts/physics_cost.py                      # libero-distance-proxy, 4 episodes per cell
    python scripts/physics_cost.py --study calvin --episodes 2
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import jax
import mujoco
import numpy as np

from saps_mjx.experiments import get_study
from saps_mjx.backends import mujoco_backend
from saps_mjx.rollout.run import run_study
from saps_mjx.scenes import get_scene
from saps_mjx.core.run_settings import RunSettings

PAIRS_PER_CALL = 8  # sampled from each physics call's rows (a choice: thousands of pairs in all)


def sample_pairs(study, max_pairs: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(state, command, state a control step later) rows sampled from the study's physics calls
    (seeded, so reproducible)."""
    pairs, step = [], mujoco_backend.MuJoCoBackend.physics_step

    def sampling(self, states, controls, out_state, out_sensor):
        after, sensors = step(self, states, controls, out_state, out_sensor)
        if len(pairs) < max_pairs:
            rng = np.random.default_rng(len(pairs))
            for i in rng.choice(len(states), min(PAIRS_PER_CALL, len(states)), replace=False):
                pairs.append((states[i].copy(), controls[i].copy(), after[i].copy()))
        return after, sensors

    mujoco_backend.MuJoCoBackend.physics_step = sampling
    try:
        run_study(study, RunSettings(backend="mujoco"))
    finally:
        mujoco_backend.MuJoCoBackend.physics_step = step
    return pairs


def replay(model, pairs, n_substeps: int) -> dict:
    """One control step of every pair on one thread: wall and timer microseconds per substep, and how
    many replays ended in the rollout's own state bit for bit (the replay is the study's physics)."""
    d = mujoco.MjData(model)
    timers = {n: int(getattr(mujoco.mjtTimer, n)) for n in dir(mujoco.mjtTimer) if n.startswith("mjTIMER_")}
    spent, iterations, contacts, wall, same = collections.Counter(), [], [], 0.0, 0
    end = np.empty(mujoco.mj_stateSize(model, mujoco_backend.STATE_SPEC))
    for state, command, after in pairs:
        mujoco.mj_resetData(model, d)
        mujoco.mj_setState(model, d, state, mujoco_backend.STATE_SPEC)
        mujoco.mj_setState(model, d, command, mujoco_backend.CONTROL_SPEC)
        t0 = time.perf_counter()
        for _ in range(n_substeps):
            mujoco.mj_step(model, d)
            iterations.append(int(d.solver_niter[0]))
            contacts.append(int(d.ncon))
        wall += time.perf_counter() - t0
        mujoco.mj_getState(model, d, end, mujoco_backend.STATE_SPEC)
        same += bool(np.array_equal(end, after))
        for name, i in timers.items():
            if i < len(d.timer):
                spent[name] += d.timer[i].duration
    n = n_substeps * len(pairs)
    return {"substeps": n, "replays_equal_to_rollout": f"{same} of {len(pairs)}", "us_per_substep": round(1e6 * wall / n, 2),
            "by_stage_us": {k.removeprefix("mjTIMER_").lower(): round(1e6 * v / n, 2)
                            for k, v in spent.most_common() if v > 0},
            "solver_iterations_mean": round(float(np.mean(iterations)), 2),
            "contacts_mean": round(float(np.mean(contacts)), 2)}


def resting(scene, control_steps: int = 20) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Raw physics' pairs: one nominal episode's initial state, its command held, for ``control_steps``
    control steps (as ``bench`` steps it)."""
    model = scene.model
    nominal = jax.tree.map(lambda x: x[0], scene.variant_params())
    init = jax.device_get(scene.reset(jax.random.PRNGKey(0), nominal))
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.ctrl[:] = init.qpos, init.qvel, init.ctrl
    d.mocap_pos[:], d.mocap_quat[:] = init.mocap_pos, init.mocap_quat
    mujoco.mj_forward(model, d)
    command = np.concatenate([d.ctrl, d.mocap_pos.ravel(), d.mocap_quat.ravel()])
    pairs, size = [], mujoco.mj_stateSize(model, mujoco_backend.STATE_SPEC)
    state = np.empty(size)
    mujoco.mj_getState(model, d, state, mujoco_backend.STATE_SPEC)
    for _ in range(control_steps):  # as the rollout steps: each control step from the state alone
        mujoco.mj_resetData(model, d)
        mujoco.mj_setState(model, d, state, mujoco_backend.STATE_SPEC)
        mujoco.mj_setState(model, d, command, mujoco_backend.CONTROL_SPEC)
        for _ in range(scene.n_substeps):
            mujoco.mj_step(model, d)
        after = np.empty(size)
        mujoco.mj_getState(model, d, after, mujoco_backend.STATE_SPEC)
        pairs.append((state, command, after))
        state = after
    return pairs * 10  # ten times over: enough substeps for steady timings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="libero-distance-proxy")
    ap.add_argument("--episodes", type=int, default=4, help="episodes per cell of the sampled run")
    ap.add_argument("--pairs", type=int, default=4000, help="(state, command) pairs to replay at most")
    args = ap.parse_args()
    study = get_study(args.study).replace(episodes=args.episodes).validated()
    scene = get_scene(study.scene)
    pairs = sample_pairs(study, args.pairs)
    out = {"study": study.name, "episodes_per_cell": args.episodes, "mujoco": mujoco.__version__,
           "visited": replay(scene.model, pairs, scene.n_substeps),
           "resting": replay(scene.model, resting(scene), scene.n_substeps)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
