"""Why the goal-choice version's shared-autonomy episodes fail on a LIBERO-PRO task: one mechanism each.

    python scripts/goal_choice_failures.py [--variants task_mugs,task_drwr_cheese]
        [--methods takeover,blending,cosine] [--episodes 10] [--seed SEED]

Rolls out episodes 0..N-1 of the chosen cells of ``libero-pro-goal-choice`` (the goal-choice stand-in, the
operator who lets go on progress, their shipped input calibration) on the C engine, on one seed
(default: the pre-registered seed of that version's held-out run, so the episodes are that run's
first N), keeping each step's stand-in choice (memorised or instructed binding) and the operator's
trigger state. Each failed episode gets one mechanism (:func:`mechanism`), and each stage whose two
bindings name different objects gets its proximity headroom (:func:`proximity_headroom`): the
strongest evidence any gripper position can give the stand-in before an object is in the hand,
against what a flip needs (:func:`flip_threshold`). Prints JSON: counts per cell, and per episode.
docs/trust.md's LIBERO-PRO section quotes it.
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PREREGISTRATION = ROOT / "experiments" / "preregistrations" / "libero-pro-human-goal-choice.json"
STUDY = "libero-pro-goal-choice"  # G1: the goal-choice stand-in, the releasing operator, their shipped calibration


# ---- the two quantities of the stand-in's choice (pure) ------------------------------------------
def proximity_headroom(tcp0, instructed, memorised, proximity_per_m: float) -> float:
    """The most negative proximity evidence (logit, toward the instructed binding) that any gripper
    position can give while neither object is in the hand, for a stage whose first look was at
    ``tcp0``: evidence = -k [(d_m - d_m0) - (d_i - d_i0)], and d_m - d_i is at most the objects'
    horizontal distance (the triangle inequality on column distances of objects at one height,
    reached over the instructed object or beyond it)."""
    from saps_mjx.policies.goal_choice import column_distance

    tcp0, instructed, memorised = (np.asarray(x, np.float32) for x in (tcp0, instructed, memorised))
    start_gap = float(column_distance(tcp0, memorised)) - float(column_distance(tcp0, instructed))
    widest_gap = float(np.linalg.norm((memorised - instructed)[:2]))
    return -proximity_per_m * (widest_gap - start_gap)


def flip_threshold(confusion: float, draw: float, hysteresis: float) -> float:
    """The evidence below which a stand-in that took the memorised binding at its first look
    (``draw`` < ``confusion``) switches to the instructed one: minus its prior and the hysteresis."""
    from saps_mjx.policies.goal_choice import logit

    return -(float(logit(confusion) - logit(draw)) + hysteresis)


def mechanism(ep: dict) -> str:
    """One failed episode's mechanism from its summary (:func:`summarise`): which stage it ended
    in, whether an earlier stage's result was undone, and whether the stand-in ever left the
    memorised binding there."""
    if ep["success"]:
        return "success"
    stage = ep["last_stage"]
    if stage > 0 and ep["first_row_checked"] and not ep["first_row_holds_at_end"]:
        how = "its object caught between the pads" if ep["first_object_gripped_later"] else "pushed"
        return f"stage 0's result undone in stage {stage} ({how})"
    if not ep["rows_differ"]:
        return f"stage {stage} not finished, the two bindings agree there"
    if ep["memorised_throughout"]:
        done = ", its own (memorised) row done" if ep["memorised_row_done"] else ""
        lifted = "instructed object lifted at some point" if ep["instructed_lifted"] else "instructed object never lifted"
        return f"stage {stage}: memorised binding kept throughout{done}, {lifted}"
    return f"stage {stage}: flipped, not finished"


# ---- recording and reading the episodes ----------------------------------------------------------
def keep_choice_state() -> None:
    """Make the C engine's recorded steps also keep the stand-in's choice and the operator's
    trigger (the engine's trace keeps physics, action and metrics only)."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_choice(sensordata, physics_state, state) -> dict:
        policy, trigger = state.policy, state.operator.trigger
        return {**plain(sensordata, physics_state, state), "memorised": np.asarray(policy.memorised, bool),
                "draw": np.asarray(policy.draw), "engaged": np.asarray(trigger.active, bool),
                "testing": np.asarray(trigger.test_steps) > 0}

    mujoco_backend.trace_step = with_choice


def summarise(scene, variant: dict, trace: list[dict], m: int, confusion: float, params) -> dict:
    """What :func:`mechanism` and the headroom table read of method ``m``'s run in one episode's trace."""
    import jax

    from saps_mjx.scenes.base import stage_row
    from saps_mjx.traces.render import per_step

    steps = per_step(trace)
    done = steps["done"][m]
    end = int(np.argmax(done)) if done.any() else len(done) - 1
    stage = np.array([s["stage"][m] for s in trace[:end + 1]])
    memorised = np.array([s["memorised"][m] for s in trace[:end + 1]])
    engaged = np.array([s["engaged"][m] for s in trace[:end + 1]])
    obs = jax.vmap(scene.observe)(np.stack([s["sensordata"][m] for s in trace[:end + 1]]))
    at = lambda k: jax.tree.map(lambda x: x[k], obs)
    last = int(stage[-1])
    row = lambda table, s: stage_row(variant[table], min(s, int(variant["n_stages"]) - 1))
    working = min(last, int(variant["n_stages"]) - 1)  # the stage it ended in (a success: its last)
    first, here, theirs = row("task", 0), row("task", working), row("policy_task", working)
    since = int(np.argmax(stage >= working))
    later = jax.tree.map(lambda x: x[since:], obs)
    each = lambda test, r: np.asarray(jax.vmap(lambda o: test(o, r))(later))
    objects = np.asarray(obs.objects[since])
    obj, their_obj = int(here["object"]), int(theirs["object"])
    draw = float(trace[0]["draw"][m])
    ep = {
        "success": bool(last >= int(variant["n_stages"])), "steps": end + 1, "last_stage": last,
        "first_row_checked": bool(int(variant["n_stages"]) > 1 and int(row("task", 1)["check_first"])),
        "first_row_holds_at_end": bool(scene.holds(first, at(end))),
        "first_object_gripped_later": bool(last > 0 and each(scene.in_hand, first).any()),
        "rows_differ": bool(np.any([np.any(np.asarray(a) != np.asarray(b))
                                    for a, b in zip(jax.tree.leaves(here), jax.tree.leaves(theirs))])),
        "memorised_throughout": bool(memorised[stage == working].all()),
        "memorised_row_done": bool(each(scene.in_target, theirs).any()),
        "instructed_lifted": bool(obj != their_obj and float(later.objects[:, obj, 2].max()) > objects[obj, 2] + 0.015),
        "engaged_share": round(float(engaged.mean()), 3), "confused": draw < confusion,
    }
    if obj != their_obj and not ep["success"]:
        ep["headroom"] = round(proximity_headroom(obs.tcp_pos[since], objects[obj], objects[their_obj],
                                                  params.proximity_per_m), 2)
        ep["flip_needs_below"] = round(flip_threshold(confusion, draw, params.hysteresis), 2)
    return ep


def refuse_bad_arguments(episodes: int, methods: list[str], variants: list[str], known_methods, known_variants):
    """One line and a non-zero exit before any work: what is wrong and what is allowed."""
    if episodes < 1:
        raise SystemExit(f"--episodes: must be an integer >= 1, got {episodes}")
    if unknown := [m for m in methods if m not in known_methods]:
        raise SystemExit(f"--methods: {unknown[0]!r} is not a method of {STUDY} (allowed: {', '.join(known_methods)})")
    if unknown := [v for v in variants if v not in known_variants]:
        raise SystemExit(f"--variants: {unknown[0]!r} is not a variant of {STUDY}'s scene")


def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.policies import policy_params
    from saps_mjx.scenes import get_scene
    from saps_mjx.traces.render import record_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", default="task_mugs,task_drwr_cheese")
    p.add_argument("--methods", default="takeover,blending,cosine")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, help="default: the goal-choice held-out run's pre-registered seed")
    args = p.parse_args()
    study = get_study(STUDY)
    wanted, variants = args.methods.split(","), args.variants.split(",")
    refuse_bad_arguments(args.episodes, wanted, variants, [m.name for m in study.methods],
                         [v.name for v in get_scene(study.scene).variants])
    seed = args.seed if args.seed is not None else json.loads(PREREGISTRATION.read_text())["seed"]
    keep_choice_state()
    study = study.replace(seed=seed, episodes=args.episodes,
                          methods=tuple(m for m in study.methods if m.name in wanted)).validated()
    scene = get_scene(study.scene)
    params = policy_params(study.policy, **study.policy_params)
    out = {"seed": seed, "study": STUDY, "episodes": args.episodes, "cells": {}}
    for name in variants:
        variant = scene.select_variants([name])[0].params
        confusion = float(study.variant_params.get(name, {}).get("confusion", variant["confusion"]))
        labels, traces = record_episodes(study, name, range(args.episodes))
        for m, label in enumerate(labels):
            eps = [summarise(scene, variant, trace, m, confusion, params) for trace in traces]
            counts = collections.Counter(mechanism(ep) for ep in eps)
            out["cells"][f"{name}/{label}"] = {"mechanisms": dict(counts.most_common()), "episodes": eps}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
