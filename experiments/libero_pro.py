"""The SAPS paper's LIBERO-PRO study: five methods on the ten task/swap perturbations and their originals.

The paper uses n = 25 episodes per task; the default here is lower because the full grid (16
variants x 5 methods x 25 = 2000 episodes; 10 per cell already took 344 s) takes well over 5 minutes
on a 2-core CPU with the C engine. Pass ``--episodes 25`` (or run on a GPU) for the paper's n.
"""

from __future__ import annotations

import saps_mjx.scenes.libero_pro  # noqa: F401  (registers "libero-pro")
from saps_mjx.experiments.calibrated import with_shipped_calibration
from saps_mjx.experiments.paper_methods import PAPER_METHODS, PAPER_PAIRED_METHODS
from saps_mjx.core.paper_data import paper_setup
from saps_mjx.sim.study import Study

PAPER_EPISODES = 25
DEFAULT_EPISODES = 8  # 10 took 344 s (5.7 min) on the shared 2-core CPU
# The paper's human-study times run past LIBERO's step limits (11-26 s at 20 Hz): pi0.5 alone 30.7 s and
# teleoperation 46.0 s on average (inputs: no shared autonomy), so its episodes were not cut there; it
# does not state its limit. Three times the limits (33-78 s) is the paper's own remedy for teleoperation's
# time-outs ("tripling the timeout", CALVIN, Sec. 4.2); at twice the limits (22-52 s) the simulated
# teleoperation, a calibration input, timed out on the short suites (67.5% vs the paper's 98.8%).
HUMAN_STUDY_TIME_SCALE = 3.0
# The distance study keeps twice its limit (a choice that bounds the cost): its calibration has no
# teleoperation input, and its operator finishes well inside (validate's teleoperation: see its report).
DISTANCE_HUMAN_TIME_SCALE = 2.0
# Within an episode a confidently wrong VLA does not learn from its failed grasps ("pi0.5 often enters
# incorrect or inefficient recovery behaviors", Sec. 4.1.1): its belief pull is never corrected (a
# choice; with the default 0.7 per failure the stand-in always recovers given the longer limits, so no
# pull reaches pi0.5's policy-only success, as calibrating showed).
HUMAN_STUDY_POLICY = {"retry_correction": 1.0}
# The ten perturbed tasks of the paper's Table A3 (its originals are not in its human study).
# The one operator of each benchmark in the paper, as the population of that experience.
HUMAN_POPULATION = {scene: f"human-{level}" for scene, level in paper_setup("operator_experience").items()}
PERTURBED = ("task_soup_butter", "swap_soup_cheese", "swap_cheese_butter", "task_mugs", "swap_mugs", "task_choco",
             "swap_juice", "task_bowl", "swap_bowl", "task_drwr_cheese")

HUMAN = Study(
    name="libero-pro-human", scene="libero-pro", methods=PAPER_PAIRED_METHODS, episodes=DEFAULT_EPISODES,
    variants=PERTURBED, operator="human", population=HUMAN_POPULATION["libero-pro"],
    time_limit_scale=HUMAN_STUDY_TIME_SCALE, policy_params=HUMAN_STUDY_POLICY,
    description="The LIBERO-PRO study as the paper ran it with people: the ten perturbed tasks, the "
                "human-limited operator, the paper's operator for it (without robot experience) and its "
                "keyboard/gamepad pairing; uncalibrated (what `saps-mjx validate` calibrates and predicts).")

# The same study with the steering structures that inputs can fix: the goal-choice stand-in (a
# training prior per task from the policy alone, a proximity term a hand-over probe fixes) and the
# operator who lets go on progress (thresholds a watch-and-flag pilot fixes; choices until one is run).
STEERED = HUMAN.replace(
    name="libero-pro-human-goal-choice", policy="goal-choice", operator_params={"release": "progress"},
    description="The LIBERO-PRO human study with the goal-choice stand-in and the operator who lets go on "
                "progress; uncalibrated (what `saps-mjx validate` calibrates and predicts).")

# G3: the goal-choice version with evidence only from the hand's motion its own command does not
# explain (saps_mjx/policies/goal_choice_steered.py) and the operator who also restores a finished
# stage the robot undid (operators/composable.py RestoringOperator).
STEERED_RESTORING = STEERED.replace(
    name="libero-pro-human-goal-choice-3", policy="goal-choice-steered", operator="human-restoring",
    description="The LIBERO-PRO human study with the goal-choice stand-in steered by outside motion of the hand "
                "and the operator who lets go on progress and restores an undone stage; uncalibrated (what "
                "`saps-mjx validate` calibrates and predicts).")

# G4: G3 with the stand-in whose correction of one stage counts at the next stage's first look
# (saps_mjx/policies/goal_choice_carried.py); G3's operator. Alone and under teleoperation it runs G3's
# episodes (the policy alone is never corrected; teleoperation has no stand-in in the loop), so it
# takes G3's input calibration.
CARRIED = STEERED_RESTORING.replace(
    name="libero-pro-human-goal-choice-4", policy="goal-choice-carried",
    description="The LIBERO-PRO human study with the goal-choice stand-in steered by outside motion of the hand "
                "whose correction of one stage carries to the next stage's first look, and the operator who lets "
                "go on progress and restores an undone stage; uncalibrated (G3's input calibration is its own).")

# G5: G4 with the operator whose hold before a test release lasts longer the less of the robot's motion
# its own command made (operators/composable.py authority_hold). Alone the policy has no operator, and
# under teleoperation the operator never tests a release, so it takes G4's (= G3's) input calibration.
AUTHORITY_HOLD = CARRIED.replace(
    name="libero-pro-human-goal-choice-5", operator_params={**CARRIED.operator_params, "authority_hold": True},
    description="The LIBERO-PRO human study with G4's stand-in (its correction of one stage carries to the next "
                "stage's first look) and the operator who lets go on progress, restores an undone stage and keeps "
                "its hand on longer the less of the robot's motion its own command made; uncalibrated (G3's input "
                "calibration is its own).")

STUDIES: dict[str, Study] = {
    # The default is the version that scored best on the held-out protocols both versions ran
    # (experiments/revision-log.md says how that was decided, before the last of those runs).
    "libero-pro": with_shipped_calibration(
        AUTHORITY_HOLD, "libero-pro-human-goal-choice-3", name="libero-pro",
        description="The SAPS paper's LIBERO-PRO study as it ran with people (the ten perturbed tasks, the "
                    "human-limited novice operator, the paper's device pairing and speed cap, three times "
                    "LIBERO's limits), with the goal-choice stand-in steered by outside motion of the hand whose "
                    "correction of one stage carries to the next, the operator who lets go on progress, restores "
                    "an undone stage and keeps its hand on longer the less of the robot's motion its command made, "
                    "and G3's shipped calibration of pi0.5's and teleoperation's success (G5; G4's version is "
                    "libero-pro-goal-choice-4, G3's libero-pro-goal-choice-3, G1's libero-pro-goal-choice)."),
    "libero-pro-scripted": with_shipped_calibration(
        HUMAN, "libero-pro-human", name="libero-pro-scripted",
        description="The LIBERO-PRO human study with the scripted stand-in (near sight and rebinding radii) and "
                    "the operator who lets go on evidence, with their shipped calibration of pi0.5's and "
                    "teleoperation's success."),
    "libero-pro-human": HUMAN,
    "libero-pro-human-goal-choice": STEERED,
    "libero-pro-human-goal-choice-3": STEERED_RESTORING,
    "libero-pro-human-goal-choice-4": CARRIED,
    "libero-pro-human-goal-choice-5": AUTHORITY_HOLD,
    "libero-pro-goal-choice": with_shipped_calibration(
        STEERED, "libero-pro-human-goal-choice", name="libero-pro-goal-choice",
        description="The LIBERO-PRO human study with the goal-choice stand-in and the operator who lets go on "
                    "progress, with their shipped input calibration (pi0.5's and teleoperation's success)."),
    "libero-pro-goal-choice-3": with_shipped_calibration(
        STEERED_RESTORING, "libero-pro-human-goal-choice-3", name="libero-pro-goal-choice-3",
        description="G3 by a name that stays when the default moves: the goal-choice stand-in steered by outside "
                    "motion of the hand and the operator who restores an undone stage, with their shipped input "
                    "calibration (pi0.5's and teleoperation's success)."),
    "libero-pro-goal-choice-4": with_shipped_calibration(
        CARRIED, "libero-pro-human-goal-choice-3", name="libero-pro-goal-choice-4",
        description="G4: G3 with a stand-in whose correction of one stage carries to the next stage's first look, "
                    "with G3's shipped input calibration (pi0.5's and teleoperation's success: the same episodes "
                    "alone and under teleoperation)."),
    "libero-pro-goal-choice-5": with_shipped_calibration(
        AUTHORITY_HOLD, "libero-pro-human-goal-choice-3", name="libero-pro-goal-choice-5",
        description="G5: G4 with the operator who keeps its hand on longer the less of the robot's motion its own "
                    "command made, with G3's shipped input calibration (pi0.5's and teleoperation's success: the "
                    "same episodes alone and under teleoperation)."),
    "libero-pro-proxy": Study(
        name="libero-pro-proxy", scene="libero-pro", methods=PAPER_METHODS, episodes=DEFAULT_EPISODES,
        description="LIBERO-PRO with the goal-directed proxy operator and the hand-set stand-in: policy, teleop, "
                    "takeover, blending (alpha=0.5), cosine (k=6) on the ten task/swap perturbations and the six "
                    "original tasks they perturb."),
}
