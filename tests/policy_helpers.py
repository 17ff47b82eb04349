"""A step-by-step driver for policy tests (no physics needed)."""

import jax
import jax.numpy as jnp
import numpy as np



def drive(policy, params, variant, observations, stages, seed=0):
    """Step ``policy.act`` through ``observations`` with the task at ``stages``; returns each step's
    chunk after acting (T, chunk_len, 7) and executed action (T, 7)."""
    variant = jax.tree.map(jnp.asarray, variant)  # indexed by a traced stage, as in a rollout
    step = jax.jit(lambda state, obs, key, stage: policy.act(params, state, obs, key, variant, stage))
    state = policy.init(params, jax.random.PRNGKey(seed), observations[0], variant)
    chunks, actions = [], []
    for t, (obs, stage) in enumerate(zip(observations, stages)):
        state, action = step(state, obs, jax.random.PRNGKey(seed + 1 + t), jnp.int32(stage))
        chunks.append(np.asarray(state.chunk))
        actions.append(np.asarray(action))
    return np.stack(chunks), np.stack(actions)


def replan_steps(exec_steps: int, stages) -> list[int]:
    """When a chunking policy should plan: at the first step, every ``exec_steps`` steps after its last
    plan, and at once when the stage changes."""
    out, last = [], None
    for t, stage in enumerate(stages):
        if last is None or t - last >= exec_steps or stage != stages[t - 1]:
            out.append(t)
            last = t
    return out
