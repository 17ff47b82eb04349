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

Continuous batching on the slot engine the C engine uses (:mod:`saps_mjx.backends.slots`): a finished
episode's slot takes the next episode of the grid (its worker keeps the slot's environment while the
task stays the same, so only a reset is paid).
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing
import multiprocessing.connection
import time

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.backends.base import Backend
from saps_mjx.backends.mujoco_backend import default_threads
from saps_mjx.backends.slots import SlotRollout, Slots, pad_to_slots, slot_count, take_into
from saps_mjx.sim.controller import Controller
from saps_mjx.core.faults import EpisodeFault, one_line
from saps_mjx.policies.host import HostInputs
from saps_mjx.core.errors import UserError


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
    """A worker process's loop over :class:`SlotEnvs` requests. An environment's Python error is sent
    back as ``(ENV_ERROR, one line)``: it would repeat on a restarted worker, unlike a crash."""
    envs = SlotEnvs(adapter)
    conn.send(READY)  # booted: from here on, every request has WORKER_REPLY_TIMEOUT_S to be answered
    try:
        while (message := receive_request(conn))[0] != "close":
            try:
                reply = envs.handle(*message)
            except Exception as exc:  # the environment's code: told, not survived
                reply = (ENV_ERROR, one_line(exc))
            conn.send(reply)
    finally:
        envs.close()


def receive_request(conn):
    """The next request; ``close`` when the backend has gone (its end of the pipe closed)."""
    try:
        return conn.recv()
    except (EOFError, OSError):
        return ("close", None)


ENV_ERROR, READY = "environment error", "ready"
# A choice: far above what a healthy worker takes to answer (creating a robosuite task takes seconds, a
# control step milliseconds), so that only a worker that hangs reaches it.
WORKER_REPLY_TIMEOUT_S = 300.0
# A choice: an episode whose worker died or hung this many times is the environment's bug, which
# restarting would only repeat, not chance.
MAX_EPISODE_RESTARTS = 2


class WorkerLost(Exception):
    """Workers that died or hung during a call (each restarted since); ``replies``: the other workers'."""

    def __init__(self, workers: set[int], replies: dict):
        super().__init__(f"host workers {sorted(workers)} died or hung")
        self.workers, self.replies = workers, replies


class HostEnvironmentError(Exception):
    """An environment raised in its worker: ``slots`` it was for, ``reason`` in one line."""

    def __init__(self, reason: str, slots: list[int]):
        super().__init__(reason)
        self.reason, self.slots = reason, slots


class LocalWorker:
    """A worker in this process (``n_workers=0``: tests and debugging), with a pipe's two calls."""

    def __init__(self, adapter):
        self.envs, self.reply = SlotEnvs(adapter), None

    def send(self, message) -> None:
        self.reply = self.envs.close() if message[0] == "close" else self.envs.handle(*message)

    def recv(self):
        return self.reply


class Workers:
    """Slot ``i``'s environment lives in worker ``i % n``; a call goes to every worker at once.

    A worker that dies (killed, a segfault in the simulator) or gives no answer within ``timeout_s``
    is killed and started afresh, without its environments; the call then raises :class:`WorkerLost`
    with the other workers' replies, and the caller starts that worker's episodes again."""

    def __init__(self, adapter, n_workers: int, timeout_s: float = WORKER_REPLY_TIMEOUT_S):
        self.adapter, self.timeout_s = adapter, float(timeout_s)
        self.procs, self.conns = [], []
        self.restarts = 0  # workers started afresh after dying or hanging
        if n_workers == 0:
            self.conns = [LocalWorker(adapter)]
            return
        self.procs, self.conns = [None] * n_workers, [None] * n_workers
        for w in range(n_workers):
            self.start(w)

    def start(self, w: int) -> None:
        ctx = multiprocessing.get_context("spawn")  # a forked jax runtime is not safe
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=serve, args=(child, self.adapter), daemon=True)
        proc.start()
        child.close()  # the worker's end lives in the worker only: its death reads as end of file here
        self.procs[w], self.conns[w] = proc, parent
        # Booting (a fresh interpreter importing the environment's packages) is not a reply: waited for
        # apart, without the timeout, and a worker that cannot boot stops the run.
        multiprocessing.connection.wait([parent, proc.sentinel])
        try:
            booted = parent.recv() == READY
        except (EOFError, OSError):
            booted = False
        if not booted:
            raise RuntimeError(f"host worker {w} died while starting (exit status {proc.exitcode})")

    def restart(self, w: int) -> None:
        """Kill worker ``w`` (dead or hung) and start a fresh one in its place."""
        self.procs[w].kill()
        self.procs[w].join()
        self.conns[w].close()
        self.start(w)
        self.restarts += 1

    def worker_of(self, slot: int) -> int:
        return int(slot) % len(self.conns)

    def call(self, op: str, per_slot: dict[int, object]) -> dict[int, np.ndarray]:
        busy, lost = [], set()
        for w, conn in enumerate(self.conns):
            mine = [(s, v) for s, v in per_slot.items() if self.worker_of(s) == w]
            if mine:
                try:
                    conn.send((op, mine))
                    busy.append(w)
                except OSError:  # its pipe is gone: the worker died between calls
                    lost.add(w)
        out, deadline = {}, time.monotonic() + self.timeout_s
        for w in busy:
            reply = self.receive(w, deadline)
            if reply is None:
                lost.add(w)
            elif isinstance(reply, tuple) and reply[:1] == (ENV_ERROR,):
                raise HostEnvironmentError(reply[1], sorted(s for s in per_slot if self.worker_of(s) == w))
            else:
                out.update(reply)
        if lost:
            for w in sorted(lost):
                self.restart(w)
            raise WorkerLost(lost, out)
        return out

    def receive(self, w: int, deadline: float):
        """Worker ``w``'s reply, or None when it died or did not answer by ``deadline``."""
        conn = self.conns[w]
        if not self.procs:  # in this process: nothing to lose
            return conn.recv()
        ready = multiprocessing.connection.wait([conn, self.procs[w].sentinel],
                                                timeout=max(0.0, deadline - time.monotonic()))
        if conn not in ready:  # dead without a reply, or hung
            return None
        try:
            return conn.recv()
        except (EOFError, OSError):  # died while answering
            return None

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(("close", None))
            except OSError:
                pass
        for proc in self.procs:
            proc.join(timeout=30)
            if proc.is_alive():  # hung: it never reads the close
                proc.kill()
                proc.join()
        self.procs, self.conns = [], []


def frames_apart(replies: dict, inputs: HostInputs | None) -> dict:
    """Each slot's sensordata, its camera images (where a reply has them) handed to ``inputs``."""
    out = {}
    for slot, reply in replies.items():
        out[slot] = reply
        if isinstance(reply, tuple):
            out[slot], images = reply
            if inputs is not None:
                inputs.set_frame(slot, images)
    return out


class HostBackend(Backend):
    """Environments stepping in Python, one per slot, in ``n_workers`` processes (0: in this one)."""

    name = "host"

    def __init__(self, scene, n_workers: int | None = None, cameras=(), reply_timeout_s: float = WORKER_REPLY_TIMEOUT_S):
        super().__init__(scene)
        if not hasattr(scene, "host_adapter"):
            raise UserError(f"backend: scene {scene.name!r} has no host environment; the host backend runs "
                            "scenes that step in Python (e.g. libero-pro-real)")
        self.n_workers = default_threads() if n_workers is None else int(n_workers)
        self.cameras = tuple(cameras)
        self.workers = Workers(scene.host_adapter(cameras=self.cameras) if self.cameras else scene.host_adapter(),
                               self.n_workers, reply_timeout_s)
        self.physics_s = 0.0  # seconds waiting for the environments

    def close(self):
        self.workers.close()

    def auto_batch_size(self, controller, spec, work_left: int) -> int:
        """One environment per worker: each worker steps its environments one after another."""
        return min(max(1, self.n_workers), work_left)

    def call(self, op: str, per_slot: dict, inputs: HostInputs | None = None) -> dict:
        """Each slot's sensordata; camera images, where the environments render them, go to ``inputs``
        for the host policy (they never enter the jitted step). A lost worker's :class:`WorkerLost`
        carries the other workers' sensordata the same way."""
        t0 = time.perf_counter()
        try:
            return frames_apart(self.workers.call(op, per_slot), inputs)
        except WorkerLost as lost:
            raise WorkerLost(lost.workers, frames_apart(lost.replies, inputs)) from None
        finally:
            self.physics_s += time.perf_counter() - t0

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


class HostRollout(SlotRollout):
    """Continuous batching over host environments (:class:`~saps_mjx.backends.slots.SlotRollout`).

    Unlike the C engine, an episode is reset when it gets its slot (the state lives in the slot's
    environment, not in an array): its start request (``scene.reset``) is computed once per block and
    kept with the slot. A worker that dies or hangs is restarted (:class:`Workers`) and the episodes
    it held are started again from those requests and their keys, so their rows are the ones an
    undisturbed run gives; :meth:`stats` counts the restarts. It records no traces.
    """

    def __init__(self, backend: HostBackend, controller: Controller, horizon: int):
        super().__init__(backend, controller, horizon)
        self.reruns: collections.Counter = collections.Counter()  # episode id -> times started again
        self.control_steps = 0  # the loop's steps that stepped any environment (all in lockstep)

    def warm_up(self, specs) -> None:
        """Compile every program (and create the slots' environments) with a one-step rollout."""
        self(specs, n_steps=1)

    def stats(self) -> dict:
        """Host workers restarted after dying or hanging, and episodes started again because of it (none
        of the C engine's shared physics: each environment steps its own episode); the lockstep control
        steps, which with the episodes' steps say how busy the slots were."""
        return {"host_worker_restarts": self.backend.workers.restarts,
                "host_episodes_rerun": int(sum(self.reruns.values())), "host_control_steps": self.control_steps,
                **self.backend.physics_stats()}

    def open(self, first, blocks):
        """Empty slots (every environment waits for its first episode's start) and the blocks' episodes."""
        p = self.programs
        usable = len(jax.tree.leaves(first[0])[0])
        specs = pad_to_slots(first[0], usable)
        n = slot_count(usable)
        sensors = np.zeros((n, self.backend.scene.n_sensordata))
        slots = HostSlots(usable=usable, specs=specs, state=p["init"](specs, jnp.asarray(sensors, jnp.float32)),
                          sensors=sensors, ids=np.full(n, -1), steps=np.zeros(n, np.int64), done=np.zeros(n, bool),
                          starts={})
        return slots, Arrivals(self, blocks, first)

    def step_physics(self, slots: "HostSlots", live: np.ndarray, controls: np.ndarray) -> None:
        live = np.flatnonzero(live)
        if live.size:
            self.control_steps += 1
            self.step_environments(slots, live, controls)

    def start_episodes(self, slots: "HostSlots", to) -> None:
        """Reset the environments of slots ``to`` to their episodes' starts and initialise the controller
        there. Where a worker is lost meanwhile, its other running episodes start again too."""
        todo, started = {int(s) for s in to}, {int(s) for s in to}
        while todo:
            try:
                fresh = self.backend.call("reset", {s: slots.starts[s] for s in sorted(todo)}, self.inputs)
            except WorkerLost as lost:
                fresh = lost.replies
                again = self.lost_episodes(slots, lost.workers) | {s for s in started if self.worker_of(s) in lost.workers}
                self.count_reruns(slots, again)
                todo |= again
                started |= again
            except HostEnvironmentError as exc:
                raise EpisodeFault(f"host environment: {exc.reason}", slots.ids[exc.slots]) from None
            for s, sensors in fresh.items():
                if s in todo:
                    slots.sensors[s] = sensors
                    todo.discard(s)
        p, n = self.programs, len(slots.ids)
        mask = np.zeros(n, bool)
        mask[sorted(started)] = True
        fresh_state = p["init"](slots.specs, jnp.asarray(slots.sensors, jnp.float32))
        slots.state = take_into(slots.state, fresh_state, np.arange(n, dtype=np.int32), mask)
        slots.steps[mask], slots.done[mask] = 0, False

    def worker_of(self, slot: int) -> int:
        return self.backend.workers.worker_of(slot)

    def lost_episodes(self, slots: "HostSlots", workers: set[int]) -> set[int]:
        """The slots of ``workers`` whose episodes were running (their environments are gone)."""
        running = np.flatnonzero((slots.ids >= 0) & ~slots.done)
        return {int(s) for s in running if self.worker_of(s) in workers}

    def count_reruns(self, slots: "HostSlots", again: set[int]) -> None:
        """Count the episodes of slots ``again`` as started again; one lost too often stops the run."""
        for s in again:
            episode = int(slots.ids[s])
            self.reruns[episode] += 1
            if self.reruns[episode] > MAX_EPISODE_RESTARTS:
                raise EpisodeFault(f"host environment: its worker died or hung {self.reruns[episode]} times in "
                                   "the same episode", [episode])

    def step_environments(self, slots: "HostSlots", live: np.ndarray, controls: np.ndarray) -> None:
        """Step the environments of slots ``live``; the episodes of a worker lost meanwhile start again."""
        try:
            out = self.backend.call("step", {int(s): controls[s] for s in live}, self.inputs)
        except WorkerLost as lost:
            out = lost.replies
            again = self.lost_episodes(slots, lost.workers)
            self.count_reruns(slots, again)
            self.start_episodes(slots, sorted(again))
        except HostEnvironmentError as exc:
            raise EpisodeFault(f"host environment: {exc.reason}", slots.ids[exc.slots]) from None
        stepped = np.array([s for s in live if int(s) in out], np.int64)
        if stepped.size:
            slots.sensors[stepped] = np.stack([out[int(s)] for s in stepped])


@dataclasses.dataclass
class HostSlots(Slots):
    """The slots with each one's start request, to start its episode again."""

    starts: dict


class Block:
    """A block of new episodes: specs (padded), their start requests, and the ids of the real ones."""

    def __init__(self, programs, specs, ids):
        self.specs = pad_to_slots(specs, len(jax.tree.leaves(specs)[0]))
        self.starts = jax.device_get(programs["reset"](self.specs))
        self.ids, self.next = np.asarray(ids), 0


class Arrivals:
    """Episodes waiting for a slot, block after block, in grid order; a slot that takes one starts its
    environment there (:meth:`HostRollout.start_episodes`)."""

    def __init__(self, rollout: HostRollout, blocks, first):
        self.rollout, self.blocks = rollout, blocks
        self.block = Block(rollout.programs, *first)

    def refill(self, slots: HostSlots) -> None:
        """Every free usable slot takes the next waiting episode, while any wait."""
        n = len(slots.ids)
        for block, to, source in self.take(np.flatnonzero(slots.ids[:slots.usable] < 0)):
            mask, index = np.zeros(n, bool), np.zeros(n, np.int32)
            mask[to], index[to] = True, source
            slots.specs = take_into(slots.specs, block.specs, index, mask)
            slots.starts.update((int(s), jax.tree.map(lambda x, j=j: x[j], block.starts)) for s, j in zip(to, source))
            slots.ids[to] = block.ids[source]
            self.rollout.start_episodes(slots, to)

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
                self.block = None if following is None else Block(self.rollout.programs, *following)
