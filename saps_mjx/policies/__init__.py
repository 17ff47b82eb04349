"""Stand-ins for a frozen pretrained policy (a VLA such as pi0.5), by name.

- :mod:`~saps_mjx.policies.base`: the protocol, the action-chunk loop and the observation features;
- :mod:`~saps_mjx.policies.scripted`: ``scripted``, brittle and steerable around the scene's expert;
- :mod:`~saps_mjx.policies.goal_choice`: ``goal-choice``, a choice between the instructed and the memorised
  binding by a training prior and 3-D proximity (fails alone, follows a nudge);
- :mod:`~saps_mjx.policies.goal_choice_steered`: ``goal-choice-steered``, the same with evidence only from the
  hand's motion its own command does not explain;
- :mod:`~saps_mjx.policies.goal_choice_carried`: ``goal-choice-carried``, the same with a correction of one stage
  counted at the next stage's first look;
- :mod:`~saps_mjx.policies.chain_goal_choice`: ``goal-choice-chains``, the same on task chains, any stage misread
  at a rate per chain position;
- :mod:`~saps_mjx.policies.learned`: ``learned``, the shipped behaviour-cloned MLP and its weights;
- :mod:`~saps_mjx.policies.user`: a user's JAX function as a policy (:func:`register_policy`);
- :mod:`~saps_mjx.policies.host`: a user's Python callable in any framework, run on the host
  (:func:`register_host_policy`).

Training the learned policy lives above this package, in :mod:`saps_mjx.analyses.training`.
"""

from __future__ import annotations

from saps_mjx.core.parameters import check_values
from saps_mjx.policies.base import ChunkPolicy, Policy, features
from saps_mjx.policies.chain_goal_choice import ChainGoalChoiceParams, ChainGoalChoicePolicy
from saps_mjx.policies.goal_choice import GoalChoiceParams, GoalChoicePolicy, GoalChoiceState
from saps_mjx.policies.goal_choice_carried import CarriedGoalChoiceParams, CarriedGoalChoicePolicy
from saps_mjx.policies.goal_choice_steered import SteeredGoalChoiceParams, SteeredGoalChoicePolicy
from saps_mjx.policies.host import HostFunctionPolicy, host_policy
from saps_mjx.policies.learned import (ChunkMLP, LearnedPolicy, LearnedPolicyParams, LearnedState, load_bundle,
                                       save_bundle, weights_path)
from saps_mjx.policies.scripted import ChunkState, ScriptedPolicy, ScriptedPolicyParams
from saps_mjx.policies.user import FunctionPolicy, function_policy
from saps_mjx.core.registry import Registry

POLICIES: Registry[type[Policy]] = Registry("policy")
POLICIES.register("scripted", ScriptedPolicy)
POLICIES.register("learned", LearnedPolicy)
POLICIES.register("goal-choice", GoalChoicePolicy)
POLICIES.register("goal-choice-steered", SteeredGoalChoicePolicy)
POLICIES.register("goal-choice-carried", CarriedGoalChoicePolicy)
POLICIES.register("goal-choice-chains", ChainGoalChoicePolicy)


def register_policy(name: str, fn, chunk_len: int = 10) -> None:
    """Make ``fn(observation, key) -> (chunk_len, 7) action chunk`` available as policy ``name``
    (see :func:`saps_mjx.policies.user.function_policy`); registering a name again replaces it."""
    POLICIES.register(name, function_policy(name, fn, chunk_len), replace=True)


def register_host_policy(name: str, fn, chunk_len: int = 10) -> None:
    """Make a plain Python callable ``fn(observation dict) -> (batch, chunk_len, 7)`` NumPy chunk available
    as policy ``name`` (see :mod:`saps_mjx.policies.host`); registering a name again replaces it."""
    POLICIES.register(name, host_policy(name, fn, chunk_len), replace=True)


def get_policy(name: str, scene) -> Policy:
    return POLICIES.get(name)(scene)


def policy_params(name: str, **overrides):
    """The named policy's parameters: defaults with ``overrides``, each checked against its declaration."""
    policy = POLICIES.get(name)
    params = policy.Params(**check_values(policy.Params, overrides, "policy"))
    policy.check_combination(params)
    return params


def declared_assumptions(name: str | None, overrides: dict | None = None) -> list:
    """The named policy's declared assumptions (the parameters that say their source, then its fixed
    ones) at the values a run with ``overrides`` uses, for a report's provenance; none for a policy
    that is not registered (a user's, not imported)."""
    from saps_mjx.core.paper_data import policy_assumptions

    if name is None or name not in POLICIES:
        return []
    given = dict(overrides or {})
    return policy_assumptions(name, policy_params(name, **given), given, POLICIES.get(name).fixed_assumptions())


__all__ = ["POLICIES", "CarriedGoalChoiceParams", "CarriedGoalChoicePolicy", "ChainGoalChoiceParams", "ChainGoalChoicePolicy", "ChunkMLP", "ChunkPolicy", "ChunkState",
           "FunctionPolicy", "GoalChoiceParams", "GoalChoicePolicy",
           "GoalChoiceState", "HostFunctionPolicy",
           "LearnedPolicy", "LearnedPolicyParams", "LearnedState", "Policy", "ScriptedPolicy", "ScriptedPolicyParams",
           "SteeredGoalChoiceParams", "SteeredGoalChoicePolicy",
           "declared_assumptions", "features", "get_policy", "load_bundle", "policy_params", "register_host_policy", "register_policy",
           "save_bundle", "weights_path"]
