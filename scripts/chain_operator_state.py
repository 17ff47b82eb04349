"""When the simulated operator steps in and lets go on the CALVIN chains, read from its per-step state.

    python scripts/chain_operator_state.py [--seed SEED] [--episodes N] [--method cosine]

Rolls out the chosen method's chains again (every chain, episodes 0..N-1, on the C engine, which
gives the run's own episodes) under both release rules (``calvin-chains-evidence``,
``calvin-chains-release``) on one seed (default: the chain protocol's pre-registered seed), keeping
each step's operator trigger state (engaged, and under the progress rule whether a test release is
under way), and prints per rule: the share of steps with active input (the run's human share) and
engaged, engaged after its first onset, onsets, releases and test releases per chain, the chains in
which it never lets go once it has stepped in, and the subtask at which each broken chain stopped.
docs/trust.md's CALVIN section quotes it.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PREREGISTRATION = ROOT / "experiments" / "preregistrations" / "calvin-chains-release.json"


def keep_operator_state() -> None:
    """Make the C engine's recorded steps also keep the operator's trigger state (the engine's trace
    keeps physics, action and metrics only; this script needs when the operator is engaged)."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_trigger(sensordata, physics_state, state) -> dict:
        trigger = state.operator.trigger
        return {**plain(sensordata, physics_state, state), "engaged": np.asarray(trigger.active, bool),
                "testing": np.asarray(trigger.test_steps) > 0}

    mujoco_backend.trace_step = with_trigger


def summary(traces: list[tuple[str, list[dict]]], chains) -> dict:
    """Per-rule numbers over ``traces`` ((variant, one method's trace) pairs)."""
    from saps_mjx.traces.render import per_step

    share, engaged, after, onsets, releases, tests, held_on, stops = [], [], [], [], [], [], 0, collections.Counter()
    for variant, trace in traces:
        steps = per_step(trace)
        done = steps["done"][0]
        end = int(np.argmax(done)) if done.any() else len(done)
        on = np.array([t["engaged"][0] for t in trace], bool)[:end]
        testing = np.array([t["testing"][0] for t in trace], bool)[:end]
        share.append(steps["active"][0][:end].mean())
        engaged.append(on.mean())
        ups, downs = np.flatnonzero(on[1:] & ~on[:-1]) + 1, np.flatnonzero(~on[1:] & on[:-1]) + 1
        onsets.append(len(ups) + bool(on[:1].any()))
        releases.append(len(downs))
        tests.append(int((testing[1:] & ~testing[:-1]).sum()))
        if on.any():
            after.append(on[int(np.argmax(on)):].mean())
            held_on += not len(downs)
        stage = int(np.asarray(trace[min(end, len(trace) - 1)]["stage"])[0])
        subtasks = chains[int(variant.split("_")[1])][1]
        if stage < len(subtasks):
            stops[subtasks[stage]] += 1
    mean = lambda xs: float(np.mean(xs)) if xs else 0.0
    return {"chains": len(traces), "input_active_share": mean(share), "engaged_share": mean(engaged),
            "engaged_share_after_first_onset": mean(after), "onsets_per_chain": mean(onsets),
            "releases_per_chain": mean(releases), "test_releases_per_chain": mean(tests),
            "chains_never_released_after_onset": held_on, "chains_with_an_onset": len(after),
            "broken_chains": sum(stops.values()), "stopped_at": dict(stops.most_common())}


def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.traces.render import record_episodes
    from saps_mjx.scenes.calvin import CHAINS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, help="default: the chain protocol's pre-registered seed")
    p.add_argument("--episodes", type=int, default=3, help="episodes per chain (default 3, the paper's n)")
    p.add_argument("--method", default="cosine")
    args = p.parse_args()
    seed = args.seed if args.seed is not None else json.loads(PREREGISTRATION.read_text())["seed"]
    keep_operator_state()
    out = {}
    for name in ("calvin-chains-evidence", "calvin-chains-release"):
        study = get_study(name)
        study = study.replace(seed=seed, episodes=args.episodes,
                              methods=tuple(m for m in study.methods if m.name == args.method)).validated()
        traces = []
        for variant in study.variants:
            _, per_episode = record_episodes(study, variant, range(args.episodes))
            traces += [(variant, t) for t in per_episode]
        out[name] = summary(traces, CHAINS)
    print(json.dumps({"seed": seed, "method": args.method, **out}, indent=2))


if __name__ == "__main__":
    main()
