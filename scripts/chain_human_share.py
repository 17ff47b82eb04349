"""Where a chain protocol's Cosine human share comes from, step by step: a diagnosis only, it changes nothing::

    taskset -c 0 nice -n 10 python scripts/chain_human_share.py \\
        [--study calvin-chains-offset-while-steering] [--chains chain_00,chain_01] [--episodes 0,1,2] \\
        [--out experiments/chains/calvin-chains-offset-while-steering/human_share.json] [--what-if-retest]

Reads the kept run of ``saps-mjx validate STUDY`` (``experiments/chains/STUDY/``: its pre-registered
seed and its episodes.csv), rolls out again on the C engine (which gives the run's own episodes) the
chosen Cosine chain episodes, keeping each step's operator state, and splits the run's human share
(the mean over episodes of each episode's share of steps with active input) into parts that each sum
to it: by subtask, by the operator's subgoal-machine phase, by the cosine between the policy's
proposal and the operator's command, by where in its hold the operator is (the first ``min_active_steps``
after an onset, until the first test release, after a failed test), by how the hold ends (released on
progress, or still held when the episode ends), by whether the hold was carried over from an earlier
subtask, and, paired with the policy alone on the same chain and episode (its kept row), by whether
the policy alone completes that subtask. It also checks each re-rolled episode's human share against
the kept row. ``--what-if-retest`` (attribution only, not a model; it patches this process and changes
no file) re-rolls them with an operator who, after a failed test release, tests again as after an
onset instead of steering on until its subgoal moves on. ``taskset -c 0`` keeps the C engine to one
worker (it takes as many as the CPUs it may use).
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import chain_blend_state as blend  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
PHASES = blend.PHASES
CROSSED = (("hold_part", "subtask_outcome"), ("hold_part", "cosine_policy_vs_operator"),
           ("subtask_outcome", "policy_alone_completes_this_subtask"), ("operator_phase", "cosine_policy_vs_operator"),
           ("hold_part", "operator_phase"))


def keep_share_state() -> None:
    """The blend script's per-step record, plus the trigger's evidence, failed-test flag and hold count."""
    from saps_mjx.backends import mujoco_backend

    blend.keep_blend_state()
    with_blend = mujoco_backend.trace_step

    def with_trigger(sensordata, physics_state, state) -> dict:
        trig = state.operator.trigger
        return {**with_blend(sensordata, physics_state, state), "evidence": np.asarray(trig.evidence),
                "test_failed": np.asarray(trig.test_failed, bool), "held_steps": np.asarray(trig.active_steps),
                "op_stage": np.asarray(state.operator.phase.stage)}

    mujoco_backend.trace_step = with_trigger


def retest_after_a_failed_test() -> None:
    """A what-if for attribution only, not a model: the operator whose test release failed tests again
    as after an onset (once held ``min_active_steps``, at the end of a movement), instead of steering
    on until its subgoal moves on. It patches this process's trigger block; no file changes."""
    import jax.numpy as jnp

    from saps_mjx.operators import blocks

    plain = blocks.progress_hysteresis

    def no_lock(state, *args, **kwargs):
        return plain(state.replace(test_failed=jnp.zeros_like(state.test_failed)), *args, **kwargs)

    blocks.progress_hysteresis = no_lock


def holds(engaged: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of each run of engaged steps, end exclusive."""
    edges = np.diff(np.concatenate([[0], engaged.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def step_labels(s: dict, delay: int, min_hold: int) -> dict[str, np.ndarray]:
    """Per step of one episode (arrays ``s`` over its live steps), the label of each split. A command
    reaches the robot ``delay`` steps after the hand issues it, so a step with input is placed in the
    hold (and phase) of the step its command was issued at."""
    n = len(s["active"])
    src = np.maximum(np.arange(n) - delay, 0)  # the step whose command arrives now
    engaged, testing, failed = s["engaged"], s["testing"], s["test_failed"]
    hold_part = np.full(n, "not engaged", dtype=object)
    hold_end = np.full(n, "not engaged", dtype=object)
    carried = np.full(n, "not engaged", dtype=object)
    for a, b in holds(engaged):
        tests = np.flatnonzero(testing[a:b])
        first_test = a + (tests[0] if tests.size else b - a)
        idx = np.arange(a, b)
        part = np.where(idx < a + min_hold, "first min_active_steps after onset",
                        np.where(idx < first_test, "after that, before the first test release",
                                 np.where(failed[idx], "after a failed test (waits for its subgoal to move on)",
                                          "after a test that ended early or between tests")))
        part = np.where(testing[idx], "test release", part)
        hold_part[idx] = part
        hold_end[idx] = "released on progress" if b < n else "still held at the episode's end"
        carried[idx] = np.where(s["stage"][idx] > s["stage"][a], "carried over from an earlier subtask",
                                "within the subtask of its onset")
    cos = blend.cosine(s["a_human"][:, :6], s["a_policy"][:, :6])
    bins = np.where(cos > 0.5, "cos > 0.5 (the robot already heads its way)",
                    np.where(cos >= 0.0, "0 <= cos <= 0.5", "cos < 0 (opposing)"))
    return {"hold_part": hold_part[src], "hold_end": hold_end[src], "carried_over": carried[src],
            "operator_phase": np.array([PHASES[p] for p in s["op_phase"][src]], dtype=object),
            "policy_phase": np.array([PHASES[p] for p in s["pol_phase"][src]], dtype=object),
            "same_phase": np.where(s["op_phase"][src] == s["pol_phase"][src], "same phase", "different phase"),
            "cosine_policy_vs_operator": bins}


def delay_of(s: dict, most: int = 8) -> tuple[int, float]:
    """The episode's reaction delay (drawn per episode from the population), read off its steps: the
    shift at which the steps with input best match the steps its hand was on, and that match's share."""
    on = s["engaged"] & ~s["testing"]
    fit = [float(np.mean(s["active"][d:] == on[:len(on) - d])) for d in range(most + 1)]
    return int(np.argmax(fit)), max(fit)


def drawn_params(study, variant: str, chosen: list[int]) -> list[dict]:
    """Each chosen episode's operator parameters as the run drew them from its population (the specs
    record_episodes builds for the same episodes): its hold before a test, reaction delay, onset threshold."""
    from saps_mjx.rollout.grid import build_cells, chunk_specs
    from saps_mjx.scenes import get_scene

    one = study.replace(variants=(variant,)).validated()
    cells, meta = build_cells(one, get_scene(one.scene))
    specs = chunk_specs(cells, one.seed, one.episodes, 0, len(chosen), len(meta) * one.episodes, one.population,
                        flat=np.array(chosen))
    op = specs.operator
    return [{"min_active_steps": int(op.min_active_steps[j]), "delay_steps": int(op.delay_steps[j]),
             "on_threshold": float(op.on_threshold[j]), "test_release_steps": int(op.test_release_steps[j]),
             "stall_speed": float(op.stall_speed[j])}
            for j in range(len(chosen))]


def test_outcomes(s: dict, on_threshold: float, stall_speed: float) -> tuple[collections.Counter, list[int]]:
    """How each test release of one episode ended: released (the operator lets go), renewed trouble
    (the evidence back over the onset threshold, the test cut short) or no progress seen at its end.
    Renewed trouble is split by what the operator saw with its hand off: the robot still (slower than
    its ``stall_speed`` on most of the test's steps: the stall evidence) or moving off its line. Also
    returns (first step, step after) of each test that renewed trouble cut short."""
    testing, engaged = s["testing"], s["engaged"]
    speed = np.linalg.norm(s["action"][:, :3], axis=-1)  # what was executed, what the operator watches
    out, trouble = collections.Counter(), []
    for t in np.flatnonzero(testing & ~np.concatenate([[False], testing[:-1]])):
        rest = np.flatnonzero(~testing[t:])
        if not rest.size:
            out["still testing at the episode's end"] += 1
            continue
        end = t + int(rest[0])  # the first step after the test
        # a test begins where the operator's subgoal moved on (its plan turns to a new waypoint) or at
        # the end of a movement (hand at rest, or near the subgoal)
        moved = t > 0 and (s["op_phase"][t] != s["op_phase"][t - 1] or s["op_stage"][t] != s["op_stage"][t - 1])
        out[f"began where its subgoal moved on: {'yes' if moved else 'no'}"] += 1
        if not engaged[end]:
            out["released"] += 1
            out[f"released, began where its subgoal moved on: {'yes' if moved else 'no'}"] += 1
        elif s["evidence"][end] > on_threshold:
            still = np.mean(speed[t:end] <= stall_speed) > 0.5
            phases = f"{PHASES[s['op_phase'][end]]}/{PHASES[s['pol_phase'][end]]}"
            out[f"renewed trouble, robot {'still' if still else 'moving off its line'} (operator/policy {phases})"] += 1
            trouble.append((int(t), end))
            out[f"renewed trouble, began where its subgoal moved on: {'yes' if moved else 'no'}"] += 1
        else:
            out["no progress seen at its end"] += 1
    return out, trouble


def split(episodes: list[dict], key: str) -> dict[str, float]:
    """The run's human share (per cent, mean over episodes of each one's share) split by ``key``'s label."""
    parts = collections.Counter()
    for e in episodes:
        for label in e["labels"][key][e["active"]]:  # only the steps with input: no label of none shows
            parts[label] += 1 / len(e["active"])
    return {k: round(100.0 * v / len(episodes), 2) for k, v in parts.most_common()}


def per_episode_numbers(s: dict) -> dict:
    """One episode's onsets, holds, tests and releases."""
    hs = holds(s["engaged"])
    testing = s["testing"]
    starts = np.flatnonzero(testing[1:] & ~testing[:-1]) + 1
    to_first = [int(np.flatnonzero(testing[a:b])[0]) for a, b in hs if testing[a:b].any()]
    # a test that ends with the operator still engaged failed (renewed trouble or no progress seen)
    ends = [t + int(np.argmin(testing[t:])) if not testing[t:].all() else len(testing) for t in starts]
    failed = sum(e < len(testing) and s["engaged"][e] for e in ends)
    return {"onsets": len(hs), "hold_lengths": [int(b - a) for a, b in hs], "steps_to_first_test": to_first,
            "tests": len(starts), "tests_failed": int(failed), "releases": sum(b < len(testing) for _, b in hs)}


def summarise(episodes: list[dict]) -> dict:
    """Every split, each summing to the run's human share, with the hold statistics beside them."""
    share = round(100.0 * float(np.mean([e["active"].mean() for e in episodes])), 2)
    nums = [e["numbers"] for e in episodes]
    flat = lambda k: [x for n in nums for x in n[k]]
    mean = lambda xs: round(float(np.mean(xs)), 2) if len(xs) else None
    keys = ("subtask_position", "subtask", "operator_phase", "policy_phase", "same_phase", "cosine_policy_vs_operator",
            "hold_part", "hold_end", "carried_over", "policy_alone_completes_this_subtask", "subtask_outcome",
            "chain_outcome")
    for e in episodes:  # two-way splits: the hold against the subtask's outcome and the blend's agreement
        lab = e["labels"]
        for a, b in CROSSED:
            lab[f"{a} x {b}"] = np.array([f"{x} | {y}" for x, y in zip(lab[a], lab[b])], dtype=object)
    keys += tuple(f"{a} x {b}" for a, b in CROSSED)
    tests = sum((e["tests"] for e in episodes), collections.Counter())
    gaps = [g for e in episodes for g in e["trouble_gaps"]]
    same = [x for e in episodes for x in e["trouble_same_phase"]]
    return {"episodes": len(episodes), "human_share_pct": share, "splits": {k: split(episodes, k) for k in keys},
            "test_releases_ended": dict(tests.most_common()),
            "tests_cut_short_by_renewed_trouble": {
                "count": len(gaps), "operator_and_policy_in_the_same_phase": int(sum(same)),
                "evidence_over_threshold_at_its_first_step": int(sum(x for e in episodes for x in e["trouble_at_start"])),
                "test_steps_quartiles": np.percentile([x for e in episodes for x in e["trouble_steps"]] or [0],
                                                      [25, 50, 75]).tolist(),
                "gap_to_operator_subgoal_m_quartiles":
                    np.round(np.percentile(gaps, [25, 50, 75]), 3).tolist() if gaps else None},
            "holds": {"onsets_per_episode": mean([n["onsets"] for n in nums]),
                      "mean_hold_steps": mean(flat("hold_lengths")),
                      "median_hold_steps": float(np.median(flat("hold_lengths"))) if flat("hold_lengths") else None,
                      "mean_steps_onset_to_first_test": mean(flat("steps_to_first_test")),
                      "tests_per_episode": mean([n["tests"] for n in nums]),
                      "share_of_tests_failed": mean([n["tests_failed"] / max(n["tests"], 1) for n in nums if n["tests"]]),
                      "releases_per_episode": mean([n["releases"] for n in nums]),
                      "mean_steps_per_episode": mean([len(e["active"]) for e in episodes])}}


def episode_arrays(trace: list[dict]) -> dict[str, np.ndarray]:
    """The chosen method's (row 0) per-step arrays over the episode's live steps."""
    from saps_mjx.traces.render import per_step

    steps = per_step(trace)
    done = steps["done"][0]
    end = int(np.argmax(done)) if done.any() else len(done)
    at = lambda key: np.array([np.asarray(t[key])[0] for t in trace])[:end]
    final = int(np.asarray(trace[min(end, len(trace) - 1)]["stage"])[0])  # the done step finishes the last one
    return {"active": steps["active"][0][:end], "final_stage": final, **{k: at(k) for k in (
        "a_policy", "a_human", "alpha", "engaged", "testing", "test_failed", "held_steps", "evidence", "action",
        "op_goal", "sensordata", "op_phase", "op_stage", "pol_phase", "stage")}}


def decompose(study_name: str, variants: list[str] | None = None, chosen=(0, 1, 2), what_if: bool = False) -> dict:
    """Roll out again the Cosine episodes ``chosen`` of ``variants`` (default: every chain) of the kept
    run of ``study_name`` and split their human share; each episode is checked against its kept row
    (``what_if``: under :func:`retest_after_a_failed_test`, which is not expected to match it)."""
    from saps_mjx.experiments import get_study
    from saps_mjx.scenes.calvin import CHAINS
    from saps_mjx.traces.render import record_episodes

    kept = blend.CHAINS_KEPT / study_name
    if not (kept / study_name / "episodes.csv").is_file():
        raise SystemExit(f"--study: no kept run {kept / study_name / 'episodes.csv'}; allowed: a folder of experiments/chains")
    seed = json.loads((kept / "preregistration.json").read_text())["seed"]
    with open(kept / study_name / "episodes.csv", newline="") as f:
        rows = {(r["method"], r["variant"], int(r["episode"])): r for r in csv.DictReader(f)}
    import jax.numpy as jnp

    from saps_mjx.scenes import get_scene

    keep_share_state()
    if what_if:
        retest_after_a_failed_test()
    study = get_study(study_name)
    study = study.replace(seed=seed, episodes=3, methods=tuple(m for m in study.methods if m.name == "cosine")).validated()
    scene = get_scene(study.scene)
    episodes, check = [], []
    for variant in variants or list(study.variants):
        _, traces = record_episodes(study, variant, list(chosen))
        drawn = drawn_params(study, variant, list(chosen))
        subtasks = CHAINS[int(variant.split("_")[1])][1]
        for e, trace, params in zip(chosen, traces, drawn):
            s = episode_arrays(trace)
            cos_row, pol_row = rows[("cosine", variant, e)], rows[("policy", variant, e)]
            cos_done, pol_done = int(cos_row["stages_done"]), int(pol_row["stages_done"])
            delay, fit = delay_of(s)  # read off the steps, beside the drawn one (the two should agree)
            labels = step_labels(s, params["delay_steps"], params["min_active_steps"])
            stage = s["stage"]
            labels["subtask_position"] = np.array([f"subtask {int(x) + 1}" for x in stage], dtype=object)
            labels["subtask"] = np.array([subtasks[min(int(x), 4)] for x in stage], dtype=object)
            labels["policy_alone_completes_this_subtask"] = np.where(
                stage < pol_done, "the policy alone completes it", "the policy alone does not")
            labels["subtask_outcome"] = np.where(stage < cos_done, "a subtask Cosine completes",
                                                 "the subtask a broken chain stops at (to its timeout)")
            outcome = ("Cosine completes fewer than the policy alone" if cos_done < pol_done else
                       "Cosine completes more" if cos_done > pol_done else
                       "same subtasks, all 5" if cos_done == 5 else "same subtasks, fewer than 5")
            labels["chain_outcome"] = np.full(len(stage), outcome, dtype=object)
            tests, trouble = test_outcomes(s, params["on_threshold"], params["stall_speed"])
            # how far the gripper is from the operator's subgoal (its submovement's goal) where trouble cut a test short
            gaps = [float(np.linalg.norm(s["op_goal"][t] - scene.observe(jnp.asarray(s["sensordata"][t])).tcp_pos))
                    for _, t in trouble]
            # the trouble was there already when the hand came off (evidence over the threshold at the
            # test's first step, carried over from the hold), or came with what the robot did alone
            carried = [bool(s["evidence"][a] > params["on_threshold"]) for a, _ in trouble]
            episodes.append({"active": s["active"], "labels": labels, "numbers": per_episode_numbers(s),
                             "tests": tests, "trouble_gaps": gaps, "trouble_same_phase": [
                                 bool(s["op_phase"][t] == s["pol_phase"][t]) for _, t in trouble],
                             "trouble_steps": [b - a for a, b in trouble], "trouble_at_start": carried})
            check.append({"chain": variant, "episode": e, "kept_human_pct": round(100 * float(cos_row["intervention_rate"]), 3),
                          "rerun_human_pct": round(100 * float(s["active"].mean()), 3),
                          "kept_steps": int(cos_row["steps"]), "rerun_steps": len(s["active"]),
                          "kept_stages_done": cos_done, "rerun_stages_done": min(s["final_stage"], len(subtasks)),
                          "policy_alone_stages_done": pol_done, "delay_steps_read_off": delay,
                          "input_matches_hand_on_delayed": round(fit, 4), **params})
        print(f"{variant}: done", file=sys.stderr, flush=True)
    same = lambda c: (c["kept_steps"] == c["rerun_steps"] and c["kept_stages_done"] == c["rerun_stages_done"]
                      and abs(c["kept_human_pct"] - c["rerun_human_pct"]) < 1e-3)
    kept_share = round(float(np.mean([c["kept_human_pct"] for c in check])), 2)
    done = lambda k: round(float(np.mean([c[k] for c in check])), 3)
    return {"study": study_name, "seed": seed, "method": "cosine",
            "what_if": "retest after a failed test (not a model)" if what_if else None,
            "matches_kept_run": all(map(same, check)), "kept_human_share_pct_of_these_episodes": kept_share,
            "mean_subtasks_done": {"kept": done("kept_stages_done"), "rerun": done("rerun_stages_done"),
                                   "policy_alone": done("policy_alone_stages_done")},
            **summarise(episodes), "per_episode": check}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", default="calvin-chains-offset-while-steering", help="a kept chain protocol run")
    p.add_argument("--chains", default="", help="comma-separated (default: every chain of the run)")
    p.add_argument("--episodes", default="0,1,2", help="comma-separated episode indices (default 0,1,2)")
    p.add_argument("--out", default="", help="write the JSON here as well as printing it")
    p.add_argument("--what-if-retest", action="store_true",
                   help="attribution only: the operator tests again after a failed test as after an onset")
    args = p.parse_args()
    out = decompose(args.study, args.chains.split(",") if args.chains else None,
                    [int(e) for e in args.episodes.split(",")], args.what_if_retest)
    text = json.dumps(out, indent=1)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
