"""Why Cosine's blend does not finish the subtask where a goal-choice chain breaks, read step by step.

    python scripts/chain_blend_state.py [--study calvin-chains-goal-choice] [--method cosine]

Reads the kept run of ``saps-mjx validate STUDY`` (``experiments/chains/STUDY/``, a chain protocol
whose study has the goal-choice stand-in) and rolls out again, on the C engine (which gives
the run's own episodes) and the pre-registered seed, every chain episode of ``--method`` that completes
fewer subtasks than the policy alone on the same chain and episode. For each, at the stage where it
stops, it keeps every step's policy proposal, the operator's delivered command, Cosine's alpha, both
subgoal machines' phases, the operator's subgoal and its camera error at the subtask's object, and
prints: the steps engaged and with input, the mean cosine and alpha over the steps with input, how
often the two machines are in the same phase, the distance from the gripper to the operator's subgoal
over the stage, the subtask's joint progress, and each machine's failed attempts. docs/trust.md's
CALVIN section quotes it.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHAINS_KEPT = ROOT / "experiments" / "chains"
PHASES = ("approach", "descend", "act", "hold", "retreat")  # scenes/calvin.py's expert machine


def keep_blend_state() -> None:
    """Make the C engine's recorded steps also keep both sides of the blend and both subgoal machines."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_blend(sensordata, physics_state, state) -> dict:
        pol, op = state.policy, state.operator
        rows = np.arange(np.asarray(pol.index).shape[0])
        return {**plain(sensordata, physics_state, state),
                "a_policy": np.asarray(pol.chunk)[rows, np.asarray(pol.index) - 1],
                "a_human": np.asarray(op.delivered), "alpha": np.asarray(state.last_alpha),
                "engaged": np.asarray(op.trigger.active, bool), "testing": np.asarray(op.trigger.test_steps) > 0,
                "op_phase": np.asarray(op.phase.phase), "op_failures": np.asarray(op.phase.failures),
                "pol_phase": np.asarray(pol.phase.phase), "pol_failures": np.asarray(pol.phase.failures),
                "op_goal": np.asarray(op.submove.goal), "bias": np.asarray(op.percept_bias),
                "memorised": np.asarray(pol.memorised, bool), "alignment": np.asarray(op.alignment)}

    mujoco_backend.trace_step = with_blend


def cosine(a, b) -> np.ndarray:
    """Per row, the cosine of two 6-D motions (0 where either is zero, as the rule defines it)."""
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    return np.where((na > 0) & (nb > 0), np.sum(a * b, -1) / np.maximum(na * nb, 1e-12), 0.0)


def stage_numbers(scene, trace: list[dict], stage: int, subtask: str, eps: float) -> dict:
    """The numbers of one stage of one recorded episode (its first row: the chosen method)."""
    import jax.numpy as jnp

    from saps_mjx.scenes.calvin import JNT, OBJ, SKILL

    at = lambda key: np.array([np.asarray(t[key])[0] for t in trace])
    steps = np.flatnonzero(at("stage").astype(int) == stage)
    pick = lambda key: at(key)[steps]
    obs = [scene.observe(jnp.asarray(s)) for s in pick("sensordata")]
    tcp = np.array([np.asarray(o.tcp_pos) for o in obs])
    joints = np.array([np.asarray(o.joints) for o in obs])
    a_p, a_h, alpha = pick("a_policy")[:, :6], pick("a_human")[:, :6], pick("alpha")
    with_input = np.linalg.norm(a_h, axis=-1) > eps
    cos = cosine(a_h, a_p)
    op_phase, pol_phase = pick("op_phase").astype(int), pick("pol_phase").astype(int)
    gap = np.linalg.norm(pick("op_goal") - tcp, axis=-1)
    skill = SKILL[subtask]
    obj, jnt = int(OBJ[skill]), int(JNT[skill])
    # the operator's camera error at the subtask's object, far from it (its per-episode bias)
    bias = np.linalg.norm(pick("bias")[0, obj])
    thirds = np.array_split(gap, 3)
    mean = lambda x: round(float(np.mean(x)), 3) if np.size(x) else None
    push = skill < 6  # drawer, slider, lightbulb: a joint pushed along its axis
    engaged = pick("engaged").astype(bool)
    # where the robot comes within the operator's reach of its subgoal while it watches: how fast it goes
    speed = np.linalg.norm(pick("action")[:, :3], axis=-1)
    watching_near = ~engaged & (gap < 0.04)
    taken = np.linalg.norm(pick("alignment"), axis=-1) > 0
    # a step whose stored alignment becomes a new offset: one taken there and kept (an offset taken while
    # the operator stays engaged is not kept, so it is not counted: the operator zeroes it while it steers)
    alignment = pick("alignment")
    kept_new = np.concatenate([[False], np.any(alignment[1:] != alignment[:-1], axis=-1)]) & taken
    hands_on_before = np.concatenate([[False], (engaged & ~pick("testing").astype(bool))[:-1]])
    onsets = np.flatnonzero(engaged & ~np.concatenate([[False], engaged[:-1]]))
    return {
        "steps": int(steps.size),
        "watching_within_4cm_steps": int(watching_near.sum()),
        "min_executed_speed_watching_within_4cm": round(float(speed[watching_near].min()), 3) if watching_near.any() else None,
        "steps_with_an_alignment_taken": int(taken.sum()),
        "offsets_kept_taken_watching": int((kept_new & ~hands_on_before).sum()),
        "offsets_kept_taken_steering": int((kept_new & hands_on_before).sum()),
        "onsets": [f"{PHASES[op_phase[i]]}/{PHASES[pol_phase[i]]}" for i in onsets],  # operator's / policy's phase
        "share_input_operator_approach_policy_past_it": mean((op_phase == 0) & (pol_phase > 0) & with_input)
        if with_input.any() else None, "engaged_share": mean(pick("engaged")), "input_share": mean(with_input),
        "test_release_share": mean(pick("testing")),
        "mean_cos_with_input": mean(cos[with_input]), "mean_alpha_with_input": mean(alpha[with_input]),
        "share_cos_below_0_with_input": mean(cos[with_input] < 0),
        "mean_policy_speed_with_input": mean(np.linalg.norm(a_p[with_input, :3], axis=-1)),
        "mean_human_speed_with_input": mean(np.linalg.norm(a_h[with_input, :3], axis=-1)),
        "same_phase_share": mean(op_phase == pol_phase),
        "operator_phases": dict(collections.Counter(PHASES[p] for p in op_phase)),
        "policy_phases": dict(collections.Counter(PHASES[p] for p in pol_phase)),
        "gap_to_operator_subgoal_m_by_third": [mean(t) for t in thirds],
        "operator_camera_bias_m": round(float(bias), 3),
        "joint_moved": round(float(joints[-1, jnt] - joints[0, jnt]), 3) if push else None,
        "joint_range": [round(float(joints[:, jnt].min()), 3), round(float(joints[:, jnt].max()), 3)] if push else None,
        "operator_failed_attempts": int(pick("op_failures")[-1] - pick("op_failures")[0]),
        "policy_failed_attempts": int(pick("pol_failures")[-1] - pick("pol_failures")[0]),
    }


def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.calvin import CHAINS
    from saps_mjx.traces.render import per_step, record_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", default="calvin-chains-goal-choice", help="a kept chain protocol run (default C2's)")
    p.add_argument("--method", default="cosine")
    p.add_argument("--chains", default="", help="only these chains, comma-separated (default: every broken one)")
    args = p.parse_args()
    kept = CHAINS_KEPT / args.study
    if not (kept / args.study / "episodes.csv").is_file():
        raise SystemExit(f"--study: no kept run {kept / args.study / 'episodes.csv'}; allowed: a folder of experiments/chains")
    seed = json.loads((kept / "preregistration.json").read_text())["seed"]
    with open(kept / args.study / "episodes.csv", newline="") as f:
        done = {(r["method"], r["variant"], int(r["episode"])): int(r["stages_done"]) for r in csv.DictReader(f)}
    broken = sorted((v, e) for (m, v, e), d in done.items() if m == args.method and d < done[("policy", v, e)]
                    and (not args.chains or v in args.chains.split(",")))
    keep_blend_state()
    study = get_study(args.study)
    study = study.replace(seed=seed, episodes=3, methods=tuple(m for m in study.methods if m.name == args.method))
    study = study.validated()
    eps = float(study.methods[0].params["eps"])
    scene = get_scene(study.scene)
    out = []
    for variant in sorted({v for v, _ in broken}):
        chosen = [e for v, e in broken if v == variant]
        _, traces = record_episodes(study, variant, chosen)
        subtasks = CHAINS[int(variant.split("_")[1])][1]
        for e, trace in zip(chosen, traces):
            stage = done[(args.method, variant, e)]
            assert int(per_step(trace)["done"][0][-1]), "the recorded episode runs to its end"
            out.append({"chain": variant, "episode": e, "policy_alone": done[("policy", variant, e)],
                        args.method: stage, "stopped_at": subtasks[stage],
                        **stage_numbers(scene, trace, stage, subtasks[stage], eps)})
    print(json.dumps({"study": args.study, "seed": seed, "method": args.method, "broken": out}, indent=2))


if __name__ == "__main__":
    main()
