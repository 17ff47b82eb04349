"""Operator test helpers: a fake pick-scene observation, its first variant, the command a correct
policy proposes and a short open-loop run of an operator."""

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.operators import operator_params
from saps_mjx.operators.composable import canonical
from tests.helpers import fake_obs

def pick_obs(scene):
    """The pick scene at rest: tcp 30 cm above the table, fingers open, the box at its nominal place."""
    return fake_obs([0.40, 0.0, 0.30], scene.nominal_obj, tcp_quat=scene.down_quat)


def first_variant(scene):
    return jax.tree.map(jnp.asarray, scene.variants[0].params)


def correct_command(op, scene):
    """The noise-free command toward the first subgoal: what a correct policy proposes."""
    p = operator_params()
    return op.intent(p, op.init(p, None, pick_obs(scene)), pick_obs(scene), first_variant(scene), 0)[3]


def run_operator(op, act, scene, params, a_policy, steps, last_action=None, state=None, seed=0):
    """``steps`` calls of ``act`` (``op.act``, jitted) on the fake observation, with a fixed policy
    proposal and executed action, the episode key ``PRNGKey(seed)`` and the key of step t
    ``PRNGKey(seed + t)``: (state, commands)."""
    params = canonical(params)
    state = op.init(params, jax.random.PRNGKey(seed), pick_obs(scene)) if state is None else state
    last_action = jnp.zeros(7) if last_action is None else last_action
    out = []
    for t in range(steps):
        state, a_h = act(params, state, pick_obs(scene), a_policy, jax.random.PRNGKey(seed + t),
                         first_variant(scene), 0, last_action)
        out.append(np.asarray(a_h))
    return state, np.stack(out)
