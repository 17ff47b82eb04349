"""Synthetic operators: simulated humans that command the end effector."""

from operators.goal_directed import (OPERATORS, GoalDirectedOperator, OperatorParams, get_operator,
                                     operator_params)

__all__ = ["OPERATORS", "GoalDirectedOperator", "OperatorParams", "get_operator", "operator_params"]
