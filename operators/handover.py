"""The hand-over operator: brings the gripper to the instructed object, then lets go for good.

It is the goal-directed operator (:func:`saps_mjx.operators.composable.goal_directed_operator`, all of its
fields open) intervening from the first step, until the tcp first comes within ``handover_m``
(horizontally) of the object the current stage instructs; from then on it is idle for good (exact
zeros), so under ``takeover`` the policy finishes alone; or after ``release_after_s`` wherever the
gripper is (the nudge), or as the task reaches stage ``release_stage`` (the two-stage probe: it does
the first stage, the policy the next). The ``steerability`` study
(``experiments/steerability.py``) uses it to ask whether a policy stand-in, once a person has put
its gripper over the right object, completes the task: the steerability the SAPS paper relies on.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.operators.composable import (GOAL_DIRECTED_FIELDS, ComposableParams, ComposableState, refuse_unknown,
                                  goal_directed_operator, goal_directed_params)
from saps_mjx.core.parameters import Allowed, check_values, param
from saps_mjx.scenes.base import Obs, stage_row
from saps_mjx.core.errors import UserError

HANDOVER_FIELDS = GOAL_DIRECTED_FIELDS + ("handover_m", "release_after_s", "release_stage")


@struct.dataclass
class HandoverParams(ComposableParams):
    # A choice: the gripper over the object, within twice the expert's own 1 cm alignment before it descends.
    handover_m: float = param(0.02, Allowed(0, low_open=True),
                              what="m, horizontal tcp-object gap at which the operator lets go for good")
    # The probes' nudge: let go for good after this long, wherever the gripper is (inf: only at handover_m).
    release_after_s: float = param(math.inf, Allowed(0, low_open=True, infinite=True, note="inf: never by time"),
                                   what="s after which the operator lets go for good, wherever the gripper is")
    # The two-stage probe: do the first stage, let go for good as the next begins (0: never by stage).
    release_stage: int = param(0, Allowed(0, integer=True),
                               what="the task stage at whose start the operator lets go for good (0: never by stage)")


@struct.dataclass
class HandoverState:
    base: ComposableState
    handed_over: jax.Array   # it has let go (for good)
    steps: jax.Array         # control steps so far


def handover_params(**overrides) -> HandoverParams:
    """The goal-directed defaults and ``handover_m`` with ``overrides`` of :data:`HANDOVER_FIELDS`."""
    refuse_unknown(overrides, HANDOVER_FIELDS)
    own = {name: overrides.pop(name) for name in ("handover_m", "release_after_s", "release_stage")
           if name in overrides}
    check_values(HandoverParams, own, "operator")
    base = goal_directed_params(**overrides)
    release = own.get("release_after_s", HandoverParams.release_after_s)
    return HandoverParams(**{f.name: getattr(base, f.name) for f in dataclasses.fields(ComposableParams)},
                          handover_m=own.get("handover_m", HandoverParams.handover_m), release_after_s=float(release),
                          release_stage=int(own.get("release_stage", HandoverParams.release_stage)))


class HandoverOperator:
    """See the module docstring."""

    name = "handover"
    Params = HandoverParams

    def __init__(self, scene):
        if "object" not in scene.variants[0].params["task"]:
            raise UserError(f"operator: handover needs a scene whose task rows name an object (pick, libero-pro), "
                            f"got {scene.name!r}")
        self.scene, self.base = scene, goal_directed_operator(scene)

    def init(self, params: HandoverParams, key, obs: Obs, variant: dict | None = None) -> HandoverState:
        return HandoverState(base=self.base.init(params, key, obs, variant), handed_over=jnp.bool_(False),
                             steps=jnp.int32(0))

    def act(self, params: HandoverParams, state: HandoverState, obs: Obs, a_policy, key, variant: dict, stage,
            last_action=None):
        target = obs.objects[stage_row(variant["task"], stage)["object"]]
        near = jnp.linalg.norm((target - obs.tcp_pos)[:2]) < params.handover_m
        reached = (params.release_stage > 0) & (stage >= params.release_stage)
        handed_over = state.handed_over | near | (state.steps * self.scene.ctrl_dt >= params.release_after_s) | reached
        base, command = self.base.act(params.replace(always_active=True), state.base, obs, a_policy, key, variant,
                                      stage, last_action)
        return (HandoverState(base=base, handed_over=handed_over, steps=state.steps + 1),
                jnp.where(handed_over, 0.0, command))
