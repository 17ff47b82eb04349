"""Every step of the default LIBERO-PRO version's shared-autonomy episodes: what fails on task_mugs,
where each method's intervention steps go, and why cells miss on the real LIBERO-PRO tasks.

    python scripts/steered_episode_steps.py record [--variants ALL] [--episodes 25] [--seed SEED] --out DIR
    python scripts/steered_episode_steps.py mugs --steps DIR
    python scripts/steered_episode_steps.py intervention --steps DIR
    LIBERO_CONFIG_PATH=$(mktemp -d) python scripts/steered_episode_steps.py record --scene libero-pro-real \
        --variants TASK --methods METHOD --episode-list 0,3 --workers 2 --out DIR
    python scripts/steered_episode_steps.py real-misses --steps DIR... [--proxy-steps DIR...] [--after-fix-steps DIR...]

``record`` rolls out episodes 0..N-1 of Takeover, Blending and Cosine of ``libero-pro`` (the
goal-choice stand-in steered by the hand's outside motion, the operator who lets go on progress and
restores an undone stage, their shipped input calibration) on the C engine, on one seed (default: the
pre-registered seed of that version's held-out run, so the episodes are that run's first N), and keeps
per step and episode what the stand-in binds (memorised or instructed), its evidence, the stage the
operator works on (below the task's stage: it restores), its subgoal phase and trigger, both sides of
the blend, alpha, the hand and the objects (one ``VARIANT.npz`` per task in ``DIR``, not shipped: about
15 MB for the ten tasks; with ``meta.json``, the study and seed they came from). ``mugs`` gives each failed task_mugs episode one mechanism (:func:`mugs_mechanism`)
and prints JSON counts per method and per episode; ``intervention`` prints, per task and method, in
successes and failures, how many steps carry the operator's input, in how many stretches (onsets) of
what length, at which stage and subgoal phase, and how its command points relative to the policy's
(:func:`intervention_numbers`). docs/trust.md's LIBERO-PRO G3 section quotes both; their outputs are
kept beside the run (``experiments/calibrations/fitted/libero-pro-human-goal-choice-3/``).

``record --scene libero-pro-real`` rolls out the real column's G3 study (``real_column --protocol
inputs-g3``: its calibration and seed, so an episode's key is the shipped row's) on the real tasks, on
a host backend that keeps every step (LIBERO workers; about 0.12 CPU-seconds a step), and keeps the
same fields plus LIBERO's stage predicates; ``--methods`` and ``--episode-list`` pick the cells and
episodes (the proxy's same episodes: the same options without ``--scene``). ``real-misses`` gives each
recorded real episode one mechanism (:func:`miss_mechanism`: the instructed object pushed or knocked
off before any grasp and by whom, lifts that ended in a drop, a hand stuck at the end), says whether it
reproduces the shipped row, and sets the proxy's same episodes beside it; docs/trust.md's G3 real-column
section quotes it (``experiments/proxy/real_column_g3/real_misses.json``).
"""

from __future__ import annotations

import argparse
import collections
import json
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PREREGISTRATION = ROOT / "experiments" / "preregistrations" / "libero-pro-human-goal-choice-3.json"
STUDY = "libero-pro-goal-choice-3"  # G3's structures and its shipped input calibration (the default until G4)
METHODS = ("takeover", "blending", "cosine")
PHASES = ("approach", "descend", "grasp", "lift", "carry", "lower", "release", "retreat")  # pick_place_machine
DESCEND, GRASP = 1, 2  # pick_place_machine's phases
LIFTED_M = 0.015  # an object this far above where it rested has been lifted (pick_place_machine's LIFTED)
DRAWER_PHASES = ("drawer approach", "drawer descend", "drawer pull", "drawer retreat")  # scenes/libero_pro.py


# ---- recording -----------------------------------------------------------------------------------
def keep_step_state() -> None:
    """Make the C engine's recorded steps keep the stand-in's choice, the operator's stage, phase and
    trigger, and both sides of the blend (and drop the physics state, which nothing here reads)."""
    from saps_mjx.backends import mujoco_backend

    plain = mujoco_backend.trace_step

    def with_state(sensordata, physics_state, state) -> dict:
        pol, op = state.policy, state.operator
        rows = np.arange(np.asarray(pol.index).shape[0])
        kept = plain(sensordata, physics_state, state)
        del kept["physics"]
        return {**kept, "a_policy": np.asarray(pol.chunk)[rows, np.asarray(pol.index) - 1],
                "a_human": np.asarray(op.delivered), "alpha": np.asarray(state.last_alpha),
                "memorised": np.asarray(pol.memorised, bool), "evidence": np.asarray(pol.evidence),
                "draw": np.asarray(pol.draw), "pol_phase": np.asarray(pol.phase.phase),
                "op_stage": np.asarray(op.phase.stage), "op_phase": np.asarray(op.phase.phase),
                "engaged": np.asarray(op.trigger.active, bool), "testing": np.asarray(op.trigger.test_steps) > 0,
                "op_goal": np.asarray(op.submove.goal), "op_bias": np.asarray(op.percept_bias),
                "op_evidence": np.asarray(op.trigger.evidence), "pull": np.asarray(pol.pull),
                "noise": np.asarray(pol.noise), "held": np.asarray(pol.last_held, bool),
                "cand_dist": np.asarray(pol.last_dist), "choice_stage": np.asarray(pol.choice_stage)}

    mujoco_backend.trace_step = with_state


def episode_arrays(scene, trace: list[dict], m: int) -> dict[str, np.ndarray]:
    """Method row ``m`` of one episode's trace as arrays over its steps (to its end), with the hand,
    fingers and objects read from the sensors and the operator's input per step."""
    import jax

    from saps_mjx.traces.render import per_step

    steps = per_step(trace)
    done = steps["done"][m]
    end = int(np.argmax(done)) if done.any() else len(done) - 1
    pick = lambda key: np.stack([np.asarray(s[key][m]) for s in trace[:end + 1]])
    obs = jax.vmap(scene.observe)(pick("sensordata"))
    out = {key: pick(key) for key in ("stage", "a_policy", "a_human", "alpha", "memorised", "evidence",
                                      "pol_phase", "op_stage", "op_phase", "engaged", "testing", "op_goal",
                                      "op_evidence", "pull", "held", "cand_dist", "choice_stage")}
    out.update(input=human_input(out["a_human"]), tcp=np.asarray(obs.tcp_pos), fingers=np.asarray(obs.fingers),
               objects=np.asarray(obs.objects), draw=np.float32(trace[0]["draw"][m]),
               op_bias=np.asarray(trace[0]["op_bias"][m]), noise=np.asarray(trace[0]["noise"][m]),
               joints=np.asarray(obs.joints))  # the real scene's: LIBERO's stage predicates, then its success
    return out


def record(study, variant: str, episodes, out: pathlib.Path, workers: int = 0) -> None:
    """One task's episodes (indices ``episodes``), every method, kept as ``out/VARIANT.npz`` (arrays
    ``METHOD/EPISODE/FIELD``); the real scene's on the host backend with ``workers`` LIBERO processes."""
    from saps_mjx.scenes import get_scene
    from saps_mjx.traces.render import record_episodes

    scene = get_scene(study.scene)
    episodes = [int(e) for e in episodes]
    if study.scene == REAL_SCENE:
        labels, traces = record_host_episodes(study, variant, episodes, workers)
    else:
        labels, traces = record_episodes(study, variant, episodes)
    arrays = {}
    for e, trace in zip(episodes, traces):
        for m, label in enumerate(labels):
            for field, value in episode_arrays(scene, trace, m).items():
                arrays[f"{label}/{e}/{field}"] = value
    np.savez_compressed(out / f"{variant}.npz", **arrays)


# ---- the real LIBERO-PRO tasks: the host backend, recording every step -----------------------------
REAL_SCENE = "libero-pro-real"
REAL_PROTOCOL = "inputs-g3"  # the real column's protocol whose episodes are recorded (its study, seed, keys)


def tracing_host_backend(scene, workers: int):
    """The host backend whose rollout keeps every step as the C engine's does (:func:`keep_step_state`'s
    fields; no physics state: the environments hold it). The host backend records no traces itself:
    its runs are the studies', whose rows need none."""
    import dataclasses

    import jax

    from saps_mjx.backends import mujoco_backend
    from saps_mjx.backends.host_backend import HostBackend, HostRollout

    class TracingRollout(HostRollout):
        def trace_step(self, slots):
            used = slice(0, slots.usable)  # the slots past these are padding, never run
            return mujoco_backend.trace_step(slots.sensors[used], np.zeros((slots.usable, 0)),
                                             jax.tree.map(lambda x: x[used], slots.state))

    class TracingHostBackend(HostBackend):
        @property
        def capabilities(self):
            return dataclasses.replace(super().capabilities, records_traces=True)

        def make_rollout(self, controller, horizon=None):
            return TracingRollout(self, controller, horizon or self.scene.horizon)

    return TracingHostBackend(scene, n_workers=workers)


def record_host_episodes(study, variant: str, episodes: list[int], workers: int, n_steps: int | None = None):
    """The real scene's :func:`saps_mjx.traces.render.record_episodes`: the episodes ``episodes`` of
    ``variant`` for every method of ``study`` in one batch, each in an environment of its own (the same
    grid elements, so the same keys, as the study's run), to their time limit or ``n_steps``; returns
    (method labels, one trace per episode)."""
    from saps_mjx.rollout.grid import build_cells, chunk_specs
    from saps_mjx.rollout.setup import set_up_study
    from saps_mjx.scenes import get_scene

    study = study.replace(variants=(variant,), episodes=max(study.episodes, max(episodes) + 1)).validated()
    setup = set_up_study(study, backend=tracing_host_backend(get_scene(study.scene), workers))
    cells, meta = build_cells(study, setup.scene)
    n_eps = len(episodes)
    flat = np.array([i * study.episodes + e for i in range(len(meta)) for e in episodes])  # (method, episode)
    specs = chunk_specs(cells, study.seed, study.episodes, 0, len(flat), len(meta) * study.episodes,
                        study.population, flat=flat)
    trace: list = []
    with setup:
        setup.rollout()(specs, n_steps=n_steps, trace=trace)
    traces = []
    for j in range(n_eps):
        rows = np.arange(len(meta)) * n_eps + j
        one = [{k: v[rows] for k, v in step.items()} for step in trace]
        ended = np.flatnonzero([step["done"].all() for step in one])
        traces.append(one[:int(ended[0]) + 1] if ended.size else one)
    return [m["method"] for m in meta], traces


def recorded_study(scene: str, seed: int | None, methods) -> object:
    """What ``record`` rolls out: on the proxy scene ``libero-pro`` at ``seed``; on the real one the real
    column's G3 study (:data:`REAL_PROTOCOL`), so that its episodes are the shipped rows'."""
    from saps_mjx.experiments import get_study
    from saps_mjx.experiments.proxy.real_column import prediction_study

    if scene == REAL_SCENE:
        study = prediction_study(REAL_SCENE, 25, REAL_PROTOCOL)
        study = study.replace(seed=seed) if seed is not None else study
    else:
        study = get_study(STUDY).replace(seed=seed if seed is not None else json.loads(PREREGISTRATION.read_text())["seed"])
    return study.replace(methods=tuple(m for m in study.methods if m.name in methods)).validated()


def recording_meta(study, episodes) -> dict:
    """What a recorded folder holds: the study, its scene and seed, the episodes (how many from 0, or
    which) and the methods."""
    real = study.scene == REAL_SCENE
    return {"study": study.name if real else STUDY, "scene": study.scene, "seed": int(study.seed),
            "episodes": episodes if isinstance(episodes, int) else [int(e) for e in episodes],
            "methods": [m.name for m in study.methods], "backend": "host" if real else "mujoco"}


def read_meta(steps: pathlib.Path) -> dict:
    path = steps / "meta.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def human_input(a_human: np.ndarray) -> np.ndarray:
    """Per step, the operator's input as the study counts it: the paper's activity test,
    ||a_human[:6]|| > eps (every method of the study has the paper's eps), the episode's last step included."""
    from saps_mjx.sim.arbitration import DEFAULT_EPS, MOTION

    return np.linalg.norm(np.asarray(a_human)[:, MOTION], axis=-1) > DEFAULT_EPS


def load_episodes(steps: pathlib.Path, variant: str) -> dict[str, list[dict]]:
    """``{method: [episode arrays, ...]}`` of one task from ``record``'s file."""
    path = steps / f"{variant}.npz"
    if not path.is_file():
        raise SystemExit(f"--steps: no recorded task {path}; run `record --variants {variant} --out {steps}` first")
    data = np.load(path)
    out: dict[str, dict[int, dict]] = collections.defaultdict(dict)
    for key in data.files:
        method, e, field = key.split("/")
        out[method].setdefault(int(e), {})[field] = data[key]
    return {method: [eps[e] | {"input": human_input(eps[e]["a_human"]), "episode": e} for e in sorted(eps)]
            for method, eps in out.items()}


def restoring_steps(ep: dict) -> np.ndarray:
    """Per step, whether the operator worked on an earlier stage than the task's: its stage at step t
    was chosen from the task's stage after step t - 1 (a stage that just ended is not restoring)."""
    stage, op_stage = ep["stage"].astype(int), ep["op_stage"].astype(int)
    return np.concatenate([[False], op_stage[1:] < stage[:-1]])


# ---- task_mugs: one mechanism per failure (pure, on one episode's arrays) --------------------------
def stretches(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True in ``flags``."""
    f = np.concatenate([[False], np.asarray(flags, bool), [False]])
    starts, ends = np.flatnonzero(f[1:] & ~f[:-1]), np.flatnonzero(~f[1:] & f[:-1])
    return [(int(s), int(e - s)) for s, e in zip(starts, ends)]


def mugs_summary(scene, variant: dict, ep: dict) -> dict:
    """What :func:`mugs_mechanism` reads of one task_mugs episode: its stages, the stand-in's binding
    in each, the first mug's placement over the second stage, and where the operator restored."""
    from saps_mjx.scenes.base import stage_row
    from saps_mjx.scenes.libero_pro import WHITE_MUG, YELLOW_MUG

    stage = ep["stage"].astype(int)
    n_stages = int(variant["n_stages"])
    first = stage_row(variant["task"], 0)
    second, second_memorised = stage_row(variant["task"], 1), stage_row(variant["policy_task"], 1)
    objects = ep["objects"]
    place = lambda row: np.asarray(row["target"])
    white, yellow = objects[:, WHITE_MUG], objects[:, YELLOW_MUG]
    in_second = stage >= 1
    t1 = int(np.argmax(in_second)) if in_second.any() else None
    first_holds = resting_on(white, place(first), np.asarray(first["half"]), float(np.asarray(scene.half)[WHITE_MUG][2]))
    restoring = restoring_steps(ep)
    summary = {
        "success": bool(stage[-1] >= n_stages), "steps": int(stage.size), "last_stage": int(min(stage[-1], n_stages)),
        "first_stage_done_at": t1,
        "memorised_share_stage0": round(float(ep["memorised"][stage == 0].mean()), 3),
        "memorised_share_stage1": round(float(ep["memorised"][in_second].mean()), 3) if t1 is not None else None,
        "memorised_at_stage1_first_look": bool(ep["memorised"][t1]) if t1 is not None else None,
        "input_share": round(float(ep["input"].mean()), 3),
        "restoring_steps": int(restoring.sum()),
        "restoring_stretches": len(stretches(restoring)),
    }
    if t1 is not None:
        holds_later = first_holds[t1:]
        summary["first_undone_at"] = int(t1 + np.argmax(~holds_later)) if (~holds_later).any() else None
        summary["first_holds_at_end"] = bool(first_holds[-1])
        summary["first_holds_share_stage1"] = round(float(holds_later.mean()), 3)
        # the yellow mug's distance to each candidate place at the end, and the white mug's to its plate
        summary["yellow_to_instructed_place_m"] = round(float(np.linalg.norm(yellow[-1, :2] - place(second)[:2])), 3)
        summary["yellow_to_memorised_place_m"] = round(
            float(np.linalg.norm(yellow[-1, :2] - place(second_memorised)[:2])), 3)
        summary["white_to_its_place_m"] = round(float(np.linalg.norm(white[-1, :2] - place(first)[:2])), 3)
        summary["memorised_when_first_undone"] = (bool(ep["memorised"][summary["first_undone_at"]])
                                                  if summary["first_undone_at"] is not None else None)
        # the memorised second row puts the yellow mug where the first one stands (the instruction's
        # plates swapped): when it first rests there, and whether it is ever lifted off again
        rest_z = float(np.asarray(scene.half)[YELLOW_MUG][2])
        on_first_plate = resting_on(yellow, place(second_memorised), np.asarray(second_memorised["half"]), rest_z)
        on_first_plate &= in_second
        at = int(np.argmax(on_first_plate)) if on_first_plate.any() else None
        summary["yellow_on_first_plate_at"] = at
        summary["yellow_on_first_plate_at_end"] = bool(on_first_plate[-1])
        summary["yellow_lifted_after_that"] = (bool((yellow[at:, 2] > yellow[at, 2] + LIFTED_M).any())
                                               if at is not None else None)
        summary["input_share_after_that"] = round(float(ep["input"][at:].mean()), 3) if at is not None else None
        summary["lowest_tcp_after_that_m"] = round(float(ep["tcp"][at + 20:, 2].min()), 3) \
            if at is not None and at + 20 < stage.size else None
    # the operator's test releases that begin as its machine reaches a grasp: it lets go as the fingers should close
    test_onsets = [t for t, _ in stretches(ep["testing"]) if t > 0]
    summary["test_releases_stage1"] = int(sum(stage[t] >= 1 for t in test_onsets))
    summary["test_releases_at_a_grasp_stage1"] = int(sum(stage[t] >= 1 and int(ep["op_phase"][t]) == GRASP for t in test_onsets))
    # the first mug lifted while the operator restores it, and how each lift ended
    white_rest = float(np.asarray(scene.half)[WHITE_MUG][2]) + 0.01  # its centre on the table or a plate
    lifted = (white[:, 2] > white_rest + LIFTED_M) & in_second
    lifts = [(t, n) for t, n in stretches(lifted) if restoring[t:t + n].any()]
    hands_on = ep["engaged"] & ~ep["testing"]
    summary["first_mug_lifts_while_restoring"] = len(lifts)
    summary["first_mug_lifts_ended_hands_off"] = int(sum(not hands_on[min(t + n, stage.size - 1)] for t, n in lifts))
    summary["first_mug_lifts_ended_on_its_plate"] = int(sum(bool(first_holds[min(t + n + 10, stage.size - 1)]) for t, n in lifts))
    # where the hand is while the operator's machine descends to a grasp after the first mug was undone:
    # the machine grasps only with the hand within 8 mm of its grasp point (pick_place_machine)
    after = np.arange(stage.size) >= (summary.get("first_undone_at") or stage.size)
    descending = after & (ep["op_phase"].astype(int) == DESCEND)
    if descending.any():
        gap = ep["tcp"][descending] - ep["op_goal"][descending]
        summary["descend_steps_after_undone"] = int(descending.sum())
        summary["descend_hand_above_grasp_point_m"] = round(float(np.median(gap[:, 2])), 3)
        summary["descend_hand_xy_from_grasp_point_m"] = round(float(np.median(np.linalg.norm(gap[:, :2], axis=-1))), 3)
        summary["descend_input_share"] = round(float(ep["input"][descending].mean()), 3)
        idle = descending & ~ep["input"]
        summary["descend_policy_up_speed_without_input"] = (round(float(np.mean(ep["a_policy"][idle, 2])), 3)
                                                            if idle.any() else None)
    summary.update(end_memorised=bool(ep["memorised"][-1]), end_policy_phase=PHASES[int(ep["pol_phase"][-1])],
                   end_operator_stage=int(ep["op_stage"][-1]), end_operator_phase=PHASES[int(ep["op_phase"][-1])],
                   end_evidence=round(float(ep["evidence"][-1]), 2), confusion_draw=round(float(ep["draw"]), 3))
    return summary


def resting_on(positions: np.ndarray, target: np.ndarray, half_xy: np.ndarray, half_z: float) -> np.ndarray:
    """Per step, an object resting inside a place region (the scene's in_target on kept positions)."""
    from saps_mjx.scenes.libero_pro import REST_TOL

    inside = np.all(np.abs(positions[:, :2] - target[:2]) <= half_xy, axis=-1)
    return inside & (positions[:, 2] < target[2] + half_z + REST_TOL)


def mugs_mechanism(s: dict) -> str:
    """One failed task_mugs episode's mechanism from its :func:`mugs_summary`."""
    if s["success"]:
        return "success"
    if s["first_stage_done_at"] is None:
        return "stage 0 never finished"
    if s["yellow_on_first_plate_at_end"] and s["first_holds_at_end"]:
        return "both mugs on the first mug's plate at the end (the yellow one where the memorised row puts it)"
    if s["end_operator_stage"] == 0:
        return "the first mug off its plate at the end, the operator restoring it"
    if s["first_undone_at"] is None:
        return "stage 1 not finished, the first mug in place throughout"
    return "other"


# ---- the real tasks' misses: one mechanism per failure (pure, on one episode's arrays) -------------
MOVED_M = 0.01     # a choice: the instructed object this far (xy) from its start has been pushed, not jittered
FELL_M = 0.05      # a choice: this far below its start it has fallen off what it stood on (a cabinet, a box)
STILL_M = 0.002    # a choice: a hand that moved less than this over STILL_STEPS is stuck
STILL_STEPS = 100  #   (5 s at 20 Hz; the machine's grasp and release take under 0.5 s)


def miss_summary(ep: dict, obj: int, grasp_offset: np.ndarray, top_m: float | None, hold_reach_m: float | None,
                 n_stages: int) -> dict:
    """What :func:`miss_mechanism` reads of one episode: whether and how the instructed object (index
    ``obj``, its grasp point ``grasp_offset`` from its centre, its top ``top_m`` above its centre) was
    pushed or knocked off before any lift and by whom, each lift and how it ended (the grasp point's
    largest distance from the tcp against the scene's in-hand reach ``hold_reach_m``), and whether the
    hand was stuck at the end, with the stand-in's binding and the operator's state."""
    stage, tcp, o = ep["stage"].astype(int), ep["tcp"], ep["objects"][:, obj]
    n = stage.size
    success = bool(stage[-1] >= n_stages)
    start = o[0]
    lifted = o[:, 2] > start[2] + LIFTED_M
    first_lift = int(np.argmax(lifted)) if lifted.any() else n
    xy_moved = np.linalg.norm(o[:, :2] - start[:2], axis=-1)
    fell = o[:, 2] < start[2] - FELL_M
    operator_drives = ep["input"] & (ep["alpha"] < 1.0)  # its input reaches the robot this step
    pushed_at = np.flatnonzero((xy_moved > MOVED_M) & (np.arange(n) < first_lift))
    t_push = int(pushed_at[0]) if pushed_at.size else None
    # who drove the hand over the few steps up to the push (the object moves a step after the contact)
    window = slice(max(0, t_push - 5), t_push + 1) if t_push is not None else slice(0, 0)
    summary = {
        "success": success, "steps": int(n), "memorised_share": round(float(ep["memorised"].mean()), 3),
        "memorised_at_end": bool(ep["memorised"][-1]), "engaged_share": round(float(ep["engaged"].mean()), 3),
        "input_share": round(float(ep["input"].mean()), 3),
        "pushed_before_any_lift_at": t_push,
        "operator_drove_at_push": bool(operator_drives[window].any()) if t_push is not None else None,
        "tcp_z_at_push_m": round(float(tcp[t_push, 2]), 3) if t_push is not None else None,
        "object_top_at_push_m": (round(float(o[t_push, 2] + top_m), 3)
                                 if t_push is not None and top_m is not None else None),
        "largest_push_before_any_lift_m": round(float(xy_moved[:first_lift].max()), 3) if first_lift else 0.0,
        "knocked_off_before_any_lift": bool(fell[:first_lift].any()),
    }
    lifts = stretches(lifted)
    ended = []
    for i, (t, k) in enumerate(lifts):
        stop = min(t + k, n - 1)
        # put down where it belongs: the task's stage moved on by soon after, or the episode's last lift of a success
        placed = bool(stage[min(stop + 10, n - 1)] > stage[t] or (success and i == len(lifts) - 1))
        gap = np.linalg.norm(o[t:t + k] + grasp_offset - tcp[t:t + k], axis=-1)
        # the stand-in's machine left its lift or carry for a new approach while the object was still up
        phase = ep["pol_phase"][t:t + k].astype(int)
        reapproach = bool(((phase == 0) & (np.arange(k) > 0)).any())
        ended.append({"at": int(t), "steps": int(k), "placed": placed,
                      "largest_grasp_point_gap_m": round(float(gap.max()), 3),
                      "beyond_hold_reach": bool(hold_reach_m is not None and gap.max() > hold_reach_m),
                      "machine_reapproached_while_up": reapproach,
                      "operator_engaged": bool(ep["engaged"][t:t + k].any()),
                      "blended": bool((ep["alpha"][t:t + k] < 1.0).any() & ep["input"][t:t + k].any()),
                      "fell_to_m": round(float(o[stop, 2]), 3)})
    up_input = lifted & ep["input"]
    cos = cosine(ep["a_human"][:, :3], ep["a_policy"][:, :3]) if "a_human" in ep else np.zeros(n)
    # while the object is up and the operator's input reaches the robot: do the two commands agree?
    summary["input_steps_while_up"] = int(up_input.sum())
    summary["cos_operator_policy_while_up"] = round(float(cos[up_input].mean()), 2) if up_input.any() else None
    mem = ep["memorised"].astype(bool)
    to_instructed = np.flatnonzero(~mem[1:] & mem[:-1]) + 1
    summary["first_flip_to_instructed_at"] = int(to_instructed[0]) if to_instructed.size else None
    summary["lifts"] = len(lifts)
    summary["drops"] = int(sum(not e["placed"] for e in ended))
    summary["drops_beyond_hold_reach"] = int(sum(not e["placed"] and e["beyond_hold_reach"] for e in ended))
    summary["drops_machine_reapproached"] = int(sum(not e["placed"] and e["machine_reapproached_while_up"] for e in ended))
    summary["drops_with_operator_engaged"] = int(sum(not e["placed"] and e["operator_engaged"] for e in ended))
    summary["lift_details"] = ended
    tail = tcp[-STILL_STEPS:]
    summary["stuck_at_end"] = bool(not success and n >= STILL_STEPS
                                   and np.linalg.norm(tail.max(0) - tail.min(0)) < STILL_M)
    summary["end_policy_phase"] = PHASES[int(ep["pol_phase"][-1])]
    summary["end_operator_engaged"] = bool(ep["engaged"][-1])
    summary["end_tcp_above_grasp_point_m"] = round(float(tcp[-1, 2] - (o[-1, 2] + grasp_offset[2])), 3)
    summary["end_tcp_xy_from_grasp_point_m"] = round(float(np.linalg.norm(tcp[-1, :2] - o[-1, :2] - grasp_offset[:2])), 3)
    summary["object_z_drop_at_end_m"] = round(float(start[2] - o[-1, 2]), 3)
    return summary


def miss_mechanism(s: dict) -> str:
    """One episode's mechanism from its :func:`miss_summary`."""
    if s["success"]:
        return "success"
    if s["knocked_off_before_any_lift"]:
        return ("knocked off its support before any grasp, the operator driving"
                if s["operator_drove_at_push"] else "knocked off its support before any grasp")
    if s["drops"]:
        return "lifted and dropped (the machine re-approached while the object was up)" \
            if s["drops_machine_reapproached"] else "lifted and dropped"
    if s["pushed_before_any_lift_at"] is not None and s["stuck_at_end"]:
        return ("pushed on its support by the operator's hand, then the descent blocked above it"
                if s["operator_drove_at_push"] else "pushed on its support, then the descent blocked above it")
    if s["stuck_at_end"]:
        return "the hand stuck"
    return "other"


def real_misses(steps: list[pathlib.Path], proxy_steps: list[pathlib.Path], variants=None) -> dict:
    """Per recorded real task and method (``steps``: record's folders on the real tasks): each episode's
    :func:`miss_summary` and mechanism, whether it reproduces the real column's row (success, steps),
    the mechanisms' counts over the failures and the successes, and the same episodes on the proxy
    scene (from ``proxy_steps``, record's folders on the proxy)."""
    from saps_mjx.experiments.proxy.proxy_check import read_rows
    from saps_mjx.experiments.proxy.real_column import HERE, PROTOCOLS
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.libero_real import HOLD_REACH

    real, proxy = get_scene(REAL_SCENE), get_scene("libero-pro")
    column = HERE / PROTOCOLS[REAL_PROTOCOL].folder / "real"
    out = {"recorded": [read_meta(d) for d in steps], "proxy_recorded": [read_meta(d) for d in proxy_steps]}
    for folder, name in [(d, f.stem) for d in steps for f in sorted(d.glob("*.npz"))]:
        if variants and name not in variants:
            continue
        variant = real.select_variants([name])[0]
        row = {k: np.asarray(v)[0] for k, v in variant.params["task"].items()}
        obj = int(row["object"])
        top = float(np.asarray(real.layouts[name]["extents"])[obj][1][2])
        rows = {(r["method_name"], int(r["episode"])): r for r in read_rows(str(column / f"{name}.csv"))}
        p_variant = proxy.select_variants([name])[0].params
        p_obj = int(np.asarray(p_variant["task"]["object"])[0])
        p_eps = collections.defaultdict(dict)  # method -> episode -> the proxy's arrays
        for d in proxy_steps:
            if (d / f"{name}.npz").is_file():
                for method, eps in load_episodes(d, name).items():
                    p_eps[method].update((e["episode"], e) for e in eps)
        for method, eps in load_episodes(folder, name).items():
            if f"{name}/{method}" in out:
                raise SystemExit(f"--steps: {name}/{method} is recorded in two of the folders; give one")
            p_by = p_eps.get(method, {})
            per = []
            for ep in eps:
                s = miss_summary(ep, obj, row["grasp_offset"], top, HOLD_REACH, int(variant.params["n_stages"]))
                shipped = rows.get((method, ep["episode"]))
                s = {"episode": ep["episode"], "mechanism": miss_mechanism(s),
                     "shipped_success": str(shipped["success"]) == "True" if shipped else None,
                     "shipped_steps": int(float(shipped["steps"])) if shipped else None, **s}
                if ep["episode"] in p_by:
                    ps = miss_summary(p_by[ep["episode"]], p_obj, np.zeros(3), None, None, int(p_variant["n_stages"]))
                    s["proxy"] = {k: ps[k] for k in ("success", "steps", "memorised_at_end", "first_flip_to_instructed_at",
                                                     "lifts", "drops",
                                                     "largest_push_before_any_lift_m", "knocked_off_before_any_lift")}
                per.append(s)
            fails = [s for s in per if not s["success"]]
            out[f"{name}/{method}"] = {
                "episodes": len(per), "failures": len(fails),
                "success_as_shipped": sum(s["success"] == s["shipped_success"] for s in per),
                "steps_as_shipped": sum(s["steps"] == s["shipped_steps"] for s in per),
                "mechanisms": dict(collections.Counter(s["mechanism"] for s in fails).most_common()),
                "failures_pushed_by_the_operator_before_any_lift": sum(bool(s["operator_drove_at_push"]) for s in fails),
                "successes_pushed_by_the_operator_before_any_lift": sum(
                    bool(s["operator_drove_at_push"]) for s in per if s["success"]),
                "failures_with_a_drop": sum(s["drops"] > 0 for s in fails),
                "successes_with_a_drop": sum(s["drops"] > 0 for s in per if s["success"]),
                "drops": sum(s["drops"] for s in per), "drops_beyond_hold_reach": sum(s["drops_beyond_hold_reach"] for s in per),
                "drops_machine_reapproached": sum(s["drops_machine_reapproached"] for s in per),
                "drops_with_operator_engaged": sum(s["drops_with_operator_engaged"] for s in per),
                "proxy_successes": (sum(s["proxy"]["success"] for s in per if "proxy" in s)
                                    if any("proxy" in s for s in per) else None),
                "per_episode": per}
    return out


# ---- where intervention steps go (pure, on one episode's arrays) ---------------------------------
def cosine(a, b) -> np.ndarray:
    """Per row, the cosine of two motions (0 where either is zero, as the rule defines it)."""
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    return np.where((na > 0) & (nb > 0), np.sum(a * b, -1) / np.maximum(na * nb, 1e-12), 0.0)


def phase_names(ep: dict, drawer_stages: np.ndarray) -> np.ndarray:
    """Per step, the operator's subgoal phase by name (the drawer machine's on a drawer stage)."""
    op_stage, phase = ep["op_stage"].astype(int), ep["op_phase"].astype(int)
    drawer = drawer_stages[np.clip(op_stage, 0, drawer_stages.size - 1)]
    return np.where(drawer, np.array(DRAWER_PHASES + ("",) * 4)[phase], np.array(PHASES)[phase])


def episode_intervention(ep: dict, n_stages: int, drawer_stages: np.ndarray) -> dict:
    """One episode's input steps: stretches, their lengths, where they fall, and the command's
    direction against the policy's."""
    success = bool(ep["stage"][-1] >= n_stages)
    # a finished episode's last recorded step saw the success and acted no more (the controller's live steps)
    acted = ep["stage"].size - 1 if success else ep["stage"].size
    ep = {k: (v[:acted] if np.ndim(v) and len(v) == ep["stage"].size else v) for k, v in ep.items()}
    inp = ep["input"].astype(bool)
    runs = stretches(inp)
    cos = cosine(ep["a_human"][:, :6], ep["a_policy"][:, :6])
    return {"steps": int(inp.size), "input_steps": int(inp.sum()), "onsets": len(runs),
            "stretch_lengths": [n for _, n in runs], "engaged_steps": int(ep["engaged"].sum()),
            "engaged_lengths": [n for _, n in stretches(ep["engaged"] & ~ep["testing"])],
            "cos": cos[inp], "alpha": ep["alpha"][inp], "phase": phase_names(ep, drawer_stages)[inp],
            "stage": ep["stage"][inp].astype(int), "restoring": restoring_steps(ep)[inp],
            "memorised": ep["memorised"][inp], "success": success}


def pooled(eps: list[dict]) -> dict:
    """The numbers of a group of episodes (successes or failures of one cell)."""
    if not eps:
        return {"episodes": 0}
    cat = lambda key: np.concatenate([e[key] for e in eps]) if eps else np.array([])
    lengths = np.array([n for e in eps for n in e["stretch_lengths"]])
    steps, inp = sum(e["steps"] for e in eps), sum(e["input_steps"] for e in eps)
    cos, alpha, phase = cat("cos"), cat("alpha"), cat("phase")
    r = lambda x, d=3: round(float(x), d)
    out = {"episodes": len(eps), "intervention_rate": r(np.mean([e["input_steps"] / e["steps"] for e in eps])),
           "input_share_of_steps": r(inp / steps), "mean_steps": r(steps / len(eps), 1),
           "mean_input_steps": r(inp / len(eps), 1), "mean_onsets": r(lengths.size / len(eps), 2),
           "stretch_median_steps": r(np.median(lengths), 1) if lengths.size else None,
           "stretch_mean_steps": r(lengths.mean(), 1) if lengths.size else None,
           "engaged_share": r(sum(e["engaged_steps"] for e in eps) / steps)}
    # the operator's own interventions: hands on (engaged, not in a test release), each from its onset to its release
    held = np.array([n for e in eps for n in e["engaged_lengths"]])
    out.update(hands_on_onsets_per_episode=r(held.size / len(eps), 2),
               hands_on_median_steps=r(np.median(held), 1) if held.size else None,
               hands_on_mean_steps=r(held.mean(), 1) if held.size else None,
               input_share_of_hands_on=r(inp / held.sum()) if held.size else None)
    if inp:
        out.update(cos_mean=r(cos.mean()), cos_above_0_5=r((cos > 0.5).mean()), cos_below_0=r((cos < 0).mean()),
                   alpha_mean=r(alpha.mean()), restoring_share=r(cat("restoring").mean()),
                   memorised_share=r(cat("memorised").mean()),
                   input_by_phase={str(p): r((phase == p).mean()) for p in np.unique(phase)})
    return out


def intervention_numbers(episodes: list[dict], n_stages: int, drawer_stages: np.ndarray) -> dict:
    """Per cell: all episodes, successes and failures apart."""
    per = [episode_intervention(ep, n_stages, drawer_stages) for ep in episodes]
    return {"all": pooled(per), "successes": pooled([e for e in per if e["success"]]),
            "failures": pooled([e for e in per if not e["success"]])}


def pooled_methods(per_episode: dict[str, list[dict]]) -> dict:
    """Per method over every task: the study's intervention (mean of the cells' means), what the
    failures and the successes give of it, and the same over the episodes that every method finished
    (one draw of the stand-in, the operator's noise and the scene: common random numbers)."""
    methods = sorted(per_episode)
    n = len(per_episode[methods[0]])
    all_done = [all(per_episode[m][i]["success"] for m in methods) for i in range(n)]
    rate = lambda e: e["input_steps"] / e["steps"]
    out = {}
    for m in methods:
        eps = per_episode[m]
        tasks = sorted({e["task"] for e in eps})
        cell_means = [np.mean([rate(e) for e in eps if e["task"] == t]) for t in tasks]
        failed = [e for e in eps if not e["success"]]
        out[m] = {"intervention": round(float(np.mean(cell_means)), 4),
                  "failures": len(failed),
                  "share_of_the_rate_sum_from_failures": round(sum(rate(e) for e in failed) / sum(rate(e) for e in eps), 3),
                  "intervention_on_successes": round(float(np.mean([rate(e) for e in eps if e["success"]])), 4),
                  "intervention_on_episodes_every_method_finished": round(
                      float(np.mean([rate(e) for e, ok in zip(eps, all_done) if ok])), 4),
                  "episodes_every_method_finished": int(sum(all_done)),
                  "successes": pooled([e for e in eps if e["success"]]), "failures_pooled": pooled(failed)}
    return out


# ---- the command line ----------------------------------------------------------------------------
def main() -> None:
    from saps_mjx.experiments import get_study
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.libero_pro import OPEN_DRAWER

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("record", "mugs", "intervention", "real-misses"))
    p.add_argument("--variants", default="", help="comma-separated tasks (default: the study's ten)")
    p.add_argument("--episodes", type=int, default=25)
    p.add_argument("--seed", type=int, help="default: the held-out run's pre-registered seed")
    p.add_argument("--scene", choices=("libero-pro", REAL_SCENE), default="libero-pro",
                   help=f"record: the proxy scene, or the real tasks (host backend; the real column's {REAL_PROTOCOL} study)")
    p.add_argument("--methods", default=",".join(METHODS), help="record: comma-separated methods")
    p.add_argument("--episode-list", default="", help="record: comma-separated episode indices (instead of 0..N-1)")
    p.add_argument("--workers", type=int, default=0, help="record on the real tasks: LIBERO worker processes "
                                                          "(0: in this process)")
    p.add_argument("--out", type=pathlib.Path, help="record: the folder for the per-step files")
    p.add_argument("--steps", type=pathlib.Path, nargs="+",
                   help="mugs, intervention: record's folder; real-misses: record's folders on the real tasks")
    p.add_argument("--proxy-steps", type=pathlib.Path, nargs="*", default=[],
                   help="real-misses: record's folders of the same episodes on the proxy scene")
    p.add_argument("--after-fix-steps", type=pathlib.Path, nargs="*", default=[],
                   help="real-misses: record's folders on the real tasks with the stand-in's place and in-hand "
                        "test from the scene (read apart, as after_the_fix)")
    args = p.parse_args()
    study = get_study(STUDY)
    scene = get_scene(study.scene)
    variants = args.variants.split(",") if args.variants else list(study.variants)
    if unknown := [v for v in variants if v not in study.variants]:
        raise SystemExit(f"--variants: {unknown[0]!r} is not a task of {STUDY} (allowed: {', '.join(study.variants)})")
    if args.what == "record":
        if args.episodes < 1:
            raise SystemExit(f"--episodes: must be an integer >= 1, got {args.episodes}")
        if args.out is None:
            raise SystemExit("--out: record needs a folder for its per-step files")
        methods = [m for m in args.methods.split(",") if m]
        if unknown := [m for m in methods if m not in METHODS]:
            raise SystemExit(f"--methods: {unknown[0]!r} is not one of {', '.join(METHODS)}")
        try:
            episodes = [int(e) for e in args.episode_list.split(",") if e] or list(range(args.episodes))
        except ValueError:
            raise SystemExit(f"--episode-list: comma-separated integers, got {args.episode_list!r}") from None
        if min(episodes) < 0:
            raise SystemExit(f"--episode-list: indices must be >= 0, got {min(episodes)}")
        args.out.mkdir(parents=True, exist_ok=True)
        keep_step_state()
        study = recorded_study(args.scene, args.seed, methods)
        (args.out / "meta.json").write_text(json.dumps(recording_meta(
            study, episodes if args.episode_list else args.episodes)))
        for variant in variants:
            record(study, variant, episodes, args.out, args.workers)
            print(f"{variant}: kept", flush=True)
        return
    if args.steps is None:
        raise SystemExit(f"--steps: {args.what} reads record's folder")
    if args.what == "real-misses":
        chosen = variants if args.variants else None
        out = real_misses(args.steps, args.proxy_steps, chosen)
        if args.after_fix_steps:
            out["after_the_fix"] = real_misses(args.after_fix_steps, [], chosen)
        print(json.dumps(out, indent=1))
        return
    if len(args.steps) > 1:
        raise SystemExit(f"--steps: {args.what} reads one folder")
    args.steps = args.steps[0]
    if args.what == "mugs":
        variant = scene.select_variants(["task_mugs"])[0].params
        out = {}
        for method, eps in load_episodes(args.steps, "task_mugs").items():
            summaries = [mugs_summary(scene, variant, ep) for ep in eps]
            out[method] = {"successes": sum(s["success"] for s in summaries),
                           "mechanisms": dict(collections.Counter(
                               mugs_mechanism(s) for s in summaries if not s["success"]).most_common()),
                           "episodes": summaries}
        print(json.dumps({"recorded": read_meta(args.steps), **out}, indent=1))
        return
    out, per_episode = {}, collections.defaultdict(list)
    for name in variants:
        variant = scene.select_variants([name])[0].params
        drawer_stages = np.asarray(variant["task"]["skill"]) == OPEN_DRAWER
        recorded = load_episodes(args.steps, name)
        out[name] = {method: intervention_numbers(eps, int(variant["n_stages"]), drawer_stages)
                     for method, eps in recorded.items()}
        for method, eps in recorded.items():
            per_episode[method] += [episode_intervention(ep, int(variant["n_stages"]), drawer_stages) | {"task": name}
                                    for ep in eps]
    print(json.dumps({"recorded": read_meta(args.steps), "pooled": pooled_methods(per_episode), "cells": out}, indent=1))


if __name__ == "__main__":
    main()
