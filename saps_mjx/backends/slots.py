"""The slot engine of the backends whose physics runs between jitted controller calls: the C engine
(``mujoco``), MuJoCo Warp behind the C engine's loop (``warp``) and environments stepped in Python
(``host``). MJX runs its slots inside one compiled program (:mod:`~saps_mjx.backends.mjx_backend`),
with the same never-used tail (:data:`TAIL_SLOTS`).

Continuous batching (:class:`SlotRollout`): the batch is a fixed number of slots; only episodes that
are not done are stepped, and a finished episode's slot takes the next episode of the grid between
control steps, so a study never steps dead episodes nor waits for its slowest one per batch. One
loop for every such backend (:meth:`SlotRollout.stream`); a backend says how slots open, how waiting
episodes take free slots and how the live slots' physics is stepped.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.sim.controller import Controller, EpisodeSpec, KeyStream
from saps_mjx.core.faults import EpisodeFault, callback_error
from saps_mjx.policies.host import HostFunctionPolicy, HostInputs
from saps_mjx.core import registry
from saps_mjx.core.errors import UserError

# XLA's CPU loops compute the last few elements of a batch on another code path (vector tails) whose
# rounding can differ in the last bit, so an episode's numbers would depend on its place in the
# batch. The controller's batch therefore ends in this many never-used slots: every episode is
# computed on the main path, wherever and whenever it runs.
TAIL_SLOTS = 32
# A choice: the slots are rounded up so that batches of many sizes share a few compiled programs
# (compiling costs more than a small batch's run): a power of two up to this many, a multiple of it
# beyond, where at most this many spare slots are stepped by the controller, never by physics (0.86
# of a 500-slot study's rollout, docs/benchmarks.md). Spare slots are never used, as the tail is not.
SLOT_QUANTUM = 128


def slot_count(usable: int) -> int:
    """The slots of a batch of ``usable`` episodes: at least :data:`TAIL_SLOTS` more, rounded up to a
    power of two up to :data:`SLOT_QUANTUM` and to a multiple of it beyond (see there)."""
    needed = usable + TAIL_SLOTS
    if needed <= SLOT_QUANTUM:
        return 1 << (needed - 1).bit_length()
    return -(-needed // SLOT_QUANTUM) * SLOT_QUANTUM


@jax.jit
def take_into(slots, fresh, source, mask):
    """Slots where ``mask`` get element ``source`` of ``fresh`` (a block of new episodes); the others
    keep theirs. One fixed-shape program, however many slots are refilled."""
    def one(s, f):
        return jnp.where(mask.reshape(mask.shape + (1,) * (s.ndim - 1)), f[source], s)
    return jax.tree.map(one, slots, fresh)


def pad_batch(tree, n: int):
    """``tree``'s batch (leading axis) with ``n`` copies of its last element appended."""
    return jax.tree.map(lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], n, 0)]), tree)


def pad_to_slots(specs, usable: int):
    """A block of ``usable`` specs padded to :func:`slot_count` slots (copies of its last), on the device."""
    return jax.tree.map(jnp.asarray, pad_batch(specs, slot_count(usable) - usable))


def controller_programs(scene, controller: Controller) -> dict:
    """The controller's pieces, jitted for a batch: reset, init, step (-> flat controls), finish. Made
    once per controller and scene, so that every rollout of a controller kept between set-ups
    (:func:`saps_mjx.rollout.setup.set_up`) reuses their traced and compiled programs."""
    kept = controller.batched_programs  # (scene, registries' changes, programs), once made
    if kept is None or kept[0] is not scene or kept[1] != registry.changes():  # tracing reads the methods' registry
        kept = (scene, registry.changes(), batched_programs(scene, controller))
        controller.batched_programs = kept
    return kept[2]


def batched_programs(scene, controller: Controller) -> dict:
    """The controller's pieces, jitted afresh for a batch (see :func:`controller_programs`)."""
    def step(specs, state, sensordata):
        state, cmd = jax.vmap(controller.step)(specs, state, sensordata)
        batch = cmd.ctrl.shape[0]
        controls = jnp.concatenate([cmd.ctrl, cmd.mocap_pos.reshape(batch, -1),
                                    cmd.mocap_quat.reshape(batch, -1)], axis=-1)
        return state, controls

    return {"reset": jax.jit(jax.vmap(lambda spec: scene.reset(jax.random.fold_in(spec.key, KeyStream.RESET), spec.variant))),
            "init": jax.jit(jax.vmap(controller.init)), "step": jax.jit(step),
            "finish": jax.jit(jax.vmap(controller.finish))}


@dataclasses.dataclass
class Slots:
    """What the slots hold between control steps; ``ids[i] < 0`` marks slot ``i`` free. Only the first
    ``usable`` are ever filled; the rest (at least :data:`TAIL_SLOTS`, :func:`slot_count`) never are.
    A backend keeps its physics beside these (:class:`~saps_mjx.backends.mujoco_backend.EngineSlots`,
    :class:`~saps_mjx.backends.host_backend.HostSlots`)."""

    usable: int
    ids: np.ndarray       # episode id per slot
    steps: np.ndarray     # control steps taken per slot
    done: np.ndarray      # the controller's doneness per slot, after its last step
    specs: EpisodeSpec
    state: object         # batched EpisodeState (jax)
    sensors: np.ndarray   # each slot's sensordata, what its controller step observes


class SlotRollout:
    """Continuous batching of episodes over a fixed number of slots, physics stepped between jitted
    controller calls (see the module docstring).

    ``stream(blocks)`` takes blocks of specs, all of one size (one spec per slot), with their episode
    ids (fewer ids than specs: the rest is padding, never run) and yields ``(ids, results)`` as
    episodes finish. Only live episodes are stepped; a finished episode's slot takes the next
    episode between control steps. Every episode carries its own spec, key and step counter, so its
    numbers do not depend on its slot or on when it ran. Calling it on one batch of specs returns
    that batch's results.

    A backend's rollout gives :meth:`open` (the slots, and the episodes waiting for them, whose
    ``refill(slots)`` fills free slots), :meth:`step_physics` and, where it records traces,
    :meth:`trace_step`.
    """

    def __init__(self, backend, controller: Controller, horizon: int):
        self.backend, self.horizon = backend, horizon
        self.programs = dict(controller_programs(backend.scene, controller))  # its own dict of the shared programs
        self.policy_name = controller.policy.name
        # camera images and live slots for a host policy, and the slots of an answer it had refused,
        # handed to it here (not through module state)
        self.inputs = HostInputs()
        if isinstance(controller.policy, HostFunctionPolicy):
            controller.policy.take_host_inputs(self.inputs)

    # ---- what a backend gives ---------------------------------------------------------------
    def open(self, first, blocks):
        """``(slots, waiting)`` for a stream whose first block is ``first`` (``(specs, ids)``) and whose
        other blocks ``blocks`` yields; ``waiting.refill(slots)`` gives free slots their episodes."""
        raise NotImplementedError

    def step_physics(self, slots: Slots, live: np.ndarray, controls: np.ndarray) -> None:
        """One control step of physics for the slots ``live`` (a mask) with their ``controls``, their
        sensors updated in ``slots``."""
        raise NotImplementedError

    def trace_step(self, slots: Slots) -> dict:
        """What a recorded step keeps of the usable slots (backends that record traces only)."""
        raise NotImplementedError

    def stats(self) -> dict:
        """For the run info: what the rollout counts of its scheduling, and its backend of its physics."""
        return self.backend.physics_stats()

    # ---- the loop ---------------------------------------------------------------------------
    def controller_step(self, specs, state, sensors, ids: np.ndarray):
        """The jitted controller step for every slot (``ids``: each slot's episode, -1 where none). A host
        callback that fails inside it (a user's policy) stops the run with an :class:`EpisodeFault`
        holding the episodes it hit: those its refused answer was for, else every one in flight."""
        self.inputs.set_live_slots(ids >= 0)  # a host policy plans for these slots only
        try:
            return jax.block_until_ready(self.programs["step"](specs, state, jnp.asarray(sensors, jnp.float32)))
        except Exception as exc:  # jaxlib's runtime error, with the callback's traceback as its text
            reason = callback_error(exc)
            if reason is None:
                raise
            slots = self.inputs.take_fault_slots()
            if slots is None:  # a callback of the user's own (a JAX policy's): not one of our checks
                reason = f"policy {self.policy_name!r}: a host callback in its step failed: {reason}"
                slots = np.flatnonzero(ids >= 0)
            hit = ids[slots]
            raise EpisodeFault(reason, hit[hit >= 0]) from None

    def __call__(self, specs: EpisodeSpec, n_steps: int | None = None, trace: list | None = None) -> dict:
        """Roll out one batch; with ``trace`` (a list), append one :meth:`trace_step` dict per control step."""
        n = len(jax.tree.leaves(specs)[0])
        results = {}
        for ids, out in self.stream([(specs, np.arange(n))], n_steps=n_steps, trace=trace):
            for field, values in out.items():
                results.setdefault(field, np.empty((n,) + values.shape[1:], values.dtype))[ids] = values
        return results

    def stream(self, blocks, n_steps: int | None = None, trace: list | None = None):
        """Yield ``(ids, results)`` for the episodes of ``blocks`` (``(specs, ids)`` pairs) as they finish."""
        if trace is not None and not self.backend.capabilities.records_traces:
            raise UserError(f"trace: the {self.backend.name} backend does not record traces (render and "
                            "training use the C engine)")
        n_steps = self.horizon if n_steps is None else n_steps
        p = self.programs
        blocks = iter(blocks)
        first = next(blocks, None)
        if first is None:
            return
        slots, waiting = self.open(first, blocks)
        while True:
            retiring = (slots.ids >= 0) & (slots.done | (slots.steps >= n_steps))
            if retiring.any():
                out = jax.device_get(p["finish"](slots.specs, slots.state, jnp.asarray(slots.sensors, jnp.float32)))
                where = np.flatnonzero(retiring)
                yield slots.ids[where], {f: np.asarray(v)[where] for f, v in out.items()}
                slots.ids[where] = -1
            waiting.refill(slots)
            occupied = slots.ids >= 0
            if not occupied.any():
                return
            slots.state, controls = self.controller_step(slots.specs, slots.state, slots.sensors, slots.ids)
            slots.steps += occupied
            slots.done = np.array(slots.state.metrics.done)
            if trace is not None:  # what each slot acted on, and what it did
                trace.append(self.trace_step(slots))
            self.step_physics(slots, occupied & ~slots.done, np.asarray(controls, np.float64))
