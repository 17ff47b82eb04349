"""The goal-choice stand-in on task chains: any stage may be misread, at a rate per chain position.

:class:`ChainGoalChoicePolicy` (registered as ``goal-choice-chains``) is
:class:`~saps_mjx.policies.goal_choice.GoalChoicePolicy` with two bindings the scene names for every
stage instead of one memorised task row per variant:

- the **instructed** binding: the stage's subtask, its objects where the cameras see them;
- the **memorised** binding: the scene's related wrong subtask of that stage
  (``scene.wrong_rows``: on CALVIN the opposite direction on the drawer and door, the other light, a
  look-alike block), its objects where it remembers them (pulled toward the training layout, as
  ``goal-choice`` remembers them).

The prior of stage ``k`` is ``logit(confusion_k) - logit(u_k)``, a fresh uniform draw ``u_k`` per stage,
so the policy alone misreads stage ``k`` with probability ``confusion_k`` whatever happened before:
a chain's survival to position ``k`` is the product of ``1 - confusion_j`` (times the instructed
binding's own success). :func:`position_confusion` gives the confusions in closed form from a
policy-alone row of per-position successes (the paper's Table 1: ST-1..ST-5 of pi0.5): the share of
the chains alive at position ``k - 1`` that fail at ``k``.

The proximity term is goal-choice's, measured to each binding's contact point
(``scene.contact_point``: the handle, knob, button or block its action starts at, in the column above
it). The policy's own approach runs down the column of its own contact point, so it strengthens its
choice; a person who brings the gripper to the instructed contact point rather than the remembered one
flips it. Where the two bindings act on the same fixture (a drawer opened or closed) the points differ
only by how far the memory is pulled, so such a stage is weakly steerable by proximity: the person
must do the subtask through the blend.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.errors import UserError
from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.goal_choice import GoalChoiceParams, GoalChoicePolicy, GoalChoiceState
from saps_mjx.scenes.base import Obs

N_POSITIONS = 5  # the paper's chains have five subtasks (Table 1's ST-1..ST-5)


def position_confusion(st_k) -> tuple[float, ...]:
    """Per chain position, the share of the chains alive before it that fail at it: from a policy-alone
    row ``st_k`` (fractions of chains whose subtask k succeeds, non-increasing), 1 - ST-k / ST-(k-1)."""
    alive = (1.0, *st_k[:-1])
    return tuple(0.0 if before <= 0 else max(0.0, 1.0 - now / before) for before, now in zip(alive, st_k))


def _confusion(k: int, value: float, counts: str):
    return param(value, Allowed(0, 1), kind="calibrated-policy-only",
                 what=f"probability that the policy alone misreads the chain's subtask {k} (the related wrong one)",
                 source=f"Table 1 (tab:calvin_chain_n30), pi0.5 alone: 1 - ST-{k} / ST-{k - 1} = {counts} "
                        f"(position_confusion, closed form)")


@struct.dataclass
class ChainGoalChoiceParams(GoalChoiceParams):
    """goal-choice's assumptions, and the confusion at each of the five chain positions (inputs)."""

    confusion_st1: float = _confusion(1, 0.1, "1 - 27/30")
    confusion_st2: float = _confusion(2, 0.0741, "1 - 25/27")
    confusion_st3: float = _confusion(3, 0.12, "1 - 22/25")
    confusion_st4: float = _confusion(4, 0.0, "1 - 22/22")
    confusion_st5: float = _confusion(5, 0.1364, "1 - 19/22")

    def confusions(self) -> jax.Array:
        return jnp.stack([jnp.asarray(getattr(self, f"confusion_st{k}"), jnp.float32)
                          for k in range(1, N_POSITIONS + 1)])


class ChainGoalChoicePolicy(GoalChoicePolicy):
    """goal-choice with a memorised binding and a confusion for every stage (see the module docstring)."""

    name = "goal-choice-chains"
    Params = ChainGoalChoiceParams

    def __init__(self, scene):
        super().__init__(scene)
        missing = [m for m in ("wrong_rows", "contact_point") if not hasattr(scene, m)]
        if missing:
            raise UserError(f"policy goal-choice-chains: scene {scene.name!r} names no {' or '.join(missing)}; "
                            f"allowed: a scene with task chains that names both (calvin)")
        self._points = True  # every binding has a contact point

    def init(self, params: ChainGoalChoiceParams, key: jax.Array, obs: Obs, variant: dict) -> GoalChoiceState:
        state = super().init(params, key, obs, variant)
        n_rows = jax.tree.leaves(variant["task"])[0].shape[0]
        k_conf = jax.random.split(key, 3)[2]
        return state.replace(draw=jax.random.uniform(k_conf, (n_rows,)))  # one reading per stage

    def candidate_point(self, obs: Obs, row: dict, est: jax.Array):
        """(the binding's contact point, never 'in the hand': the point stays the block's while it is
        carried)."""
        return self.scene.contact_point(row, obs, est), jnp.bool_(False)

    def plan(self, params: ChainGoalChoiceParams, state: GoalChoiceState, obs: Obs, key, variant: dict,
             stage) -> GoalChoiceState:
        """goal-choice's replan with this stage's wrong subtask as the memorised row and this stage's
        reading and confusion."""
        i = jnp.clip(stage, 0, state.draw.shape[0] - 1)
        position = jnp.clip(stage, 0, N_POSITIONS - 1)
        staged = {**variant, "policy_task": self.scene.wrong_rows(variant["task"]),
                  "confusion": params.confusions()[position]}
        planned = super().plan(params, state.replace(draw=state.draw[i]), obs, key, staged, stage)
        return planned.replace(draw=state.draw)
