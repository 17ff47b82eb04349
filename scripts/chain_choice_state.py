"""Which binding the goal-choice stand-in held, stage by stage, in the Cosine chains that differ from the policy alone's.

    python scripts/chain_choice_state.py [--method cosine]

Reads the kept run of ``saps-mjx validate calvin-chains-goal-choice``
(``experiments/chains/calvin-chains-goal-choice/``), rolls out again, on the C engine (which gives
the run's own episodes) and the pre-registered seed, every chain episode of ``--method`` whose
subtask count differs from the policy alone's on the same chain and episode, keeping each step's
choice of the stand-in (the memorised binding or the instructed one) and whether the operator is
engaged, and prints per episode and stage: the subtask, its steps, the share of them on the
memorised binding, the choice's flips and the share with the operator engaged. docs/trust.md's
CALVIN section quotes it.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
KEPT = ROOT / "experiments" / "chains" / "calvin-chains-goal-choice"
STUDY = "calvin-chains-goal-choice"


def keep_choice_state() -> None:
    """Make the C engine's recorded steps also keep the stand-in's choice and the operator's trigger."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_choice(sensordata, physics_state, state) -> dict:
        return {**plain(sensordata, physics_state, state), "memorised": np.asarray(state.policy.memorised, bool),
                "engaged": np.asarray(state.operator.trigger.active, bool)}

    mujoco_backend.trace_step = with_choice


def stages_done(rows) -> dict:
    return {(r["method"], r["variant"], int(r["episode"])): int(r["stages_done"]) for r in rows}


def per_stage(trace: list[dict], subtasks) -> list[dict]:
    """Each stage the episode reached, up to its end: what the stand-in chose and the operator did."""
    from saps_mjx.traces.render import per_step

    done = per_step(trace)["done"][0]
    end = int(np.argmax(done)) if done.any() else len(done) - 1
    pick = lambda key: np.array([np.asarray(t[key])[0] for t in trace])[:end + 1]
    stage, memorised, engaged = pick("stage").astype(int), pick("memorised").astype(bool), pick("engaged").astype(bool)
    out = []
    for k in sorted(set(stage.tolist()) - {len(subtasks)}):
        held = memorised[stage == k]
        out.append({"stage": k, "subtask": subtasks[k], "steps": int(held.size),
                    "memorised_share": round(float(held.mean()), 2), "flips": int((held[1:] != held[:-1]).sum()),
                    "engaged_share": round(float(engaged[stage == k].mean()), 2)})
    return out


def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.scenes.calvin import CHAINS
    from saps_mjx.traces.render import record_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--method", default="cosine")
    args = p.parse_args()
    seed = json.loads((KEPT / "preregistration.json").read_text())["seed"]
    with open(KEPT / STUDY / "episodes.csv", newline="") as f:
        done = stages_done(csv.DictReader(f))
    episodes = sorted((v, e) for (m, v, e), d in done.items() if m == args.method and d != done[("policy", v, e)])
    keep_choice_state()
    study = get_study(STUDY)
    study = study.replace(seed=seed, episodes=3, methods=tuple(m for m in study.methods if m.name == args.method))
    study = study.validated()
    out = []
    for variant in sorted({v for v, _ in episodes}):
        chosen = [e for v, e in episodes if v == variant]
        _, traces = record_episodes(study, variant, chosen)
        for e, trace in zip(chosen, traces):
            out.append({"chain": variant, "episode": e, "policy_alone": done[("policy", variant, e)],
                        args.method: done[(args.method, variant, e)],
                        "stages": per_stage(trace, CHAINS[int(variant.split("_")[1])][1])})
    print(json.dumps({"seed": seed, "method": args.method, "episodes": out}, indent=2))


if __name__ == "__main__":
    main()
