"""A goal-choice stand-in for a frozen pretrained policy: it fails alone yet follows a nudge.

:class:`GoalChoicePolicy` (registered as ``goal-choice``) drives the scene's expert machine like the
``scripted`` stand-in, but what it steers toward is a *choice* made again at every replan between two
candidate bindings of the current stage:

- the **instructed** binding: the stage's row of ``variant["task"]``, objects where its cameras see
  them (the true positions plus its per-episode perception error ``belief_noise_m``);
- the **memorised** binding: the training-time row (``variant["policy_task"]``), objects where it
  remembers them (each pulled toward its training spot ``variant["train_objects"]`` by a fraction that
  grows with the displacement, exactly as ``scripted`` pulls its belief: ``pull_per_m``,
  ``policy_pull``, ``retry_correction``).

Its score difference, memorised minus instructed, is a logit choice (random utility, McFadden 1974)
of a training prior and a proximity term, the form of affordance competition between reachable
targets (Cisek 2007), biased by memory the way LIBERO-PRO's policies fail (they act as though the
object or instruction were the memorised one)::

    z = prior + evidence,   prior = logit(confusion) - logit(u),   u ~ U(0, 1) once per episode
    evidence = - proximity_per_m * [(d_mem - d_mem,0) - (d_inst - d_inst,0)]

where ``d`` is the 3-D distance from the tcp to each candidate's current point (the object it would
pick; the place it would put it once that object is in the hand), measured to the vertical column
above that point (:func:`column_distance`: what is under the top-down gripper), and ``d_0`` the same
at the stage's first look. So at the first look of a stage the choice is the prior's alone: the
memorised binding with probability ``confusion`` (``u < confusion``, the same draw as ``scripted``'s
confused episodes: common random numbers), and the policy-alone rate fixes the prior through the
variant's existing ``confusion`` (calibration configs that fit ``variant.TASK.confusion`` to the
policy alone still work). Where the two rows agree (a swap, the distance study: the same object,
remembered elsewhere) the prior is even and the first look takes its memory; the pull
(``variant.policy_pull``, fitted to the policy alone as for ``scripted``) says how wrong that memory is.

Afterwards the current choice is kept unless the other candidate wins by ``hysteresis``. Moving
toward the column above its chosen point brings the gripper as much closer to it as the path's
horizontal length and no closer than that to any other (the triangle inequality), and descending or
lifting in it changes neither (unless the other stands higher than the gripper), so the policy's own
path only strengthens its choice: it does not rescue itself. (To the point itself this fails: heading for the hover point above its object, a
policy comes nearer to a farther object in line beyond it faster than to its own, and a measured
unconfused episode of task_drwr_cheese talked itself into the wrong object that way.) A person who
brings the gripper clearly nearer to the instructed object than to the memorised one, relative to
where the stage began, flips it: ``proximity_per_m`` is its steerability, which the no-human
hand-over probe (``saps-mjx probe``) measures; it does not move the policy-alone rate. There is no xy
near-sight radius and no rebinding radius. A flip restarts the expert machine's approach (failures
kept). Every field of :class:`GoalChoiceParams` says where its number comes from; the constants
below do too.

Scenes whose task rows do not name an ``object`` (CALVIN's rows name a skill) give no candidate
points: there the choice is the prior's alone (unsteerable by proximity), said in docs/models.md.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from saps_mjx.core.geometry import toward
from saps_mjx.core.parameters import Allowed, param
from saps_mjx.policies.base import ChunkPolicy
from saps_mjx.scenes.arm import FINGER_OPEN, GRIP_REACH
from saps_mjx.scenes.base import Obs, Phase, stage_row

# Jeffreys' scale: a Bayes factor of 3 is "substantial" evidence (Jeffreys 1961; Kass & Raftery 1995).
JEFFREYS_SUBSTANTIAL = math.log(3.0)
# A numerical guard: confusion 0 or 1 (and the uniform draw) are clipped this far inside (0, 1) before
# the logit, so a prior is at most logit(1 - 1e-4) = 9.2 strong; the first look itself is u < confusion.
PRIOR_EPS = 1e-4
# In the hand: the object's centre within the arm's grip reach of the tcp (scenes/arm.py, GRIP_REACH)
# and the fingers closed at least this far from fully open (a choice: 1 cm, so that fingers closed on
# any object, 5-6 cm across the pads, count and the open hand, 8 cm, does not).
HELD_CLOSED_BY = 0.01


@struct.dataclass
class GoalChoiceParams:
    """The goal-choice stand-in's assumptions; every report lists them (saps_mjx.core.paper_data).

    Steerability: ``proximity_per_m`` (fixed by the hand-over probe) and ``hysteresis``; the prior is
    the variant's ``confusion`` (fixed by the policy-alone rate); brittleness of its memory:
    ``pull_per_m``, ``retry_correction``, ``belief_noise_m`` (as ``scripted``); speed and chunking as
    ``scripted``.
    """

    proximity_per_m: float = param(
        55.0, Allowed(0), what="steerability: logit per metre the gripper comes nearer to one candidate than to the "
                               "other since the stage's first look (0 = unsteerable)",
        source="a choice until probed: hysteresis / 2 cm (log 3 / 0.02 m = 55), i.e. with an even prior the candidate "
               "the gripper has come 2 cm nearer to (the hand-over probe's default gap: the gripper over the object) "
               "takes over; fix it with `saps-mjx probe` (hand-over curve) on your policy: pi0.5 was never probed")
    hysteresis: float = param(
        JEFFREYS_SUBSTANTIAL, Allowed(0), what="logit margin by which another candidate must win before the current "
                                               "choice switches",
        source="log 3 = 1.10: a Bayes factor of 3, 'substantial' evidence on Jeffreys' scale (Jeffreys 1961; "
               "Kass & Raftery 1995)")
    pull_per_m: float = param(
        2.0, Allowed(0), what="max pull of the memorised positions toward the training spots, per metre of offset",
        source="as scripted: a choice, its success falls with the object's offset (variant.policy_pull fits it per "
               "task to the policy alone)")
    retry_correction: float = param(
        0.7, Allowed(0, 1), what="after each failed grasp the memory's pull is multiplied by this",
        source="as scripted: a choice, a VLA half-recovers after a failed grasp (1 = never learns; the human "
               "studies use 1)")
    belief_noise_m: float = param(
        0.003, Allowed(0), what="per-episode Gaussian perception error of every object, m (each horizontal axis)",
        source="as scripted: a choice, a few mm, below a grasp's tolerance")
    speed: float = param(
        0.15, Allowed(0, low_open=True), what="m/s cap of the commanded tcp velocity (0.75 x the operator's 0.2)",
        source="as scripted: a choice, below the operator's cap, as a stick at full deflection outruns a cautious VLA")
    gain: float = param(5.0, Allowed(0, low_open=True), what="1/s proportional gain toward the subgoal",
                        source="as scripted: a choice, reaches the speed cap beyond 3 cm from the subgoal")
    chunk_len: int = param(10, Allowed(1, 100, integer=True), static=True,
                           what="actions per predicted chunk", source="as scripted: a choice, 0.5 s at 20 Hz")
    exec_steps: int = param(5, Allowed(1, 100, integer=True), static=True,  # and <= chunk_len
                            what="actions executed of each chunk before replanning",
                            source="as scripted: a choice, half the chunk, as pi0.5 executes part of each chunk")


@struct.dataclass
class GoalChoiceState:
    chunk: jax.Array        # (chunk_len, 7) predicted actions
    index: jax.Array        # position in the chunk of the next action to execute
    phase: Phase
    pull: jax.Array         # this episode's memory pull coefficient (fraction per metre)
    noise: jax.Array        # (n_objects, 3) this episode's perception error
    draw: jax.Array         # this episode's uniform draw u of its reading of the instruction
    memorised: jax.Array    # the current choice: the memorised binding (else the instructed one)
    choice_stage: jax.Array  # the stage the choice was made for (-1: none yet)
    evidence: jax.Array     # proximity evidence for the memorised binding since the stage's first look (logit)
    last_dist: jax.Array    # (2,) tcp distance to the instructed, memorised candidate at the last replan
    last_held: jax.Array    # (2,) their object was in the hand at the last replan
    failures_seen: jax.Array
    agreement: jax.Array    # the last replan's chunk agreement (saps_mjx.policies.base.chunk_agreement)


def logit(p):
    p = jnp.clip(p, PRIOR_EPS, 1.0 - PRIOR_EPS)
    return jnp.log(p) - jnp.log1p(-p)


def column_distance(tcp: jax.Array, point: jax.Array) -> jax.Array:
    """3-D distance from the tcp to the vertical column above ``point``: the horizontal distance while
    the gripper is above it, growing with the height it is below it (an object on the cabinet is not
    under a gripper at table height). The top-down wrist camera sees what is under the gripper, and
    the expert's approach and descent run down that column, so moving toward a candidate brings the
    gripper that much nearer to it (the horizontal part of the move) and no nearer than that to any
    other above which it is (the horizontal distance is 1-Lipschitz)."""
    gap = point - tcp
    return jnp.linalg.norm(jnp.stack([gap[0], gap[1], jnp.maximum(gap[2], 0.0)]))


def rows_differ(a: dict, b: dict) -> jax.Array:
    """The two task rows bind different things (any field differs)."""
    return jnp.any(jnp.stack([jnp.any(x != y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))]))


def update_choice(memorised, first_look, first_choice, z, hysteresis):
    """The choice after this replan: at a stage's first look ``first_choice``; afterwards the other
    candidate takes over only when it wins by ``hysteresis`` (``z``: memorised minus instructed)."""
    kept = jnp.where(memorised, z >= -hysteresis, z > hysteresis)
    return jnp.where(first_look, first_choice, kept)


class GoalChoicePolicy(ChunkPolicy):
    """Goal-choice stand-in around the scene's expert machine (see the module docstring)."""

    name = "goal-choice"
    Params = GoalChoiceParams

    def __init__(self, scene):
        super().__init__(scene)
        task = scene.variants[0].params["task"]
        self._points = "object" in task       # rows name an object: candidates have points
        # A scene whose rows name the place by one of its observed points, and whose grasp is not at the
        # object's centre (the real LIBERO tasks: a bowl is held at its rim, 5 cm from its centre), gives
        # the candidates' place point and in-hand test (``candidate_place``, ``candidate_in_hand``); the
        # project's scenes name a fixed place point (``target``) and grasp objects at their centre.
        self._place_of = getattr(scene, "candidate_place", None)
        self._in_hand = getattr(scene, "candidate_in_hand", None)
        self._places = "target" in task or self._place_of is not None  # rows name a place point

    @classmethod
    def fixed_assumptions(cls) -> tuple:
        return (("held_reach_m", GRIP_REACH, "an object counts as in the hand within this of the tcp (where the "
                 "scene gives no in-hand test of its own, as the real LIBERO tasks do)",
                 "the arm's grip test reach (scenes/arm.py GRIP_REACH)"),
                ("held_closed_by_m", HELD_CLOSED_BY, "... with the fingers closed at least this far from open",
                 "a choice: below every object's width across the pads"),
                ("prior_eps", PRIOR_EPS, "confusion and the draw are clipped this far inside (0, 1) for the logit",
                 "a numerical guard (the first look itself is u < confusion)"))

    def init(self, params: GoalChoiceParams, key: jax.Array, obs: Obs, variant: dict) -> GoalChoiceState:
        # The same split as scripted's: the same pull, error and reading (u < confusion) per episode.
        k_pull, k_noise, k_conf = jax.random.split(key, 3)
        pull = jax.random.uniform(k_pull) * params.pull_per_m * variant["policy_pull"]
        n_objects = variant["train_objects"].shape[0]
        noise = params.belief_noise_m * jax.random.normal(k_noise, (n_objects, 3)) * jnp.array([1.0, 1.0, 0.0])
        return GoalChoiceState(
            chunk=jnp.zeros((params.chunk_len, 7)), index=jnp.int32(params.exec_steps),
            phase=Phase.start(steps_per_call=params.exec_steps), pull=pull, noise=noise,
            draw=jax.random.uniform(k_conf), memorised=jnp.bool_(False), choice_stage=jnp.int32(-1),
            evidence=jnp.float32(0.0), last_dist=jnp.zeros(2), last_held=jnp.zeros(2, bool),
            failures_seen=jnp.int32(0), agreement=jnp.float32(0.0))

    # ---- what it perceives and remembers -------------------------------------------------------
    def seen(self, state: GoalChoiceState, obs: Obs) -> jax.Array:
        """Object positions as its cameras see them: the truth off by this episode's error."""
        return obs.objects + state.noise

    def remembered(self, state: GoalChoiceState, obs: Obs, train_objects: jax.Array) -> jax.Array:
        """Object positions as it remembers them: each pulled toward its training spot, more the farther
        it moved (scripted's belief, without its near sight)."""
        offset = (obs.objects - train_objects).at[:, 2].set(0.0)
        frac = jnp.clip(state.pull * jnp.linalg.norm(offset, axis=-1, keepdims=True), 0.0, 1.0)
        return obs.objects - frac * offset + state.noise

    def candidate_point(self, obs: Obs, row: dict, est: jax.Array):
        """(point, in the hand) of one binding: its object's point until that object is in the hand,
        then its place point (rows without one: the tcp itself)."""
        obj = row["object"]
        if self._in_hand is not None:
            held = self._in_hand(obs, row)
        else:
            held = (jnp.linalg.norm(obs.objects[obj] - obs.tcp_pos) < GRIP_REACH) \
                & (jnp.sum(obs.fingers) < 2 * FINGER_OPEN - HELD_CLOSED_BY)
        if self._place_of is not None:
            place = self._place_of(row, est)
        else:
            place = row["target"] if self._places else obs.tcp_pos
        return jnp.where(held, place, est[obj]), held

    def candidate(self, obs: Obs, row: dict, est: jax.Array):
        """(tcp distance, in the hand) of one binding: the column distance to its point."""
        point, held = self.candidate_point(obs, row, est)
        return column_distance(obs.tcp_pos, point), held

    def proximity_step(self, params: GoalChoiceParams, state, obs: Obs, dist, points) -> jax.Array:
        """This replan's evidence for the memorised binding: how much nearer the gripper came to the
        instructed candidate than to the memorised one since the last replan (``points``: their points)."""
        return -params.proximity_per_m * ((dist[1] - state.last_dist[1]) - (dist[0] - state.last_dist[0]))

    def first_look(self, params: GoalChoiceParams, state, variant: dict, differ, prior):
        """(the choice at a stage's first look, the evidence the stage starts with): the prior's alone
        (the memorised row where the rows agree), from no evidence."""
        return jnp.where(differ, state.draw < variant["confusion"], True), jnp.float32(0.0)

    def choose(self, params: GoalChoiceParams, state: GoalChoiceState, obs: Obs, variant: dict, stage,
               true_row: dict, train_row: dict, seen, remembered) -> GoalChoiceState:
        """The state with this replan's choice, its evidence and the candidates' distances."""
        first_look = state.choice_stage != stage
        differ = rows_differ(true_row, train_row)
        prior = jnp.where(differ, logit(variant["confusion"]) - logit(state.draw), 0.0)
        first_choice, start = self.first_look(params, state, variant, differ, prior)
        if self._points:
            p_i, h_i = self.candidate_point(obs, true_row, seen)
            p_m, h_m = self.candidate_point(obs, train_row, remembered)
            d_i, d_m = column_distance(obs.tcp_pos, p_i), column_distance(obs.tcp_pos, p_m)
            dist, held = jnp.stack([d_i, d_m]), jnp.stack([h_i, h_m])
            # Distances are compared within a stretch where neither candidate's point jumped (an object
            # entering or leaving the hand switches it to its place point): the evidence carries over.
            same = ~first_look & jnp.all(held == state.last_held)
            step = self.proximity_step(params, state, obs, dist, (p_i, p_m))
            evidence = jnp.where(first_look, start, state.evidence + jnp.where(same, step, 0.0))
        else:
            dist, held, evidence = state.last_dist, state.last_held, jnp.float32(0.0)
        memorised = update_choice(state.memorised, first_look, first_choice, prior + evidence, params.hysteresis)
        # A flip is a new goal: the expert machine starts its approach again (its failures are kept).
        flipped = ~first_look & (memorised != state.memorised)
        phase = state.phase.follow(stage)
        phase = phase.replace(phase=jnp.where(flipped, 0, phase.phase).astype(jnp.int32),
                              timer=jnp.where(flipped, 0, phase.timer).astype(jnp.int32))
        return state.replace(memorised=memorised, choice_stage=jnp.asarray(stage, jnp.int32),
                             evidence=jnp.asarray(evidence, jnp.float32), last_dist=dist, last_held=held, phase=phase)

    def planned_stage(self, state: GoalChoiceState) -> jax.Array:
        return state.phase.stage

    def plan(self, params: GoalChoiceParams, state: GoalChoiceState, obs: Obs, key, variant: dict,
             stage) -> GoalChoiceState:
        """Choose the binding, then predict a new chunk: open-loop saturated-P motion toward its subgoal."""
        true_row, train_row = stage_row(variant["task"], stage), stage_row(variant["policy_task"], stage)
        seen, remembered = self.seen(state, obs), self.remembered(state, obs, variant["train_objects"])
        state = self.choose(params, state, obs, variant, stage, true_row, train_row, seen, remembered)
        row = jax.tree.map(lambda a, b: jnp.where(state.memorised, b, a), true_row, train_row)
        est = jnp.where(state.memorised, remembered, seen)
        phase, target, grip = self.scene.expert(state.phase, obs, est, row)
        failed_again = phase.failures > state.failures_seen
        pull = jnp.where(failed_again, state.pull * params.retry_correction, state.pull)

        def predict(pos, _):
            v = toward(target, pos, params.gain, params.speed)
            return pos + v * self.scene.ctrl_dt, v

        _, vels = jax.lax.scan(predict, obs.tcp_pos, None, length=params.chunk_len, unroll=True)
        chunk = jnp.concatenate([vels, jnp.zeros((params.chunk_len, 3)),
                                 jnp.full((params.chunk_len, 1), grip)], axis=-1)
        return state.replace(chunk=chunk, index=jnp.int32(0), phase=phase, pull=pull, failures_seen=phase.failures)
