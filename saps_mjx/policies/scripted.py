"""A scripted stand-in for a frozen pretrained policy (a VLA such as pi0.5).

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
Its confidence is a parameter too: by default it is confidently wrong (its successive chunks agree
however wrong they are); ``replan_spread_per_m > 0`` redraws part of its belief error at every replan,
more the farther objects moved from training, so its chunks disagree out of distribution (what the
``chunk-agreement`` arbitration rule reads). Every field of :class:`ScriptedPolicyParams` says what it
is and where its default comes from, and every report lists them.

It emits action chunks (:class:`saps_mjx.policies.base.ChunkPolicy`): every ``exec_steps``
control steps it predicts ``chunk_len`` actions open-loop from its current belief and executes the
first ``exec_steps``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.geometry import toward
from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.base import ChunkPolicy
from saps_mjx.scenes.base import Obs, Phase, stage_row


@struct.dataclass
class ScriptedPolicyParams:
    """Defaults give roughly 90% success at the nominal position falling to ~20-30% at 0.29 m.

    Each field is an assumption of the stand-in with its source; every report lists them
    (saps_mjx.core.paper_data). Brittleness: ``pull_per_m``, ``retry_correction``, ``belief_noise_m``;
    steerability: ``near_sight_m``, ``rebind_m``; speed relative to the operator: ``speed``;
    confidence: ``replan_spread_per_m``.
    """

    pull_per_m: float = param(
        2.0, Allowed(0), what="max belief pull toward the memorised position, per metre of offset",
        source="a choice, set with the policy alone so that its success falls with the box's offset "
               "(a report's policy rows measure how far)")
    retry_correction: float = param(
        0.7, Allowed(0, 1), what="after each failed grasp the belief pull is multiplied by this",
        source="a choice: a VLA half-recovers after a failed grasp (1 = never learns; the human studies use 1)")
    belief_noise_m: float = param(
        0.003, Allowed(0), what="per-episode Gaussian belief error, m (each horizontal axis)",
        source="a choice: a few mm, below a grasp's tolerance")
    near_sight_m: float = param(
        0.06, Allowed(0), what="wrist camera: the belief is exact within half of this of an object, fading out "
                               "to it, m",
        source="a choice (steerability): added after a stand-in without it could not be steered; 0 = unsteerable")
    rebind_m: float = param(
        0.04, Allowed(0), what="a confused policy brought this close to the instructed object or target takes it, m",
        source="a choice (steerability): VLAs act on what is under the gripper; 0 = never rebinds")
    speed: float = param(
        0.15, Allowed(0, low_open=True), what="m/s cap of the commanded tcp velocity (0.75 x the operator's 0.2)",
        source="a choice: below the operator's cap, as a stick at full deflection outruns a cautious VLA; at "
               "0.3 an equal blend can never overpower a confidently wrong policy")
    # Static: a traced 0 would still change XLA's fused arithmetic in the last bit (libero-pro's paths).
    replan_spread_per_m: float = param(
        0.0, Allowed(0), static=True, what="confidence: std of a fresh belief error at each replan, per metre the object "
                              "moved from training (its successive chunks then disagree out of distribution)",
        source="a choice: 0, confidently wrong (its chunks agree with each other however wrong it is)")
    gain: float = param(5.0, Allowed(0, low_open=True), what="1/s proportional gain toward the subgoal",
                        source="a choice: reaches the speed cap beyond 3 cm from the subgoal")
    # Chunks are unrolled when compiled: 100 steps (5 s at 20 Hz) bounds the program size (a choice).
    chunk_len: int = param(10, Allowed(1, 100, integer=True), static=True,
                           what="actions per predicted chunk", source="a choice: 0.5 s at 20 Hz")
    exec_steps: int = param(5, Allowed(1, 100, integer=True), static=True,  # and <= chunk_len
                            what="actions executed of each chunk before replanning",
                            source="a choice: half the chunk, as pi0.5 executes part of each chunk")


@struct.dataclass
class ChunkState:
    chunk: jax.Array       # (chunk_len, 7) predicted actions
    index: jax.Array       # position in the chunk of the next action to execute
    phase: Phase
    pull: jax.Array        # this episode's belief pull coefficient (fraction per metre)
    noise: jax.Array       # (n_objects, 3) this episode's belief error
    confused: jax.Array    # this episode it follows the training-time task
    failures_seen: jax.Array
    agreement: jax.Array   # the last replan's chunk agreement (saps_mjx.policies.base.chunk_agreement)


class ScriptedPolicy(ChunkPolicy):
    """Brittle scripted policy around the scene's expert machine (see module docstring)."""

    name = "scripted"
    Params = ScriptedPolicyParams

    def init(self, params: ScriptedPolicyParams, key: jax.Array, obs: Obs, variant: dict) -> ChunkState:
        k_pull, k_noise, k_conf = jax.random.split(key, 3)
        pull = jax.random.uniform(k_pull) * params.pull_per_m * variant["policy_pull"]
        n_objects = variant["train_objects"].shape[0]
        noise = params.belief_noise_m * jax.random.normal(k_noise, (n_objects, 3)) * jnp.array([1.0, 1.0, 0.0])
        confused = jax.random.uniform(k_conf) < variant["confusion"]
        return ChunkState(chunk=jnp.zeros((params.chunk_len, 7)), index=jnp.int32(params.exec_steps),
                          phase=Phase.start(steps_per_call=params.exec_steps), pull=pull, noise=noise, confused=confused,
                          failures_seen=jnp.int32(0), agreement=jnp.float32(0.0))

    def belief(self, state: ChunkState, obs: Obs, train_objects: jax.Array, near_sight_m=0.0,
               spread_per_m=0.0, key=None) -> jax.Array:
        """Believed object positions: each pulled toward its training spot, more the farther it is,
        off by a fresh error of std ``spread_per_m`` x that distance (drawn from ``key``), and seen as
        it is once the gripper is within ``near_sight_m`` of it (the wrist camera)."""
        offset = (obs.objects - train_objects).at[:, 2].set(0.0)
        distance = jnp.linalg.norm(offset, axis=-1, keepdims=True)
        frac = jnp.clip(state.pull * distance, 0.0, 1.0)
        gap = jnp.linalg.norm((obs.objects - obs.tcp_pos)[:, :2], axis=-1, keepdims=True)
        half = jnp.maximum(near_sight_m, 1e-6) / 2
        sight = jnp.where(near_sight_m > 0, jnp.clip(gap / half - 1.0, 0.0, 1.0), 1.0)
        error = state.noise
        if spread_per_m > 0:  # a static choice (see ScriptedPolicyParams.replan_spread_per_m)
            error = error + spread_per_m * distance * jax.random.normal(key, offset.shape) * jnp.array([1.0, 1.0, 0.0])
        return obs.objects - frac * sight * offset + error * sight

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

    def planned_stage(self, state: ChunkState) -> jax.Array:
        return state.phase.stage

    def plan(self, params: ScriptedPolicyParams, state: ChunkState, obs: Obs, key, variant: dict,
             stage) -> ChunkState:
        """Predict a new chunk: open-loop saturated-P motion toward the current subgoal."""
        state = state.replace(confused=self.steered(params, state, obs, variant, stage))
        belief = self.belief(state, obs, variant["train_objects"], params.near_sight_m,
                             params.replan_spread_per_m, key)
        phase, target, grip = self.scene.expert(state.phase.follow(stage), obs, belief,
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
