"""Steerability of a policy stand-in: does it finish the task once a person has brought its
gripper to the instructed object and let go?

On the pick scene's distance variants, two arms per episode (common random numbers): ``policy``, the
stand-in alone, and ``handover``, ``takeover`` with the hand-over operator (``operators/handover.py``):
the goal-directed operator (its default noise and delay) drives the gripper until the tcp is within
``handover_m`` = 2 cm (horizontally) of the box, then is idle for good, so the policy finishes alone;
``handover_5cm`` lets go farther out (5 cm, a choice: about the scripted stand-in's 6 cm wrist sight),
a sensitivity check of that distance. Run it for each stand-in
(``saps-mjx run steerability --policy scripted`` / ``--policy learned``): for the scripted stand-in the
steering rules are written in (its ``near_sight_m`` and ``rebind_m``); for the learned one whatever
steerability it has comes from its data.
"""

from __future__ import annotations

from saps_mjx.sim.study import MethodSpec, Study

HANDOVER_METHODS = (
    MethodSpec("policy"),
    MethodSpec("takeover", eps=1e-3, label="handover"),
    MethodSpec("takeover", eps=1e-3, label="handover_5cm", operator_params={"handover_m": 0.05}),
)

STUDIES: dict[str, Study] = {
    "steerability": Study(
        name="steerability", scene="pick", methods=HANDOVER_METHODS, episodes=20, operator="handover",
        description="Steerability: the policy alone against distance, and the policy finishing alone after the "
                    "hand-over operator has brought the gripper within 2 cm (or 5 cm) of the box and let go."),
}
