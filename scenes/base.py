"""What every scene provides (:class:`Scene`), the data it exchanges, and the scene registry.

A scene is a MuJoCo model plus tasks: how an episode starts (per perturbation variant), what the
agents observe, the expert's subgoal machine (shared by the synthetic operator, who perceives the
truth, and the policy stand-in, who perceives a distorted world), and the success tests. Variants are
data (a pytree of arrays), so all variants of a scene run in one compiled program.

A task is a sequence of *stages* (one placement, one CALVIN subtask, ...). The variant's arrays
describe it (see :func:`variant_params`): ``task`` holds one row per stage (whatever the scene's
expert and success test read: object index, target, skill id), ``n_stages`` how many rows are live,
``stage_limit``/``time_limit`` the per-stage and whole-episode step limits, and the policy stand-in's
view of the world: ``policy_task`` (the training-time binding it follows with probability
``confusion``), ``train_objects`` (where objects were in training; its belief is pulled toward them)
and ``policy_pull`` (a multiplier of that pull).

A new scene subclasses :class:`Scene` (its abstract members are the protocol; ``scenes/pick_place.py``
is the reference one), registers it with ``@register_scene("name")`` and is imported in
``scenes/__init__.py``.
"""

from __future__ import annotations

import abc
import dataclasses
import os
from typing import Any, ClassVar, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

import saps_mjx
from saps_mjx.core.geometry import quat_rotate
from saps_mjx.core.registry import Registry
from saps_mjx.scenes.arm import FINGER_OPEN, START_TCP, TCP_OFFSET, WORKSPACE_HI, WORKSPACE_LO, hand_for_tcp
from saps_mjx.core.errors import UserError

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
JITTER_XY = 0.01   # +- uniform start jitter of every movable object, per axis (m)
JITTER_YAW = 0.1   # +- uniform start yaw jitter of every movable object (rad)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One perturbation of a scene's nominal layout (Python-side metadata and its array params)."""

    name: str
    distance_m: float
    params: dict[str, Any]  # arrays: becomes the variant pytree that vmap maps over
    description: str = ""


@struct.dataclass
class PhysicsInit:
    """An episode's initial physics state, the same for every backend."""

    qpos: jax.Array
    qvel: jax.Array
    mocap_pos: jax.Array
    mocap_quat: jax.Array
    ctrl: jax.Array


@struct.dataclass
class Command:
    """What the controller sends to physics once per control step."""

    mocap_pos: jax.Array
    mocap_quat: jax.Array
    ctrl: jax.Array


@struct.dataclass
class Obs:
    """What both agents and the metrics read from the simulator's sensors."""

    tcp_pos: jax.Array
    tcp_quat: jax.Array
    fingers: jax.Array      # (2,) finger slide positions, 0 = closed, 0.04 = open
    objects: jax.Array      # (n_objects, 3) positions of the movable objects
    object_vels: jax.Array  # (n_objects, 3) their linear velocities
    joints: jax.Array       # (n_joints,) articulated-object joint positions (drawer, slider...); may be empty
    finite: jax.Array       # all sensor values finite


@struct.dataclass
class Phase:
    """The expert's subgoal machine state: discrete phase, a timer, failed attempts, and the stage.

    The timer counts the *control steps* since the phase was entered, whoever runs the machine: the
    operator steps it every control step, a chunking policy only when it plans, every
    ``steps_per_call`` control steps; :meth:`follow` runs the timer on at each call. So a dwell of
    ``GRASP_STEPS`` lasts that many control steps for both (for the policy, rounded up to whole
    chunks).
    """

    phase: jax.Array
    timer: jax.Array
    failures: jax.Array
    stage: jax.Array
    steps_per_call: int = struct.field(pytree_node=False, default=1)  # control steps between calls

    @classmethod
    def start(cls, stage=0, steps_per_call: int = 1):
        return cls(phase=jnp.int32(0), timer=jnp.int32(0), failures=jnp.int32(0), stage=jnp.int32(stage),
                   steps_per_call=int(steps_per_call))

    def follow(self, stage) -> "Phase":
        """The machine as it stands at this call: ``steps_per_call`` control steps later than the
        last one (the timer has run on), or restarted (failures kept) when the task moved on to
        another stage."""
        same = self.stage == stage
        return self.replace(phase=jnp.where(same, self.phase, 0).astype(jnp.int32),
                            timer=jnp.where(same, self.timer + self.steps_per_call, 0).astype(jnp.int32),
                            stage=jnp.asarray(stage, jnp.int32))

    def advance(self, nxt, failed) -> "Phase":
        """The machine's next state: phase ``nxt`` (its timer restarts at 0 when the phase changes),
        one more failure when ``failed``."""
        nxt = jnp.asarray(nxt).astype(jnp.int32)
        timer = jnp.where(nxt == self.phase, self.timer, 0).astype(jnp.int32)
        return self.replace(phase=nxt, timer=timer,
                            failures=(self.failures + jnp.asarray(failed).astype(jnp.int32)).astype(jnp.int32))


@struct.dataclass
class TaskState:
    """Progress through the task's stages; ``memo`` is the scene's own memory for its success tests."""

    stage: jax.Array        # index of the current stage; == n_stages once every stage is done
    stage_start: jax.Array  # control step at which the current stage began
    success_step: jax.Array # step at which the last stage succeeded (-1 until then)
    failed: jax.Array       # ran out of time (per-stage or whole-episode limit)
    memo: Any


def stage_row(task, stage):
    """Row ``stage`` of a task table (clamped to the last row, so a finished task stays indexable)."""
    n = jax.tree.leaves(task)[0].shape[0]
    i = jnp.clip(stage, 0, n - 1)
    return jax.tree.map(lambda x: x[i], task)


def task_init(scene, variant, obs: Obs) -> TaskState:
    return TaskState(stage=jnp.int32(0), stage_start=jnp.int32(0), success_step=jnp.int32(-1),
                     failed=jnp.bool_(False), memo=scene.memo_init(variant, obs))


def task_update(scene, variant, ts: TaskState, obs: Obs, t) -> TaskState:
    """One observation: the current stage may succeed (the next one starts) or run out of time."""
    n_stages = variant["n_stages"]
    running = (ts.stage < n_stages) & ~ts.failed
    done_now = running & scene.stage_success(variant, stage_row(variant["task"], ts.stage), ts.memo, obs)
    stage = ts.stage + done_now.astype(jnp.int32)
    finished = stage >= n_stages
    out_of_time = running & ~done_now & (((t - ts.stage_start) >= variant["stage_limit"])
                                         | (t >= variant["time_limit"]))
    memo = scene.memo_update(variant, ts.memo, obs, done_now & ~finished)
    return TaskState(stage=stage.astype(jnp.int32),
                     stage_start=jnp.where(done_now, t, ts.stage_start).astype(jnp.int32),
                     success_step=jnp.where(done_now & finished, t, ts.success_step).astype(jnp.int32),
                     failed=ts.failed | out_of_time, memo=memo)


def variant_params(task: dict, *, n_stages: int, time_limit: int, train_objects, stage_limit: int | None = None,
                   policy_task: dict | None = None, confusion: float = 0.0, policy_pull: float = 1.0,
                   **extra) -> dict:
    """The array params every scene's variants carry (see the module docstring); ``extra`` is free."""
    as_i = lambda v: np.int32(v)
    return {"task": {k: np.asarray(v) for k, v in task.items()},
            "policy_task": {k: np.asarray(v) for k, v in (policy_task or task).items()},
            "n_stages": as_i(n_stages), "time_limit": as_i(time_limit),
            "stage_limit": as_i(stage_limit if stage_limit is not None else time_limit),
            "train_objects": np.asarray(train_objects, np.float32),
            "confusion": np.float32(confusion), "policy_pull": np.float32(policy_pull),
            **{k: np.asarray(v) for k, v in extra.items()}}


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Name -> slice of ``sensordata`` for every sensor of the model."""
    out = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[model.sensor(i).name] = slice(adr, adr + dim)
    return out


def settled_arm(model: mujoco.MjModel, hand_pos, hand_quat, seconds=2.0, keyframe=0):
    """Joint angles that put the hand at the start pose: let the weld pull the passive arm there."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, keyframe)
    data.mocap_pos[0], data.mocap_quat[0] = hand_pos, hand_quat
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return np.array(data.qpos)


def load_model(path: str) -> mujoco.MjModel:
    """Load an MJCF file with a one-line error that names the file."""
    try:
        return mujoco.MjModel.from_xml_path(path)
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"model file {path}: {first}") from None


def jittered_poses(key: jax.Array, starts: jax.Array):
    """Free-body start poses: ``starts`` (n, 3) plus a uniform xy jitter, and a uniform yaw about z."""
    k_xy, k_yaw = jax.random.split(key)
    n = starts.shape[0]
    jitter = jax.random.uniform(k_xy, (n, 2), minval=-JITTER_XY, maxval=JITTER_XY)
    yaw = jax.random.uniform(k_yaw, (n,), minval=-JITTER_YAW, maxval=JITTER_YAW)
    pos = starts + jnp.concatenate([jitter, jnp.zeros((n, 1))], axis=-1)
    quat = jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], axis=-1)
    return pos, quat


def set_free_bodies(qpos: jax.Array, qadr, pos: jax.Array, quat: jax.Array) -> jax.Array:
    """``qpos`` with the free joints at addresses ``qadr`` (n,) set to poses ``pos`` (n, 3), ``quat`` (n, 4)."""
    idx = jnp.asarray(qadr)[:, None] + jnp.arange(7)[None]
    return qpos.at[idx].set(jnp.concatenate([pos, quat], axis=-1))


class Scene(abc.ABC):
    """A scene: its model, variants, episode start, observation, task tests and expert.

    The constructor does the set-up every scene shares: it loads ``asset``, derives ``n_substeps``
    and the sensor slices, puts the shared arm (:mod:`saps_mjx.scenes.arm`) at its start pose, calls
    :meth:`read_model` for the scene's own handles into the model, settles the arm
    (:meth:`rest_qpos`), builds ``variants`` (:meth:`make_variants`) and takes ``horizon`` from
    them. A subclass states ``name``, ``description`` and ``asset`` and implements the abstract
    methods. Everything an episode calls (``reset``, ``observe``, ``stage_success``, ``expert``, ...)
    is pure JAX over pytrees.
    """

    name: ClassVar[str]          # the registry name
    description: ClassVar[str]   # one line for ``saps-mjx list``
    asset: ClassVar[str]         # MJCF file (see :data:`ASSETS`)
    ctrl_dt: ClassVar[float] = 0.05  # control period (s): 20 Hz, LIBERO's rate (the step limits count it)
    horizon: int                 # scan length in control steps: the longest ``time_limit`` (derived)

    def __init__(self, model_path: str | None = None):
        missing = [a for a in ("name", "description", "asset") if not hasattr(self, a)]
        if missing:
            raise TypeError(f"scene {type(self).__name__}: missing class attribute(s) {', '.join(missing)}")
        self.model = load_model(model_path or self.asset)
        self.n_substeps = int(round(self.ctrl_dt / self.model.opt.timestep))
        self.sensors = sensor_slices(self.model)
        self.down_quat = np.array(self.model.body("mocap").quat, dtype=np.float32)
        self.start_hand = hand_for_tcp(START_TCP, self.down_quat)
        self.read_model(self.model)
        self.qpos0 = self.rest_qpos()
        self.variants: tuple[Variant, ...] = self.make_variants()
        self.horizon = max(int(v.params["time_limit"]) for v in self.variants)

    # ---- set-up hooks ---------------------------------------------------------------------------
    def read_model(self, model: mujoco.MjModel) -> None:
        """Read the scene's own handles into the model (qpos addresses, sizes, fixture points)."""

    def rest_qpos(self) -> np.ndarray:
        """The qpos an episode starts from before ``reset`` places the objects: the settled arm."""
        return settled_arm(self.model, self.start_hand, self.down_quat).astype(np.float32)

    @abc.abstractmethod
    def make_variants(self) -> tuple[Variant, ...]:
        """The scene's perturbation variants (every one with the same pytree structure)."""

    # ---- variants -------------------------------------------------------------------------------
    @property
    def training_variants(self) -> tuple[str, ...]:
        """The variants a learned stand-in is trained on (by default the first, nominal one)."""
        return (self.variants[0].name,)

    def select_variants(self, names: Sequence[str] | None) -> tuple[Variant, ...]:
        """The named variants (all when ``names`` is None), refusing unknown names."""
        if names is None:
            return self.variants
        by_name = {v.name: v for v in self.variants}
        for n in names:
            if n not in by_name:
                raise UserError(f"variant: unknown variant {n!r} of scene {self.name!r}; "
                                f"choose from {', '.join(by_name)}")
        return tuple(by_name[n] for n in names)

    def variant_params(self, names: Sequence[str] | None = None) -> dict:
        """Stacked array params of the chosen variants (all by default), with a leading variant axis."""
        variants = self.select_variants(names)
        return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *[v.params for v in variants])

    # ---- episode start and observation ---------------------------------------------------------
    @abc.abstractmethod
    def reset(self, key: jax.Array, variant: dict) -> PhysicsInit:
        """An episode's initial physics state (end with :meth:`arm_state`)."""

    @abc.abstractmethod
    def observe(self, sensordata: jax.Array) -> Obs:
        """The observation from the sensor readings (build it with :meth:`observation`)."""

    def arm_state(self, qpos: jax.Array) -> PhysicsInit:
        """An episode's initial physics state: ``qpos`` at rest, hand at the start pose, fingers open."""
        return PhysicsInit(qpos=qpos, qvel=jnp.zeros(self.model.nv), mocap_pos=jnp.asarray(self.start_hand)[None],
                           mocap_quat=jnp.asarray(self.down_quat)[None], ctrl=jnp.full((2,), FINGER_OPEN))

    def observation(self, sensordata: jax.Array, objects: jax.Array, object_vels: jax.Array,
                    joints: jax.Array | None = None) -> Obs:
        """An :class:`Obs` from the arm's sensors (``tcp_pos``, ``tcp_quat``, ``finger_left/right``) and
        the scene's object points, their velocities and its joint positions (none by default)."""
        s = self.sensors
        fingers = jnp.concatenate([sensordata[s["finger_left"]], sensordata[s["finger_right"]]])
        return Obs(tcp_pos=sensordata[s["tcp_pos"]], tcp_quat=sensordata[s["tcp_quat"]], fingers=fingers,
                   objects=objects, object_vels=object_vels,
                   joints=jnp.zeros((0,)) if joints is None else joints, finite=jnp.all(jnp.isfinite(sensordata)))

    # ---- the arm's controller -------------------------------------------------------------------
    def start_target(self):
        """The controller's initial tcp target pose."""
        return jnp.asarray(START_TCP, jnp.float32), jnp.asarray(self.down_quat)

    def command(self, tcp_target: jax.Array, quat_target: jax.Array, gripper: jax.Array) -> Command:
        """tcp target pose and gripper (0 open .. 1 closed) -> mocap hand pose and finger control."""
        hand = tcp_target - quat_rotate(quat_target, jnp.array([0.0, 0.0, TCP_OFFSET]))
        ctrl = FINGER_OPEN * (1.0 - jnp.clip(gripper, 0.0, 1.0))
        return Command(mocap_pos=hand[None], mocap_quat=quat_target[None], ctrl=jnp.stack([ctrl, ctrl]))

    def clip_target(self, tcp_target):
        """The tcp target kept inside the arm's workspace box."""
        return jnp.clip(tcp_target, jnp.array(WORKSPACE_LO), jnp.array(WORKSPACE_HI))

    # ---- the task -------------------------------------------------------------------------------
    def memo_init(self, variant: dict, obs: Obs):
        """The scene's task memory at the episode start (none by default: the tests read ``obs``)."""
        return jnp.zeros(())

    def memo_update(self, variant: dict, memo, obs: Obs, stage_started: jax.Array):
        """The task memory after one observation; ``stage_started``: the next stage begins now."""
        return memo

    @abc.abstractmethod
    def stage_success(self, variant: dict, row: dict, memo, obs: Obs) -> jax.Array:
        """The stage described by task ``row`` has succeeded."""

    def undone_stage(self, variant: dict, obs: Obs, stage) -> jax.Array:
        """The stage a person watching the task would work on: an earlier, finished stage whose
        result no longer holds (so the current one cannot succeed), else ``stage``. Scenes whose
        success tests never look back at earlier stages have nothing to restore."""
        return jnp.asarray(stage, jnp.int32)

    @abc.abstractmethod
    def expert(self, ph: Phase, obs: Obs, objects_est: jax.Array, row: dict):
        """The subgoal machine: ``(new phase, tcp subgoal, gripper 0 open .. 1 closed)``.

        ``objects_est`` is where the agent believes the objects are (the truth for the operator, a
        distorted belief for the policy stand-in); everything else it reads from ``obs`` is true.
        """


SCENES: Registry[type[Scene]] = Registry("scene")


def register_scene(name: str):
    """Class decorator: ``@register_scene("name")`` makes the scene loadable by :func:`get_scene`."""
    return SCENES.decorator(name)


_CACHE: dict[str, Scene] = {}


def get_scene(name: str) -> Scene:
    """Load a scene by name (built once per process)."""
    if name not in _CACHE:
        saps_mjx.use_deterministic_gpu_kernels()  # a scene's set-up is a process's first JAX work
        _CACHE[name] = SCENES.get(name)()
    return _CACHE[name]
