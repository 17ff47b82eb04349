"""A synthetic operator assembled from the blocks of :mod:`saps_mjx.operators.blocks`, its choices as data.

Every choice (intent model, noise model, corruption, input device, intervention trigger) is a small
int code in :class:`ComposableParams`, and :class:`ComposableOperator` evaluates every alternative and
picks with ``jnp.select``. So a batch of operators that mixes, say, keyboard and gamepad users with
different delays is one ``vmap`` of one compiled program: a sweep over operator parameters, or a
population sampled per episode (:mod:`saps_mjx.operators.populations`), costs no recompilation. A preset fixes
some choices when the operator is built instead, and only its own blocks are compiled.

Per control step (see :mod:`saps_mjx.operators.blocks` for each block):

1. subgoal: the scene's expert machine on what the operator perceives (the true object positions,
   or a camera estimate with a per-episode depth bias that improves near the gripper; the robot
   itself it sees as it is); the operator knows the task;
2. intent: proportional or minimum-jerk tcp velocity toward it, or Fitts-timed submovements with
   stop-and-look pauses, capped at ``speed``; gripper 0/1;
3. trigger: is the operator intervening (always; or EMA evidence of trouble with hysteresis,
   judged from the policy's proposal or from the executed action; ``persistent`` also judges its own
   push while pushing and waits ``stall_patience_steps`` before calling a still robot stuck); and
   when it lets go (``release``): ``evidence``, once the evidence falls below ``off_threshold``
   (``persistent``: only between submovements), or ``progress``, after a short test release at the end
   of a movement in which the robot, on its own, closed on the operator's subgoal faster than
   ``release_speed`` or reached the hand-off region ``release_region_m`` around it
   (:func:`saps_mjx.operators.blocks.progress_hysteresis`); with ``authority_hold`` its hold before a test
   lasts longer the less of the robot's motion its own command made (:func:`saps_mjx.operators.blocks.authority_hold_steps`),
   and with ``trouble_once_off`` renewed trouble ends a test only once its hand is off at the robot;
4. noise on the translation (direction, Gaussian, OU, depth, signal-dependent), re-capped at
   ``speed``; 5. corruption (random or bursty Markov);
6. input device (continuous, keyboard, gamepad); 7. idle -> exact zeros;
8. lag (repeat the previous command); 9. reaction delay.

The defaults are the reference ``goal-directed`` operator (proportional intent, direction noise,
continuous input, deviation trigger, no lag or corruption). :func:`goal_directed_operator` and
:func:`goal_directed_params` are that preset: those blocks fixed, only their fields open. It draws
the same numbers as the fixed-structure operator it replaced; ``tests/test_operator.py`` checks that
against a reference copy of that operator's step. :func:`human_operator` and :func:`human_params`
are the ``human`` preset: camera perception, Fitts submovements, signal-dependent noise and the
persistent trigger fixed, the interface open (gamepad by default) so that a study can pair devices
with methods, and the release open (``evidence`` by default, today's rule; ``release = "progress"``
for the operator who lets go), so that a study, a sweep or a population can choose or mix the two
in one compiled program.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from saps_mjx.operators import blocks as m
from saps_mjx.core.parameters import Allowed, check_fields, param
from saps_mjx.core.paper_data import paper_setup
from saps_mjx.scenes.base import Obs, Phase, stage_row
from saps_mjx.core.errors import UserError

# Choice codes. Their order is part of saved parameter files: append, never reorder.
INTENTS = ("proportional", "min-jerk", "fitts")
NOISES = ("none", "direction", "gaussian", "ou", "depth", "signal-dependent")
CORRUPTIONS = ("none", "random", "markov")
INTERFACES = ("continuous", "keyboard", "gamepad")
TRIGGERS = ("always", "deviation", "stall", "executed", "persistent")
PERCEPTIONS = ("true", "camera")
# When an operator that has stepped in lets go: "evidence", once the smoothed evidence of trouble
# falls below off_threshold (and, for the persistent trigger, only with the hand at rest): the rule
# every operator had before "progress"; "progress", after a test release in which the robot, on its
# own, closed on the operator's subgoal or reached the hand-off region near it
# (saps_mjx.operators.blocks.progress_hysteresis).
RELEASES = ("evidence", "progress")
CHOICES = {"intent": INTENTS, "noise": NOISES, "corruption": CORRUPTIONS, "interface": INTERFACES,
           "trigger": TRIGGERS, "perception": PERCEPTIONS, "release": RELEASES}
code = {field: {name: i for i, name in enumerate(names)} for field, names in CHOICES.items()}

# The pick scene's "agentview" camera (pos 1.3 0 0.75, xyaxes 0 1 0 -0.45 0 0.9) looks along -z of
# its frame, z = x cross y = (0.9, 0, 0.45) normalised: down and back across the table, toward -x.
AGENTVIEW_AXIS = (-0.894427, 0.0, -0.447214)


@struct.dataclass
class ComposableParams:
    """Every field is a pytree leaf (a vmap axis in a sweep). Defaults = the goal-directed operator."""

    # intent
    intent: int = param(0, Allowed.code(INTENTS))  # INTENTS code: proportional
    speed: float = param(0.2, Allowed(0, low_open=True))  # m/s cap (SAPS: about 0.2 m/s for safety)
    gain: float = param(5.0, Allowed(0, low_open=True))  # 1/s: proportional within 4 cm of the subgoal
    # m: a subgoal jump larger than this starts a new min-jerk reach
    jerk_jump: float = param(0.02, Allowed(0, low_open=True))
    # noise (translation only)
    noise: int = param(1, Allowed.code(NOISES))  # NOISES code: direction
    dir_noise: float = param(0.25, Allowed(0))  # direction: std of the Gaussian added to the unit direction
    mag_noise: float = param(0.2, Allowed(0))  # direction: std of the log of the speed factor
    noise_std: float = param(0.03, Allowed(0))  # gaussian / depth: isotropic std, m/s per axis
    ou_std: float = param(0.03, Allowed(0))  # ou: stationary std, m/s per axis
    ou_tau: float = param(0.5, Allowed(0, low_open=True))  # ou: correlation time, s
    depth_std: float = param(0.06, Allowed(0))  # depth: extra std along the viewing axis, m/s
    view_axis: jax.Array = param(factory=lambda: np.asarray(AGENTVIEW_AXIS, np.float32), allowed=Allowed(vector=3))
    # delay and lag
    # reaction delay, control steps (200 ms at 20 Hz); < MAX_DELAY
    delay_steps: int = param(4, Allowed(0, m.MAX_DELAY - 1, integer=True))
    lag_prob: float = param(0.0, Allowed(0, 1))  # repeat the previous command with this probability
    # corruption
    corruption: int = param(0, Allowed.code(CORRUPTIONS))  # CORRUPTIONS code: none
    corrupt_prob: float = param(0.0, Allowed(0, 1))  # random: probability of a random command per step
    enter_prob: float = param(0.1, Allowed(0, 1))  # markov: clean -> corrupt per step
    leave_prob: float = param(0.1, Allowed(0, 1))  # markov: corrupt -> clean per step
    # input device
    interface: int = param(0, Allowed.code(INTERFACES))  # INTERFACES code: continuous
    key_speed: float = param(0.1, Allowed(0, low_open=True))  # keyboard: m/s per held key (5 mm per 20 Hz step)
    press_threshold: float = param(0.03, Allowed(0))  # keyboard: press when the wanted axis speed exceeds this, m/s
    full_scale: float = param(0.2, Allowed(0, low_open=True))  # gamepad: m/s at full stick deflection
    dead_zone: float = param(0.1, Allowed(0, 1, high_open=True))  # gamepad: fraction of full deflection that reads 0
    # when to intervene
    trigger: int = param(1, Allowed.code(TRIGGERS))  # TRIGGERS code: deviation
    evidence_rate: float = param(0.15, Allowed(0, 1, low_open=True))  # EMA rate of the trouble evidence per step
    on_threshold: float = param(0.6, Allowed(0, 1))
    off_threshold: float = param(0.2, Allowed(0, 1))
    # once active, stay so at least this long (0.5 s)
    min_active_steps: int = param(10, Allowed(0, 10_000, integer=True))
    stall_speed: float = param(0.02, Allowed(0))  # m/s: slower than this while the operator would move = stall
    # teleoperation: never idle (the controller sets it for teleop methods)
    always_active: bool = param(False, Allowed.of(bool, "true or false"))
    # perception (camera: see saps_mjx.operators.blocks.camera_estimate)
    perception: int = param(0, Allowed.code(PERCEPTIONS))  # PERCEPTIONS code: the true state
    # camera: per-episode std of its object estimates along the view axis (a choice)
    depth_bias_m: float = param(0.03, Allowed(0))
    # camera: the same across it, per image axis (a choice: read off the image)
    lateral_bias_m: float = param(0.005, Allowed(0))
    percept_noise_m: float = param(0.005, Allowed(0))  # camera: per-step std of a fresh depth error (a choice)
    # camera: the error shrinks within this gripper-object gap (a choice, > the 0.10 hover)
    near_sight_m: float = param(0.15, Allowed(0, low_open=True))
    # camera: fraction of the error left at the gripper (a choice: a relative judgement)
    near_error: float = param(0.2, Allowed(0, 1))
    # camera: subgoal offsets within this many error stds are not objected to (a choice)
    judge_sigmas: float = param(2.0, Allowed(0))
    # Fitts submovements (intent "fitts"; saps_mjx.operators.blocks.submovement_intent)
    # Fitts' a (a choice: intercepts are 0-0.4 s; the reaction is the delay block's)
    fitts_intercept_s: float = param(0.1, Allowed(0))
    # bits/s, 1/b for thumbstick or continuous input (Ramcharitar & Teather 2017)
    throughput: float = param(2.4, Allowed(0, low_open=True))
    # bits/s on a keyboard (a choice below the thumbstick's: lower for keys)
    key_throughput: float = param(1.5, Allowed(0, low_open=True))
    # W (a choice: about twice the expert machine's tightest arrival tolerance, 8 mm)
    target_width_m: float = param(0.015, Allowed(0, low_open=True))
    # stop to look after a submovement (move-and-wait, Ferrell 1965; a choice: always)
    pause_prob: float = param(1.0, Allowed(0, 1))
    # 400 ms: a look-and-decide is a choice reaction, 350-450 ms
    pause_steps: int = param(8, Allowed(0, 10_000, integer=True))
    # signal-dependent noise (Harris & Wolpert 1998; van Beers et al. 2004)
    sdn_cv: float = param(0.1, Allowed(0))  # per-axis std per m/s of commanded speed (a choice)
    sdn_std: float = param(0.005, Allowed(0))  # m/s, the constant part (a choice)
    # keyboard
    # translation keys held at once (1: one axis at a time, LIBERO issue #128)
    keys_at_once: int = param(3, Allowed(1, 3, integer=True))
    # persistent trigger: a still robot counts as stuck once still longer than this; 1 s (a choice):
    # longer than a grasp's or release's dwell (0.3-0.4 s) plus a chunking policy's replan (0.25 s)
    stall_patience_steps: int = param(20, Allowed(0, 10_000, integer=True))
    # gamepad: fraction of the dead zone pushed through (1: none of a move is lost)
    dead_zone_skill: float = param(0.0, Allowed(0, 1))
    # adaptation to the rule: people raise their gain as the controlled system's falls, up to
    # saturation (McRuer & Jex 1967, crossover model), and push longer against automation that
    # resists them (Abbink et al. 2012): the command is scaled by 1 / (1 - adapt x resisted) up to the
    # device's speed cap, and stop-and-look pauses become rarer by the same share
    adapt: float = param(0.0, Allowed(0, 1))  # 0: no adaptation (the reference operators); 1: full compensation
    # per-step EMA rate of the resistance it feels (a choice: about 0.5 s)
    resist_rate: float = param(0.1, Allowed(0, 1, low_open=True))
    # when to let go (RELEASES code; the onset is on_threshold's either way). "progress" reads the
    # three fields after it; "evidence" (today's rule) reads off_threshold. A watch-and-flag pilot
    # fixes on_threshold and release_speed (saps_mjx.traces.pilot_traces.watch_thresholds).
    release: int = param(0, Allowed.code(RELEASES))  # RELEASES code: evidence
    # m/s the gripper must close on the subgoal during a test release for the operator to let go.
    # source: a choice, the operator's own stall_speed (slower than this it calls the robot still); no
    # published value for judging a robot's approach on a screen -- a watch-and-flag pilot fixes it
    release_speed: float = param(0.02, Allowed(0))
    # m: the hand-off region around the subgoal (plus the perception tolerance) in which it lets go.
    # source: a choice, the proportional zone of the operator's own intent (speed / gain = 4 cm, where
    # it would itself slow down to arrive); watch and flag reports the gaps at such releases
    release_region_m: float = param(0.04, Allowed(0))
    # control steps of a test release: 10 = 0.5 s. source: one look-and-decide, a choice reaction of
    # 350-450 ms (validity.md's human-factors table), rounded up to whole chunks of a 5-step replanning policy
    test_release_steps: int = param(10, Allowed(1, 10_000, integer=True))
    # while it watches, a waypoint of its plan counts as reached when the robot has stopped within the
    # offset the operator cannot resolve (its perception tolerance): it takes the robot's alignment as
    # its own rather than wait for one it cannot see. source: a choice, the same perceptual limit as
    # judged_intent's ("it does not object to an offset it cannot resolve"); False: the operator before it
    accepts_unresolved_offset: bool = param(False, Allowed.of(bool, "true or false"))
    # while it watches, a waypoint of its plan counts as reached when the robot passes within that same
    # offset and goes on along the plan's next leg faster than stall_speed (the speed it calls still, so
    # a robot too slow to be seen going on is the stopped case above). source: a choice, the same
    # perceptual limit: a robot passing through its own hover point and going down looks to the operator
    # as one that was there; False: the operator before it
    accepts_offset_in_passing: bool = param(False, Allowed.of(bool, "true or false"))
    # while it steers under shared control, a waypoint of its plan counts as reached when the robot is
    # within that same offset and its plan, moved there, goes on to its next phase. source: a choice, the
    # same perceptual limit: it cannot resolve its own hand's offset either; teleoperation keeps its
    # plan's own arrival tests (a choice of scope: the robot goes only where the hand sends it there);
    # False: the operator before it
    accepts_offset_while_steering: bool = param(False, Allowed.of(bool, "true or false"))
    # under the progress release, its hold before a test release lasts min_active_steps / w, w the share of
    # the robot's motion its own command accounted for (1 - the blend weight the policy got, read off
    # the executed motion, its command and the policy's proposal at resist_rate), at most ten times as long.
    # source: the crossover model's compensation (McRuer & Jex 1967; the compensate block: a person puts in
    # what the controlled system takes away from its command, up to MAX_COMPENSATION) applied to the time it
    # keeps its hand on, not only its gain; a person's sense of agency falls with the automation's share of
    # the outcome (Berberian et al. 2012), and reliance needs the automation seen doing the work itself
    # (Lee & See 2004), so progress its discounted command did not make does not end its hold early.
    # The 1 / w form and the tenfold cap are choices (a cap of 4-20x is as plausible; not a decision-map
    # axis). At full authority (Takeover while it steers, teleoperation) it is the hold it had; False: the
    # operator before it
    authority_hold: bool = param(False, Allowed.of(bool, "true or false"))
    # progress release: renewed trouble ends a test only once its hand is off (delay_steps in); False: before it
    # source: a supervisor judges automation once its own input has left the loop (Sheridan 1992); the wait is
    # delay_steps, the population's reaction time, no new number
    trouble_once_off: bool = param(False, Allowed.of(bool, "true or false"))


@struct.dataclass
class ComposableState:
    phase: Phase
    trigger: m.TriggerState
    jerk: m.MinJerkState
    ou: jax.Array
    corrupted: jax.Array
    previous: jax.Array     # (7,) the command issued last step (what a laggy operator repeats)
    delay: m.DelayState
    percept_bias: jax.Array  # (n_objects, 3) this episode's camera estimate bias
    submove: m.SubmovementState
    resisted: jax.Array      # EMA of the share of its commands the robot did not carry out
    delivered: jax.Array     # (7,) the command that reached the robot last step (after the delay)
    alignment: jax.Array     # (3,) this stage's offset taken from the robot (the accepts_* fields)
    proposal: jax.Array      # (7,) the policy's proposal last step (what the blend mixed with its command)
    authority: jax.Array     # (2,) the least-squares terms of its command's share of the motion (authority_hold)


def validate(params: ComposableParams) -> ComposableParams:
    """Raise a one-line UserError naming the first bad field (any element of a batch); else return."""
    check_fields(params, "operator")
    if np.any(np.asarray(params.off_threshold) > np.asarray(params.on_threshold)):
        raise UserError("operator.off_threshold: must be <= operator.on_threshold (hysteresis)")
    return params


def choice_code(field: str, value) -> int:
    """The code of a choice given by name (or already as its code), refusing unknown names."""
    names = CHOICES[field]
    if isinstance(value, str):
        if value not in code[field]:
            raise UserError(f"operator.{field}: unknown choice {value!r}; choose one of {', '.join(names)}")
        return code[field][value]
    return value


def refuse_unknown(overrides: dict, allowed) -> None:
    for k in overrides:
        if k not in allowed:
            raise UserError(f"operator.{k}: unknown parameter; allowed: {', '.join(sorted(allowed))}")


def composable_params(**overrides) -> ComposableParams:
    """Defaults with ``overrides``; choice fields may be given by name (``interface="keyboard"``).
    Unknown fields or names and out-of-range values raise one-line ValueErrors."""
    refuse_unknown(overrides, {f.name for f in dataclasses.fields(ComposableParams)})
    values = {k: choice_code(k, v) if k in CHOICES else v for k, v in overrides.items()}
    return validate(ComposableParams(**values))


def operator_blocks() -> dict[str, tuple[str, ...]]:
    """The composable operator's blocks by kind (intent, noise, corruption, interface, trigger)."""
    return dict(CHOICES)


def with_choice(params: ComposableParams, field: str, value) -> ComposableParams:
    """``params`` (a single operator or a batch) with one choice forced, e.g. the interface a study
    pairs with a method, keeping every other sampled parameter."""
    c = choice_code(field, value)
    return params.replace(**{field: jnp.full(jnp.shape(getattr(params, field)), c, jnp.int32)})


def canonical(params: ComposableParams) -> ComposableParams:
    """Every leaf as an array of a fixed dtype (int32 codes and counts, bool, float32), so that
    params built in different ways stack into one batch."""
    def cast(f):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        dtype = jnp.bool_ if isinstance(default, bool) else jnp.int32 if isinstance(default, int) else jnp.float32
        return jnp.asarray(getattr(params, f.name), dtype)
    return params.replace(**{f.name: cast(f) for f in dataclasses.fields(ComposableParams)})


def _pick(kind, options):
    """``options[kind]()`` for a choice code ``kind``. A fixed choice (a Python int, a preset's) traces
    its own option alone; a choice given as data traces every option and keeps one, so that it vmaps."""
    if isinstance(kind, int):
        return options[kind]()
    values = [option() for option in options]
    conditions = [kind == i for i in range(len(values))]
    return jax.tree.map(lambda *xs: jnp.select(conditions, xs, xs[0]), *values)


class _Block:
    """A block with memory, run at most once and only if an option needs it: ``(state, output)``.
    A block that did not run keeps its state (``state_or``)."""

    def __init__(self, run):
        self.run, self.out = run, None

    def __call__(self):
        if self.out is None:
            self.out = self.run()
        return self.out

    def state_or(self, old):
        return old if self.out is None else self.out[0]


def moves_along(velocity: jax.Array, leg: jax.Array, speed) -> jax.Array:
    """Whether ``velocity`` goes along ``leg`` faster than ``speed`` (its component on the leg's
    direction); never along a leg of zero length."""
    length = jnp.linalg.norm(leg)
    return (length > 0) & (jnp.dot(velocity, leg) > speed * length)


class ComposableOperator:
    name = "composable"
    Params = ComposableParams

    def __init__(self, scene, fixed_choices: dict[str, str] | None = None, lag: bool = True):
        """``fixed_choices`` (e.g. ``{"noise": "direction"}``) fixes blocks when the operator is built,
        as a preset does: only those blocks are compiled, and the params' codes for them are not read;
        ``lag=False`` leaves the lag block out (``lag_prob`` is not read)."""
        self.scene, self.lag = scene, lag
        self.fixed = {field: choice_code(field, name) for field, name in (fixed_choices or {}).items()}

    def choice(self, p: ComposableParams, field: str):
        """The code of choice ``field``: fixed by the operator (a Python int) or read from ``p``."""
        return self.fixed.get(field, getattr(p, field))

    def init(self, params: ComposableParams, key: jax.Array, obs: Obs, variant: dict | None = None) -> ComposableState:
        """The episode's start; the camera estimate's per-episode bias is drawn here from ``key``
        (zero without a key, or where the preset fixes the true state)."""
        n_objects = obs.objects.shape[0]
        bias = jnp.zeros((n_objects, 3))
        if key is not None and self.fixed.get("perception") != code["perception"]["true"]:
            bias = m.view_error(jax.random.fold_in(key, 5), (n_objects,), params.depth_bias_m, params.lateral_bias_m,
                                jnp.asarray(params.view_axis))
        return ComposableState(phase=Phase.start(), trigger=m.trigger_init(), jerk=m.min_jerk_init(),
                               ou=m.ou_init(), corrupted=m.markov_init(), previous=jnp.zeros(7),
                               delay=m.delay_init(7), percept_bias=bias, submove=m.submovement_init(),
                               resisted=jnp.float32(0.0), delivered=jnp.zeros(7), alignment=jnp.zeros(3),
                               proposal=jnp.zeros(7), authority=jnp.zeros(2))

    def perceive(self, p: ComposableParams, state: ComposableState, obs: Obs, key) -> tuple:
        """Where the operator believes the objects are, and the offset from a subgoal it cannot
        resolve: the truth (and 0), or its camera estimate (and ``judge_sigmas`` times the estimate's
        error std at the object it believes nearest the gripper)."""
        def camera():
            axis = jnp.asarray(p.view_axis)
            estimate = m.camera_estimate(obs.objects, obs.tcp_pos, state.percept_bias, p.percept_noise_m, axis,
                                         p.near_sight_m, p.near_error, key)
            std = jnp.sqrt(p.depth_bias_m**2 + 2 * p.lateral_bias_m**2 + p.percept_noise_m**2)
            nearest = jnp.min(m.near_factor(estimate, obs.tcp_pos, p.near_sight_m, p.near_error))
            return estimate, p.judge_sigmas * std * nearest
        return _pick(self.choice(p, "perception"), [lambda: (obs.objects, jnp.float32(0.0)), camera])

    def intent(self, p: ComposableParams, state: ComposableState, obs: Obs, variant: dict, stage, key=None,
               last_action=None):
        """The subgoal machine on what the operator perceives, and the command the trigger judges the
        watched motion against (the noise-free command, except for Fitts submovements, which are
        judged by the direction to the subgoal): (phase, target, min-jerk block, judged, tolerance,
        alignment)."""
        objects, tolerance = self.perceive(p, state, obs, key)
        row, follow = stage_row(variant["task"], stage), state.phase.follow(stage)
        alignment = jnp.where(state.phase.stage == stage, state.alignment, 0.0)  # a new stage: its own eyes
        phase, target, grip = self.scene.expert(follow, obs, objects + alignment, row)
        watched = jnp.zeros(3) if last_action is None else last_action[:3]
        phase, target, grip, alignment = self.take_robot_alignment(
            p, state, obs, objects, row, follow, (phase, target, grip), alignment, tolerance, watched)
        min_jerk = _Block(lambda: m.min_jerk_intent(state.jerk, target, obs.tcp_pos, p.gain, p.speed, p.jerk_jump,
                                                    self.scene.ctrl_dt))
        v = _pick(self.choice(p, "intent"), [
            lambda: m.proportional_intent(target, obs.tcp_pos, p.gain, p.speed), lambda: min_jerk()[1],
            lambda: m.judged_intent(target, obs.tcp_pos, p.gain, p.speed, tolerance)])
        return phase, target, min_jerk, jnp.concatenate([v, jnp.zeros(3), grip[None]]), tolerance, alignment

    def take_robot_alignment(self, p, state, obs, objects, row, follow, planned, alignment, tolerance, watched):
        """While it watches (not steering, not teleoperating), a robot within ``tolerance`` of the waypoint
        is where the operator would have put it, when it has stopped there (``accepts_unresolved_offset``)
        or when it goes on along the leg the plan takes next (``accepts_offset_in_passing``): the offset
        joins this stage's alignment and the machine is run again on it, so its plan moves on where the
        robot's does. The next leg is the one from the robot to the waypoint the machine, moved to the
        robot, places next. Only at a waypoint placed from the objects: one straight above or below the
        gripper (a climb, a lift, a retreat) is placed from the gripper itself, and the robot's offset
        from it says nothing about the objects. Where two legs run the same way (down to a button, then
        pressing it), a robot still on the first counts as going on, up to ``tolerance`` early.

        While it steers under shared control (engaged, not in a test release, not teleoperating), a
        robot within ``tolerance`` of the waypoint counts as there when the machine, moved to the robot,
        goes on to its next phase (``accepts_offset_while_steering``): where reaching the waypoint would
        not move the plan on (a press or a grasp under way, fingers still open above a handle) the plan is left
        where it is, so the operator's hand never stops at a target moved onto the robot."""
        phase, target, grip = planned
        hands_on = state.trigger.active & (state.trigger.test_steps == 0)
        watching = ~(hands_on | p.always_active | (self.choice(p, "trigger") == code["trigger"]["always"]))
        steering = hands_on & ~p.always_active
        stopped = jnp.linalg.norm(watched) <= p.stall_speed
        offset = obs.tcp_pos - target
        near = (jnp.linalg.norm(offset) <= tolerance) & (jnp.linalg.norm(offset) > 0)
        moved = alignment + offset
        phase2, target2, grip2 = self.scene.expert(follow, obs, objects + moved, row)
        going_on = moves_along(watched, target2 - obs.tcp_pos, p.stall_speed)
        follows_objects = jnp.any(target[:2] != obs.tcp_pos[:2])
        seen_there = (p.accepts_unresolved_offset & stopped) | (p.accepts_offset_in_passing & going_on)
        reached_steering = p.accepts_offset_while_steering & (phase2.phase != phase.phase)
        take = ((watching & seen_there) | (steering & reached_steering)) & near & follows_objects
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(take, x, y), a, b)
        return (*pick((phase2, target2, grip2), (phase, target, grip)), jnp.where(take, moved, alignment))

    def act(self, params: ComposableParams, state: ComposableState, obs: Obs, a_policy: jax.Array,
            key: jax.Array, variant: dict, stage, last_action: jax.Array | None = None):
        p = params
        last_action = a_policy if last_action is None else last_action
        # The direction noise draws from ``key`` itself (the stream of the fixed-structure operator
        # the goal-directed preset replaced, so its results did not change); every other block gets
        # its own independent stream.
        k_ou, k_gauss, k_corrupt, k_markov, k_lag = jax.random.split(jax.random.fold_in(key, 1), 5)
        k_percept, k_motor, k_sdn = jax.random.split(jax.random.fold_in(key, 2), 3)
        phase, target, min_jerk, judged, tolerance, alignment = self.intent(p, state, obs, variant, stage, k_percept,
                                                                             last_action)

        # When to intervene.
        trigger = self.choice(p, "trigger")
        persistent = trigger == code["trigger"]["persistent"]
        watched = m.watched_action(a_policy, last_action, (trigger == code["trigger"]["executed"]) | persistent)
        still, still_long, can_release = state.trigger.still_steps, True, True
        if not isinstance(trigger, int) or persistent:  # a preset without it compiles none of this
            # while it pushes it judges whether the robot follows its push (a keyboard's staircase is
            # what it pressed for, not the robot going wrong); otherwise against where it would go
            pushing = persistent & state.trigger.active & (jnp.linalg.norm(state.previous[:3]) > 0)
            judged = jnp.where(pushing, state.previous, judged)
            still = m.still_steps(state.trigger.still_steps, watched, p.stall_speed)
            still_long = jnp.logical_not(persistent) | (still > p.stall_patience_steps)
            can_release = jnp.logical_not(persistent) | m.at_rest(state.submove)
        evidence = jnp.where(trigger == code["trigger"]["stall"],
                             m.stall_evidence(judged, watched, p.stall_speed, still_long),
                             m.deviation_evidence(judged, watched, p.stall_speed, still_long))
        force = p.always_active | (trigger == code["trigger"]["always"])
        # When to let go: once the evidence falls (today's rule), or on progress after a test release.
        # ``hands_on``: engaged and not testing (a test release issues nothing while it watches).
        held = state.trigger.replace(still_steps=still)
        # How much of the robot's last motion its own command made; with authority_hold the hold before a
        # test release lasts longer the less it made (exactly min_active_steps at full authority).
        share = m.blend_weight_evidence(state.authority, state.delivered, last_action, state.proposal, p.resist_rate)
        hold_steps = jnp.where(p.authority_hold, m.authority_hold_steps(p.min_active_steps, m.command_authority(share)),
                               p.min_active_steps)

        def progress():
            # A test release comes at the end of a movement: with the hand at rest, in the hand-off
            # region, or where the operator's subgoal machine moved on (it reached the subgoal it
            # steered to, or a stage ended). Fitts submovements chase a moving subgoal for seconds,
            # so the hand alone is seldom at rest while it steers.
            moved_on = (phase.phase != state.phase.phase) | (phase.stage != state.phase.stage)
            near = jnp.linalg.norm(target - obs.tcp_pos) <= p.release_region_m + tolerance
            return m.progress_hysteresis(held, evidence, p.evidence_rate, p.on_threshold, hold_steps,
                                         p.test_release_steps, p.release_speed, p.release_region_m, target,
                                         obs.tcp_pos, tolerance, self.scene.ctrl_dt, p.delay_steps, force,
                                         can_release | near, moved_on, trouble_once_off=p.trouble_once_off)

        trig, active, testing = _pick(self.choice(p, "release"), [
            lambda: (*m.hysteresis(held, evidence, p.evidence_rate, p.on_threshold, p.off_threshold,
                                   p.min_active_steps, force, can_release), jnp.bool_(False)),
            progress])
        hands_on = active & ~testing

        # How much of the command that reached the robot it failed to carry out (what the rule took away).
        resisted = m.resistance(state.delivered, last_action, p.resist_rate, state.resisted)
        resisted = jnp.where(active, resisted, 0.0)  # a fresh intervention starts unresisted

        # What the operator's hand wants: the judged command, or Fitts submovements (planned afresh
        # from where the robot is whenever the operator is idle).
        interface = self.choice(p, "interface")
        throughput = jnp.where(interface == code["interface"]["keyboard"], p.key_throughput, p.throughput)
        submove = _Block(lambda: m.submovement_intent(
            state.submove, target, obs.tcp_pos, gain=p.gain, speed=p.speed, jump=p.jerk_jump, width=p.target_width_m,
            intercept=p.fitts_intercept_s, throughput=throughput, pause_prob=p.pause_prob * (1 - p.adapt * resisted),
            pause_steps=p.pause_steps, restart=~hands_on, dt=self.scene.ctrl_dt, key=k_motor))
        intent = _pick(self.choice(p, "intent"), [lambda: judged, lambda: judged,
                                                  lambda: judged.at[:3].set(submove()[1])])

        # What the operator's hand does: noise, corruption, input device.
        wanted, noise = intent[:3], self.choice(p, "noise")
        drift = _Block(lambda: m.ou_noise(state.ou, wanted, p.ou_std, p.ou_tau, self.scene.ctrl_dt, k_ou))
        v = _pick(noise, [lambda: wanted, lambda: m.direction_noise(wanted, p.dir_noise, p.mag_noise, p.speed, key),
                          lambda: m.gaussian_noise(wanted, p.noise_std, k_gauss), lambda: drift()[1],
                          lambda: m.depth_noise(wanted, p.noise_std, p.depth_std, jnp.asarray(p.view_axis), k_gauss),
                          lambda: m.signal_dependent_noise(wanted, p.sdn_cv, p.sdn_std, k_sdn)])
        # re-capped at ``speed``, but for the direction noise that caps itself
        command = intent.at[:3].set(jnp.where(noise == code["noise"]["direction"], v, m.clip_norm(v, p.speed)))
        saturation = jnp.where(interface == code["interface"]["keyboard"], p.key_speed, p.full_scale)
        command = m.compensate(command, resisted, p.adapt, saturation)
        bursts = _Block(lambda: m.markov_corruption(state.corrupted, command, p.enter_prob, p.leave_prob, p.speed,
                                                    k_markov))
        command = _pick(self.choice(p, "corruption"), [
            lambda: command, lambda: m.random_corruption(command, p.corrupt_prob, p.speed, k_corrupt),
            lambda: bursts()[1]])
        command = _pick(interface, [
            lambda: command, lambda: m.keyboard(command, p.key_speed, p.press_threshold, p.keys_at_once),
            lambda: m.gamepad(command, p.full_scale, p.dead_zone, p.dead_zone_skill)])
        ou, corrupted = drift.state_or(state.ou), bursts.state_or(state.corrupted)

        if self.lag:
            _, command = m.lag(state.previous, command, p.lag_prob, k_lag)
        command = jnp.where(hands_on, command, 0.0)  # idle: exact zeros, so every arbitration rule sees it
        previous = command  # what was issued (0 when idle): at onset a laggy operator may repeat 0
        delay, out = m.delay(state.delay, command, p.delay_steps)
        new = ComposableState(phase=phase, trigger=trig, jerk=min_jerk.state_or(state.jerk), ou=ou,
                              corrupted=corrupted, previous=previous, delay=delay, percept_bias=state.percept_bias,
                              submove=submove.state_or(state.submove), resisted=resisted, delivered=out,
                              alignment=jnp.where(hands_on, 0.0, alignment),  # steering: its own eyes again
                              proposal=a_policy, authority=share)
        return new, out


# The goal-directed preset: the blocks of the defaults (no lag), fixed when the operator is built so
# that only they are compiled, and only their parameters open (so the params agree with the blocks).
GOAL_DIRECTED_CHOICES = {field: CHOICES[field][getattr(ComposableParams(), field)] for field in CHOICES}
GOAL_DIRECTED_FIELDS = ("speed", "gain", "dir_noise", "mag_noise", "delay_steps", "evidence_rate", "on_threshold",
                        "off_threshold", "min_active_steps", "stall_speed", "always_active")


def goal_directed_operator(scene) -> ComposableOperator:
    return ComposableOperator(scene, GOAL_DIRECTED_CHOICES, lag=False)


def goal_directed_params(**overrides) -> ComposableParams:
    """The reference operator: the composable defaults with ``overrides`` of :data:`GOAL_DIRECTED_FIELDS`."""
    refuse_unknown(overrides, GOAL_DIRECTED_FIELDS)
    return composable_params(**overrides)


# The human preset: an operator with the limits of a person at a screen (camera perception,
# Fitts-timed submovements with stop-and-look, signal-dependent noise, watching what the robot
# does); its blocks fixed, the interface left open so that a study can pair a device with a method,
# and the release left open (default "evidence", the rule it always had; "progress": it lets go).
HUMAN_CHOICES = {"perception": "camera", "intent": "fitts", "noise": "signal-dependent", "corruption": "none",
                 "trigger": "persistent"}


def human_defaults() -> dict:
    """The human preset's values: its fixed blocks and its default parameters (read from the paper's
    set-up when asked, not at import)."""
    return {**HUMAN_CHOICES,
            "interface": "gamepad",     # continuous with a dead zone (the paper's Cosine device)
            "delay_steps": 5,           # 250 ms: visual reaction 190 ms (150-300) plus the loop
            # the paper's set-up: its speed cap on both devices, its (unstated) keys held at once
            "key_speed": paper_setup("teleop_speed_cap"),
            "full_scale": paper_setup("teleop_speed_cap"),
            "keys_at_once": paper_setup("keyboard_keys_at_once"),
            # a person sees whether the robot moves, so no push is lost in the dead zone (a choice)
            "dead_zone_skill": 1.0,
            # people adapt to the system they control, fully up to saturation (the crossover model)
            "adapt": 1.0}


HUMAN_FIELDS = tuple(sorted({f.name for f in dataclasses.fields(ComposableParams)} - set(HUMAN_CHOICES) - {"lag_prob"}))


def human_operator(scene) -> ComposableOperator:
    return ComposableOperator(scene, HUMAN_CHOICES, lag=False)


class RestoringOperator(ComposableOperator):
    """The composable operator whose subgoal machine re-checks finished stages: where the current
    stage cannot succeed because an earlier stage's result was undone (the scene's
    :meth:`~saps_mjx.scenes.base.Scene.undone_stage`: the first mug pushed off its plate), it works on
    that stage until it holds again, then returns to the current one. A person watching the task
    sees the whole scene, not only the object in hand, and a goal-directed plan checks its preconditions
    (supervisory control's monitoring of the task state, Sheridan 1992). Whether a finished result still
    holds is read from the true state: a mug off its plate is displaced by more than the camera's
    depth error (a choice)."""

    name = "restoring"

    def intent(self, p: ComposableParams, state: ComposableState, obs: Obs, variant: dict, stage, key=None,
               last_action=None):
        return super().intent(p, state, obs, variant, self.scene.undone_stage(variant, obs, stage), key, last_action)


def restoring_human_operator(scene) -> RestoringOperator:
    """The human preset with the subgoal machine that restores an undone stage."""
    return RestoringOperator(scene, HUMAN_CHOICES, lag=False)


def human_params(**overrides) -> ComposableParams:
    """The human preset's parameters: :func:`human_defaults` with ``overrides`` of :data:`HUMAN_FIELDS`."""
    refuse_unknown(overrides, HUMAN_FIELDS)
    return composable_params(**{**human_defaults(), **overrides})
