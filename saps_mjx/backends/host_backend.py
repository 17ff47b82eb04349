"""Host backend: the jitted controller driving environments that step in Python (LIBERO, robosuite...).

The controller (policy, operator, arbitration, metrics) is the same JAX code as on the other
backends, jitted for the batch of slots; only the environments differ: each slot is one environment,
living in a worker process (one per core by default, started with ``spawn``; the environment is
created inside the worker), stepped once per control step with the slot's command.

A scene for this backend (``scenes/libero_real``) provides, besides the :class:`saps_mjx.scenes.base.Scene`
protocol:

- ``host_adapter()``: a picklable object the workers use, with ``make(task) -> env``,
  ``reset(env, start) -> sensordata``, ``step(env, controls) -> sensordata`` and ``close(env)``;
  ``sensordata`` is the flat vector the scene's ``observe`` reads, so nothing in the controller changes;
- ``reset(key, variant) -> start``: a dict of arrays saying how an episode starts (``start["task"]``
  names the environment; the rest is the adapter's, e.g. which init state);
- ``n_sensordata``: the length of that vector.

Continuous batching as on the C engine: a finished episode's slot takes the next episode of the grid
(its worker keeps the slot's environment while the task stays the same, so only a reset is paid).
"""

from __future__ import annotations

import multiprocessing
import time

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.backends.base import Backend
from saps_mjx.backends.mujoco_backend import (
    TAIL_SLOTS,
    EngineRollout,
    default_threads,
    pad_batch,
    take_into,
)
from saps_mjx.controller import Controller
from saps_mjx.policies.host import HostInputs


class SlotEnvs:
    """One environment per slot, created on the slot's first episode of a task and kept while it stays."""

    def __init__(self, adapter):
        self.adapter, self.envs = adapter, {}  # slot -> (task, env)

    def handle(self, op: str, payload) -> dict:
        if op == "step":
            return {slot: self.adapter.step(self.envs[slot][1], controls) for slot, controls in payload}
        out = {}
        for slot, start in payload:  # "reset"
            task = int(start["task"])
            if slot in self.envs and self.envs[slot][0] != task:
                self.adapter.close(self.envs.pop(slot)[1])
            if slot not in self.envs:
                self.envs[slot] = (task, self.adapter.make(task))
            out[slot] = self.adapter.reset(self.envs[slot][1], start)
        return out

    def close(self) -> None:
        for _, env in self.envs.values():
            self.adapter.close(env)
        self.envs = {}


def serve(conn, adapter) -> None:
    """A worker process's loop over :class:`SlotEnvs` requests."""
    envs = SlotEnvs(adapter)
    try:
        while (message := conn.recv())[0] != "close":
            conn.send(envs.handle(*message))
    finally:
        envs.close()


class LocalWorker:
    """A worker in this process (``n_workers=0``: tests and debugging), with a pipe's two calls."""

    def __init__(self, adapter):
        self.envs, self.reply = SlotEnvs(adapter), None

    def send(self, message) -> None:
        self.reply = self.envs.close() if message[0] == "close" else self.envs.handle(*message)

    def recv(self):
        return self.reply


class Workers:
    """Slot ``i``'s environment lives in worker ``i % n``; a call goes to every worker at once."""

    def __init__(self, adapter, n_workers: int):
        self.procs, self.conns = [], []
        if n_workers == 0:
            self.conns = [LocalWorker(adapter)]
            return
        ctx = multiprocessing.get_context("spawn")  # a forked jax runtime is not safe
        for _ in range(n_workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=serve, args=(child, adapter), daemon=True)
            proc.start()
            self.procs.append(proc)
            self.conns.append(parent)

    def call(self, op: str, per_slot: dict[int, object]) -> dict[int, np.ndarray]:
        n = len(self.conns)
        busy = []
        for w, conn in enumerate(self.conns):
            mine = [(s, v) for s, v in per_slot.items() if s % n == w]
            if mine:
                conn.send((op, mine))
                busy.append(conn)
        out = {}
        for conn in busy:
            out.update(conn.recv())
        return out

    def close(self) -> None:
        for conn in self.conns:
            conn.send(("close", None))
        for proc in self.procs:
            proc.join(timeout=30)
        self.procs, self.conns = [], []


class HostBackend(Backend):
    """Environments stepping in Python, one per slot, in ``n_workers`` processes (0: in this one)."""

    name = "host"

    def __init__(self, scene, n_workers: int | None = None, cameras=()):
        super().__init__(scene)
        if not hasattr(scene, "host_adapter"):
            raise ValueError(f"backend: scene {scene.name!r} has no host environment; the host backend runs "
                             "scenes that step in Python (e.g. libero-pro-real)")
        self.n_workers = default_threads() if n_workers is None else int(n_workers)
        self.cameras = tuple(cameras)
        self.workers = Workers(scene.host_adapter(cameras=self.cameras) if self.cameras else scene.host_adapter(),
                               self.n_workers)
        self.physics_s = 0.0  # seconds waiting for the environments

    def close(self):
        self.workers.close()

    def auto_batch_size(self, controller, spec, work_left: int) -> int:
        """One environment per worker: each worker steps its environments one after another."""
        return min(max(1, self.n_workers), work_left)

    def call(self, op: str, per_slot: dict, inputs: HostInputs | None = None) -> dict:
        """Each slot's sensordata; camera images, where the environments render them, go to ``inputs``
        for the host policy (they never enter the jitted step)."""
        t0 = time.perf_counter()
        out = self.workers.call(op, per_slot)
        self.physics_s += time.perf_counter() - t0
        for slot, reply in out.items():
            if isinstance(reply, tuple):
                out[slot], images = reply
                if inputs is not None:
                    inputs.set_frame(slot, images)
        return out

    def make_rollout(self, controller: Controller, horizon: int | None = None) -> HostRollout:
        return HostRollout(self, controller, horizon or self.scene.horizon)

    def compile(self, run: HostRollout, specs) -> HostRollout:
        run.warm_up(specs)
        return run

    def raw_physics(self, batch: int, n_control_steps: int):
        """The environments alone, holding still (the command of the start pose), stepped as the loop does."""
        scene = self.scene
        nominal = jax.tree.map(lambda x: x[0], scene.variant_params())
        start = jax.device_get(scene.reset(jax.random.PRNGKey(0), nominal))
        tcp, quat = scene.start_target()
        cmd = scene.command(tcp, quat, jnp.float32(0.0))
        hold = np.concatenate([np.ravel(cmd.ctrl), np.ravel(cmd.mocap_pos), np.ravel(cmd.mocap_quat)])

        def run(_keys=None):
            self.call("reset", {i: start for i in range(batch)})
            for _ in range(n_control_steps):
                out = self.call("step", {i: hold for i in range(batch)})
            return np.stack([out[i] for i in range(batch)])

        return run


class HostRollout(EngineRollout):
    """Continuous batching over host environments (see :class:`EngineRollout` for ``stream``'s contract).

    Unlike the C engine, an episode is reset when it gets its slot (the state lives in the slot's
    environment, not in an array): its start request (``scene.reset``) is computed once per block.
    """

    def __init__(self, backend: HostBackend, controller: Controller, horizon: int):
        super().__init__(backend, controller, horizon)

    def warm_up(self, specs) -> None:
        """Compile every program (and create the slots' environments) with a one-step rollout."""
        self(specs, n_steps=1)

    def stats(self) -> dict:
        """Nothing of the C engine's shared physics: each environment steps its own episode."""
        return {}

    def stream(self, blocks, n_steps: int | None = None, trace: list | None = None):
        if trace is not None:
            raise ValueError("trace: the host backend does not record traces (render and training use the C engine)")
        n_steps = self.horizon if n_steps is None else n_steps
        p, be = self.programs, self.backend
        blocks = iter(blocks)
        first = next(blocks, None)
        if first is None:
            return
        usable = len(jax.tree.leaves(first[0])[0])
        specs = jax.tree.map(jnp.asarray, pad_batch(first[0], TAIL_SLOTS))
        n = usable + TAIL_SLOTS
        sensors = np.zeros((n, be.scene.n_sensordata))
        state = p["init"](specs, jnp.asarray(sensors, jnp.float32))
        ids, steps, done = np.full(n, -1), np.zeros(n, np.int64), np.zeros(n, bool)
        waiting = Arrivals(p, blocks, first)
        while True:
            retiring = (ids >= 0) & (done | (steps >= n_steps))
            if retiring.any():
                out = jax.device_get(p["finish"](specs, state, jnp.asarray(sensors, jnp.float32)))
                where = np.flatnonzero(retiring)
                yield ids[where], {f: np.asarray(v)[where] for f, v in out.items()}
                ids[where] = -1
            for block, to, source in waiting.take(np.flatnonzero(ids[:usable] < 0)):
                mask, index = np.zeros(n, bool), np.zeros(n, np.int32)
                mask[to], index[to] = True, source
                specs = take_into(specs, block.specs, index, mask)
                fresh = be.call("reset", {int(s): jax.tree.map(lambda x, j=j: x[j], block.starts)
                                          for s, j in zip(to, source)}, self.inputs)
                sensors[to] = np.stack([fresh[int(s)] for s in to])
                started = p["init"](specs, jnp.asarray(sensors, jnp.float32))
                state = take_into(state, started, np.arange(n, dtype=np.int32), mask)
                ids[to], steps[to], done[to] = block.ids[source], 0, False
            occupied = ids >= 0
            if not occupied.any():
                return
            state, controls = self.controller_step(specs, state, sensors, ids)
            steps += occupied
            done = np.array(state.metrics.done)
            live = np.flatnonzero(occupied & ~done)
            if live.size:
                controls = np.asarray(controls, np.float64)
                out = be.call("step", {int(s): controls[s] for s in live}, self.inputs)
                sensors[live] = np.stack([out[int(s)] for s in live])


class Block:
    """A block of new episodes: specs (padded), their start requests, and the ids of the real ones."""

    def __init__(self, programs, specs, ids):
        self.specs = jax.tree.map(jnp.asarray, pad_batch(specs, TAIL_SLOTS))
        self.starts = jax.device_get(programs["reset"](self.specs))
        self.ids, self.next = np.asarray(ids), 0


class Arrivals:
    """Episodes waiting for a slot, block after block."""

    def __init__(self, programs, blocks, first):
        self.programs, self.blocks = programs, blocks
        self.block = Block(programs, *first)

    def take(self, free: np.ndarray):
        """``(block, slots, indices in the block)`` for as many waiting episodes as ``free`` slots."""
        while free.size and self.block is not None:
            k = min(free.size, len(self.block.ids) - self.block.next)
            if k:
                source = np.arange(self.block.next, self.block.next + k, dtype=np.int32)
                yield self.block, free[:k], source
                self.block.next += k
                free = free[k:]
            if self.block.next >= len(self.block.ids):
                following = next(self.blocks, None)
                self.block = None if following is None else Block(self.programs, *following)
