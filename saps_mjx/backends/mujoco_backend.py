"""MuJoCo C-engine backend: ``mujoco.rollout`` steps the live episodes once per control step.

The controller (policy, operator, arbitration, metrics) is the same JAX code as on MJX, jitted for
the batch; only physics runs in C, on a persistent thread pool. The loop over control steps is in
Python, one iteration per control step for the whole batch -- never per episode.

Continuous batching (:class:`EngineRollout`, on the slot engine of :mod:`saps_mjx.backends.slots`): the
batch is a fixed number of slots; only episodes that are not done are stepped, and a finished
episode's slot takes the next episode of the grid between control steps, so a study never steps dead
episodes nor waits for its slowest one per batch.

Shared physics: under common random numbers every method of one (seed, variant, episode) starts from
the same state, and while the operator is idle every arbitration method sends the policy's command,
so their physics is the same bit for bit until the first step where the commands differ (in the
default study, 38% of the live control steps). Episodes with equal keys take slots together,
and live slots whose physics state and command are equal bit for bit are stepped once (the others get
a copy of its result): the same numbers, less physics.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

from saps_mjx.backends.base import Backend
from saps_mjx.backends.slots import TAIL_SLOTS, SlotRollout, Slots, pad_to_slots, take_into
from saps_mjx.sim.controller import Controller, EpisodeSpec
from saps_mjx.core.errors import UserError

CONTROL_SPEC = (mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS
                | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
# Free slots are refilled once this share of them is free (or nothing runs): a refill gathers the
# whole controller state once, and an empty slot costs no physics, only its share of a controller step.
REFILL_SHARE = 1 / 32


class MuJoCoWarnings:
    """MuJoCo's warnings (``Nan, Inf or huge value in QACC at DOF 3. The simulation is unstable...``)
    counted by kind while a backend runs, instead of printed to the terminal and appended to
    ``MUJOCO_LOG.TXT``: MuJoCo resets such an episode's state, and the controller's divergence check
    ends it, so the count is what a study's reader needs. MuJoCo's warning hook is one per process,
    so the previous one is put back on ``close``."""

    def __init__(self):
        self.counts: dict[str, int] = {}
        self.previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(self.record)

    def record(self, message: str) -> None:  # called from the rollout's threads, holding the GIL
        kind = message.split(" at ")[0].split(". ")[0].strip()
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def close(self) -> None:
        if mujoco.get_mju_user_warning() == self.record:
            mujoco.set_mju_user_warning(self.previous)


def default_threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def trace_step(sensordata, physics_state, state) -> dict:
    """What a recorded step keeps: the observation and physics state it acted on, and what it did."""
    m = state.metrics
    return {"sensordata": np.asarray(sensordata, np.float32), "physics": np.array(physics_state),
            "action": np.asarray(state.last_action), "done": np.asarray(m.done),
            "alpha_sum": np.asarray(m.alpha_sum), "active_steps": np.asarray(m.active_steps),
            "stage": np.asarray(state.task.stage)}


class MuJoCoBackend(Backend):
    name = "mujoco"

    def __init__(self, scene, nthread: int | None = None, share_physics: bool = True):
        super().__init__(scene)
        self.model = scene.model
        self.share_physics = share_physics  # step bit-identical (state, command) rows once (module docstring)
        self.nthread = nthread or default_threads()
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.pool = rollout.Rollout(nthread=self.nthread)
        self.nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)
        self.physics_s = 0.0  # seconds spent in physics calls (the study bench's breakdown)
        self.warnings = MuJoCoWarnings()

    def close(self):
        self.pool.close()
        self.warnings.close()

    def physics_stats(self) -> dict:
        """For the run info: MuJoCo's warnings during the run, by kind (none in a healthy study)."""
        return {"mujoco_warnings": dict(self.warnings.counts)}

    @staticmethod
    def default_batch_size() -> int:
        # A choice: CPU-side batches of 500 keep the thread pool busy; accelerators take far more.
        return 8192 if jax.default_backend() != "cpu" else 500

    # ---- physics --------------------------------------------------------------------------
    def initial_states(self, qpos, qvel, mocap_pos, mocap_quat, ctrl):
        """Full physics state vectors and sensors for a batch of initial conditions."""
        m, d = self.model, self.datas[0]
        batch = qpos.shape[0]
        states = np.empty((batch, self.nstate))
        sensors = np.empty((batch, m.nsensordata))
        for i in range(batch):  # once per episode at reset, not in the control loop
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[i], qvel[i], ctrl[i]
            d.mocap_pos[:], d.mocap_quat[:] = mocap_pos[i], mocap_quat[i]
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, states[i], STATE_SPEC)
            sensors[i] = d.sensordata
        return states, sensors

    def physics_step(self, states: np.ndarray, controls: np.ndarray, out_state, out_sensor):
        """One control step for the whole batch: ``n_substeps`` physics steps with held controls."""
        # With skip_checks the wrapper does not tile the model: pass one reference per episode.
        models = [self.model] * states.shape[0]
        held = np.repeat(controls[:, None, :], self.scene.n_substeps, axis=1)  # no tiling either
        t0 = time.perf_counter()
        self.pool.rollout(models, self.datas, states, held, control_spec=CONTROL_SPEC,
                          nstep=self.scene.n_substeps, skip_checks=True, state=out_state,
                          sensordata=out_sensor)
        self.physics_s += time.perf_counter() - t0
        return out_state[:, -1], out_sensor[:, -1]

    def _buffers(self, batch):
        n = self.scene.n_substeps
        return (np.empty((batch, n, self.nstate)), np.empty((batch, n, self.model.nsensordata)))

    # ---- episodes -------------------------------------------------------------------------
    def make_rollout(self, controller: Controller, horizon: int | None = None) -> "EngineRollout":
        return EngineRollout(self, controller, horizon or self.scene.horizon)

    def compile(self, run: "EngineRollout", specs) -> "EngineRollout":
        """Compile the jitted pieces for ``specs``' batch, which becomes the number of slots."""
        run.warm_up(specs)
        return run

    def raw_physics(self, batch: int, n_control_steps: int):
        """Fixed-control physics only, same call pattern (one rollout call per control step)."""
        scene = self.scene
        nominal = jax.tree.map(lambda x: x[0], scene.variant_params())
        keys = jax.random.split(jax.random.PRNGKey(0), batch)
        phys = jax.device_get(jax.vmap(lambda k: scene.reset(k, nominal))(keys))
        states0, _ = self.initial_states(phys.qpos, phys.qvel, phys.mocap_pos, phys.mocap_quat, phys.ctrl)
        controls = np.concatenate([phys.ctrl, phys.mocap_pos.reshape(batch, -1),
                                   phys.mocap_quat.reshape(batch, -1)], axis=-1).astype(np.float64)

        def run(_keys=None):
            states = states0.copy()
            out_state, out_sensor = self._buffers(batch)
            for _ in range(n_control_steps):
                states, _s = self.physics_step(states, controls, out_state, out_sensor)
                states = states.copy()
            return states

        return run


@dataclasses.dataclass
class EngineSlots(Slots):
    """The slots with each one's full physics state (what the C engine steps)."""

    physics: np.ndarray


class EngineRollout(SlotRollout):
    """The C engine's rollout (:class:`~saps_mjx.backends.slots.SlotRollout`): a block's episodes are reset
    and initialised when the block is taken (:meth:`prepare`), wait in :class:`Queue` (the methods of
    one episode next to each other where the backend shares physics) and are stepped by the backend's
    :meth:`~MuJoCoBackend.physics_step`, once per set of bit-identical rows where it shares physics.
    Render and training record a ``trace`` of every slot's steps (:func:`trace_step`).
    """

    def __init__(self, backend: MuJoCoBackend, controller: Controller, horizon: int):
        super().__init__(backend, controller, horizon)
        self.rows_stepped = self.rows_shared = 0  # live slot control steps: stepped, and given a copy
        self.buffers = None  # the physics call's output buffers, made for each stream's slots

    def warm_up(self, specs: EpisodeSpec) -> None:
        """Compile every program for this batch of slots: a one-step rollout and a refill."""
        self(specs, n_steps=1)
        self.rows_stepped = self.rows_shared = 0  # the stats count the study's steps, not this one
        block = self.prepare(specs, np.arange(0))
        nothing = np.zeros(len(block.ids), bool)
        jax.block_until_ready(take_into((block.specs, block.state), (block.specs, block.state),
                                        np.zeros(len(block.ids), np.int32), nothing))

    def prepare(self, specs: EpisodeSpec, ids: np.ndarray) -> EngineSlots:
        """A block of new episodes (ids for its first specs), reset and initialised, as slots."""
        p, be = self.programs, self.backend
        usable = len(jax.tree.leaves(specs)[0])
        if len(ids) > usable:
            raise UserError(f"ids: {len(ids)} episode ids for a block of {usable} specs")
        specs = pad_to_slots(specs, usable)  # on the device once, not every step
        phys = jax.device_get(p["reset"](specs))
        physics, sensors = be.initial_states(phys.qpos, phys.qvel, phys.mocap_pos, phys.mocap_quat, phys.ctrl)
        n = len(physics)
        return EngineSlots(usable=usable, ids=np.concatenate([ids, np.full(n - len(ids), -1)]),
                           steps=np.zeros(n, np.int64), done=np.zeros(n, bool), specs=specs,
                           state=p["init"](specs, jnp.asarray(sensors, jnp.float32)), sensors=sensors,
                           physics=physics)

    def open(self, first, blocks):
        slots = self.prepare(*first)
        waiting = Queue(self, blocks)
        # rows for the live slots (never more than the usable ones); Warp makes a world per row, and
        # keeps the count its figures were measured at whatever the slots are rounded up to
        self.buffers = self.backend._buffers(slots.usable + TAIL_SLOTS)
        return slots, waiting

    def trace_step(self, slots: EngineSlots) -> dict:
        used = slice(slots.usable)
        return trace_step(slots.sensors[used], slots.physics[used], jax.tree.map(lambda x: x[used], slots.state))

    def step_physics(self, slots: EngineSlots, live: np.ndarray, controls: np.ndarray) -> None:
        self.step_live(slots, live, controls, self.buffers)

    def step_live(self, slots: EngineSlots, live: np.ndarray, controls: np.ndarray, buffers) -> None:
        """Physics for the live slots only (a done episode's results are frozen: controller.observe),
        once per set of bit-identical (state, command) rows when the backend shares physics."""
        rows = np.flatnonzero(live)
        if not rows.size:
            return
        physics, controls = slots.physics[rows], controls[rows]
        first, copy_of = np.arange(rows.size), None
        if self.backend.capabilities.shares_physics:
            first, copy_of = identical_rows(physics, controls)
        k = first.size  # the first k rows of the slots' output buffers (contiguous, as the pool needs)
        state, sensors = self.backend.physics_step(physics[first], controls[first], buffers[0][:k], buffers[1][:k])
        if copy_of is not None:  # back to the rows' order (the distinct ones were stepped in key order)
            state, sensors = state[copy_of], sensors[copy_of]
        slots.physics[rows], slots.sensors[rows] = state, sensors
        self.rows_stepped += k
        self.rows_shared += rows.size - k

    def stats(self) -> dict:
        """For the run info: live slot control steps, and how many of them shared another's physics."""
        return {"physics_rows_stepped": self.rows_stepped, "physics_rows_shared": self.rows_shared,
                **self.backend.physics_stats()}


def identical_rows(*arrays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows equal bit for bit across ``arrays`` (same leading axis): the index of one row of each
    distinct set, and for every row the position of its set among those."""
    as_bytes = np.concatenate([np.ascontiguousarray(a).view(np.uint8).reshape(len(a), -1) for a in arrays], axis=1)
    keys = np.ascontiguousarray(as_bytes).view(np.dtype((np.void, as_bytes.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.ravel()


def take_order(keys: np.ndarray, waiting: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The order in which a block's ``waiting`` elements take slots: elements with equal keys (the
    methods of one seed, variant and episode) next to each other, groups in order of first appearance,
    so that they start together and can share physics. Returns the elements and each one's group."""
    idx = np.flatnonzero(waiting)
    first, inverse = identical_rows(keys[idx])
    group = np.argsort(np.argsort(first))[inverse]  # groups numbered by first appearance
    by_group = np.argsort(group, kind="stable")
    return idx[by_group], group[by_group]


class Queue:
    """Episodes waiting for a slot: the current block's not yet started ones (in :func:`take_order`),
    then the next blocks."""

    def __init__(self, rollout: EngineRollout, blocks):
        self.rollout, self.blocks = rollout, blocks
        self.block, self.order, self.group, self.pos = None, np.arange(0), np.arange(0), 0

    def _ready(self) -> bool:
        """Whether an episode is waiting (preparing the next block when the current one is used up)."""
        while self.pos >= len(self.order):
            specs_ids = next(self.blocks, None)
            if specs_ids is None:
                return False
            self.block, self.pos = self.rollout.prepare(*specs_ids), 0
            waiting = self.block.ids >= 0
            if self.rollout.backend.capabilities.shares_physics:
                self.order, self.group = take_order(np.asarray(self.block.specs.key), waiting)
            else:  # grid order, every episode a group of its own (a greedy schedule)
                self.order = np.flatnonzero(waiting)
                self.group = np.arange(len(self.order))
        return True

    def _take(self, n: int) -> np.ndarray:
        """The next (up to) ``n`` waiting elements of the block, ending at a whole group unless the
        first group alone is longer than ``n`` (a split group's parts start at different steps)."""
        end = min(self.pos + n, len(self.order))
        if end < len(self.order) and self.group[end] == self.group[end - 1]:
            group_start = int(np.searchsorted(self.group, self.group[end - 1]))
            end = group_start if group_start > self.pos else end
        source, self.pos = self.order[self.pos:end], end
        return source

    def refill(self, slots: EngineSlots) -> None:
        free = np.flatnonzero(slots.ids[:slots.usable] < 0)
        if free.size < max(1, int(slots.usable * REFILL_SHARE)) and (slots.ids >= 0).any():
            return
        while free.size and self._ready():
            source = self._take(free.size)
            self.fill(slots, free[:source.size], source)
            free = free[source.size:]
            if free.size and self.pos < len(self.order):  # stopped at a group's start: it waits for room
                return

    def fill(self, slots: EngineSlots, to: np.ndarray, source: np.ndarray) -> None:
        b, n = self.block, len(slots.ids)
        mask, index = np.zeros(n, bool), np.zeros(n, np.int32)
        mask[to], index[to] = True, source
        slots.specs, slots.state = take_into((slots.specs, slots.state), (b.specs, b.state), index, mask)
        slots.physics[to], slots.sensors[to] = b.physics[source], b.sensors[source]
        slots.ids[to], slots.steps[to], slots.done[to] = b.ids[source], 0, False
