"""Stand-ins for a frozen pretrained policy (a VLA such as pi0.5).

:class:`ScriptedPolicy` is competent in its training distribution and brittle outside it, the way the
SAPS paper describes pi0.5 on LIBERO: it acts as though objects were near where they were during
training. Its belief of each object's position is pulled toward the training layout
(``variant["train_objects"]``), by a fraction that grows with the displacement
(``pull = u * pull_per_m * policy_pull * distance``, ``u`` uniform in [0, 1] per episode), so it
reaches to the wrong place, closes on nothing, lifts, notices and retries -- with a belief only partly
corrected (``retry_correction``), i.e. it stalls in a loop or recovers inefficiently. Under a task
perturbation it follows the training-time task (``variant["policy_task"]``) with probability
``variant["confusion"]`` per episode: confidently wrong.

It is also *steerable*, as the SAPS paper relies on: within ``near_sight_m`` of an object its wrist
camera corrects the belief (so a human who brings the gripper near the true object has fixed its
reach), and a confused policy brought within ``rebind_m`` of the instructed object or target goes on
with the instructed task (it acts on what is under its gripper). Its speed (0.15 m/s) is below the
operator's cap (0.2 m/s), as a keyboard or stick at full deflection outruns a cautious VLA in
LIBERO's normalised action space; with a faster policy, an equal blend (alpha = 0.5) can never
overpower a confidently wrong policy, which is what an earlier version of this stand-in showed.
Setting ``near_sight_m = rebind_m = 0`` and ``speed = 0.3`` gives that unsteerable policy back.

It emits action chunks: every ``exec_steps``
control steps it predicts ``chunk_len`` actions open-loop from its current belief and executes the
first ``exec_steps``.

A policy is a small object with ``init(params, key, obs, variant) -> state`` and
``act(params, state, obs, key, variant, stage) -> (state, a_policy)``; params are a pytree so that
sweeps vmap.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.geometry import toward
from scenes.base import Obs, Phase, stage_row


@struct.dataclass
class ScriptedPolicyParams:
    """Defaults give roughly 90% success at the nominal position falling to ~20-30% at 0.29 m."""

    pull_per_m: float = 2.0        # max belief pull toward the memorised position, per metre of offset
    retry_correction: float = 0.7  # after each failed grasp the pull is multiplied by this
    belief_noise_m: float = 0.003  # per-episode Gaussian error of the believed position (each axis)
    near_sight_m: float = 0.06     # wrist camera: belief exact within half of this of an object, fading out to it
    rebind_m: float = 0.04         # a confused policy brought this close to the instructed object or target takes it
    speed: float = 0.15            # m/s cap of the commanded tcp velocity (below the operator's 0.2: see docs)
    gain: float = 5.0              # 1/s proportional gain toward the subgoal
    chunk_len: int = struct.field(pytree_node=False, default=10)
    exec_steps: int = struct.field(pytree_node=False, default=5)


@struct.dataclass
class ChunkState:
    chunk: jax.Array       # (chunk_len, 7) predicted actions
    index: jax.Array       # position in the chunk of the next action to execute
    phase: Phase
    pull: jax.Array        # this episode's belief pull coefficient (fraction per metre)
    noise: jax.Array       # (n_objects, 3) this episode's belief error
    confused: jax.Array    # this episode it follows the training-time task
    failures_seen: jax.Array


class ScriptedPolicy:
    """Brittle scripted policy around the scene's expert machine (see module docstring)."""

    name = "scripted"
    Params = ScriptedPolicyParams

    def __init__(self, scene):
        self.scene = scene

    def init(self, params: ScriptedPolicyParams, key: jax.Array, obs: Obs, variant: dict) -> ChunkState:
        k_pull, k_noise, k_conf = jax.random.split(key, 3)
        pull = jax.random.uniform(k_pull) * params.pull_per_m * variant["policy_pull"]
        n_objects = variant["train_objects"].shape[0]
        noise = params.belief_noise_m * jax.random.normal(k_noise, (n_objects, 3)) * jnp.array([1.0, 1.0, 0.0])
        confused = jax.random.uniform(k_conf) < variant["confusion"]
        return ChunkState(chunk=jnp.zeros((params.chunk_len, 7)), index=jnp.int32(params.exec_steps),
                          phase=Phase.start(), pull=pull, noise=noise, confused=confused,
                          failures_seen=jnp.int32(0))

    def belief(self, state: ChunkState, obs: Obs, train_objects: jax.Array, near_sight_m=0.0) -> jax.Array:
        """Believed object positions: each pulled toward its training spot, more the farther it is,
        and seen as it is once the gripper is within ``near_sight_m`` of it (the wrist camera)."""
        offset = (obs.objects - train_objects).at[:, 2].set(0.0)
        distance = jnp.linalg.norm(offset, axis=-1, keepdims=True)
        frac = jnp.clip(state.pull * distance, 0.0, 1.0)
        gap = jnp.linalg.norm((obs.objects - obs.tcp_pos)[:, :2], axis=-1, keepdims=True)
        half = jnp.maximum(near_sight_m, 1e-6) / 2
        sight = jnp.where(near_sight_m > 0, jnp.clip(gap / half - 1.0, 0.0, 1.0), 1.0)
        return obs.objects - frac * sight * offset + state.noise * sight

    def steered(self, params, state: ChunkState, obs: Obs, variant: dict, stage):
        """A confused policy that finds itself at the instructed object, or carrying over the
        instructed target (a human brought it there), goes on with the instructed task: VLAs act
        on what is under the gripper. Returns the updated confusion."""
        true_row, train_row = stage_row(variant["task"], stage), stage_row(variant["policy_task"], stage)
        near = lambda p: jnp.linalg.norm((p - obs.tcp_pos)[:2]) < params.rebind_m
        steered = jnp.bool_(False)
        if "object" in true_row:
            steered |= (true_row["object"] != train_row["object"]) & near(obs.objects[true_row["object"]])
        if "target" in true_row:
            steered |= jnp.any(true_row["target"] != train_row["target"]) & near(true_row["target"])
        return state.confused & ~steered

    def task_row(self, state: ChunkState, variant: dict, stage):
        """The stage as the policy understands it: the training-time binding when confused."""
        true_row, train_row = stage_row(variant["task"], stage), stage_row(variant["policy_task"], stage)
        return jax.tree.map(lambda a, b: jnp.where(state.confused, b, a), true_row, train_row)

    def plan(self, params: ScriptedPolicyParams, state: ChunkState, obs: Obs, variant: dict, stage) -> ChunkState:
        """Predict a new chunk: open-loop saturated-P motion toward the current subgoal."""
        state = state.replace(confused=self.steered(params, state, obs, variant, stage))
        phase, target, grip = self.scene.expert(state.phase.follow(stage), obs,
                                                self.belief(state, obs, variant["train_objects"], params.near_sight_m),
                                                self.task_row(state, variant, stage))
        failed_again = phase.failures > state.failures_seen
        pull = jnp.where(failed_again, state.pull * params.retry_correction, state.pull)

        def predict(pos, _):
            v = toward(target, pos, params.gain, params.speed)
            return pos + v * self.scene.ctrl_dt, v

        # Unrolled: ten tiny sequential steps fuse into one kernel on a GPU instead of a loop.
        _, vels = jax.lax.scan(predict, obs.tcp_pos, None, length=params.chunk_len, unroll=True)
        chunk = jnp.concatenate([vels, jnp.zeros((params.chunk_len, 3)),
                                 jnp.full((params.chunk_len, 1), grip)], axis=-1)
        return state.replace(chunk=chunk, index=jnp.int32(0), phase=phase, pull=pull,
                             failures_seen=phase.failures)

    def act(self, params: ScriptedPolicyParams, state: ChunkState, obs: Obs, key: jax.Array, variant: dict,
            stage):
        # A new stage is a new instruction: replan at once rather than finish the old chunk.
        replan = (state.index >= params.exec_steps) | (state.phase.stage != stage)
        state = jax.lax.cond(replan, lambda s: self.plan(params, s, obs, variant, stage), lambda s: s, state)
        action = state.chunk[state.index]
        return state.replace(index=state.index + 1), action


from saps_mjx.learned import LearnedPolicy, LearnedPolicyParams, LearnedState, features  # noqa: E402


class FunctionPolicy:
    """A user's JAX policy ``fn(observation, key) -> (chunk_len, 7)`` run in chunks (see register_policy).

    ``observation`` is :func:`saps_mjx.learned.features` of the current state and task stage.
    """

    Params = LearnedPolicyParams
    fn = staticmethod(lambda x, key: jnp.zeros((10, 7)))
    chunk_len = 10

    def __init__(self, scene):
        self.scene = scene

    def init(self, params, key, obs: Obs, variant: dict) -> LearnedState:
        return LearnedState(chunk=jnp.zeros((self.chunk_len, 7)), index=jnp.int32(params.exec_steps),
                            stage=jnp.int32(0))

    def act(self, params, state: LearnedState, obs: Obs, key, variant: dict, stage):
        replan = (state.index >= params.exec_steps) | (state.stage != stage)
        x = features(obs, stage_row(variant["task"], stage))
        state = jax.lax.cond(replan, lambda s: LearnedState(chunk=self.fn(x, key).reshape(self.chunk_len, 7),
                                                            index=jnp.int32(0), stage=jnp.asarray(stage, jnp.int32)),
                             lambda s: s, state)
        return state.replace(index=state.index + 1), state.chunk[state.index]


POLICIES = {"scripted": ScriptedPolicy, "learned": LearnedPolicy}


def register_policy(name: str, fn, chunk_len: int = 10) -> None:
    """Make ``fn(observation, key) -> (chunk_len, 7) action chunk`` available as policy ``name``.

    Actions are (vx, vy, vz, wx, wy, wz, gripper) with gripper 0 open .. 1 closed; the first
    ``exec_steps`` (a policy parameter, default 5) of each chunk are executed before replanning.
    """
    if not callable(fn):
        raise ValueError(f"policy {name!r}: fn must be callable, got {type(fn).__name__}")
    POLICIES[name] = type(f"FunctionPolicy_{name}", (FunctionPolicy,),
                          {"name": name, "fn": staticmethod(fn), "chunk_len": int(chunk_len)})


def get_policy(name: str, scene):
    if name not in POLICIES:
        raise ValueError(f"policy: unknown policy {name!r}; choose one of {', '.join(POLICIES)}")
    return POLICIES[name](scene)


def policy_params(name: str, **overrides):
    if name not in POLICIES:
        raise ValueError(f"policy: unknown policy {name!r}; choose one of {', '.join(POLICIES)}")
    cls = POLICIES[name].Params
    fields = {f.name for f in dataclasses.fields(cls)}
    for k in overrides:
        if k not in fields:
            raise ValueError(f"policy.{k}: unknown parameter; allowed: {', '.join(sorted(fields))}")
    return cls(**overrides)
