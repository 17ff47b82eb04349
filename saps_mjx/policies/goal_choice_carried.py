"""The steered goal-choice stand-in whose correction carries over to the next stage of the instruction.

:class:`CarriedGoalChoicePolicy` (registered as ``goal-choice-carried``) is ``goal-choice-steered``
(:mod:`saps_mjx.policies.goal_choice_steered`: evidence only from the hand's motion its own chunk does
not explain) with one change, at a stage's first look. ``goal-choice-steered`` reads the instruction
there from its prior alone, the episode's one draw, at every stage; this one counts, at the next
stage's first look, the evidence that corrected the stage before::

    z_first = prior + carried,   carried = correction_retention * evidence_end

with the reading the previous stage ended on kept unless the other wins by ``hysteresis`` (as between
two replans of one stage). ``evidence_end`` is the previous stage's evidence at its last replan
(itself started from what that stage carried), counted only where

- that stage ended on the other reading than the prior's (``memorised != (u < confusion)``: a
  correction flipped it, and it held), and
- both stages choose between the instructed row and the memorised one (their rows differ; where
  they agree the choice is where an object is, not which instruction, and nothing carries).

Otherwise ``carried`` is 0 and the first look is ``goal-choice-steered``'s, the same draw. The stage's
evidence then accrues from ``carried`` as it would from 0. The policy alone gets no evidence from its
own motion (``goal-choice-steered``), so it is never corrected and its episodes are
``goal-choice-steered``'s.

Why: the paper describes the corrections it studies as sparse guidance "after which the VLA can
resume autonomous task completion" (Sec. 1) while "the policy continues supplying low-level
manipulation behavior" (Sec. 4.2): a correction that sets the task's direction for the rest of the
instruction, not one stage of it. Both stages of a LIBERO-PRO task perturbation are the same
instruction misread the same way (task_mugs: both mugs to the swapped plates), so evidence that the
first stage's reading was wrong is evidence about the second's. A memoryless VLA could carry it only
through what it sees (the first stage done the instructed way); this stand-in keeps it as a number.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.goal_choice import rows_differ, update_choice
from saps_mjx.policies.goal_choice_steered import (SteeredGoalChoiceParams, SteeredGoalChoicePolicy,
                                                   SteeredGoalChoiceState)


@struct.dataclass
class CarriedGoalChoiceParams(SteeredGoalChoiceParams):
    """``goal-choice-steered``'s assumptions and how much of a correction carries to the next stage."""

    correction_retention: float = param(
        1.0, Allowed(0, 1), what="fraction of the evidence that corrected a stage (logit) counted at the next "
                                 "stage's first look, where both choose between the instructed and memorised row",
        source="a choice from the paper's picture of a correction after which the VLA 'can resume autonomous task "
               "completion' (Sec. 1): all of it, the same instruction's reading; 0 = goal-choice-steered")


@struct.dataclass
class CarriedGoalChoiceState(SteeredGoalChoiceState):
    stage_differ: jax.Array  # the rows of the stage the choice was made for differ (instructed vs memorised)
    carried: jax.Array       # the evidence the current stage started with (logit; 0: none carried)


def carried_evidence(evidence, memorised, prior_choice, both_differ, retention) -> jax.Array:
    """The evidence a stage carries to the next one's first look: ``retention`` of its last evidence
    where it ended on the reading the prior did not choose and both stages' rows differ, else 0."""
    corrected = both_differ & (memorised != prior_choice)
    return jnp.where(corrected, retention * evidence, 0.0).astype(jnp.float32)


class CarriedGoalChoicePolicy(SteeredGoalChoicePolicy):
    """``goal-choice-steered`` whose correction carries to the next stage's first look (module docstring)."""

    name = "goal-choice-carried"
    Params = CarriedGoalChoiceParams

    def init(self, params, key: jax.Array, obs, variant: dict) -> CarriedGoalChoiceState:
        base = super().init(params, key, obs, variant)
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        return CarriedGoalChoiceState(**fields, stage_differ=jnp.bool_(False), carried=jnp.float32(0.0))

    def first_look(self, params, state, variant: dict, differ, prior):
        prior_choice, _ = super().first_look(params, state, variant, differ, prior)
        both_differ = state.stage_differ & differ & (state.choice_stage >= 0)
        carried = carried_evidence(state.evidence, state.memorised, state.draw < variant["confusion"],
                                   both_differ, params.correction_retention)
        # what carries is the reading the stage ended on, kept as within a stage unless the other wins
        kept = update_choice(state.memorised, False, prior_choice, prior + carried, params.hysteresis)
        return jnp.where(carried != 0.0, kept, prior_choice), carried

    def choose(self, params, state, obs, variant: dict, stage, true_row: dict, train_row: dict, seen,
               remembered) -> CarriedGoalChoiceState:
        """``goal-choice``'s choice; at a first look it also keeps whether the rows differ and what carried."""
        first_look = state.choice_stage != stage
        new = super().choose(params, state, obs, variant, stage, true_row, train_row, seen, remembered)
        carried = jnp.where(first_look, new.evidence, state.carried)
        differ = jnp.where(first_look, rows_differ(true_row, train_row), state.stage_differ)
        return new.replace(stage_differ=differ, carried=jnp.asarray(carried, jnp.float32))
