"""Synthetic operators: simulated humans that command the end effector.

``composable`` assembles intent, noise, corruption, input device and intervention trigger from
:mod:`saps_mjx.operators.blocks` with every choice as data; ``goal-directed`` (the default) is its reference
preset, the blocks of the composable defaults fixed and only their fields open; ``human`` is the
preset with human limits (camera perception, Fitts-timed submovements, stop-and-look, signal-dependent
noise, watching the executed motion; ``release="progress"`` makes it the operator who lets go after a
test release that shows progress, ``"evidence"``, its default, keeps today's rule); ``human-restoring`` is
that preset with a subgoal machine that restores a finished stage the robot undid (``authority_hold=True``
makes either hold on before a test release longer the less of the robot's motion its command made); ``handover`` (:mod:`saps_mjx.operators.handover`) assists until the
gripper is at the instructed object, then lets go for good.
:mod:`saps_mjx.operators.populations` samples composable operators per episode from named populations
(expert, novice, mixed, keyboard-*, gamepad-*, ...).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from saps_mjx.operators.composable import (ComposableOperator, ComposableParams, composable_params, goal_directed_operator,
                                  goal_directed_params, human_operator, human_params, operator_blocks,
                                  restoring_human_operator)
from saps_mjx.operators.handover import HandoverOperator, handover_params
from saps_mjx.operators.populations import population_names
from saps_mjx.core.registry import Registry


@dataclasses.dataclass(frozen=True)
class OperatorEntry:
    make: Callable      # scene -> operator (init, act)
    params: Callable    # **overrides -> its validated parameter pytree
    takes_populations: bool = False  # its params are ComposableParams with the interface open


OPERATORS: Registry[OperatorEntry] = Registry("operator")


def register_operator(name: str, make: Callable, params: Callable, takes_populations: bool = False) -> OperatorEntry:
    """Add an operator (or a preset of one) under ``name`` for studies and sweeps; with
    ``takes_populations`` a study may sample it from a population and pair interfaces with methods."""
    return OPERATORS.register(name, OperatorEntry(make, params, takes_populations))


register_operator("goal-directed", goal_directed_operator, goal_directed_params)
register_operator("composable", ComposableOperator, composable_params, takes_populations=True)
register_operator("human", human_operator, human_params, takes_populations=True)
register_operator("human-restoring", restoring_human_operator, human_params, takes_populations=True)
register_operator("handover", HandoverOperator, handover_params)


def get_operator(name: str, scene):
    return OPERATORS.get(name).make(scene)


def operator_params(name: str = "goal-directed", **overrides):
    """The named operator's parameters: defaults with validated ``overrides``."""
    return OPERATORS.get(name).params(**overrides)


__all__ = ["OPERATORS", "ComposableOperator", "ComposableParams", "OperatorEntry", "composable_params",
           "get_operator", "goal_directed_operator", "goal_directed_params", "human_operator", "human_params", "operator_blocks", "operator_params",
           "population_names", "register_operator"]
