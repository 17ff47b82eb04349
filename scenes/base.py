"""What every scene provides, and the scene registry.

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

A scene implements (see ``scenes/pick_place.py`` for the reference one):

- ``name, description, model, ctrl_dt, n_substeps, horizon`` (static: the scan length, the longest
  ``time_limit``), ``variants`` (a tuple of :class:`Variant`), ``select_variants(names)``,
  ``variant_params(names)``;
- ``reset(key, variant) -> PhysicsInit``, ``start_target() -> (tcp, quat)``,
  ``observe(sensordata) -> Obs``, ``command(tcp, quat, gripper) -> Command``, ``clip_target(tcp)``;
- ``memo_init(variant, obs)`` and ``memo_update(variant, memo, obs, stage_started)``: the scene's
  own task memory (joint positions at the stage start, logical LED states, ...);
- ``stage_success(variant, stage_row, memo, obs) -> bool``;
- ``expert(phase, obs, objects_est, stage_row) -> (phase, tcp_target, gripper)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
from flax import struct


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
    """The expert's subgoal machine state: discrete phase, a timer, failed attempts, and the stage."""

    phase: jax.Array
    timer: jax.Array
    failures: jax.Array
    stage: jax.Array

    @classmethod
    def start(cls, stage=0):
        return cls(phase=jnp.int32(0), timer=jnp.int32(0), failures=jnp.int32(0), stage=jnp.int32(stage))

    def follow(self, stage) -> "Phase":
        """Restart the machine (failures kept) when the task moved on to another stage."""
        same = self.stage == stage
        return Phase(phase=jnp.where(same, self.phase, 0).astype(jnp.int32),
                     timer=jnp.where(same, self.timer, 0).astype(jnp.int32),
                     failures=self.failures, stage=jnp.asarray(stage, jnp.int32))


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
    import numpy as np
    as_i = lambda v: np.int32(v)
    return {"task": {k: np.asarray(v) for k, v in task.items()},
            "policy_task": {k: np.asarray(v) for k, v in (policy_task or task).items()},
            "n_stages": as_i(n_stages), "time_limit": as_i(time_limit),
            "stage_limit": as_i(stage_limit if stage_limit is not None else time_limit),
            "train_objects": np.asarray(train_objects, np.float32),
            "confusion": np.float32(confusion), "policy_pull": np.float32(policy_pull),
            **{k: np.asarray(v) for k, v in extra.items()}}


SCENES: dict[str, Callable[[], Any]] = {}


def register_scene(name: str):
    def deco(factory):
        SCENES[name] = factory
        return factory
    return deco


_CACHE: dict[str, Any] = {}


def get_scene(name: str):
    """Load a scene by name (built once per process)."""
    if name not in SCENES:
        raise ValueError(f"scene: unknown scene {name!r}; choose one of {', '.join(sorted(SCENES))}")
    if name not in _CACHE:
        _CACHE[name] = SCENES[name]()
    return _CACHE[name]


def sensor_slices(model: mujoco.MjModel) -> dict[str, slice]:
    """Name -> slice of ``sensordata`` for every sensor of the model."""
    out = {}
    for i in range(model.nsensor):
        adr, dim = int(model.sensor_adr[i]), int(model.sensor_dim[i])
        out[model.sensor(i).name] = slice(adr, adr + dim)
    return out


def select_variants(scene, names) -> tuple[Variant, ...]:
    """The named variants of ``scene`` (all when ``names`` is None), refusing unknown names."""
    if names is None:
        return scene.variants
    by_name = {v.name: v for v in scene.variants}
    for n in names:
        if n not in by_name:
            raise ValueError(f"variant: unknown variant {n!r} of scene {scene.name!r}; "
                             f"choose from {', '.join(by_name)}")
    return tuple(by_name[n] for n in names)


def settled_arm(model: mujoco.MjModel, hand_pos, hand_quat, seconds=2.0, keyframe=0):
    """Joint angles that put the hand at the start pose: let the weld pull the passive arm there."""
    import numpy as np

    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, keyframe)
    data.mocap_pos[0], data.mocap_quat[0] = hand_pos, hand_quat
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return np.array(data.qpos)


class VariantTable:
    """Mixin for scenes with a ``variants`` tuple: choose variants by name and stack their arrays."""

    def select_variants(self, names: list[str] | None) -> tuple[Variant, ...]:
        return select_variants(self, names)

    def variant_params(self, names: list[str] | None = None) -> dict:
        """Stacked array params of the chosen variants (all by default)."""
        return stack_variant_params(self.select_variants(names))


def stack_variant_params(variants) -> dict:
    """One pytree with a leading variant axis (every variant of a scene has the same structure)."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *[v.params for v in variants])


def load_model(path: str) -> mujoco.MjModel:
    """Load an MJCF file with a one-line error that names the file."""
    try:
        return mujoco.MjModel.from_xml_path(path)
    except Exception as exc:  # mujoco raises ValueError with a multi-line message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"model file {path}: {first}") from None
