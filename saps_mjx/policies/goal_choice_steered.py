"""The goal-choice stand-in whose proximity evidence is what being steered did to the hand.

:class:`SteeredGoalChoicePolicy` (registered as ``goal-choice-steered``) is ``goal-choice``
(:mod:`saps_mjx.policies.goal_choice`: the same prior, candidates, hysteresis and expert machine) with
one change: where ``goal-choice`` counts how much nearer the gripper came to one candidate than to the
other since the stage's first look, whoever moved it, this one counts only the part of the hand's
motion its own chunk does not explain. At each replan it keeps where its chunk's first
``exec_steps`` actions would take the hand (its forward model: the commanded velocity integrated over
the control steps); at the next replan the hand's displacement from there is the motion that came
from outside (the reafference principle: a motor system subtracts the predicted consequence of its
own command and attributes the rest to the world; von Holst & Mittelstaedt 1950; Wolpert, Ghahramani
& Jordan 1995). Less ``own_motion_tolerance_m`` (the forward model's own error, measured on the
policy alone), that outside motion is evidence as in ``goal-choice``::

    step = -proximity_per_m * [(d_mem(tcp) - d_mem(own)) - (d_inst(tcp) - d_inst(own))]
    own  = tcp - shrink(tcp - expected, own_motion_tolerance_m)

with ``d`` the column distances of ``goal-choice`` and ``shrink(r, t) = r * max(0, 1 - t / |r|)``.
The evidence accrues over the stage (reset at each stage's first look, and not counted across a
replan where a candidate's point jumped, as in ``goal-choice``).

Why: a VLA steered by a person sees its hand go where it did not send it; its own path, which it
predicts, gives no evidence, so the policy alone still does not rescue itself (alone the hand goes
where the chunk sends it, within the tolerance). Unlike ``goal-choice`` the evidence does not depend
on where the stage began: a stage that starts with the instructed object already between the
gripper and the memorised one (LIBERO-PRO's task_drwr_cheese, after the drawer is opened) can still
be flipped by a person who keeps pushing the hand toward the instructed object, however often the
policy pulls it back.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.goal_choice import GoalChoiceParams, GoalChoicePolicy, GoalChoiceState, column_distance
from saps_mjx.scenes.base import Obs


@struct.dataclass
class SteeredGoalChoiceParams(GoalChoiceParams):
    """``goal-choice``'s assumptions and the forward model's tolerance."""

    own_motion_tolerance_m: float = param(
        0.002, Allowed(0), what="m of the hand's displacement per replan its own chunk does not explain that count "
                                "as its forward model's error, not as outside motion",
        source="measured: over twice the policy alone's largest such displacement, 0.87 mm in 7,078 replans "
               "(scripts/own_motion_error.py: LIBERO-PRO's ten perturbed tasks, 4 episodes each, seed 7, C engine)")


@struct.dataclass
class SteeredGoalChoiceState(GoalChoiceState):
    expected: jax.Array     # (3,) where the last chunk's executed part would take the tcp on its own
    outside: jax.Array      # (3,) the tcp's displacement from ``expected`` at the last replan


def shrink(r: jax.Array, tolerance) -> jax.Array:
    """``r`` shortened by ``tolerance`` (0 when it is shorter): the part beyond the forward model's error."""
    size = jnp.linalg.norm(r)
    return r * jnp.maximum(0.0, 1.0 - tolerance / jnp.maximum(size, 1e-9))


def outside_evidence(tcp, expected, points, proximity_per_m, tolerance) -> jax.Array:
    """Evidence for the memorised binding (``points``: instructed, memorised) from the hand's motion
    that its own command does not explain (the displacement from ``expected``, less ``tolerance``)."""
    own = tcp - shrink(tcp - expected, tolerance)
    p_i, p_m = points
    moved_m = column_distance(tcp, p_m) - column_distance(own, p_m)
    moved_i = column_distance(tcp, p_i) - column_distance(own, p_i)
    return -proximity_per_m * (moved_m - moved_i)


class SteeredGoalChoicePolicy(GoalChoicePolicy):
    """``goal-choice`` with evidence only from outside motion of the hand (see the module docstring)."""

    name = "goal-choice-steered"
    Params = SteeredGoalChoiceParams

    def init(self, params, key: jax.Array, obs: Obs, variant: dict) -> SteeredGoalChoiceState:
        base = super().init(params, key, obs, variant)
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        return SteeredGoalChoiceState(**fields, expected=obs.tcp_pos, outside=jnp.zeros(3))

    def proximity_step(self, params, state, obs: Obs, dist, points) -> jax.Array:
        return outside_evidence(obs.tcp_pos, state.expected, points, params.proximity_per_m,
                                params.own_motion_tolerance_m)

    def plan(self, params, state, obs: Obs, key, variant: dict, stage) -> SteeredGoalChoiceState:
        """``goal-choice``'s plan, and where the executed part of the new chunk would take the hand."""
        outside = obs.tcp_pos - state.expected
        state = super().plan(params, state, obs, key, variant, stage)
        own_path = jnp.sum(state.chunk[:params.exec_steps, :3], axis=0) * self.scene.ctrl_dt
        return state.replace(expected=obs.tcp_pos + own_path, outside=outside)
