"""``saps-mjx probe``: how steerable a policy is, measured with no human at all.

The steerability that every shared-autonomy answer rests on cannot be read off the policy alone or
teleoperation alone; these probes measure it with a scripted operator (the hand-over operator,
``operators/handover.py``) on any scene with task objects and any policy (a user's included):

- **hand-over curve**: the operator drives the gripper to within ``r`` (horizontally) of the
  instructed object, then lets go for good (Takeover, so the policy has the arm alone after that);
  success against ``r``. A policy that finishes from 16 cm is easy to steer; one that needs 1 cm is not.
- **nudge and release**: the operator pushes toward the instructed object for ``T`` seconds, then
  lets go for good wherever the gripper is: does the policy keep the new goal or drift back to its
  wrong one? Success against ``T``.
- **blend authority**: the same hand-over at ``r`` = 2 cm under each rule (Takeover, Blending, Cosine):
  how long the operator must push before the gripper gets there against the policy (seconds of
  active input), and how often it never does. Takeover's time is the operator's own; the others'
  extra time is what the rule's mixing costs.
- **carry-over** (``stages``, asked for by name): the operator does a two-stage task's first stage
  (it steers from the first step) and lets go for good as the second begins (Takeover): does the
  policy bind the second stage as the first was done, or read it from its prior again? Success
  against the policy alone, per task; on a task with one stage it is the operator's own success.

Every arm of a probe runs on the same episodes (common random numbers). The probe file
(``probe.json``) is a calibration input like the policy's autonomous success: it involves no person.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from saps_mjx.rollout.run import run_study
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.core.errors import UserError

FORMAT = "saps-mjx-probe/1"
PROBES = ("handover", "nudge", "authority", "stages")
DEFAULT_PROBES = ("handover", "nudge", "authority")  # what a plain probe (and a probe: study) runs
DEFAULT_RADII_M = (0.01, 0.02, 0.04, 0.08, 0.16)  # a choice: doubling from the expert's 1 cm alignment
DEFAULT_NUDGE_S = (0.5, 1.0, 2.0, 4.0)             # a choice: doubling from a reaction's order of magnitude
AUTHORITY_RADIUS_M = 0.02                         # the hand-over operator's default gap (operators/handover.py)
NEVER_M = 1e-4  # a nudge's gap: the gripper never gets this close, so only the time lets go
RELEASE_STAGE = 1  # the carry-over probe lets go as the second stage (index 1) begins
# The rules of the paper with its parameters (Methodology: Blending alpha = 0.5, Cosine k = 6, eps = 1e-3).
AUTHORITY_RULES = (MethodSpec("takeover", eps=1e-3), MethodSpec("blending", alpha=0.5, eps=1e-3),
                   MethodSpec("cosine", k=6.0, eps=1e-3))


@dataclasses.dataclass(frozen=True)
class ProbePlan:
    """Which probes, at which radii and durations, on which study's scene, variants, policy and n."""
    study: Study
    probes: tuple[str, ...] = DEFAULT_PROBES
    radii_m: tuple[float, ...] = DEFAULT_RADII_M
    nudge_s: tuple[float, ...] = DEFAULT_NUDGE_S

    def __post_init__(self):
        unknown = [p for p in self.probes if p not in PROBES]
        if unknown or not self.probes:
            raise UserError(f"--probes: choose from {', '.join(PROBES)}, got {', '.join(unknown) or 'none'}")
        if not self.radii_m or any(not (math.isfinite(r) and r > 0) for r in self.radii_m):
            raise UserError(f"--radii: must be positive distances in m, got {self.radii_m}")
        if not self.nudge_s or any(not (math.isfinite(t) and t > 0) for t in self.nudge_s):
            raise UserError(f"--nudge-s: must be positive durations in s, got {self.nudge_s}")


def arm_label(probe: str, value: float, rule: str = "takeover") -> str:
    unit = {"handover": ("r", 100, "cm"), "nudge": ("t", 1, "s"), "authority": ("", 1, ""),
            "stages": ("", 1, "")}[probe]
    if probe == "authority":
        return f"authority_{rule}"
    if probe == "stages":
        return f"stages_released_at_{value:g}"
    return f"{probe}_{unit[0]}{value * unit[1]:g}{unit[2]}"


def probe_study(plan: ProbePlan) -> Study:
    """One study of every probe's arms, and the policy alone, with the hand-over operator."""
    arms = [MethodSpec("policy")]
    if "handover" in plan.probes:
        arms += [MethodSpec("takeover", eps=1e-3, label=arm_label("handover", r), operator_params={"handover_m": r})
                 for r in plan.radii_m]
    if "nudge" in plan.probes:
        arms += [MethodSpec("takeover", eps=1e-3, label=arm_label("nudge", t),
                            operator_params={"handover_m": NEVER_M, "release_after_s": t}) for t in plan.nudge_s]
    if "authority" in plan.probes:
        arms += [dataclasses.replace(m, label=arm_label("authority", 0, m.name),
                                     operator_params={"handover_m": AUTHORITY_RADIUS_M}) for m in AUTHORITY_RULES]
    if "stages" in plan.probes:
        arms += [MethodSpec("takeover", eps=1e-3, label=arm_label("stages", RELEASE_STAGE),
                            operator_params={"handover_m": NEVER_M, "release_stage": RELEASE_STAGE})]
    base = plan.study
    return base.replace(name=f"{base.name}-probe", methods=tuple(arms), operator="handover", operator_params={},
                        population=None, operator_scale={},
                        description=f"No-human probes of the policy {base.policy!r} on {base.scene!r}").validated()


def arm_summary(rows: list[dict], label: str, dt: float) -> dict:
    """Success (Wilson 95%), and the seconds of active input, of one arm's episodes."""
    from saps_mjx.statistics.intervals import wilson_interval

    mine = [r for r in rows if r["method"] == label]
    k, n = sum(bool(r["success"]) for r in mine), len(mine)
    active_s = np.array([float(r["intervention_rate"]) * float(r["steps"]) * dt for r in mine])
    # pushed to the end: the operator never let go, so the gripper never got within the radius
    never = sum(float(r["intervention_rate"]) > 0.999 for r in mine)
    lo, hi = wilson_interval(k, n) if n else (math.nan, math.nan)
    return {"arm": label, "n": n, "successes": k, "success_rate": k / n if n else math.nan, "ci": [lo, hi],
            "active_s_mean": float(active_s.mean()) if n else math.nan, "never_reached": never}


def summarize(plan: ProbePlan, rows: list[dict], dt: float) -> dict:
    """The probe record: each curve's points (pooled over variants), and per variant."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    out = {"format": FORMAT, "scene": plan.study.scene, "policy": plan.study.policy,
           "policy_params": dict(plan.study.policy_params), "variants": variants, "episodes": plan.study.episodes,
           "seed": plan.study.seed, "policy_alone": arm_summary(rows, "policy", dt)}
    if "handover" in plan.probes:
        out["handover"] = [dict(arm_summary(rows, arm_label("handover", r), dt), radius_m=r) for r in plan.radii_m]
    if "nudge" in plan.probes:
        out["nudge"] = [dict(arm_summary(rows, arm_label("nudge", t), dt), push_s=t) for t in plan.nudge_s]
    if "authority" in plan.probes:
        out["authority"] = [dict(arm_summary(rows, arm_label("authority", 0, m.name), dt), rule=m.name,
                                 radius_m=AUTHORITY_RADIUS_M) for m in AUTHORITY_RULES]
    if "stages" in plan.probes:
        out["stages"] = [dict(arm_summary(rows, arm_label("stages", RELEASE_STAGE), dt), release_stage=RELEASE_STAGE)]
    out["per_variant"] = {v: {a["arm"]: arm_summary([r for r in rows if r["variant"] == v], a["arm"], dt)
                              ["success_rate"] for a in _arms(out)} for v in variants}
    return out


def _arms(record: dict) -> list[dict]:
    return [record["policy_alone"], *record.get("handover", []), *record.get("nudge", []),
            *record.get("authority", []), *record.get("stages", [])]


def run_probe(plan: ProbePlan, settings: RunSettings = RunSettings(),
              on_progress: Callable[[int, int], None] | None = None) -> tuple[dict, list[dict], dict]:
    """(probe record, rows, run info) of every probe of ``plan``."""
    from saps_mjx.scenes import get_scene

    study = probe_study(plan)
    rows, info = run_study(study, settings, on_progress=on_progress)
    record = summarize(plan, rows, get_scene(study.scene).ctrl_dt)
    record["cost"] = {k: info[k] for k in ("backend", "episodes_total", "wall_s", "compile_s")}
    return record, rows, info


def read_probe(path) -> dict:
    """A probe file, checked: its format."""
    from saps_mjx.io.files import read_format_json

    return read_format_json(path, "probe", "probe", FORMAT)


PROBE_PREFIX = "probe:"
POLICY_SEPARATOR = "@"


def with_policy(study: Study, policy: str) -> Study:
    """``study`` with another registered policy stand-in (asked for as ``NAME@POLICY``, named
    ``NAME-POLICY``, a plain name for its results folder), keeping those of its policy parameters that
    the other one declares too (e.g. the human studies' ``retry_correction``)."""
    from saps_mjx.policies import POLICIES

    declared = {f.name for f in dataclasses.fields(POLICIES.get(policy).Params)}
    return study.replace(name=f"{study.name}-{policy}", policy=policy,
                         policy_params={k: v for k, v in study.policy_params.items() if k in declared}).validated()


def with_probe_studies(studies: Callable[[str], Study]) -> Callable[[str], Study]:
    """``studies``, ``probe:NAME`` for the probe study of study NAME (every probe at the default
    radii and durations): what a calibration config names to fit the stand-in to a probe file; and
    ``NAME@POLICY`` (also ``probe:NAME@POLICY``) for study NAME with another stand-in (e.g.
    ``goal-choice``), so that one config fits either."""
    def resolve(name: str) -> Study:
        if isinstance(name, str) and name.startswith(PROBE_PREFIX):
            return probe_study(ProbePlan(resolve(name[len(PROBE_PREFIX):])))
        if isinstance(name, str) and POLICY_SEPARATOR in name:
            base, policy = name.rsplit(POLICY_SEPARATOR, 1)
            return with_policy(studies(base), policy)
        return studies(name)
    return resolve
