"""The LIBERO distance studies on the pick scene (the default study among them)."""

from __future__ import annotations

from saps_mjx.experiments.libero_pro import (DISTANCE_HUMAN_TIME_SCALE, HUMAN_POPULATION,  # the same paper's
                                             HUMAN_STUDY_POLICY)  # human studies
from saps_mjx.experiments.calibrated import with_shipped_calibration
from saps_mjx.experiments.paper_methods import PAPER_METHODS, PAPER_PAIRED_METHODS
from saps_mjx.sim.study import MethodSpec, Study

HUMAN = Study(
    name="libero-distance-human", scene="pick", methods=PAPER_PAIRED_METHODS, episodes=20,
    operator="human", population=HUMAN_POPULATION["pick"], time_limit_scale=DISTANCE_HUMAN_TIME_SCALE,
    policy_params=HUMAN_STUDY_POLICY,
    description="The LIBERO distance study with the human-limited operator (camera perception, Fitts' law "
                "submovements, persistent trigger on the executed motion), the novice population (the "
                "paper's LIBERO operator had no robot experience) and the paper's keyboard/gamepad pairing; "
                "uncalibrated (what `saps-mjx validate` calibrates).")

STUDIES: dict[str, Study] = {
    "libero-distance": with_shipped_calibration(
        HUMAN, "libero-distance-human", name="libero-distance",
        description="The default: the SAPS paper's LIBERO distance study as it ran with people (the "
                    "human-limited novice operator, the paper's keyboard/gamepad pairing and speed cap), with "
                    "the shipped calibration of pi0.5's autonomous success; 20 episodes per cell, the paper's n."),
    "libero-distance-human": HUMAN,
    # The steering structures of libero_pro.STEERED on the distance study, with its shipped input
    # calibration (made for the scripted stand-in; the input gate says whether it holds here).
    "libero-distance-goal-choice": with_shipped_calibration(
        HUMAN.replace(policy="goal-choice", operator_params={"release": "progress"}), "libero-distance-human",
        name="libero-distance-goal-choice",
        description="The default distance study with the goal-choice stand-in and the operator who lets go on "
                    "progress, with the shipped calibration of pi0.5's autonomous success (made for the "
                    "scripted stand-in)."),
    # G3's structures on the distance study, for its leave-one-study-out fit: the stand-in steered by the
    # hand's outside motion and the operator who lets go on progress and restores an undone stage.
    "libero-distance-goal-choice-steered": with_shipped_calibration(
        HUMAN.replace(policy="goal-choice-steered", operator="human-restoring", operator_params={"release": "progress"}),
        "libero-distance-human", name="libero-distance-goal-choice-steered",
        description="The default distance study with the goal-choice stand-in steered by outside motion of the hand "
                    "and the operator who lets go on progress and restores an undone stage, with the shipped "
                    "calibration of pi0.5's autonomous success (made for the scripted stand-in)."),
    # G4's structures on the distance study, for its leave-one-study-out fit (G3's with the stand-in whose
    # correction carries to the next stage; the distance study's rows agree at every stage, so none carries).
    "libero-distance-goal-choice-carried": with_shipped_calibration(
        HUMAN.replace(policy="goal-choice-carried", operator="human-restoring", operator_params={"release": "progress"}),
        "libero-distance-human", name="libero-distance-goal-choice-carried",
        description="The default distance study with G4's stand-in (steered by outside motion of the hand, its "
                    "correction carried to the next stage) and the operator who lets go on progress and restores "
                    "an undone stage, with the shipped calibration of pi0.5's autonomous success (made for the "
                    "scripted stand-in)."),
    "libero-distance-proxy": Study(
        name="libero-distance-proxy", scene="pick", methods=PAPER_METHODS, episodes=100,
        description="The LIBERO distance study with the goal-directed proxy operator (no human limits) and the "
                    "hand-set stand-in: policy, teleop, takeover, blending (alpha=0.5), cosine (k=6), eps=1e-3, at "
                    "the nominal box and the nine offsets (the benchmarks' study)."),
    "cosine-k": Study(
        name="cosine-k", scene="pick",
        methods=(MethodSpec("policy"),) + tuple(MethodSpec("cosine", k=k, label=f"cosine_k{k:g}")
                                                for k in (0.5, 1, 2, 4, 6, 10, 20)),
        episodes=20,
        description="Cosine arbitration's sigmoid steepness k swept from 0.5 to 20 against policy-only."),
    "oracle": Study(
        name="oracle", scene="pick", methods=(MethodSpec("teleop"),), episodes=10,
        operator_params={"dir_noise": 0.0, "mag_noise": 0.0, "delay_steps": 0, "always_active": True},
        description="Scene check: a noise-free, delay-free operator alone must solve every variant."),
}
