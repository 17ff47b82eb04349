"""How far the policy alone's hand lands from where its own chunk would take it, per replan.

    python scripts/own_motion_error.py [--episodes 5] [--seed 7] [--variants a,b,...]

Rolls out the policy alone (no person) of the ``goal-choice-steered`` stand-in on LIBERO-PRO's ten
perturbed tasks with G1's shipped input calibration, on the C engine, and keeps at every replan the
hand's displacement from the place its last chunk's executed part predicted (its forward model's
error: what the controller, contacts and the workspace do to its own command). Replans that come
early (a new stage) are left out: their chunk was cut short, and the stand-in counts no evidence
there. Prints JSON per task: replans, and the 50th, 99th percentile and largest error in mm. The
largest is what ``own_motion_tolerance_m`` must stay above so that the policy alone gets no evidence.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

STUDY = "libero-pro-human-goal-choice-3"
CALIBRATION = "libero-pro-human-goal-choice"  # G1's shipped input calibration: the policy alone's priors


def keep_forward_model_error() -> None:
    """Make the C engine's recorded steps also keep the stand-in's forward-model error and chunk index."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_error(sensordata, physics_state, state) -> dict:
        return {**plain(sensordata, physics_state, state), "outside": np.asarray(state.policy.outside),
                "index": np.asarray(state.policy.index)}

    mujoco_backend.trace_step = with_error


def replan_errors(trace: list[dict], exec_steps: int) -> np.ndarray:
    """|displacement from the forward model| (m) at each replan that followed a fully executed chunk,
    until the episode ended."""
    out, since = [], 0
    for step in trace:
        if bool(step["done"][0]):
            break
        since += 1
        if int(step["index"][0]) == 1:  # replanned on this step (the index restarts at 0, then +1)
            if since == exec_steps + 1:
                out.append(float(np.linalg.norm(step["outside"][0])))
            since = 1
    return np.asarray(out[1:])  # the first replan has no chunk before it


def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.calibrated import with_shipped_calibration
    from saps_mjx.experiments.libero_pro import PERTURBED
    from saps_mjx.policies import policy_params
    from saps_mjx.traces.render import record_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--variants", default=",".join(PERTURBED))
    args = p.parse_args()
    if args.episodes < 1:
        raise SystemExit(f"--episodes: must be an integer >= 1, got {args.episodes}")
    variants = args.variants.split(",")
    if unknown := [v for v in variants if v not in PERTURBED]:
        raise SystemExit(f"--variants: {unknown[0]!r} is not one of the perturbed tasks ({', '.join(PERTURBED)})")
    study = with_shipped_calibration(get_study(STUDY), CALIBRATION, name=STUDY)
    study = study.replace(seed=args.seed, episodes=args.episodes,
                          methods=tuple(m for m in study.methods if m.name == "policy")).validated()
    exec_steps = policy_params(study.policy, **study.policy_params).exec_steps
    keep_forward_model_error()
    out = {"seed": args.seed, "episodes": args.episodes, "tasks": {}}
    for name in variants:
        _, traces = record_episodes(study, name, range(args.episodes))
        err = np.concatenate([replan_errors(t, exec_steps) for t in traces]) * 1000
        out["tasks"][name] = {"replans": int(err.size), "p50_mm": round(float(np.percentile(err, 50)), 2),
                              "p99_mm": round(float(np.percentile(err, 99)), 2), "max_mm": round(float(err.max()), 2)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
