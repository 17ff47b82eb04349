"""Arbitration rules beyond the paper's against the paper's three, with the human-limited operator.

The new rules (``saps_mjx/sim/arbitration.py``): ``cosine-magnitude`` (a full-scale push also lowers
alpha), ``cosine-smoothed`` (cosine's alpha through a low-pass, tau = 0.2 s) and ``chunk-agreement``
(alpha from the policy's own chunk agreement in place of cos), each at its declared defaults. They
run on the gamepad, as the paper ran Cosine: on a keyboard every push is full scale, so the magnitude
rule could not tell a firm push from a light one. Takeover and Blending keep the paper's keyboard.
Everything else (operator, population, time limits, stand-in) is the paper studies' with people
(``libero-distance-human``, ``libero-pro-human``), so the paper's rules here give their numbers.
"""

from __future__ import annotations

from saps_mjx.experiments.libero_pro import (DISTANCE_HUMAN_TIME_SCALE, HUMAN_POPULATION, HUMAN_STUDY_POLICY,
                                             HUMAN_STUDY_TIME_SCALE, PERTURBED)
from saps_mjx.experiments.paper_methods import PAPER_PAIRED_METHODS
from saps_mjx.sim.study import MethodSpec, Study

NEW_RULES = tuple(MethodSpec(name, interface="gamepad") for name in ("cosine-magnitude", "cosine-smoothed",
                                                                     "chunk-agreement"))
# policy-only as the reference, the paper's three SA rules with its devices, then the new rules
RULE_METHODS = tuple(m for m in PAPER_PAIRED_METHODS if m.name != "teleop") + NEW_RULES

STUDIES: dict[str, Study] = {
    "rules": Study(
        name="rules", scene="pick", methods=RULE_METHODS, episodes=20, operator="human",
        population=HUMAN_POPULATION["pick"], time_limit_scale=DISTANCE_HUMAN_TIME_SCALE, policy_params=HUMAN_STUDY_POLICY,
        description="The new arbitration rules (cosine-magnitude, cosine-smoothed, chunk-agreement) against "
                    "policy-only and the paper's takeover, blending and cosine on the LIBERO distance study "
                    "with the human-limited operator (as libero-distance-human)."),
    "rules-libero-pro": Study(
        name="rules-libero-pro", scene="libero-pro", methods=RULE_METHODS, episodes=8, variants=PERTURBED,
        operator="human", population=HUMAN_POPULATION["libero-pro"], time_limit_scale=HUMAN_STUDY_TIME_SCALE,
        policy_params=HUMAN_STUDY_POLICY,
        description="The new arbitration rules against policy-only and the paper's three on the ten LIBERO-PRO "
                    "perturbations with the human-limited operator (as libero-pro-human)."),
}
