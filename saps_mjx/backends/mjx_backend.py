"""MJX backend: episodes stream through a fixed number of slots, one jitted segment at a time.

Continuous batching (:class:`StreamedRollout`), the same contract as the C engine's: the batch is a
fixed number of slots (per device); one compiled program (re)starts the slots it is told to from
their specs and runs a segment of control steps (a ``lax.scan``); between segments the host takes
the results of the episodes that ended and gives their slots the next episodes of the grid. Nothing
recompiles: which slots restart is a mask, and every slot carries its own spec, step counter and
latched results. When the grid is exhausted the last slots keep stepping, their results ignored.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import pathlib
import time
import warnings

import jax
import jax.export
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

with contextlib.redirect_stdout(io.StringIO()):  # mujoco-mjx prints a note when warp is absent
    from mujoco import mjx
    from mujoco.mjx._src import forward as mjx_forward

import saps_mjx
from saps_mjx.backends import traced_program_cache
from saps_mjx.backends.base import Backend, slots_for_memory
from saps_mjx.backends.slots import TAIL_SLOTS
from saps_mjx.sim.controller import Controller, EpisodeSpec, KeyStream
from saps_mjx.scenes.base import Command, PhysicsInit
from saps_mjx.core.errors import UserError

# Control steps per segment at most (a choice): a slot whose episode ends mid-segment idles to the
# segment's end, half a segment per episode on average (3% of the pick scene's mean episode of 176
# control steps, measured, at 12), and each segment costs one host round trip (a few ms
# on a GPU, against a segment of 12 x 10 substeps for thousands of slots) and one restart of the
# slots (one physics forward each, 1% of the segment's 120 substeps).
MAX_SEGMENT = 12
# Of an accelerator's free memory, the share slots may take (a choice): XLA's own buffers, the
# host's transfers and the allocator's fragmentation need the rest.
MEMORY_HEADROOM = 0.7
# At least this many slots' worth of episodes per slot: when the grid runs out, the last wave's slots
# idle until its longest episode ends, but on a GPU a substep's cost is mostly fixed (an H100: 4.1 ms
# + 0.38 us a slot, measured), so fewer, wider waves pay. 2: at most 30% slower than the best slot count
# predicted by scripts/slot_model.py for 2,000-200,000 episodes of the distance study (8, the old
# choice, predicted 1.5x slower at 50,000 episodes and 2.5x at 10,000); a prediction, to be measured.
MIN_WAVES = 2
# A step's temporaries (contacts, constraint Jacobians, solver state) against the bytes of one slot's
# state (a choice from memory_analysis() of the CPU program, see StreamedRollout.bytes_per_slot).
TEMPORARIES_FACTOR = 3.0


def segment_length(horizon: int, max_segment: int = MAX_SEGMENT) -> int:
    """The horizon cut into equal segments of at most ``max_segment`` control steps (so an episode
    that runs to the horizon ends at a segment's end)."""
    n_segments = -(-horizon // max_segment)
    return -(-horizon // n_segments)


@struct.dataclass
class Slots:
    """What every slot holds on the devices between segments (leading axis: slot; ``data`` may also hold
    fields once for all slots, see the backend's ``where_data``)."""

    data: mjx.Data
    state: object        # the controller's EpisodeState, an opaque pytree here
    steps: jax.Array     # control steps taken by the slot's episode
    ended: jax.Array     # the episode's results are latched (done, or at the horizon), or no episode
    results: dict        # the controller's per-episode results, latched when the episode ended


class MJXBackend(Backend):
    name = "mjx"

    def __init__(self, scene, devices=None):
        super().__init__(scene)
        self.mx = mjx.put_model(scene.model)
        # Episodes are independent: shard the slot axis over every local device (data parallel).
        self.devices = list(devices or jax.local_devices())
        self.n_devices = len(self.devices)
        mesh = jax.sharding.Mesh(np.asarray(self.devices), ("episodes",))
        self.sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("episodes"))
        if self.mx.opt.integrator not in INTEGRATORS:
            raise UserError(f"{scene.name}: option integrator must be Euler or implicitfast for MJX, got "
                            f"{self.mx.opt.integrator}")
        # The forward pass of a batch, jitted once so that every call in a traced program shares one trace.
        self.forward_batch = jax.jit(jax.vmap(lambda d: mjx.forward(self.mx, d)))
        self.integrate_batch = jax.vmap(lambda d: INTEGRATORS[self.mx.opt.integrator](self.mx, d))
        self._put_mx, self._model_bytes = self.mx, model_bytes(scene.model)
        self.deterministic = self.devices[0].platform == "cpu" or saps_mjx.use_deterministic_gpu_kernels()
        if not self.deterministic:
            warnings.warn(f"{self.devices[0].platform}: XLA's kernels are not deterministic here (JAX started before "
                          f"saps_mjx set XLA_FLAGS, or {saps_mjx.NONDETERMINISTIC_ENV} is set): the same seed can give "
                          "other episodes from run to run", stacklevel=2)

    def place(self, specs):
        """Put a batch of specs on the devices, split along the episode axis."""
        if self.n_devices == 1:
            return specs
        return jax.device_put(specs, self.sharding)

    def auto_batch_size(self, controller: Controller, spec: EpisodeSpec, work_left: int) -> int:
        """On an accelerator that reports its memory: as many slots as fit (capped by the work left)."""
        stats = self.devices[0].memory_stats() if self.devices[0].platform != "cpu" else None
        if not stats or "bytes_limit" not in stats:
            return super().auto_batch_size(controller, spec, work_left)
        free = stats["bytes_limit"] - stats.get("bytes_in_use", 0)
        per_slot = StreamedRollout(self, controller, self.scene.horizon).bytes_per_slot(spec)
        return slots_for_memory(free, per_slot * TEMPORARIES_FACTOR, work_left, tail=TAIL_SLOTS,
                                headroom=MEMORY_HEADROOM, waves=MIN_WAVES)

    # ---- physics --------------------------------------------------------------------------
    exportable = True  # the segment program can be kept as a jax.export artifact (traced_program_cache)

    def blank_data(self, init: PhysicsInit) -> mjx.Data:
        """An episode's initial state before the forward pass (:attr:`forward_batch` completes it), in
        exactly the types a stepped state has (no weak types), so one traced forward pass serves both."""
        d = mjx.make_data(self.mx)
        fields = dict(qpos=init.qpos, qvel=init.qvel, mocap_pos=init.mocap_pos, mocap_quat=init.mocap_quat,
                      ctrl=init.ctrl)
        return d.replace(**{f: jnp.asarray(v).astype(getattr(d, f).dtype) for f, v in fields.items()})

    def blank_batch(self, inits: PhysicsInit) -> mjx.Data:
        """:meth:`blank_data` for a batch of initial states (leading axis: slot)."""
        return jax.vmap(self.blank_data)(inits)

    def where_data(self, mask: jax.Array, new: mjx.Data, old: mjx.Data) -> mjx.Data:
        """The slots' data: ``new``'s rows where ``mask``, else ``old``'s (every field has the slot axis here)."""
        return jax.tree.map(lambda n, o: where_rows(mask, n, o), new, old)

    def physics_steps(self, d: mjx.Data, cmd: Command) -> mjx.Data:
        """One control step of a batch (leading axis: episode): ``n_substeps`` of ``mjx.step`` with the
        command held, arranged for tracing: the batch axis inside the scan over substeps (a vmapped scan
        is traced again per round of its batching fixpoint), and ``mjx.step`` as its two halves, the
        forward pass being :attr:`forward_batch`, which a slot's restart calls too (one trace serves both)."""
        d = d.replace(mocap_pos=cmd.mocap_pos, mocap_quat=cmd.mocap_quat, ctrl=cmd.ctrl)
        d, _ = jax.lax.scan(lambda d, _: (self.integrate_batch(self.forward_batch(d)), None), d, None,
                            length=self.scene.n_substeps)
        return d

    def retired(self, data: mjx.Data, rows: np.ndarray) -> None:
        """Count what the episodes that ended in slots ``rows`` left in ``data`` (nothing here; MuJoCo
        Warp's overflows in mjx-warp)."""

    def physics_parts(self) -> list | None:
        """What the physics of a traced program is made of (:mod:`traced_program_cache`'s key): the model
        (its MJB bytes, MuJoCo's version), MJX's sources and this module's. None once ``mx`` was replaced
        (a benchmark changing solver options): the model's bytes would no longer say what it is, so no key."""
        if self.mx is not self._put_mx:
            return None
        return [self._model_bytes, mujoco.__version__, _sources_digest(), repr(self.sharding)]

    @contextlib.contextmanager
    def physics_stood_in(self):
        """The batch's forward pass and integration replaced by the identity while tracing: the
        program around the physics in a second, for :mod:`traced_program_cache`'s key."""
        saved = self.forward_batch, self.integrate_batch
        self.forward_batch = self.integrate_batch = lambda d: d
        try:
            yield
        finally:
            self.forward_batch, self.integrate_batch = saved

    # ---- episodes -------------------------------------------------------------------------
    def make_rollout(self, controller: Controller, horizon: int | None = None) -> "StreamedRollout":
        return StreamedRollout(self, controller, horizon or self.scene.horizon, keep_program=True)

    def compile(self, rollout: "StreamedRollout", specs) -> "StreamedRollout":
        """Ahead-of-time compile for ``specs``' batch, which becomes the number of usable slots."""
        rollout.compile_for(len(jax.tree.leaves(specs)[0]), jax.tree.map(lambda x: x[0], specs))
        return rollout

    def raw_physics(self, batch: int, n_control_steps: int):
        """Fixed-control physics only, same substeps, for the benchmark's baseline."""
        scene = self.scene
        nominal = jax.tree.map(lambda x: x[0], scene.variant_params())

        def run(keys):  # the study program's shape (physics_steps)
            inits = jax.vmap(lambda key: scene.reset(key, nominal))(keys)
            cmd = Command(mocap_pos=inits.mocap_pos, mocap_quat=inits.mocap_quat, ctrl=inits.ctrl)
            d = self.forward_batch(self.blank_batch(inits))
            d, _ = jax.lax.scan(lambda d, _: (self.physics_steps(d, cmd), None), d, None, length=n_control_steps)
            return d.qpos

        return jax.jit(run)


# mjx.step is the forward pass and then one of these (MJX 3.17's own functions, private API: mujoco
# and mujoco-mjx are pinned together); the scenes use implicitfast.
INTEGRATORS = {mjx.IntegratorType.EULER: mjx_forward.euler, mjx.IntegratorType.IMPLICITFAST: mjx_forward.implicit}


def model_bytes(model: mujoco.MjModel) -> np.ndarray:
    """The model as MuJoCo's binary file (MJB) would hold it: every array and option."""
    buffer = np.empty(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buffer)
    return buffer


@functools.cache
def _sources_digest() -> str:
    """MJX's Python sources and this module's, hashed (a program's physics is traced from them)."""
    files = sorted(pathlib.Path(mjx.__file__).parent.rglob("*.py")) + [pathlib.Path(__file__)]
    return traced_program_cache.digest([str(f.relative_to(f.parents[1])) + "\n" + f.read_text() for f in files])


def where_rows(mask: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    """Row i of ``new`` where ``mask[i]``, else of ``old`` (leading axis: slot)."""
    if old.size == 0:  # nothing to choose; ``where`` would drop the array's sharding, and a trace would miss
        return old
    return jnp.where(mask.reshape(mask.shape + (1,) * (new.ndim - 1)), new, old)


@dataclasses.dataclass
class Layout:
    """Slot indices: each device's share of slots ends in :data:`TAIL_SLOTS` never-used ones (XLA's
    CPU loops compute a batch's last elements on another code path, see slots), so an
    episode's numbers do not depend on the slot it runs in."""

    per_device: int  # usable slots per device
    n_devices: int

    @property
    def n_slots(self) -> int:
        return self.n_devices * (self.per_device + TAIL_SLOTS)

    @property
    def usable(self) -> np.ndarray:
        return np.arange(self.n_slots) % (self.per_device + TAIL_SLOTS) < self.per_device


class StreamedRollout:
    """MJX's rollout: continuous batching of episodes over a fixed number of slots.

    ``stream(blocks)`` takes blocks of specs with their episode ids (fewer ids than specs: the rest
    is padding, never run) and yields ``(ids, results)`` as episodes end, exactly as the C engine's
    ``EngineRollout.stream``. Calling it on one batch of specs returns that batch's results.
    ``stepped_slot_steps`` counts the control steps the usable slots were stepped (live or not).
    ``keep_program``: look the traced program up in, and keep it in, :mod:`traced_program_cache` (when
    the persistent cache is on and the backend can say what its physics is).
    """

    def __init__(self, backend: MJXBackend, controller: Controller, horizon: int, keep_program: bool = False):
        self.backend, self.controller, self.horizon = backend, controller, horizon
        self.segment = segment_length(horizon)
        self.keep_program = keep_program
        self.program, self.layout, self.compile_phases = None, None, {}
        self.stepped_slot_steps = 0

    # ---- the compiled program -------------------------------------------------------------
    def _restart(self, specs: EpisodeSpec, slots: Slots, fresh):
        """The slots' physics and controller states with those ``fresh`` started from their specs.
        The fresh slots' blank data is laid into the old before the forward pass (whose result is
        then kept only for them), so that it has the stepped data's types and sharding and the
        forward pass traced for the physics step serves here too."""
        be, keep = self.backend, lambda new, old: jax.tree.map(lambda n, o: where_rows(fresh, n, o), new, old)
        blank = be.blank_batch(self._inits(specs))
        data = be.where_data(fresh, be.forward_batch(be.where_data(fresh, blank, slots.data)), slots.data)
        return data, keep(jax.vmap(self.controller.init)(specs, data.sensordata), slots.state)

    def _inits(self, specs: EpisodeSpec) -> PhysicsInit:
        """The episodes' initial physics states (leading axis: slot)."""
        scene = self.backend.scene
        return jax.vmap(lambda spec: scene.reset(jax.random.fold_in(spec.key, KeyStream.RESET), spec.variant))(specs)

    def _advance(self, specs: EpisodeSpec, slots: Slots, fresh, ended) -> Slots:
        """Every slot (leading axis): restart those ``fresh`` from their ``specs``, then a segment of
        control steps; results are latched at the step that finds the episode done, or at the
        horizon. The per-episode functions are vmapped inside the scan (see ``physics_steps``)."""
        ctl, be = self.controller, self.backend
        data, state = self._restart(specs, slots, fresh)
        steps = jnp.where(fresh, 0, slots.steps)
        control, finish = jax.vmap(ctl.step), jax.vmap(ctl.finish)

        def body(carry, _):
            data, state, steps, ended, results = carry
            state, cmd = control(specs, state, data.sensordata)
            data, steps = be.physics_steps(data, cmd), steps + 1
            ends = ~ended & (state.metrics.done | (steps >= self.horizon))
            results = jax.tree.map(lambda new, old: where_rows(ends, new, old),
                                   finish(specs, state, data.sensordata), results)
            return (data, state, steps, ended | ends, results), None

        carry = (data, state, steps, ended, slots.results)
        (data, state, steps, ended, results), _ = jax.lax.scan(body, carry, None, length=self.segment)
        return Slots(data=data, state=state, steps=steps, ended=ended, results=results)

    def _slot_shapes(self, n: int, spec: EpisodeSpec) -> Slots:
        """Shapes of ``n`` slots (nothing is computed; the forward pass keeps the data's shapes, so the
        blank data stands for it and only cheap functions are traced). Every field has the slot axis,
        except what a backend's data holds once for all slots (MuJoCo Warp's contact pool)."""
        be, ctl = self.backend, self.controller

        def batch(specs):
            data = be.blank_batch(self._inits(specs))
            state = jax.vmap(ctl.init)(specs, data.sensordata)
            return Slots(data=data, state=state, steps=jnp.zeros(n, jnp.int32), ended=jnp.ones(n, jnp.bool_),
                         results=jax.vmap(ctl.finish)(specs, state, data.sensordata))
        return jax.eval_shape(batch, jax.tree.map(lambda x: jax.ShapeDtypeStruct((n,) + np.shape(x), x.dtype), spec))

    def bytes_per_slot(self, spec: EpisodeSpec) -> int:
        """Bytes one slot's state takes on a device (its spec included)."""
        leaves = jax.tree.leaves((self._slot_shapes(1, spec), spec))
        return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in leaves))

    def compile_for(self, usable: int, spec: EpisodeSpec) -> None:
        """Compile the segment program for ``usable`` slots (all devices together; one spec shows the
        structure); ``memory_analysis`` then holds the compiled program's buffer sizes.

        The program is traced and lowered as a ``jax.export`` artifact on flat arrays (or found in
        :mod:`traced_program_cache`, skipping the trace), then compiled (or found in JAX's persistent cache):
        the same steps whether or not it was kept, so a kept program compiles to the same executable."""
        be = self.backend
        # JAX's traces of small functions (jnp.clip, argsort, ...) are cached per process, and the
        # program's StableHLO shares or duplicates their functions depending on what was traced before
        # (raw physics, an earlier study): a new text, a new persistent-cache key, a full recompile.
        # From empty caches the same program lowers to the same text in any process (measured). The
        # price: the process's other jitted functions are traced again at their next call.
        jax.clear_caches()
        self.layout = Layout(per_device=usable // be.n_devices, n_devices=be.n_devices)
        n = self.layout.n_slots
        shapes, args, flat = self._flat_program(self.layout, spec)
        leaves = jax.tree.leaves(args)
        t0 = time.perf_counter()
        key = self._program_key(flat, leaves)
        t1 = time.perf_counter()
        exported = traced_program_cache.load(key) if key else None
        kept = exported is not None
        if not kept and be.exportable:
            jax.clear_caches()  # the key's trace must not change the program's text (see above)
            # Every output split over the devices along the slot axis, as the inputs it comes back as
            # (XLA would otherwise replicate a zero-size field, and the next call's input would not match).
            exported = traced_program_cache.export(jax.jit(flat, out_shardings=be.sharding), leaves)
            if key and exported is not None:
                traced_program_cache.store(key, exported)
        t2 = time.perf_counter()
        traced_program_cache.prepare_kernels(be.devices[0])
        donate = tuple(range(len(jax.tree.leaves(args[0])))) if be.devices[0].platform != "cpu" else ()
        program = flat if exported is None else exported.call  # not exportable: traced again here
        lowered = jax.jit(program, out_shardings=be.sharding, donate_argnums=donate).lower(*leaves)
        t3 = time.perf_counter()
        self.program = SegmentProgram(lowered.compile(), jax.tree.structure(args[0]))
        # Timed apart: a persistent-cache hit saves only XLA's compile, a kept program the trace too.
        self.compile_phases = {"program_kept": kept, "key_s": round(t1 - t0, 3), "trace_s": round(t2 - t1, 3),
                               "lower_s": round(t3 - t2, 3), "xla_compile_s": round(time.perf_counter() - t3, 3)}
        self._empty = jax.jit(lambda: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes),
                              out_shardings=be.sharding)
        memory = self.program.compiled.memory_analysis()
        self.memory_analysis = None if memory is None else {
            f: int(getattr(memory, f)) for f in ("argument_size_in_bytes", "output_size_in_bytes",
                                                  "temp_size_in_bytes", "alias_size_in_bytes")}

    def _flat_program(self, layout: Layout, spec: EpisodeSpec):
        """The slots' shapes, the program's arguments for ``layout`` (shapes: slots, specs, fresh,
        ended) and the program as a function of their leaves, returning the new slots' leaves."""
        be, n = self.backend, layout.n_slots
        placed = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=be.sharding)
        shaped = lambda x: placed(jax.ShapeDtypeStruct((n,) + tuple(np.shape(x)), x.dtype))
        shapes = self._slot_shapes(n, spec)
        args = (jax.tree.map(placed, shapes), jax.tree.map(shaped, jax.eval_shape(lambda s: s, spec)),
                shaped(jnp.bool_(True)), shaped(jnp.bool_(True)))
        in_tree = jax.tree.structure(args)

        def flat(*leaves):
            slots, specs, fresh, ended = jax.tree.unflatten(in_tree, leaves)
            return jax.tree.leaves(self._advance(specs, slots, fresh, ended))
        return shapes, args, flat

    def program_key(self, usable: int, spec: EpisodeSpec) -> str | None:
        """The key :meth:`compile_for` looks its program up under (nothing is compiled), or None."""
        _, args, flat = self._flat_program(Layout(usable // self.backend.n_devices, self.backend.n_devices), spec)
        return self._program_key(flat, jax.tree.leaves(args))

    def _program_key(self, flat, leaves) -> str | None:
        """:mod:`traced_program_cache`'s key for a program, or None when it is not to be kept: not asked to
        (``keep_program``), the persistent cache off, or a backend that cannot say what its physics
        is (the tests' stand-in backends; a replaced model)."""
        parts = self.backend.physics_parts()
        if not (self.keep_program and traced_program_cache.folder()) or parts is None:
            return None
        with self.backend.physics_stood_in():
            stand_in = jax.make_jaxpr(flat)(*leaves)
        return traced_program_cache.program_key(stand_in, parts, self.backend.devices)

    def stats(self) -> dict:
        """For the run info: the slots, the segment, the control steps stepped, the program's memory."""
        return {"segment_steps": self.segment, "slots": self.layout.n_slots, "slot_steps": self.stepped_slot_steps,
                **self.compile_phases, **{f"program_{f}": v for f, v in (self.memory_analysis or {}).items()},
                **self.backend.physics_stats()}

    # ---- the host's side ------------------------------------------------------------------
    def __call__(self, specs: EpisodeSpec) -> dict:
        """Roll out one batch of specs (compiling for its size if needed); returns its results."""
        n = len(jax.tree.leaves(specs)[0])
        if self.program is None:
            self.compile_for(n, jax.tree.map(lambda x: x[0], specs))
        results = {}
        for ids, out in self.stream([(specs, np.arange(n))]):
            for field, values in out.items():
                results.setdefault(field, np.empty((n,) + values.shape[1:], values.dtype))[ids] = values
        return results

    def stream(self, blocks):
        """Yield ``(ids, results)`` for the episodes of ``blocks`` (``(specs, ids)`` pairs) as they end."""
        queue = SpecQueue(blocks)
        if not queue.ready():
            return
        layout, place = self.layout, lambda x: jax.device_put(x, self.backend.sharding)
        ids = np.full(layout.n_slots, -1)
        specs = queue.copies(layout.n_slots)  # every slot needs a spec: the never-used ones too
        fresh, ended = np.ones(layout.n_slots, bool), np.ones(layout.n_slots, bool)
        slots = self._empty()
        while True:
            free = np.flatnonzero(layout.usable & (ids < 0))
            to, episode_ids = queue.take_into(specs, free)
            ids[to], fresh[to] = episode_ids, True
            occupied = ids >= 0
            if not occupied.any():
                return
            ended = np.where(fresh, ~occupied, ended)
            slots = self.program(slots, place(specs), place(fresh), place(ended))
            self.stepped_slot_steps += self.segment * int(layout.usable.sum())
            ended, results = jax.device_get((slots.ended, slots.results))
            ended = np.array(ended)
            retiring = np.flatnonzero(occupied & ended)
            if retiring.size:
                self.backend.retired(slots.data, retiring)  # what a backend counts per episode
                yield ids[retiring], {f: np.asarray(v)[retiring] for f, v in results.items()}
            ids[retiring] = -1
            fresh[:] = False


class SegmentProgram:
    """The compiled segment program called on pytrees (it is compiled on flat arrays, as exported)."""

    def __init__(self, compiled, slots_tree):
        self.compiled, self.slots_tree = compiled, slots_tree

    def __call__(self, slots: Slots, specs, fresh, ended) -> Slots:
        return jax.tree.unflatten(self.slots_tree, self.compiled(*jax.tree.leaves((slots, specs, fresh, ended))))

    def as_text(self) -> str:
        return self.compiled.as_text()


class SpecQueue:
    """Episodes waiting for a slot, block by block, as host arrays."""

    def __init__(self, blocks):
        self.blocks, self.specs, self.ids, self.next = iter(blocks), None, np.arange(0), 0

    def ready(self) -> bool:
        """Whether an episode is waiting (taking the next block when this one is used up)."""
        while self.next >= len(self.ids):
            block = next(self.blocks, None)
            if block is None:
                return False
            specs, ids = block
            self.specs, self.ids, self.next = jax.device_get(specs), np.asarray(ids), 0
        return True

    def copies(self, n: int):
        """``n`` copies of the waiting episode's spec (what a slot without an episode runs)."""
        return jax.tree.map(lambda x: np.repeat(np.asarray(x)[self.next:self.next + 1], n, axis=0), self.specs)

    def take_into(self, specs, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Write the next waiting episodes' specs into rows ``free`` of ``specs`` (in order, as many
        as wait); returns the rows filled and their episode ids."""
        to, taken = [], []
        while len(to) < len(free) and self.ready():
            k = min(len(free) - len(to), len(self.ids) - self.next)
            rows, source = free[len(to):len(to) + k], np.arange(self.next, self.next + k)
            for dst, src in zip(jax.tree.leaves(specs), jax.tree.leaves(self.specs)):
                dst[rows] = np.asarray(src)[source]
            to.extend(rows.tolist())
            taken.extend(self.ids[source].tolist())
            self.next += k
        return np.asarray(to, np.int64), np.asarray(taken, np.int64)
