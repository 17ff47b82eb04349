"""A person drives one episode at a time: the study's controller, policy and arbitration on the C
engine, with the human's command supplied from outside each control step.

The synthetic operator is swapped for :class:`ExternalOperator`, whose command is a field of its own
state that :class:`PilotEpisode` sets before each step; everything else -- the policy, the method's
arbitration, the end-effector controller, the task and its metrics -- is the study's
:class:`~saps_mjx.controller.Controller`, stepped through the same jitted programs and slot layout
as a batched run (:class:`~saps_mjx.backends.mujoco_backend.EngineRollout`). A pilot episode is
therefore the study's episode (same seed, variant, episode key, initial state) with a person in the
operator's place.

Every step is recorded (:func:`trace_table`) and written as Parquet beside a manifest
(:func:`write_episode`); :func:`replay` sends a trace's recorded commands through a fresh driver and
checks that the executed actions and physics states come out bit for bit the same.

Held browser keys become commands by :func:`keys_to_command` and a gamepad's axes by
:func:`gamepad_to_command` (the paper's speed cap, directions as the camera sees them:
:func:`view_key_map`). A session (:func:`session_plan`) is the list of episodes a person drives: a
practice block, then every method x variant x repeat in a counterbalanced order; :func:`make_app`
is the page that drives it on a websocket from the first episode without a trace, stepping in real
time and streaming frames rendered offscreen (aiohttp, imported there). What the page sends is checked
whole (:func:`page_message`) before any of it acts: a bad message is dropped with a log line, and a
connection whose reader fails is closed with its episode kept as interrupted, never run on unattended.

**Watch and flag** (``watch=True``): the person watches the policy alone (the study's ``policy``
method: the robot is never driven by the person, so no shared-autonomy outcome is recorded) and holds
:data:`FLAG_KEY` (or the pad's A button) while they would step in. :class:`WatchOperator` records
what the operator model judges at each step -- the gripper, the objects and the subgoal of the
scene's expert machine on the true state -- beside the flag, and
:func:`saps_mjx.pilot_traces.watch_thresholds` turns a folder of such traces into the onset and
release thresholds of the releasing operator (``release = "progress"``).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import io
import json
import logging
import pathlib
import re
from collections.abc import Iterable
from typing import Annotated

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from saps_mjx.config_schema import key_text
from saps_mjx.paper_data import paper_setup
from saps_mjx.results import PILOT_TRACE_FORMAT
from saps_mjx.scenes.base import Phase, stage_row
from saps_mjx.study import Study
from saps_mjx.errors import UserError

# ---------------------------------------------------------------------------------- keyboard

# m/s: a held key's speed and the cap on the summed translation, the paper's teleoperation speed cap
# (the keyboard operator's key_speed and the gamepad's full scale use the same entry).
SPEED_CAP = float(paper_setup("teleop_speed_cap"))
# Browser KeyboardEvent.code -> (direction, sign): W/S away from / towards the viewer, D/A to the
# viewer's right / left, Q/E up / down (the planar layout of robosuite's keyboard device, a choice).
# The arrow keys do as W/S/A/D (a first-time participant reaches for them).
MOTION_KEYS = {"KeyW": ("forward", +1.0), "KeyS": ("forward", -1.0), "KeyD": ("right", +1.0),
               "KeyA": ("right", -1.0), "KeyQ": ("up", +1.0), "KeyE": ("up", -1.0),
               "ArrowUp": ("forward", +1.0), "ArrowDown": ("forward", -1.0), "ArrowRight": ("right", +1.0),
               "ArrowLeft": ("right", -1.0)}
# Held: close the gripper (1); released: open (0), the operators' gripper button (blocks.gripper_button).
GRIPPER_KEY = "Space"
KNOWN_KEYS = frozenset(MOTION_KEYS) | {GRIPPER_KEY}
# Watch and flag: held (or the pad's A button) while the person would step in. The gripper key: in a
# watch session no key drives the robot, and one big key is easy to hold and let go of.
FLAG_KEY = GRIPPER_KEY


@dataclasses.dataclass(frozen=True)
class KeyMap:
    """The world directions (unit 3-vectors) of the viewer's forward, right and up."""

    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)
    right: tuple[float, float, float] = (0.0, -1.0, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


WORLD_KEYS = KeyMap()  # a viewer standing at -x looking along +x (no camera to go by)


def view_key_map(model, camera: str | None = None) -> KeyMap:
    """The key map of someone watching through ``camera`` (default the model's first): forward and
    right are the camera's view direction and right-hand side laid flat on the table (world z up)."""
    if camera is None and not model.ncam:
        return WORLD_KEYS
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    x, y, z = data.cam_xmat[model.camera(camera if camera is not None else 0).id].reshape(3, 3).T
    # A MuJoCo camera looks along its -z; looking (nearly) straight down, the image's up is forward.
    ahead = -z if np.linalg.norm(z[:2]) >= np.linalg.norm(y[:2]) else y
    flat = lambda v: tuple(float(c) + 0.0 for c in np.array([v[0], v[1], 0.0]) / np.linalg.norm(v[:2]))  # no -0.0
    return KeyMap(forward=flat(ahead), right=flat(x))


def keys_to_command(held: Iterable[str], key_map: KeyMap = WORLD_KEYS) -> np.ndarray:
    """The 7-D command (linear m/s, angular rad/s, gripper 0..1) of a set of held keys.

    Each motion key adds :data:`SPEED_CAP` along its direction of ``key_map`` (opposite keys cancel);
    the translation's norm is then capped at :data:`SPEED_CAP`, so two keys at once are not faster
    than one. No key turns the end effector (the scenes' tasks keep the start orientation). Keys not
    in :data:`KNOWN_KEYS` are ignored (a browser reports every key).
    """
    held = set(held)
    motion = np.zeros(3, np.float64)
    for code, (direction, sign) in MOTION_KEYS.items():
        if code in held:
            motion += sign * SPEED_CAP * np.asarray(getattr(key_map, direction))
    norm = np.linalg.norm(motion)
    if norm > SPEED_CAP:
        motion *= SPEED_CAP / norm
    grip = 1.0 if GRIPPER_KEY in held else 0.0
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)


# ---------------------------------------------------------------------------------- gamepad

# The browser's "standard" gamepad layout (W3C Gamepad, Standard Gamepad section): axes 0/1 the left
# stick's x (right +) and y (down +), axis 3 the right stick's y (down +); button 0 the bottom face
# button (A), 6/7 the left/right triggers (values 0..1).
LEFT_X, LEFT_Y, RIGHT_Y = 0, 1, 3
BUTTON_A, LEFT_TRIGGER, RIGHT_TRIGGER = 0, 6, 7
# Fraction of full deflection that reads 0: the gamepad interface's default dead zone
# (``ComposableParams.dead_zone`` in operators/composable.py), so a person's pad reads as the synthetic gamepad user's.
DEAD_ZONE = 0.1
# A button counts as held past half its travel (a choice; the A button is digital, 0 or 1, anyway).
BUTTON_HELD = 0.5
MAX_PAD_VALUES = 32  # more axes or buttons than any pad reports: a message beyond it is not a pad


def dead_zoned(deflection: float, dead_zone: float = DEAD_ZONE) -> float:
    """A stick deflection in [-1, 1] with its dead zone removed and the rest rescaled, so the dead
    zone's edge reads 0 and full deflection 1 (as the gamepad interface block does)."""
    d = min(max(float(deflection), -1.0), 1.0)
    return float(np.sign(d)) * max(abs(d) - dead_zone, 0.0) / (1.0 - dead_zone)


def gamepad_to_command(axes, buttons, key_map: KeyMap = WORLD_KEYS) -> np.ndarray:
    """The 7-D command of a gamepad's raw ``axes`` and button ``values`` (browser standard layout):
    left stick right/forward, right stick up/down (or right trigger up, left trigger down), A held
    closes the gripper. Full deflection is :data:`SPEED_CAP` and so is the capped translation, as
    with the keys; a pad reporting fewer axes or buttons reads 0 for the missing ones."""
    at = lambda values, i: float(values[i]) if i < len(values) else 0.0
    right = dead_zoned(at(axes, LEFT_X))
    forward = dead_zoned(-at(axes, LEFT_Y))
    up = dead_zoned(-at(axes, RIGHT_Y) + at(buttons, RIGHT_TRIGGER) - at(buttons, LEFT_TRIGGER))
    motion = SPEED_CAP * (right * np.asarray(key_map.right) + forward * np.asarray(key_map.forward)
                          + up * np.asarray(key_map.up))
    norm = np.linalg.norm(motion)
    if norm > SPEED_CAP:
        motion *= SPEED_CAP / norm
    grip = 1.0 if at(buttons, BUTTON_A) > BUTTON_HELD else 0.0
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)


def combined_command(keys_command: np.ndarray, pad_command: np.ndarray) -> np.ndarray:
    """Keys and pad together: translations add and the sum is capped at :data:`SPEED_CAP` (two
    devices are no faster than one); the gripper closes if either closes it."""
    motion = np.asarray(keys_command[:3], np.float64) + np.asarray(pad_command[:3], np.float64)
    norm = np.linalg.norm(motion)
    if norm > SPEED_CAP:
        motion *= SPEED_CAP / norm
    grip = max(float(keys_command[6]), float(pad_command[6]))
    return np.concatenate([motion, np.zeros(3), [grip]]).astype(np.float32)


# ---------------------------------------------------------------------------------- the operator

@struct.dataclass
class ExternalParams:
    """The external operator has no parameters of its own; ``always_active`` is there because the
    controller sets it for methods that force the operator active (a person's command is as given)."""

    always_active: jax.Array = False


@struct.dataclass
class ExternalState:
    command: jax.Array        # (7,) the person's command for the coming step, set from outside
    policy_action: jax.Array  # (7,) what the policy proposed at the latest step (the operator is shown it)


class ExternalOperator:
    """An operator whose command is read from its own state: whoever steps the controller writes
    :attr:`ExternalState.command` before each step. It also keeps the policy's action it was shown,
    so the driver can record what the policy proposed."""

    def __init__(self, scene):
        self.scene = scene

    def init(self, params, key, obs, variant) -> ExternalState:
        return ExternalState(command=jnp.zeros(7, jnp.float32), policy_action=jnp.zeros(7, jnp.float32))

    def act(self, params, state: ExternalState, obs, a_policy, key, variant, stage, last_action):
        return state.replace(policy_action=jnp.asarray(a_policy, jnp.float32)), state.command


@struct.dataclass
class WatchState(ExternalState):
    phase: Phase = None      # the scene's expert machine, run on the true state as the operator model runs it
    tcp: jax.Array = None    # (3,) where the gripper was when the step began
    objects: jax.Array = None  # (n_objects, 3) where the objects were then
    subgoal: jax.Array = None  # (3,) the expert machine's subgoal then: what the operator would steer to
    grip: jax.Array = None     # its gripper command then (0 open, 1 closed)


class WatchOperator(ExternalOperator):
    """The operator of a watch-and-flag episode: it never commands (its command is zero, and the
    ``policy`` method ignores it anyway) and records, per step, what the operator model would judge
    the robot's motion against: the gripper, the objects and the subgoal of the scene's expert
    machine on the true state (the model's camera perception is left out: the fit asks where the
    person's thresholds lie, not how well they saw)."""

    def init(self, params, key, obs, variant) -> WatchState:
        base = super().init(params, key, obs, variant)
        return WatchState(command=base.command, policy_action=base.policy_action, phase=Phase.start(),
                          tcp=jnp.asarray(obs.tcp_pos, jnp.float32), objects=jnp.asarray(obs.objects, jnp.float32),
                          subgoal=jnp.asarray(obs.tcp_pos, jnp.float32), grip=jnp.float32(0.0))

    def act(self, params, state: WatchState, obs, a_policy, key, variant, stage, last_action):
        phase, target, grip = self.scene.expert(state.phase.follow(stage), obs, obs.objects,
                                                stage_row(variant["task"], stage))
        return (state.replace(policy_action=jnp.asarray(a_policy, jnp.float32), phase=phase,
                              tcp=jnp.asarray(obs.tcp_pos, jnp.float32), objects=jnp.asarray(obs.objects, jnp.float32),
                              subgoal=jnp.asarray(target, jnp.float32), grip=jnp.asarray(grip, jnp.float32)),
                jnp.zeros(7, jnp.float32))


# ---------------------------------------------------------------------------------- the driver

def method_of(study: Study, label: str):
    """The study's method labelled ``label``; a one-line ValueError names the choices."""
    by_label = {m.display: m for m in study.methods}
    if label not in by_label:
        raise UserError(f"method: unknown method {label!r} in study {study.name!r}; "
                        f"choose from {', '.join(by_label)}")
    return by_label[label]


def pilot_study(study: Study, method: str, variant: str, episode: int) -> Study:
    """``study`` narrowed to one method and one variant, with room for ``episode``; validated."""
    from saps_mjx.scenes import get_scene

    spec = method_of(study, method)
    names = [v.name for v in get_scene(study.scene).variants]
    if variant not in names:
        raise UserError(f"variant: scene {study.scene!r} has no variant {variant!r}; choose from {', '.join(names)}")
    if isinstance(episode, bool) or not isinstance(episode, int) or not 0 <= episode < 2**31 - 1:
        raise UserError(f"episode: must be an integer in [0, 2^31 - 1), got {episode!r}")
    return study.replace(methods=(spec,), variants=(variant,), episodes=max(study.episodes, episode + 1)).validated()


@dataclasses.dataclass
class Step:
    """One control step as the person drove it."""

    step: int
    time_s: float                # the step's start, s since the episode began
    command: np.ndarray          # (7,) the person's command (float32)
    active: bool                 # the controller counted the person active (||cmd[:6]|| > eps, episode live)
    alpha: float                 # the executed policy weight
    action: np.ndarray           # (7,) the executed action
    policy_action: np.ndarray    # (7,) what the policy proposed
    stage: int
    done: bool
    success: bool
    diverged: bool
    physics: np.ndarray          # full physics state after the step's control (mjSTATE_FULLPHYSICS)
    # watch and flag only (None otherwise): the person held the flag; the gripper, objects, the
    # expert machine's subgoal and its gripper command when the step began (WatchOperator)
    flag: bool | None = None
    tcp: np.ndarray | None = None
    objects: np.ndarray | None = None
    subgoal: np.ndarray | None = None
    grip: float | None = None


class PilotEpisode:
    """One episode of ``study`` under ``method``, stepped one control step at a time with the human's
    command given to :meth:`step`. Close it (or use ``with``) when done: it holds a thread pool."""

    def __init__(self, study: Study, method: str, variant: str, episode: int, watch: bool = False):
        """``watch``: a watch-and-flag episode (``method`` must be the policy alone; see the module
        docstring), stepped by :meth:`step` with a zero command and the person's ``flag``."""
        from saps_mjx.backends.mujoco_backend import EngineRollout
        from saps_mjx.controller import Controller
        from saps_mjx.grid import build_cells, chunk_specs
        from saps_mjx.setup import set_up_study

        self.given_study = study  # what a trace folder records: every cell of a session is drawn from it
        self.study = pilot_study(study, method, variant, episode)
        if watch and self.study.methods[0].name != "policy":
            raise UserError(f"method: a watch-and-flag episode shows the policy alone; {method!r} is "
                            f"{self.study.methods[0].name!r}")
        self.method, self.variant, self.episode, self.watch = method, variant, episode, watch
        setup = set_up_study(self.study, backend="mujoco")
        self.setup, self.scene = setup, setup.scene
        self.horizon = setup.horizon
        operator = (WatchOperator if watch else ExternalOperator)(setup.scene)
        self.controller = Controller(setup.scene, setup.controller.policy, operator,
                                     max_steps=setup.controller.max_steps)
        cells, _ = build_cells(self.study, setup.scene)
        specs = chunk_specs(cells, self.study.seed, self.study.episodes, 0, 1, self.study.episodes,
                            self.study.population, flat=np.array([episode]))
        specs = specs.replace(operator=ExternalParams(always_active=jnp.zeros(1, bool)))
        # The batched runs' programs and slot layout (its never-used tail slots included), so the
        # numbers are those of a batched run of this episode.
        self.engine = EngineRollout(setup.backend, self.controller, self.horizon)
        self.slots = self.engine.prepare(specs, np.arange(1))
        n = len(self.slots.ids)
        self.buffers = (np.empty((n, self.scene.n_substeps, setup.backend.nstate)),
                        np.empty((n, self.scene.n_substeps, self.scene.model.nsensordata)))
        self.steps: list[Step] = []
        self.warm_up()

    def warm_up(self) -> None:
        """Compile the step and finish programs now (their results are dropped: they are pure), so
        that the first step a person drives is not held up by compilation."""
        p, slots = self.engine.programs, self.slots
        sensors = jnp.asarray(slots.sensors, jnp.float32)
        jax.block_until_ready((p["step"](slots.specs, slots.state, sensors),
                               p["finish"](slots.specs, slots.state, sensors)))

    @property
    def n_steps(self) -> int:
        return int(self.slots.steps[0])

    @property
    def finished(self) -> bool:
        """The episode ended (success, failure, time limit, divergence) or the horizon was reached."""
        return bool(self.slots.done[0]) or self.n_steps >= self.horizon

    @property
    def physics(self) -> np.ndarray:
        """The current full physics state (what a frame shows now)."""
        return np.array(self.slots.physics[0])

    @property
    def tcp_pos(self) -> np.ndarray:
        """Where the end effector is now, as the controller observes it."""
        return np.asarray(self.scene.observe(jnp.asarray(self.slots.sensors[0], jnp.float32)).tcp_pos)

    @property
    def time_left_s(self) -> float:
        limit = min(int(self.slots.specs.variant["time_limit"][0]), self.horizon)
        return max(limit - self.n_steps, 0) * self.scene.ctrl_dt

    def step(self, command, flag: bool | None = None) -> Step:
        """One control step with the person's 7-D ``command``; refused once :attr:`finished`. In a
        watch episode ``flag`` (required) is whether the person holds the flag: the step records it
        with what the operator model judges (:class:`WatchOperator`)."""
        if self.watch != (flag is not None):
            raise UserError("flag: a watch-and-flag episode takes a flag with each step, and only it")
        command = np.asarray(command, np.float32)
        if command.shape != (7,) or not np.isfinite(command).all():
            raise UserError(f"command: must be 7 finite numbers, got {command!r}")
        if self.finished:
            raise UserError("command: the episode has ended; start another")
        slots, p = self.slots, self.engine.programs
        commands = np.zeros((len(slots.ids), 7), np.float32)
        commands[0] = command
        slots.state = slots.state.replace(operator=slots.state.operator.replace(command=jnp.asarray(commands)))
        active_before = int(slots.state.metrics.active_steps[0])
        t = self.n_steps
        slots.state, controls = p["step"](slots.specs, slots.state, jnp.asarray(slots.sensors, jnp.float32))
        slots.steps[0] += 1
        slots.done = np.array(slots.state.metrics.done)
        live = np.zeros(len(slots.ids), bool)
        live[0] = not slots.done[0]
        self.engine.step_live(slots, live, np.asarray(controls, np.float64), self.buffers)
        state = jax.tree.map(lambda x: np.asarray(x[0]), slots.state)
        n_stages = int(slots.specs.variant["n_stages"][0])
        record = Step(step=t, time_s=t * self.scene.ctrl_dt, command=command,
                      active=int(state.metrics.active_steps) > active_before, alpha=float(state.last_alpha),
                      action=np.array(state.last_action, np.float32),
                      policy_action=np.array(state.operator.policy_action, np.float32),
                      stage=int(state.task.stage), done=bool(state.metrics.done),
                      success=bool(state.task.stage >= n_stages) and not bool(state.metrics.diverged),
                      diverged=bool(state.metrics.diverged), physics=self.physics)
        if self.watch:
            op = state.operator
            record = dataclasses.replace(record, flag=bool(flag), tcp=np.array(op.tcp, np.float32),
                                         objects=np.array(op.objects, np.float32),
                                         subgoal=np.array(op.subgoal, np.float32), grip=float(op.grip))
        self.steps.append(record)
        return record

    def result(self) -> dict:
        """The episode's results as a study reports them (success, completion time, intervention...)."""
        out = jax.device_get(self.engine.programs["finish"](self.slots.specs, self.slots.state,
                                                            jnp.asarray(self.slots.sensors, jnp.float32)))
        return {k: np.asarray(v)[0].item() for k, v in out.items()}

    def close(self) -> None:
        """Give back the physics thread pool (again is fine)."""
        if self.setup is not None:
            self.setup.close()
            self.setup = None

    def __enter__(self) -> "PilotEpisode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------- sessions

SESSION_FORMAT = "saps-mjx-pilot-session/1"


@dataclasses.dataclass(frozen=True)
class PlanEntry:
    """One episode of a session: which method and variant, the episode's index in that cell (its
    initial state), its place in the session, whether it is practice, and its round (-1: practice)."""

    index: int
    method: str
    variant: str
    episode: int
    practice: bool
    round: int


def balanced_latin_square(n: int) -> list[list[int]]:
    """A Williams design over ``n`` conditions: rows are orders in which each condition takes each
    position once per ``n`` rows, and each condition follows each other one equally often (once
    over ``n`` rows for even ``n``; for odd ``n`` the square is followed by its mirror, 2n rows)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UserError(f"methods: need at least one, got {n!r}")
    first, low, high = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(c + i) % n for c in first] for i in range(n)]
    return rows + [row[::-1] for row in rows] if n % 2 and n > 1 else rows


def session_plan(methods, variants, repeats: int, practice: int, seed: int, practice_method: str,
                 first_episode: int = 0) -> tuple[PlanEntry, ...]:
    """A session's episodes, drawn before the first: ``practice`` episodes of ``practice_method`` on
    the first variant, then ``repeats`` rounds, each running every method once in the order of the
    next row of a balanced Latin square (methods assigned to its symbols by ``seed``), every variant
    of a method in a seeded shuffled order. Round ``r`` drives episode ``first_episode + r`` of each
    cell, so every method sees the same initial states; practice takes the episodes after them, so
    no measured initial state is practised."""
    import random

    methods, variants = list(methods), list(variants)
    for name, given in (("methods", methods), ("variants", variants)):
        if not given or len(set(given)) != len(given):
            raise UserError(f"{name}: need at least one, each once, got {', '.join(map(str, given)) or 'none'}")
    for name, value in (("repeats", repeats), ("practice", practice)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (1 if name == "repeats" else 0):
            raise UserError(f"{name}: must be an integer >= {1 if name == 'repeats' else 0}, got {value!r}")
    rng = random.Random(seed)  # Python's Mersenne Twister: the same seed, the same plan
    symbols = rng.sample(methods, len(methods))
    square = balanced_latin_square(len(methods))
    entries = [PlanEntry(p, practice_method, variants[0], first_episode + repeats + p, True, -1)
               for p in range(practice)]
    for r in range(repeats):
        for symbol in square[r % len(square)]:
            for variant in rng.sample(variants, len(variants)):
                entries.append(PlanEntry(len(entries), symbols[symbol], variant, first_episode + r, False, r))
    return tuple(entries)


def practice_method_of(labels) -> str:
    """The method a practice block drives: teleoperation where the study has it (no arbitration, so
    the person learns the keys, the view and the arm's speed without a head start on any
    shared-autonomy method), else the first of ``labels``."""
    labels = list(labels)
    return "teleop" if "teleop" in labels else labels[0]


def session_record(study_name: str, plan, settings: dict) -> dict:
    """What ``session.json`` holds: the study, the settings the plan was drawn from, and the plan."""
    return json_ready({"format": SESSION_FORMAT, "study": study_name, **settings,
                       "plan": [dataclasses.asdict(e) for e in plan]})


def read_session(path) -> dict:
    """A ``session.json``, checked to be one; a damaged or foreign file is a one-line ValueError."""
    from saps_mjx.files import read_format_json

    return read_format_json(path, "--out", "pilot session", SESSION_FORMAT)


def plan_of(record: dict) -> tuple[PlanEntry, ...]:
    return tuple(PlanEntry(**e) for e in record["plan"])


def done_entries(folder) -> set[int]:
    """The plan entries of ``folder`` whose episode was driven to its end or stopped by the person
    (an episode cut off by the page going away is driven again on resume)."""
    path = pathlib.Path(folder) / "manifest.json"
    if not path.is_file():
        return set()
    return {int(e["entry"]) for e in read_manifest(path)["episodes"] if e.get("outcome") != "interrupted"}


def next_entry(plan, folder) -> PlanEntry | None:
    """The first entry of ``plan`` without a finished trace in ``folder`` (None: the session is done)."""
    done = done_entries(folder)
    return next((e for e in plan if e.index not in done), None)


# ---------------------------------------------------------------------------------- traces

# 2: a folder holds a session (method and variant per episode), gamepad columns; 1 is refused.
TRACE_FORMAT = PILOT_TRACE_FORMAT
PHYSICS_STATE = "mjSTATE_FULLPHYSICS"


def episode_file(index: int, attempt: int = 1) -> str:
    """The trace file of a session entry's ``attempt``-th drive (an interrupted episode is driven
    again from its start into a file of its own: no trace is ever replaced)."""
    return f"episode-{index:04d}.parquet" if attempt == 1 else f"episode-{index:04d}-{attempt}.parquet"


def write_new_file(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path``, which must not exist yet: the bytes go to a temporary file in the
    same folder, then are hard-linked into place, so the file appears whole or not at all and an
    existing one is never replaced (a one-line ValueError says so)."""
    import os
    import tempfile

    from saps_mjx.files import FILE_MODE

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), FILE_MODE)
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise UserError(f"--out: {path} exists already; a trace is never replaced") from None
    finally:
        os.unlink(tmp)


def trace_table(steps: list[Step], held_keys: list[list[str]] | None = None,
                key_events: list[list[dict]] | None = None, pads: list[tuple] | None = None):
    """The steps as a pyarrow Table, one row per control step (its physics state is the one after the
    step's control); ``held_keys[i]`` are the keys held for step ``i``, ``key_events[i]`` the
    ``{"code", "down", "time_s"}`` presses and releases since the step before, ``time_s`` the episode
    time they arrived at, and ``pads[i]`` the gamepad's raw ``(axes, button values)`` (all empty when
    the command came from elsewhere or no pad was connected)."""
    import pyarrow as pa

    n = len(steps)
    held_keys = held_keys if held_keys is not None else [[] for _ in range(n)]
    key_events = key_events if key_events is not None else [[] for _ in range(n)]
    pads = pads if pads is not None else [((), ()) for _ in range(n)]
    if len(held_keys) != n or len(key_events) != n or len(pads) != n:
        raise UserError(f"held_keys/key_events/pads: one entry per step ({n}), "
                        f"got {len(held_keys)}/{len(key_events)}/{len(pads)}")
    vec = lambda field, dtype: pa.array([np.asarray(getattr(s, field), dtype) for s in steps],
                                        pa.list_(pa.from_numpy_dtype(dtype)))
    event = pa.struct([("code", pa.string()), ("down", pa.bool_()), ("time_s", pa.float64())])
    # a watch-and-flag episode's own columns (WATCH_COLUMNS): the flag and what the operator judges
    watch = {} if not steps or steps[0].flag is None else {
        "flag": pa.array([bool(s.flag) for s in steps], pa.bool_()), "tcp": vec("tcp", np.float32),
        "subgoal": vec("subgoal", np.float32), "grip": pa.array([float(s.grip) for s in steps], pa.float32()),
        "objects": pa.array([np.asarray(s.objects, np.float32).ravel() for s in steps], pa.list_(pa.float32()))}
    return pa.table({
        "step": pa.array([s.step for s in steps], pa.int32()),
        "time_s": pa.array([s.time_s for s in steps], pa.float64()),
        "held_keys": pa.array([sorted(k) for k in held_keys], pa.list_(pa.string())),
        "key_events": pa.array([[{"code": e["code"], "down": bool(e["down"]), "time_s": float(e.get("time_s", 0.0))}
                                 for e in evs] for evs in key_events], pa.list_(event)),
        "gamepad_axes": pa.array([[float(a) for a in axes] for axes, _ in pads], pa.list_(pa.float32())),
        "gamepad_buttons": pa.array([[float(b) for b in buttons] for _, buttons in pads], pa.list_(pa.float32())),
        "command": vec("command", np.float32),
        "active": pa.array([s.active for s in steps], pa.bool_()),
        "alpha": pa.array([s.alpha for s in steps], pa.float32()),
        "action": vec("action", np.float32),
        "policy_action": vec("policy_action", np.float32),
        "stage": pa.array([s.stage for s in steps], pa.int32()),
        "done": pa.array([s.done for s in steps], pa.bool_()),
        "success": pa.array([s.success for s in steps], pa.bool_()),
        "diverged": pa.array([s.diverged for s in steps], pa.bool_()),
        "physics": vec("physics", np.float64),
        **watch,
    })


OUTCOMES = ("ended", "stopped", "interrupted")  # the episode ran out; the person stopped it; the page went away
# A watch-and-flag trace's columns beside the others: the flag, the gripper, the expert machine's
# subgoal (3 each), its gripper command and the objects (n_objects x 3, flattened) when each step began.
WATCH_COLUMNS = ("flag", "tcp", "subgoal", "grip", "objects")
WATCH = "watch"  # a manifest's (and its entries') ``mode`` for watch-and-flag traces; none for driven ones


def manifest_entry(episode: PilotEpisode, file: str, entry: PlanEntry, outcome: str, code: dict | None = None) -> dict:
    """One episode's line in the manifest: its place in the session, its cell, how it ended, its
    results and the code it ran (a replay needs the same): ``code`` as
    :func:`~saps_mjx.run_metadata.code_version` gives it (None: read it now)."""
    from saps_mjx.run_metadata import code_version

    res = episode.result()
    limit_s = min(int(episode.slots.specs.variant["time_limit"][0]), episode.horizon) * episode.scene.ctrl_dt
    head = {"file": file, "entry": entry.index, "method": episode.method, "variant": episode.variant,
            "episode": episode.episode, "practice": entry.practice, "round": entry.round, "outcome": outcome,
            "steps": len(episode.steps), "ended": episode.finished, "time_limit_s": float(limit_s)}
    code = code if code is not None else code_version()
    if episode.watch:  # no shared control, so no shared-autonomy outcome: the policy's own, and the flags
        flags = np.array([bool(s.flag) for s in episode.steps])
        return {**head, "mode": WATCH, "policy_success": bool(res["success"]),
                "flagged_share": float(flags.mean()) if len(flags) else 0.0,
                "flag_onsets": int(np.sum(flags[1:] & ~flags[:-1]) + (flags[:1].sum() if len(flags) else 0)),
                "code": code}
    return {**head, "success": bool(res["success"]), "completion_time_s": float(res["completion_time_s"]),
            "intervention_rate": float(res["intervention_rate"]), "mean_alpha": float(res["mean_alpha"]),
            "code": code}


def session_manifest(episode: PilotEpisode, key_map: KeyMap | None = None) -> dict:
    """What a trace folder records of its episodes' set-up (every episode in it shares this; each
    episode's method and variant are in its own entry), as JSON reads it back."""
    from saps_mjx.run_metadata import versions

    study = episode.given_study
    return json_ready({
        "format": TRACE_FORMAT, "scene": study.scene, "study": study.name, "seed": study.seed,
        "ctrl_dt": episode.scene.ctrl_dt,
        "physics_state": PHYSICS_STATE,
        "physics_size": int(mujoco.mj_stateSize(episode.scene.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)),
        "speed_cap_m_s": SPEED_CAP, "motion_keys": MOTION_KEYS, "gripper_key": GRIPPER_KEY,
        "gamepad": {"left_x": LEFT_X, "left_y": LEFT_Y, "right_y": RIGHT_Y, "button_a": BUTTON_A,
                    "left_trigger": LEFT_TRIGGER, "right_trigger": RIGHT_TRIGGER, "dead_zone": DEAD_ZONE},
        "key_map": dataclasses.asdict(key_map) if key_map is not None else None,
        "config": study.to_dict(), "versions": versions(),
        **({"mode": WATCH} if episode.watch else {}), "episodes": []})


def json_ready(obj):
    """``obj`` as JSON reads it back (tuples as lists), so a stored config compares equal to a fresh one."""
    return json.loads(json.dumps(obj, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)))


def write_episode(folder, episode: PilotEpisode, held_keys=None, key_events=None,
                  key_map: KeyMap | None = None, pads=None, entry: PlanEntry | None = None,
                  outcome: str = "ended", code: dict | None = None) -> pathlib.Path:
    """Write ``episode``'s steps as ``folder/episode-NNNN.parquet`` (NNNN its ``entry``'s place in
    the session; without one, a one-episode entry numbered by the episode; a drive again of an
    interrupted entry gets ``episode-NNNN-K.parquet``, its K-th) and list it in
    ``folder/manifest.json``. The trace file is created exclusively (never replaced) and the manifest
    atomically. A folder holds one session: another study, seed, key map, configuration or versions
    is refused, and so are an entry as another cell and an entry already driven to its end or
    stopped. ``key_map`` is how held keys became commands (None: they came otherwise); ``code`` the
    code version to record (None: read now; a server reads it once, as git in a checkout is slow and
    takes its index lock)."""
    from saps_mjx.files import parquet_bytes, write_json

    if outcome not in OUTCOMES:
        raise UserError(f"outcome: one of {', '.join(OUTCOMES)}, got {outcome!r}")
    entry = entry if entry is not None else PlanEntry(episode.episode, episode.method, episode.variant,
                                                      episode.episode, False, 0)
    folder = pathlib.Path(folder)
    fresh = session_manifest(episode, key_map)
    path = folder / "manifest.json"
    manifest = read_manifest(path) if path.is_file() else fresh
    for field in ("format", "study", "seed", "key_map", "config", "versions", "mode"):
        if manifest.get(field) != fresh.get(field):
            shown = f" ({manifest.get(field)!r})" if field in ("study", "seed") else ""
            raise UserError(f"--out: {folder} holds traces of another {field}{shown}; choose another folder")
    before = [e for e in manifest["episodes"] if int(e["entry"]) == entry.index]
    for e in before:
        if (e["method"], e["variant"], e["episode"]) != (episode.method, episode.variant, episode.episode):
            raise UserError(f"--out: {folder}/{e['file']} is episode {e['episode']} of {e['method']} on "
                            f"{e['variant']}; choose another folder")
        if e.get("outcome") != "interrupted":
            raise UserError(f"--out: {folder}/{e['file']} holds entry {entry.index} of the session, "
                            f"{e.get('outcome')}; a trace is never replaced")
    name = episode_file(entry.index, len(before) + 1)
    write_new_file(folder / name, parquet_bytes(trace_table(episode.steps, held_keys, key_events, pads)))
    manifest["episodes"] = manifest["episodes"] + [manifest_entry(episode, name, entry, outcome, code)]
    manifest["written_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    write_json(path, manifest)
    return folder / name


def read_manifest(path: pathlib.Path) -> dict:
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"manifest: {path} is damaged (not JSON: {exc})") from None
    if isinstance(manifest, dict) and manifest.get("format") == "saps-mjx pilot trace 1":
        raise UserError(f"manifest: {path} is a pilot trace of format 1 (one method per folder); this "
                        f"saps-mjx reads {TRACE_FORMAT!r} only: replay it with the version that wrote it")
    if not isinstance(manifest, dict) or manifest.get("format") != TRACE_FORMAT:
        raise UserError(f"manifest: {path} is not a pilot trace manifest ({TRACE_FORMAT!r})")
    return manifest


def read_trace(path) -> tuple[dict, dict, dict]:
    """(the folder's manifest, this episode's entry in it, the trace's columns as numpy arrays)."""
    import pyarrow.parquet as pq

    path = pathlib.Path(path)
    manifest_path = path.parent / "manifest.json"
    if not path.is_file():
        raise UserError(f"--replay: no such trace file {str(path)!r}")
    if not manifest_path.is_file():
        raise UserError(f"--replay: no manifest.json beside {str(path)!r}")
    try:
        manifest = read_manifest(manifest_path)
    except ValueError as exc:
        raise UserError(f"--replay: {str(exc).removeprefix('manifest: ')}") from None
    entry = next((e for e in manifest["episodes"] if e["file"] == path.name), None)
    if entry is None:
        raise UserError(f"--replay: {manifest_path} does not list {path.name}")
    table = pq.read_table(path)
    columns = {name: table.column(name).to_pylist()
               for name in ("held_keys", "key_events", "gamepad_axes", "gamepad_buttons")}
    for name in ("command", "action", "policy_action", "physics"):
        columns[name] = np.array(table.column(name).to_pylist(), np.float64 if name == "physics" else np.float32)
    for name in ("step", "time_s", "active", "alpha", "stage", "done", "success", "diverged"):
        columns[name] = table.column(name).to_numpy()
    return manifest, entry, columns


@dataclasses.dataclass
class ReplayResult:
    matched: bool
    steps: int
    first_mismatch: int | None  # the first step whose action or physics differs (None: all equal)
    what: str                    # "action", "physics", "length" or ""


def study_from_config(config: dict) -> Study:
    """The study a manifest's ``config`` (``Study.to_dict()`` as JSON holds it) describes, validated."""
    from saps_mjx.study import MethodSpec

    fields = dict(config)
    fields["methods"] = tuple(MethodSpec(**m) for m in fields["methods"])
    for name in ("variants", "calibrated"):
        if fields.get(name) is not None:
            fields[name] = tuple(fields[name])
    return Study(**fields).validated()


def replay(path) -> ReplayResult:
    """Drive a fresh episode of the trace's study with its recorded commands; compare the executed
    actions and physics states with the recorded ones, bit for bit."""
    manifest, entry, columns = read_trace(path)
    try:
        study = study_from_config(manifest["config"])
    except (TypeError, KeyError, ValueError) as exc:
        raise UserError(f"--replay: the manifest's study configuration does not load ({exc})") from None
    with PilotEpisode(study, entry["method"], entry["variant"], int(entry["episode"])) as episode:
        for i, command in enumerate(columns["command"]):
            if episode.finished:
                return ReplayResult(False, i, i, "length")
            s = episode.step(command)
            if not np.array_equal(s.action, columns["action"][i]):
                return ReplayResult(False, i + 1, i, "action")
            if not np.array_equal(s.physics, columns["physics"][i]):
                return ReplayResult(False, i + 1, i, "physics")
    return ReplayResult(True, len(columns["command"]), None, "")


# ---------------------------------------------------------------------------------- the web page

# JPEG quality of the streamed frames (a choice: small enough for 20 frames/s on a local socket).
JPEG_QUALITY = 80



# ---------------------------------------------------------------------------------- what the page sends

log = logging.getLogger(__name__)

# A choice: the page's largest message (its seven keys held, their events, a 32-value pad) is under 2 KiB.
MAX_MESSAGE_BYTES = 64 * 1024
# A choice: the page's messages nest 3 deep (an event in the events list); deeper ones are refused unparsed.
MAX_DEPTH = 8
# A choice: more keys than the page has (7), held or pressed in one message.
MAX_KEYS = 16
# A choice: longer than any KeyboardEvent.code name (the longest standard ones have about 20 characters).
MAX_CODE = 32

Code = Annotated[str, Field(max_length=MAX_CODE)]
PadValue = Annotated[float, Field(allow_inf_nan=False)]


class Shape(BaseModel):
    # strict: JSON's own types only (no "1" for 1, no 1 for true); nothing beyond the named fields
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class KeyEvent(Shape):
    code: Code  # a key the page does not know is dropped later, as a held one is (a browser reports every key)
    down: bool


class PadState(Shape):
    axes: Annotated[list[PadValue], Field(max_length=MAX_PAD_VALUES)]
    buttons: Annotated[list[PadValue], Field(max_length=MAX_PAD_VALUES)]


class PageMessage(Shape):
    """One message of the page, every field optional: one left out is not said (``held`` and ``pad``
    keep what the last message said); ``pad`` null says the pad went away."""

    held: Annotated[list[Code], Field(max_length=MAX_KEYS)] = []
    events: Annotated[list[KeyEvent], Field(max_length=MAX_KEYS)] = []
    pad: PadState | None = None
    stop: bool = False
    next: bool = False
    start: bool = False


class BadMessage(ValueError):
    """A page message that is none of :class:`PageMessage`'s shapes; the text says what was wrong."""


# A bracket, or a JSON string (escapes included) that may run to the end unclosed: every match
# succeeds where it starts, so one pass finds them all (a pattern that must see the closing quote
# would rescan the rest of the text from every quote of an unclosed string).
TOKENS = re.compile(r'[\[\]{}]|"[^"\\]*(?:\\.[^"\\]*)*"?', re.DOTALL)


def nesting_depth(text: str) -> int:
    """How deep ``text``'s arrays and objects nest (brackets inside strings do not count), found by
    one scan, without parsing."""
    depth = deepest = 0
    for token in TOKENS.finditer(text):
        if token.group() in ("[", "{"):
            depth += 1
            deepest = max(deepest, depth)
        elif token.group() in ("]", "}"):
            depth -= 1
    return deepest


def page_message(data) -> PageMessage:
    """A websocket frame's data as a :class:`PageMessage`; anything else is a one-line
    :class:`BadMessage`. Size and depth are checked before parsing, so no message makes the parser
    hold it all or recurse without bound."""
    if not isinstance(data, str):
        raise BadMessage("message: a binary frame; the page sends JSON text")
    size = len(data.encode("utf-8", "surrogatepass"))
    if size > MAX_MESSAGE_BYTES:
        raise BadMessage(f"message: {size} bytes; at most {MAX_MESSAGE_BYTES}")
    depth = nesting_depth(data)
    if depth > MAX_DEPTH:
        raise BadMessage(f"message: nested {depth} deep; at most {MAX_DEPTH}")
    try:
        return PageMessage.model_validate_json(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where, got = ".".join(map(key_text, error["loc"])), ascii(error["input"])
        if not where:  # the message as a whole: not JSON, or not an object
            raise BadMessage(f"message: {error['msg']}") from None
        if error["type"] == "extra_forbidden":
            shape = {"events": KeyEvent, "pad": PadState}.get(error["loc"][0]) if len(error["loc"]) > 1 else None
            raise BadMessage(f"{where}: no such field; the fields are "
                             f"{', '.join(shape.model_fields if shape else PageMessage.model_fields)}") from None
        raise BadMessage(f"{where}: {error['msg']}, got {got if len(got) <= 40 else got[:37] + '...'}") from None


def pad_of(pad: PadState | None) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """A checked pad's ``(axes, button values)`` clipped to [-1, 1] and [0, 1]; no pad: nothing held."""
    if pad is None:
        return (), ()
    return tuple(min(max(x, -1.0), 1.0) for x in pad.axes), tuple(min(max(x, 0.0), 1.0) for x in pad.buttons)


class HeldKeys:
    """What the browser last said: the held keys and gamepad, the presses and releases since the last
    step (stamped with the episode time they arrived at), and whether it asked to stop or go on."""

    def __init__(self):
        self.held: set[str] = set()
        self.pad: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())  # no pad: nothing held
        self.events: list[dict] = []
        self.stop = False
        self.next = None   # asyncio.Events, made inside the running loop: the page asked for the next
        self.start = None  # episode / to start the one it shows

    def update(self, message: PageMessage, now_s: float) -> None:
        """Fold in one checked message; keys the page does not know are ignored."""
        said = message.model_fields_set
        if "held" in said:
            self.held = {k for k in message.held if k in KNOWN_KEYS}
        if "pad" in said:
            self.pad = pad_of(message.pad)
        self.events += [{"code": e.code, "down": e.down, "time_s": now_s}
                        for e in message.events if e.code in KNOWN_KEYS]
        self.stop |= message.stop
        if message.next and self.next is not None:
            self.next.set()
        if message.start and self.start is not None:
            self.start.set()

    def take(self) -> tuple[list[str], list[dict], tuple]:
        """(held keys, events since the last take, the pad's axes and buttons) for the coming step."""
        events, self.events = self.events, []
        return sorted(self.held), events, self.pad


def jpeg(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def step_status(episode: PilotEpisode, s: Step, entry: PlanEntry, n_entries: int, poses=None) -> dict:
    """What the page shows beside the view after a step (``position`` counts the session from 1);
    a watch episode's also says so and whether the flag is held; ``poses`` (:class:`PoseReader`), the
    bodies' poses and the gripper's place for a view drawn in the browser."""
    status = {"type": "step", "episode": episode.episode, "position": entry.index + 1, "of": n_entries,
              "practice": entry.practice, "method": episode.method, "step": s.step,
              "alpha": s.alpha, "active": s.active, "stage": s.stage, "time_left_s": episode.time_left_s,
              "instruction": episode.scene.description}
    if poses is not None:
        status.update(poses.of(s.physics))
    return {**status, "watch": True, "flag": bool(s.flag)} if episode.watch else status


def ready_message(episode: PilotEpisode, entry: PlanEntry, n_entries: int, countdown_s: int) -> dict:
    """What the start screen of an episode says: its place in the session, the task, what counts as
    success and how long there is, whether the person drives (and whether anything helps them) or
    watches, and how long the countdown before the clock runs is."""
    limit_s = min(int(episode.slots.specs.variant["time_limit"][0]), episode.horizon) * episode.scene.ctrl_dt
    n_stages = int(episode.slots.specs.variant["n_stages"][0])
    spec = episode.study.methods[0]
    helped = not episode.watch and spec.name != "teleop"
    return {"type": "ready", "episode": episode.episode, "position": entry.index + 1, "of": n_entries,
            "practice": entry.practice, "watch": episode.watch, "helped": helped,
            "instruction": episode.scene.description, "stages": n_stages, "time_limit_s": float(limit_s),
            "success": f"Success is the task done within {limit_s:.3g} s: {episode.scene.description}. "
                       f"The episode ends as soon as it is done.", "countdown_s": countdown_s}


# The geom types a browser draws, by MuJoCo's mjtGeom number (a height field is left out: no scene has one).
GEOM_SHAPES = {0: "plane", 2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box", 7: "mesh"}
# MuJoCo shows geom groups 0-2 by default (mjvOption.geomgroup); the others hold collision-only shapes.
SHOWN_GROUPS = 3
POSE_DIGITS = 5  # decimals of a sent pose: 10 um and 1e-5 of a quaternion, below a pixel of the view


def scene_message(model, camera: str | None = None) -> dict:
    """The scene a browser draws, sent once: every shown geom with its body, shape, size, colour and
    pose in its body, meshes' vertices and faces, and the camera the key map goes by (its place,
    view direction, up and vertical field of view)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geoms = []
    for g in range(model.ngeom):
        shape = GEOM_SHAPES.get(int(model.geom_type[g]))
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
        if shape is None or model.geom_group[g] >= SHOWN_GROUPS or rgba[3] == 0:
            continue
        geom = {"body": int(model.geom_bodyid[g]), "shape": shape, "size": model.geom_size[g].tolist(),
                "pos": model.geom_pos[g].tolist(), "quat": model.geom_quat[g].tolist(), "rgba": rgba.tolist()}
        if shape == "mesh":
            m = int(model.geom_dataid[g])
            vert, face = model.mesh_vertadr[m], model.mesh_faceadr[m]
            geom["vertices"] = model.mesh_vert[vert:vert + model.mesh_vertnum[m]].ravel().tolist()
            geom["faces"] = model.mesh_face[face:face + model.mesh_facenum[m]].ravel().tolist()
        geoms.append(geom)
    if camera is None and not model.ncam:  # a viewer at -x looking along +x and down, as WORLD_KEYS has it
        view = {"pos": [-1.2, 0.0, 1.0], "forward": [1.0, 0.0, -0.6], "up": [0.0, 0.0, 1.0],
                "fovy": float(model.vis.global_.fovy)}
    else:
        c = model.camera(camera if camera is not None else 0).id
        x, y, z = data.cam_xmat[c].reshape(3, 3).T  # a MuJoCo camera looks along its -z, its up is +y
        view = {"pos": data.cam_xpos[c].tolist(), "forward": (-z).tolist(), "up": y.tolist(),
                "fovy": float(model.cam_fovy[c])}
    return {"type": "scene", "nbody": int(model.nbody), "geoms": geoms, "camera": view}


class PoseReader:
    """The bodies' world poses of a physics state, for a view drawn in the browser: positions and
    quaternions (w, x, y, z), and the gripper's place (the model's ``tcp`` site, else its last body)."""

    def __init__(self, model):
        self.model, self.data = model, mujoco.MjData(model)
        self.tcp = model.site("tcp").id if "tcp" in {model.site(i).name for i in range(model.nsite)} else None

    def of(self, physics: np.ndarray) -> dict:
        mujoco.mj_setState(self.model, self.data, np.asarray(physics, np.float64), mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_kinematics(self.model, self.data)
        poses = np.concatenate([self.data.xpos, self.data.xquat], axis=1).round(POSE_DIGITS)
        tcp = self.data.site_xpos[self.tcp] if self.tcp is not None else self.data.xpos[-1]
        return {"poses": poses.ravel().tolist(), "tcp": tcp.round(POSE_DIGITS).tolist()}


def flag_held(held, pad) -> bool:
    """Watch and flag: whether the person holds the flag (:data:`FLAG_KEY`, or the pad's A button)."""
    _, buttons = pad
    return FLAG_KEY in held or (len(buttons) > BUTTON_A and buttons[BUTTON_A] > BUTTON_HELD)


class FrameStream:
    """Frames rendered on one worker thread of their own (a GL context belongs to the thread that
    made it), one at a time: while a frame is being made, newer steps wait for the next free turn
    rather than queueing, so a slow renderer lowers the frame rate and never the control rate."""

    def __init__(self, model, width: int, height: int, camera: str | None):
        from concurrent.futures import ThreadPoolExecutor

        from saps_mjx.render import FrameRenderer

        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pilot-frames")
        self.renderer = self.pool.submit(FrameRenderer, model, width, height, camera).result()
        self.pending = None  # the frame being made (an asyncio future), if any

    @property
    def free(self) -> bool:
        return self.pending is None or self.pending.done()

    def jpeg_of(self, physics: np.ndarray) -> bytes:
        return jpeg(self.renderer.frame(physics))

    def start(self, loop, physics: np.ndarray):
        """Start making a frame of ``physics``; its future gives the JPEG."""
        self.pending = loop.run_in_executor(self.pool, self.jpeg_of, np.array(physics))
        return self.pending

    def close(self) -> None:
        self.pool.submit(self.renderer.close).result()
        self.pool.shutdown()


# ---------------------------------------------------------------------------------- who may drive

# The names this machine answers to on its loopback interface; a Host header naming anything else
# is a page of another site reaching this server through a rebound DNS name, and is refused.
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
# Addresses that listen on every interface: the Host a remote browser sends cannot be known, so any
# is taken (the token still guards every page and socket).
EVERY_INTERFACE = frozenset({"0.0.0.0", "::"})
TOKEN_BYTES = 24  # a session token's random bytes (192 bits, more than Jupyter's 24 hex digits)


def new_token() -> str:
    """A fresh session token for the page's address (URL-safe)."""
    import secrets

    return secrets.token_urlsafe(TOKEN_BYTES)


def allowed_hosts(address: str) -> frozenset | None:
    """The host names a request may name when the server listens on ``address`` (None: any)."""
    if address in EVERY_INTERFACE:
        return None
    return LOOPBACK_NAMES | {address.strip("[]").lower()}


def host_name(host: str) -> str:
    """The name in a Host header, without its port: ``[::1]:8765`` -> ``::1``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:host.index("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def refusal(host: str, origin: str | None, given_token: str | None, token: str, hosts: frozenset | None,
            needs_token: bool) -> str | None:
    """Why a request may not reach the session (None: it may): its Host is not this server's, it
    comes from a page of another origin, or (where ``needs_token``) it lacks the session's token.
    A request without an Origin is not a browser page's script (a browser sends one with every
    websocket and cross-origin request), so it rests on the token alone."""
    import hmac

    if hosts is not None and host_name(host) not in hosts:
        return f"Host: {ascii(host)} is not this server; open the address the pilot printed"
    if origin is not None and origin.lower() not in (f"http://{host.lower()}", f"https://{host.lower()}"):
        return f"Origin: {ascii(origin)} is another site; only the pilot's own page may drive it"
    if needs_token and not hmac.compare_digest((given_token or "").encode(), token.encode()):
        return "token: missing or wrong; open the address the pilot printed, token included"
    return None


async def send_json(ws, message: dict) -> bool:
    """Send ``message`` unless the page has gone; False once it has (nobody is there to tell)."""
    if ws.closed:
        return False
    try:
        await ws.send_str(json.dumps(message))
    except ConnectionError:
        return False
    return True


PAGE_FILES = pathlib.Path(__file__).resolve().parent / "pilot_page"
PAGE_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".txt": "text/plain"}


VIEWS = ("3d", "jpeg")  # drawn in the browser from the poses of each step; frames rendered on the server
# s: the countdown between the start button and the clock (a choice: long enough to find the keys again).
COUNTDOWN_S = 3


def make_app(new_episode, plan, out, *, token: str, address: str = "127.0.0.1", view: str = "3d",
             width: int = 320, height: int = 240, camera: str | None = None, realtime: bool = True,
             countdown_s: int = COUNTDOWN_S):
    """The aiohttp application: ``/`` the page, ``/ws`` the socket that drives the entries of ``plan``
    in order from the first without a finished trace in ``out`` (``new_episode(entry) ->
    PilotEpisode``), one step per control period of the scene (as fast as it goes without
    ``realtime``), each written to ``out`` when it ends, is stopped or the page goes away. A watch
    episode (``PilotEpisode(..., watch=True)``) is stepped with a zero command and the flag the page
    holds (:func:`flag_held`): the person watches the policy alone.

    Each episode opens on a start screen (:func:`ready_message`); its first step is taken once the
    page says ``start`` (after its ``countdown_s`` countdown). ``view`` "3d": the scene is sent once
    (:func:`scene_message`) and each step's status carries the bodies' poses, drawn by the page;
    "jpeg": each step is rendered here (``width`` x ``height``, from ``camera``) and sent as a JPEG
    whenever the renderer is free.

    Every request is checked (:func:`refusal`): its Host must be one this server answers to at
    ``address``, a browser's Origin must be the page's own, and the page and the socket need
    ``?token=`` the session's ``token``. One socket drives at a time: another page (a second tab)
    is told so and closed, and leaves the session as it was.

    A socket lives as long as its reader of the page's messages: once the reader is done -- the page
    went away, or it failed -- no further step is taken, the episode is written as interrupted (driven
    again on resume) and the socket is closed."""
    import asyncio

    from aiohttp import WSMsgType, web

    from saps_mjx.run_metadata import code_version

    if view not in VIEWS:
        raise UserError(f"view: one of {', '.join(VIEWS)}, got {view!r}")
    plan = tuple(plan)
    code = code_version()  # once: every episode of this server runs the same code, and git is slow
    hosts = allowed_hosts(address)
    driver = {"reader": None, "gone": None}  # the driving socket's reader, and an event set once it is closed

    @web.middleware
    async def guard(request, handler):
        why = refusal(request.headers.get("Host", ""), request.headers.get("Origin"), request.query.get("token"),
                      token, hosts, needs_token=request.path in ("/", "/ws"))
        if why is not None:
            log.warning("pilot: refused %s %s: %s", request.method, request.path, why)
            return web.Response(status=403, text=why + "\n")
        return await handler(request)

    async def index(request):
        return web.Response(text=(PAGE_FILES / "index.html").read_text(encoding="utf-8"), content_type="text/html",
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})

    async def asset(request):
        name = request.match_info["name"]
        path = PAGE_FILES / name
        if "/" in name or path.suffix not in PAGE_TYPES or not path.is_file():
            raise web.HTTPNotFound()
        return web.Response(body=path.read_bytes(), content_type=PAGE_TYPES[path.suffix])

    async def read(ws, keys: HeldKeys, clock) -> None:
        async for msg in ws:
            if msg.type not in (WSMsgType.TEXT, WSMsgType.BINARY):
                continue  # aiohttp's own (an error is followed by the socket closing)
            try:
                message = page_message(msg.data)
            except BadMessage as exc:
                log.warning("pilot: dropped a message of the page: %s", exc)
                continue
            keys.update(message, clock())

    async def send_frame(ws, frame) -> None:
        data = await frame
        if not ws.closed:
            try:
                await ws.send_bytes(data)
            except ConnectionError:  # the page went away while the frame was made: nobody to show it to
                pass

    async def run_episode(ws, episode: PilotEpisode, entry: PlanEntry, keys: HeldKeys, frames: FrameStream | None,
                          poses: PoseReader | None, key_map: KeyMap, reader, written: dict) -> None:
        """Drive the episode; ``written["outcome"]`` says how it was written (None: no step was taken),
        even where the page's going away cancels the drive."""
        loop = asyncio.get_running_loop()
        held_log, event_log, pad_log, sending = [], [], [], None
        tick = loop.time()
        try:
            # a step only while the reader is there to hear a stop: without it the episode would run on
            # with nobody driving, and be recorded as if someone had
            while not episode.finished and not keys.stop and not ws.closed and not reader.done():
                held, events, pad = keys.take()
                if episode.watch:  # the person never drives: the policy alone, and the flag they hold
                    s = episode.step(np.zeros(7, np.float32), flag=flag_held(held, pad))
                else:
                    s = episode.step(combined_command(keys_to_command(held, key_map),
                                                      gamepad_to_command(*pad, key_map)))
                held_log.append(held)
                event_log.append(events)
                pad_log.append(pad)
                if not await send_json(ws, step_status(episode, s, entry, len(plan), poses)):
                    break  # the page went away: the step it never saw is its last
                if frames is not None and frames.free:
                    sending = asyncio.ensure_future(send_frame(ws, frames.start(loop, episode.physics)))
                # one step per control period; a step that ran late pushes the next ones back rather
                # than being caught up in a burst the person could not react to
                tick = max(tick + episode.scene.ctrl_dt, loop.time()) if realtime else loop.time()
                await asyncio.sleep(max(0.0, tick - loop.time()))
        finally:  # a stopped or abandoned episode is kept too, written first: its steps were driven
            path = outcome = None
            if episode.steps:
                outcome = "ended" if episode.finished else "stopped" if keys.stop else "interrupted"
                path = write_episode(out, episode, held_log, event_log, key_map, pad_log, entry, outcome, code)
            written["outcome"] = outcome
            if sending is not None:
                await sending
        if path is not None and outcome != "interrupted":  # an interrupted one has nobody to tell
            await send_json(ws, {"type": "end", "episode": episode.episode, "trace": path.name,
                                 "position": entry.index + 1, "of": len(plan), "steps": len(episode.steps),
                                 "outcome": outcome, "success": bool(episode.result()["success"]),
                                 **({"watch": True} if episode.watch else {})})

    async def close(ws, reader) -> None:
        """End the socket once its reader is done or the session is; a reader that failed is logged
        and the page told (its episode was written as interrupted: it is driven again)."""
        reader.cancel()
        await asyncio.wait([reader])
        failed = None if reader.cancelled() else reader.exception()
        if failed is not None:
            log.error("pilot: the reader of the page's messages failed (%s: %s); closing its connection, the "
                      "episode in progress is kept as interrupted", type(failed).__name__, failed, exc_info=failed)
            await send_json(ws, {"type": "error", "message": "the server stopped hearing this page, so the "
                                 "episode was paused; reload the page to drive it again from its start"})
        await ws.close()

    async def until(event, reader) -> None:
        """Wait until ``event`` is set or the page's reader is done (the page went away); the wait on
        the event is ended either way, even where the page's going away cancels this one."""
        waiting = asyncio.ensure_future(event.wait())
        try:
            await asyncio.wait([waiting, reader], return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiting.cancel()

    async def refuse_second(request):
        """A page that connects while another drives: told so, and closed; the session is untouched."""
        ws = web.WebSocketResponse()
        await ws.prepare(request)
        log.warning("pilot: refused a second page while another drives the session")
        await send_json(ws, {"type": "refused", "message": "another page (or tab) is driving this session; "
                             "close it to drive here"})
        await ws.close()
        return ws

    async def socket(request):
        while driver["gone"] is not None:  # a page holds the session, or is leaving it
            if driver["reader"] is None or not driver["reader"].done():
                return await refuse_second(request)
            await driver["gone"].wait()  # the last page has gone (a reload): its episode is being written
        gone = driver["gone"] = asyncio.Event()  # claimed before any wait: one page drives
        driver["reader"] = None
        ws = web.WebSocketResponse()
        keys, frames, poses, key_map, episode, entry = HeldKeys(), None, None, None, None, None
        written = {"outcome": None}
        keys.next, keys.start = asyncio.Event(), asyncio.Event()
        try:
            await ws.prepare(request)
        except BaseException:
            gone.set()
            driver["reader"] = driver["gone"] = None
            raise
        reader = driver["reader"] = asyncio.ensure_future(read(ws, keys, lambda: episode.n_steps *
                                                               episode.scene.ctrl_dt if episode is not None else 0.0))
        loop = asyncio.get_running_loop()
        try:
            while not ws.closed and not reader.done():
                entry = next_entry(plan, out)  # read afresh: a reconnected page resumes where traces end
                if entry is None:
                    await send_json(ws, {"type": "done", "of": len(plan)})
                    break
                episode = await loop.run_in_executor(None, new_episode, entry)  # compiles: keep the loop free
                if key_map is None:  # the first episode: every one of a session has the same scene
                    key_map = view_key_map(episode.scene.model, camera)
                    if view == "jpeg":
                        frames = await loop.run_in_executor(None, FrameStream, episode.scene.model, width, height,
                                                            camera)
                    else:
                        poses = PoseReader(episode.scene.model)
                        await send_json(ws, scene_message(episode.scene.model, camera))
                keys.stop = False
                keys.next.clear()
                keys.start.clear()
                ready = ready_message(episode, entry, len(plan), countdown_s)
                await send_json(ws, {**ready, **(poses.of(episode.physics) if poses is not None else {})})
                await until(keys.start, reader)

                written["outcome"] = None
                await run_episode(ws, episode, entry, keys, frames, poses, key_map, reader, written)
                episode.close()
                await until(keys.next, reader)
        finally:
            try:
                await close(ws, reader)
            finally:
                if episode is not None:
                    episode.close()
                if frames is not None:
                    frames.close()
                gone.set()
                driver["reader"] = driver["gone"] = None
                if written["outcome"] == "interrupted":
                    log.info("pilot: the page went away during episode %d of %d; its steps are kept as interrupted "
                             "and it is driven again from its start when a page connects", entry.index + 1, len(plan))
                else:
                    log.info("pilot: the page went away")
        return ws

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", index)
    app.router.add_get("/ws", socket)
    app.router.add_get("/page/{name}", asset)
    return app


class BackgroundServer:
    """An aiohttp app served on ``host``:``port`` (0: a free one) from a thread of its own, for a
    script or a notebook that goes on while the page is open; :meth:`stop` (or ``with``) ends it."""

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0):
        import asyncio
        import threading

        from aiohttp import web

        self.loop = asyncio.new_event_loop()
        self.runner = web.AppRunner(app, access_log=None)
        started = threading.Event()

        def serve():
            asyncio.set_event_loop(self.loop)
            self.loop.run_until_complete(self.runner.setup())
            site = web.TCPSite(self.runner, host, port)
            self.loop.run_until_complete(site.start())
            self.port = site._server.sockets[0].getsockname()[1]
            started.set()
            self.loop.run_forever()

        self.thread = threading.Thread(target=serve, name="pilot-server", daemon=True)
        self.thread.start()
        started.wait()
        self.host = host

    def url(self, path: str = "/", token: str | None = None) -> str:
        return f"http://{self.host}:{self.port}{path}" + (f"?token={token}" if token is not None else "")

    def stop(self) -> None:
        import asyncio

        asyncio.run_coroutine_threadsafe(self.runner.cleanup(), self.loop).result()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join()

    def __enter__(self) -> "BackgroundServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
