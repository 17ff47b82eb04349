"""The SAPS paper's CALVIN studies on the CALVIN-style desk scene.

- ``calvin``: the 11 single subtasks in the training layout and in the shifted layout D, with the
  paper's five methods (policy, teleop, takeover, blending, cosine), 10 episodes per cell (the paper's
  n = 10 per subtask); per-subtask success, EE path, time, human %.
- ``calvin-chains``: the five-subtask chains in layout D with policy, teleop and cosine (the paper's
  Table), 10 episodes per chain; summarise with :func:`saps_mjx.statistics.chains.chain_table`.
"""

from __future__ import annotations

import saps_mjx.scenes.calvin  # noqa: F401  (registers "calvin")
from saps_mjx.experiments.libero_pro import HUMAN_POPULATION
from saps_mjx.experiments.paper_methods import PAPER_METHODS, PAPER_PAIRED_METHODS
from saps_mjx.study import Study
from saps_mjx.scenes.calvin import CHAINS, SUBTASKS

SINGLE_VARIANTS = tuple(f"{n}@{layout}" for layout in ("train", "D") for n in SUBTASKS)
CHAIN_VARIANTS = tuple(f"chain_{i:02d}" for i in range(len(CHAINS)))
CHAIN_METHODS = tuple(m for m in PAPER_METHODS if m.name in ("policy", "teleop", "cosine"))

CHAIN_PAIRED_METHODS = tuple(m for m in PAPER_PAIRED_METHODS if m.name in ("policy", "teleop", "cosine"))
# The paper's CALVIN operator had robot arm experience (its appendix); no CALVIN calibration ships.
HUMAN = {"operator": "human", "population": HUMAN_POPULATION["calvin"]}

STUDIES: dict[str, Study] = {
    "calvin": Study(
        name="calvin", scene="calvin", methods=PAPER_PAIRED_METHODS, episodes=10, variants=SINGLE_VARIANTS, **HUMAN,
        description="The SAPS paper's 11 CALVIN subtasks (drawer, slider, lightbulb, LED, block lifts) in the "
                    "training layout and layout D, with the human-limited experienced operator and the paper's "
                    "device pairing (uncalibrated: no CALVIN pilot ships): policy, teleop, takeover, blending, cosine."),
    "calvin-chains": Study(
        name="calvin-chains", scene="calvin", methods=CHAIN_PAIRED_METHODS, episodes=10, variants=CHAIN_VARIANTS,
        **HUMAN,
        description="CALVIN long-horizon: five-subtask chains in layout D with persistent state, 240 steps per "
                    "subtask, stopping at the first failure, with the human-limited experienced operator: "
                    "policy, teleop, cosine."),
    "calvin-proxy": Study(
        name="calvin-proxy", scene="calvin", methods=PAPER_METHODS, episodes=10, variants=SINGLE_VARIANTS,
        description="The 11 CALVIN subtasks in both layouts with the goal-directed proxy operator."),
    "calvin-chains-proxy": Study(
        name="calvin-chains-proxy", scene="calvin", methods=CHAIN_METHODS, episodes=10, variants=CHAIN_VARIANTS,
        description="The CALVIN chains with the goal-directed proxy operator: policy, teleop, cosine."),
}
