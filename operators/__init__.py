"""Synthetic operators: simulated humans that command the end effector.

``goal-directed`` is the reference operator (fixed structure, continuous input); ``composable``
assembles intent, noise, corruption, input device and intervention trigger from
:mod:`operators.models` with every choice as data, and :mod:`operators.populations` samples it per
episode from named populations (expert, novice, mixed, keyboard-*, gamepad-*, ...).
"""

from operators.composable import ComposableOperator, ComposableParams, composable_params
from operators.goal_directed import GoalDirectedOperator, OperatorParams, goal_directed_params

OPERATORS = {"goal-directed": GoalDirectedOperator, "composable": ComposableOperator}
_PARAMS = {"goal-directed": goal_directed_params, "composable": composable_params}


def get_operator(name: str, scene):
    if name not in OPERATORS:
        raise ValueError(f"operator: unknown operator {name!r}; choose one of {', '.join(OPERATORS)}")
    return OPERATORS[name](scene)


def operator_params(name: str = "goal-directed", **overrides):
    """The named operator's parameters: defaults with validated ``overrides``."""
    if name not in OPERATORS:
        raise ValueError(f"operator: unknown operator {name!r}; choose one of {', '.join(OPERATORS)}")
    return _PARAMS[name](**overrides)


__all__ = ["OPERATORS", "ComposableOperator", "ComposableParams", "GoalDirectedOperator", "OperatorParams",
           "composable_params", "get_operator", "goal_directed_params", "operator_params"]
