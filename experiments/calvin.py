"""The SAPS paper's CALVIN studies on the CALVIN-style desk scene.

- ``calvin``: the 11 single subtasks in the training layout and in the shifted layout D, with the
  paper's five methods (policy, teleop, takeover, blending, cosine), 10 episodes per cell (the paper's
  n = 10 per subtask); per-subtask success, EE path, time, human %.
- ``calvin-chains``: the five-subtask chains in layout D with policy, teleop and cosine (the paper's
  Table), 10 episodes per chain, as ``calvin-chains-trouble-once-off`` (the version the latest chain
  protocol's pre-entered rule picked); summarise with :func:`saps_mjx.statistics.chains.chain_table`.
- ``calvin-chains-goal-choice``: the chains with the goal-choice stand-in (``goal-choice-chains``: any subtask
  misread as its related wrong one at pi0.5's rate per chain position, Table 1) and the operator who lets
  go; ``saps-mjx validate calvin-chains-goal-choice`` runs it beside ``calvin-chains-release``.
- ``calvin-chains-accepts-offset``: ``calvin-chains-goal-choice`` with an operator who, while it watches, takes
  a robot stopped within the offset it cannot resolve as at its own waypoint; ``saps-mjx validate
  calvin-chains-accepts-offset`` runs it beside ``calvin-chains-release``.
- ``calvin-chains-offset-in-passing``: ``calvin-chains-accepts-offset`` with an operator who also takes a
  robot passing within that offset, and going on along its plan's next leg, as having been at its
  waypoint; ``saps-mjx validate calvin-chains-offset-in-passing`` runs it beside
  ``calvin-chains-accepts-offset``.
- ``calvin-chains-offset-while-steering``: ``calvin-chains-offset-in-passing`` with an operator who, while it
  steers, also counts a waypoint reached with the robot within that offset when its plan, moved there,
  goes on; ``saps-mjx validate calvin-chains-offset-while-steering`` runs it beside
  ``calvin-chains-offset-in-passing``.
- ``calvin-chains-trouble-once-off``: ``calvin-chains-offset-while-steering`` with an operator who counts
  renewed trouble in a test release only once its hand is off at the robot; ``saps-mjx validate
  calvin-chains-trouble-once-off`` runs it beside ``calvin-chains-offset-while-steering``.
- ``calvin-chains-evidence`` and ``calvin-chains-release``: the same chains with the operator's two
  release rules by name: ``evidence`` (it lets go once its evidence of trouble falls, with the hand at
  rest) and ``progress`` (it lets go after a test release in which the robot closed on its subgoal).
  ``saps-mjx validate calvin-chains-release`` runs both on one pre-registered seed and scores their
  chains against the paper's Table 1 with null models (:func:`saps_mjx.statistics.chains.score_chains`).
"""

from __future__ import annotations

import saps_mjx.scenes.calvin  # noqa: F401  (registers "calvin")
from saps_mjx.experiments.libero_pro import HUMAN_POPULATION, HUMAN_STUDY_POLICY
from saps_mjx.experiments.paper_methods import PAPER_METHODS, PAPER_PAIRED_METHODS
from saps_mjx.operators.composable import ComposableParams
from saps_mjx.sim.study import Study
from saps_mjx.scenes.calvin import CHAINS, SUBTASKS

SINGLE_VARIANTS = tuple(f"{n}@{layout}" for layout in ("train", "D") for n in SUBTASKS)
CHAIN_VARIANTS = tuple(f"chain_{i:02d}" for i in range(len(CHAINS)))
CHAIN_METHODS = tuple(m for m in PAPER_METHODS if m.name in ("policy", "teleop", "cosine"))

CHAIN_PAIRED_METHODS = tuple(m for m in PAPER_PAIRED_METHODS if m.name in ("policy", "teleop", "cosine"))
# The paper's CALVIN operator had robot arm experience (its appendix); no CALVIN calibration ships.
HUMAN = {"operator": "human", "population": HUMAN_POPULATION["calvin"]}
# The operator who lets go (release = "progress"), its three thresholds spelled out so that the study's
# configuration hash pins them: the operator's declared defaults (their sources are beside them in
# operators/composable.py). No input fixes them: LIBERO-PRO's input calibration sets none, and the
# paper ran no watch-and-flag pilot.
RELEASE_FIELDS = ("release_speed", "release_region_m", "test_release_steps")
RELEASING = {"release": "progress", **{f: getattr(ComposableParams(), f) for f in RELEASE_FIELDS}}
# The paper's n for the chains: 30 per method (Table 1), the ten chains three times.
PAPER_CHAIN_EPISODES = 3
CHAINS_DESCRIPTION = ("CALVIN long-horizon: five-subtask chains in layout D with persistent state, 240 steps per "
                      "subtask, stopping at the first failure, with the human-limited experienced operator: "
                      "policy, teleop, cosine")

EVIDENCE = Study(
    name="calvin-chains-evidence", scene="calvin", methods=CHAIN_PAIRED_METHODS, episodes=10,
    variants=CHAIN_VARIANTS, **HUMAN,
    description=CHAINS_DESCRIPTION + "; the operator lets go once its evidence of trouble falls (release = evidence).")
RELEASE = EVIDENCE.replace(
    name="calvin-chains-release", operator_params=RELEASING,
    description=CHAINS_DESCRIPTION + "; the operator lets go on progress, after a test release in which the robot "
                                     "closed on its subgoal (release = progress).")

# The goal-choice stand-in on the chains (experiments/revision-log.md, C2): any subtask may be misread as
# its related wrong one, at a confusion per chain position fixed in closed form by pi0.5's policy-alone
# row of Table 1 (ChainGoalChoiceParams), steered by a person's nudge toward the instructed contact point.
# Its memory is never corrected by a failed attempt, as in the LIBERO-PRO human studies (their
# HUMAN_STUDY_POLICY: pi0.5 "often enters incorrect or inefficient recovery behaviors").
GOAL_CHOICE = RELEASE.replace(
    name="calvin-chains-goal-choice", policy="goal-choice-chains", policy_params=HUMAN_STUDY_POLICY,
    description=CHAINS_DESCRIPTION + "; the goal-choice stand-in that misreads a subtask at pi0.5's rate per chain "
                                     "position (Table 1) and the operator who lets go on progress.")

# C3 (experiments/revision-log.md): C2 with a watching operator who takes a robot stopped within the
# offset it cannot resolve as at its own waypoint (accepts_unresolved_offset), so its plan moves on
# where the robot's does instead of waiting at a hover point the robot, aligned by its own cameras, never
# visits. Teleoperation and the policy alone are unchanged by it (the operator steers or is absent).
ACCEPTS_OFFSET = GOAL_CHOICE.replace(
    name="calvin-chains-accepts-offset", operator_params={**RELEASING, "accepts_unresolved_offset": True},
    description=CHAINS_DESCRIPTION + "; the goal-choice stand-in and the operator who lets go on progress and, "
                                     "while it watches, takes a robot stopped within the offset it cannot resolve "
                                     "as at its own waypoint.")

# C4 (experiments/revision-log.md): C3 with a watching operator who also takes a robot passing within the
# offset it cannot resolve, and going on along its plan's next leg, as having been at its waypoint
# (accepts_offset_in_passing): a policy that passes its own hover point without stopping and goes down
# is seen as one that was there. Teleoperation and the policy alone are unchanged by it.
OFFSET_IN_PASSING = ACCEPTS_OFFSET.replace(
    name="calvin-chains-offset-in-passing",
    operator_params={**ACCEPTS_OFFSET.operator_params, "accepts_offset_in_passing": True},
    description=CHAINS_DESCRIPTION + "; the goal-choice stand-in and the operator who lets go on progress and, "
                                     "while it watches, takes a robot stopped within the offset it cannot resolve, "
                                     "or passing within it and going on along its plan's next leg, as at its own "
                                     "waypoint.")

# C5 (experiments/revision-log.md): C4 with an operator whose plan, while it steers, also counts a waypoint
# reached with the robot within the offset it cannot resolve, where its plan moved there goes on to its
# next phase (accepts_offset_while_steering): an operator engaged through a whole stage no longer waits
# for a hover point 1 cm from its own camera estimate. Teleoperation and the policy alone are unchanged by it.
OFFSET_WHILE_STEERING = OFFSET_IN_PASSING.replace(
    name="calvin-chains-offset-while-steering",
    operator_params={**OFFSET_IN_PASSING.operator_params, "accepts_offset_while_steering": True},
    description=CHAINS_DESCRIPTION + "; the goal-choice stand-in and the operator who lets go on progress, takes "
                                     "a watched robot stopped within the offset it cannot resolve, or passing "
                                     "within it and going on along its plan's next leg, as at its own waypoint, "
                                     "and, while it steers, counts a waypoint reached within that offset.")

# C6 (experiments/revision-log.md): C5 with an operator who counts renewed trouble only once its hand is off
# at the robot (trouble_once_off), the moment its progress check already starts from: trouble within its
# reaction delay of a test release's start no longer cuts the test short. Teleoperation (it never tests)
# and the policy alone are unchanged by it.
TROUBLE_ONCE_OFF = OFFSET_WHILE_STEERING.replace(
    name="calvin-chains-trouble-once-off",
    operator_params={**OFFSET_WHILE_STEERING.operator_params, "trouble_once_off": True},
    description=CHAINS_DESCRIPTION + "; the goal-choice stand-in and C5's operator (calvin-chains-offset-while-"
                                     "steering), who also counts renewed trouble in a test release only once its "
                                     "hand is off at the robot.")

STUDIES: dict[str, Study] = {
    "calvin": Study(
        name="calvin", scene="calvin", methods=PAPER_PAIRED_METHODS, episodes=10, variants=SINGLE_VARIANTS, **HUMAN,
        description="The SAPS paper's 11 CALVIN subtasks (drawer, slider, lightbulb, LED, block lifts) in the "
                    "training layout and layout D, with the human-limited experienced operator and the paper's "
                    "device pairing (uncalibrated: no CALVIN pilot ships): policy, teleop, takeover, blending, cosine."),
    # The default is the version the latest chain protocol's pre-entered rule picked (experiments/revision-log.md, C6).
    "calvin-chains": TROUBLE_ONCE_OFF.replace(
        name="calvin-chains", description=CHAINS_DESCRIPTION + "; the goal-choice stand-in and the operator who lets "
        "go on progress, takes a watched robot stopped within the offset it cannot resolve, or passing within it and "
        "going on along its plan's next leg, as at its waypoint, counts its waypoint reached within that offset "
        "while it steers, and counts renewed trouble in a test release only once its hand is off (as "
        "calvin-chains-trouble-once-off; calvin-chains-offset-while-steering has C5's operator, "
        "calvin-chains-offset-in-passing C4's, calvin-chains-accepts-offset C3's, calvin-chains-release the scripted "
        "stand-in and C1's)."),
    "calvin-chains-evidence": EVIDENCE,
    "calvin-chains-release": RELEASE,
    "calvin-chains-goal-choice": GOAL_CHOICE,
    "calvin-chains-accepts-offset": ACCEPTS_OFFSET,
    "calvin-chains-offset-in-passing": OFFSET_IN_PASSING,
    "calvin-chains-offset-while-steering": OFFSET_WHILE_STEERING,
    "calvin-chains-trouble-once-off": TROUBLE_ONCE_OFF,
    "calvin-proxy": Study(
        name="calvin-proxy", scene="calvin", methods=PAPER_METHODS, episodes=10, variants=SINGLE_VARIANTS,
        description="The 11 CALVIN subtasks in both layouts with the goal-directed proxy operator."),
    "calvin-chains-proxy": Study(
        name="calvin-chains-proxy", scene="calvin", methods=CHAIN_METHODS, episodes=10, variants=CHAIN_VARIANTS,
        description="The CALVIN chains with the goal-directed proxy operator: policy, teleop, cosine."),
}

# The chain protocol of `saps-mjx validate calvin-chains-release` (saps_mjx.analyses.validate.validate_chains):
# the releasing operator and, on the same pre-registered seed, the evidence release it would replace,
# with the rule the run decides, stated in the pre-registration before either runs.
CHAIN_PROTOCOLS = {
    "calvin-chains-release": {
        "comparison": "calvin-chains-evidence",
        "decides": "If calvin-chains-release's success skill (1 - its mean absolute error over Cosine's ST-SR and "
                   "ST-1..ST-5, in points, / the best null's) is ahead of calvin-chains-evidence's by more than "
                   "0.05, `run calvin-chains` runs the releasing operator from then on; within 0.05 the higher "
                   "human-share skill decides; otherwise calvin-chains keeps the evidence release. Either way "
                   "both stay selectable by name (calvin-chains-evidence, calvin-chains-release).",
    },
    # C2: the goal-choice stand-in against the version calvin-chains runs (C1's), same operator.
    "calvin-chains-goal-choice": {
        "comparison": "calvin-chains-release",
        "decides": "If calvin-chains-goal-choice's success skill (1 - its mean absolute error over Cosine's ST-SR and "
                   "ST-1..ST-5, in points, / the best null's) is ahead of calvin-chains-release's by more than "
                   "0.05, `run calvin-chains` runs the goal-choice stand-in from then on; within 0.05 the higher "
                   "human-share skill decides; otherwise calvin-chains keeps the scripted stand-in. Either way "
                   "both stay selectable by name (calvin-chains-goal-choice, calvin-chains-release).",
    },
    # C3: C2 with the operator who accepts an unresolved offset, against the version calvin-chains runs (C1's).
    "calvin-chains-accepts-offset": {
        "comparison": "calvin-chains-release",
        "decides": "If calvin-chains-accepts-offset's success skill (1 - its mean absolute error over Cosine's ST-SR "
                   "and ST-1..ST-5, in points, / the best null's) is ahead of calvin-chains-release's by more than "
                   "0.05, `run calvin-chains` runs the goal-choice stand-in with the operator who accepts an "
                   "unresolved offset from then on; within 0.05 the higher human-share skill decides; otherwise "
                   "calvin-chains keeps the scripted stand-in. Either way all stay selectable by name "
                   "(calvin-chains-accepts-offset, calvin-chains-goal-choice, calvin-chains-release).",
    },
    # C4: C3 with the operator who also takes the alignment in passing, against the version calvin-chains
    # runs (C3's).
    "calvin-chains-offset-in-passing": {
        "comparison": "calvin-chains-accepts-offset",
        "decides": "If calvin-chains-offset-in-passing's success skill (1 - its mean absolute error over Cosine's "
                   "ST-SR and ST-1..ST-5, in points, / the best null's) is ahead of calvin-chains-accepts-offset's "
                   "on the same seed by more than 0.05, `run calvin-chains` runs the operator who also takes the "
                   "robot's alignment in passing from then on; within 0.05 the higher human-share skill decides; "
                   "otherwise calvin-chains keeps calvin-chains-accepts-offset (C3's version). Either way all stay "
                   "selectable by name (calvin-chains-offset-in-passing, calvin-chains-accepts-offset, "
                   "calvin-chains-goal-choice, calvin-chains-release).",
    },
    # C5: C4 with the operator who also counts a waypoint reached within the offset while it steers,
    # against the version calvin-chains runs (C4's).
    "calvin-chains-offset-while-steering": {
        "comparison": "calvin-chains-offset-in-passing",
        "decides": "If calvin-chains-offset-while-steering's success skill (1 - its mean absolute error over "
                   "Cosine's ST-SR and ST-1..ST-5, in points, / the best null's) is ahead of "
                   "calvin-chains-offset-in-passing's on the same seed by more than 0.05, `run calvin-chains` "
                   "runs the operator who also counts a waypoint reached within the offset it cannot resolve "
                   "while it steers from then on; within 0.05 the higher human-share skill decides; otherwise "
                   "calvin-chains keeps calvin-chains-offset-in-passing (C4's version). Either way all stay "
                   "selectable by name (calvin-chains-offset-while-steering, calvin-chains-offset-in-passing, "
                   "calvin-chains-accepts-offset, calvin-chains-goal-choice, calvin-chains-release).",
        # The same two versions on a second seed, drawn from a plan of its own name, before any of its
        # episodes: C5's lead over C4 on one seed was smaller than C4's own spread across two seeds.
        "replications": {
            "calvin-chains-offset-while-steering-replication":
                "A replication of C5's chain protocol on a second seed (no model change). calvin-chains keeps "
                "calvin-chains-offset-while-steering (C5) if its success skill averaged over the two seeds (C5's "
                "run and this one) is ahead of calvin-chains-offset-in-passing's (C4's) average over the same two "
                "seeds by more than 0.05; within 0.05 the higher averaged human-share skill decides; otherwise "
                "`run calvin-chains` goes back to calvin-chains-offset-in-passing. Both seeds' numbers are "
                "reported either way, and all versions stay selectable by name.",
        },
    },
    # C6: C5 with the operator who counts renewed trouble only once its hand is off, against the version
    # calvin-chains runs (C5's). Its rule is on the human share (the structure comes from C5's human-share
    # diagnosis), with success held: "human-share" in saps_mjx.statistics.chains.chain_default.
    "calvin-chains-trouble-once-off": {
        "comparison": "calvin-chains-offset-while-steering",
        "rule": "human-share",
        "decides": "`run calvin-chains` runs calvin-chains-trouble-once-off (C6) from then on only if, on C6's seed "
                   "against calvin-chains-offset-while-steering (C5) on the same seed, C6's success skill (1 - its "
                   "mean absolute error over Cosine's ST-SR and ST-1..ST-5, in points, / the best null's) is no "
                   "more than 0.05 below C5's AND its human-share skill is higher than C5's by more than 0.05, with "
                   "C6's input gate passing; otherwise calvin-chains keeps calvin-chains-offset-while-steering "
                   "(C5's version). Either way all stay selectable by name (calvin-chains-trouble-once-off, "
                   "calvin-chains-offset-while-steering, calvin-chains-offset-in-passing, "
                   "calvin-chains-accepts-offset, calvin-chains-goal-choice, calvin-chains-release).",
    },
}
