"""Every step of one Cosine chain episode's stopping stage, both sides of the blend and both subgoal
machines, read from a kept chain protocol run: a diagnosis only, it changes nothing::

    python scripts/chain_stage_steps.py --study calvin-chains-offset-while-steering --chain chain_04 --episode 2

Rolls the episode out again on the C engine and the pre-registered seed (as
``scripts/chain_blend_state.py`` does) and prints, per step of the stage it stops at: both machines'
phases, whether the operator is engaged or testing, whether the stand-in holds its memorised row,
alpha, the gripper, the subtask's joint, the operator's subgoal and alignment, and both commands.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import chain_blend_state as blend  # noqa: E402

rounded = lambda x: np.round(np.asarray(x, dtype=float), 3).tolist()


def main() -> None:
    import jax.numpy as jnp

    from saps_mjx.experiments import get_study
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.calvin import CHAINS, JNT, SKILL
    from saps_mjx.traces.render import record_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", required=True, help="a kept chain protocol run (a folder of experiments/chains)")
    p.add_argument("--chain", required=True, help="chain_00 .. chain_09")
    p.add_argument("--episode", type=int, required=True)
    args = p.parse_args()
    kept = blend.CHAINS_KEPT / args.study
    if not (kept / args.study / "episodes.csv").is_file():
        raise SystemExit(f"--study: no kept run {kept / args.study / 'episodes.csv'}; allowed: a folder of experiments/chains")
    seed = json.loads((kept / "preregistration.json").read_text())["seed"]
    with open(kept / args.study / "episodes.csv", newline="") as f:
        done = {(r["variant"], int(r["episode"])): int(r["stages_done"]) for r in csv.DictReader(f) if r["method"] == "cosine"}
    if (args.chain, args.episode) not in done:
        raise SystemExit(f"--chain/--episode: no Cosine episode {args.chain}/{args.episode} in the kept run")
    stage = done[(args.chain, args.episode)]
    blend.keep_blend_state()
    study = get_study(args.study)
    study = study.replace(seed=seed, episodes=3, methods=tuple(m for m in study.methods if m.name == "cosine")).validated()
    scene = get_scene(study.scene)
    _, traces = record_episodes(study, args.chain, [args.episode])
    trace = traces[0]
    at = lambda key: np.array([np.asarray(t[key])[0] for t in trace])
    subtask = CHAINS[int(args.chain.split("_")[1])][1][stage]
    joint = int(JNT[SKILL[subtask]])
    steps = []
    for t in np.flatnonzero(at("stage").astype(int) == stage):
        obs = scene.observe(jnp.asarray(at("sensordata")[t]))
        steps.append({"t": int(t), "operator": blend.PHASES[int(at("op_phase")[t])],
                      "policy": blend.PHASES[int(at("pol_phase")[t])], "engaged": bool(at("engaged")[t]),
                      "testing": bool(at("testing")[t]), "memorised": bool(at("memorised")[t]),
                      "alpha": round(float(at("alpha")[t]), 3), "tcp": rounded(obs.tcp_pos),
                      "joint": round(float(obs.joints[joint]), 3), "operator_goal": rounded(at("op_goal")[t]),
                      "alignment": rounded(at("alignment")[t]), "a_policy": rounded(at("a_policy")[t][:3]),
                      "a_human": rounded(at("a_human")[t][:3])})
    print(json.dumps({"study": args.study, "seed": seed, "chain": args.chain, "episode": args.episode,
                      "stopped_at": subtask, "steps": steps}, indent=1))


if __name__ == "__main__":
    main()
