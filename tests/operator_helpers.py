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


def watch_at_drawer_hover(params_overrides: dict, last_action, bias_m: float, steps: int = 1,
                          chain: str = "chain_04", stage: int = 1):
    """The human operator watching a gripper at the true hover above ``chain``'s ``stage`` pre-contact
    point (chain_04's second stage opens the closed drawer), fingers closed, its last executed action
    ``last_action``, with its camera estimate ``bias_m`` off along x and no perception noise:
    (its phase after each step, its alignment, its commands). Kinematic: one observation, no physics."""
    from saps_mjx.operators import get_operator
    from saps_mjx.scenes import get_scene
    from saps_mjx.scenes.base import Phase, stage_row

    scene = get_scene("calvin")
    op = get_operator("human", scene)
    params = canonical(operator_params("human", release="progress", percept_noise_m=0.0, **params_overrides))
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants([chain])[0].params))
    objects = jnp.concatenate([variant["blocks"], variant["train_objects"][3:] + variant["offset"]])
    row = stage_row(variant["task"], stage)
    tcp = jnp.asarray([0.3, 0.0, 0.3])
    for _ in range(3):  # the expert's approach waypoint for a gripper already there (no climb)
        _, tcp, _ = scene.expert(Phase.start().follow(stage), fake_obs(tcp, objects, n_joints=4), objects, row)
    obs = fake_obs(tcp, objects, n_joints=4).replace(fingers=jnp.zeros(2))
    state = op.init(params, jax.random.PRNGKey(0), obs, variant)
    state = state.replace(percept_bias=jnp.zeros_like(state.percept_bias).at[:, 0].set(bias_m),
                          phase=Phase.start().follow(stage))
    last = jnp.asarray(last_action)
    act = jax.jit(op.act)
    phases, commands = [], []
    for t in range(steps):
        state, a_h = act(params, state, obs, last, jax.random.PRNGKey(t), variant, jnp.int32(stage), last)
        phases.append(int(state.phase.phase))
        commands.append(np.asarray(a_h))
    return phases, np.asarray(state.alignment), np.stack(commands)
