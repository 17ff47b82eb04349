"""MJX backend with MuJoCo Warp's physics: the whole control step in one compiled program on the GPU.

The MJX backend's streamed rollout (:class:`~saps_mjx.backends.mjx_backend.StreamedRollout`: policy,
operator, arbitration, controller, physics, metrics and the slots' restarts in one jitted segment of
control steps, continuous batching between segments) with MJX's Warp implementation for the physics
(``mjx.put_model(model, impl="warp")``): each substep is one call of MuJoCo Warp's ``step`` on every slot
at once, inside the same XLA program, so no state crosses to the host between control steps. The
``warp`` backend instead keeps the C engine's Python loop around Warp's kernels and moves every control
step's states through the host.

What differs from MJX's JAX physics:

- **Data held once for all slots.** MuJoCo Warp keeps one contact pool for all its worlds (``naconmax``
  contacts in all, ``nconmax`` per slot on average; a world may use more than its share while others
  use less). Those fields have no slot axis; restarting slots selects rows of the others only. Sizes
  are MuJoCo Warp's defaults for the model (as the ``warp`` backend's), so the two step the same buffers.
- **Overflows are counted, not printed**: episodes whose solver stopped at its iteration cap, or whose
  contacts or constraints overflowed Warp's buffers, in the run info (``warp_solver_cap_episodes``,
  ``warp_buffer_overflow_episodes``).
- **One device.** The contact pool belongs to one program on one device; several GPUs would need one
  pool per device (a ``shard_map``), not done here.
- **Not kept as a traced program.** Warp's kernels are calls into Python-registered FFI targets, which a
  ``jax.export`` artifact cannot carry, so every process traces the program (XLA's persistent cache
  still serves the compile).
- **Reproducibility.** On a CPU (Warp's LLVM path) Warp runs worlds one after another: a row's physics
  does not depend on its slot or on the batch. On a GPU its atomics order floating-point sums
  differently from run to run, as the ``warp`` backend's do.
"""

from __future__ import annotations

import contextlib
import io
import os

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.backends.base import Backend
from saps_mjx.backends.mjx_backend import INTEGRATORS, MJXBackend, mjx, where_rows
from saps_mjx.backends.warp_backend import INSTALL_HINT, warp_modules
from saps_mjx.scenes.base import Command, PhysicsInit
from saps_mjx.core.errors import UserError

INSTALL_HINT = INSTALL_HINT.replace("backend warp:", "backend mjx-warp:")
# Slots at most when the user gives none (a choice, measured on one H100 80GB with the pick scene): at
# 24,992 slots, what the memory estimate allowed, Warp ran out of GPU memory for its own temporaries
# beside XLA's buffers of the slots' data; 16,384 ran, and was the fastest of 4,096, 8,192 and 16,384.
MAX_AUTO_SLOTS = 16384


def _field(path) -> str:
    """A data leaf's MJX field name (``contact__dist`` for ``d._impl.contact__dist``)."""
    from mujoco.mjx._src.types import tree_path_to_attr_str

    return tree_path_to_attr_str(path)


class MJXWarpBackend(MJXBackend):
    name = "mjx-warp"
    exportable = False  # FFI calls into Warp: traced in each process (see the module docstring)

    def __init__(self, scene, devices=None, nconmax: int | None = None, njmax: int | None = None):
        Backend.__init__(self, scene)
        try:
            wp, mjw = warp_modules()
        except RuntimeError as e:
            raise RuntimeError(INSTALL_HINT) from e
        from mujoco.mjx.warp import types as mjx_warp_types

        self._non_vmap = frozenset(mjx_warp_types.DATA_NON_VMAP)  # fields without the slot axis
        device = (list(devices) if devices else jax.local_devices())[0]
        if device.platform not in ("cpu", "gpu") or (device.platform == "gpu"
                                                    and "nvidia" not in device.device_kind.lower()):
            raise RuntimeError(f"backend mjx-warp: MuJoCo Warp runs on NVIDIA GPUs and CPUs, not on "
                               f"{device.device_kind}; choose another with --backend")
        self.devices, self.n_devices = [device], 1
        mesh = jax.sharding.Mesh(np.asarray(self.devices), ("episodes",))
        self.sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("episodes"))
        model = scene.model
        if model.opt.integrator not in INTEGRATORS:
            raise UserError(f"{scene.name}: option integrator must be Euler or implicitfast for MJX, got "
                            f"{model.opt.integrator}")
        # MuJoCo Warp's own defaults for this model (the warp backend's buffers): contacts per world
        # (the pool holds this many per slot) and constraint rows per world.
        with wp.ScopedDevice("cpu"):
            sizes = mjw.make_data(model, nworld=1)
        self.nconmax, self.njmax = int(nconmax or sizes.naconmax), int(njmax or sizes.njmax)
        # Who captures Warp's CUDA graphs (mjx.put_model's default on a GPU: Warp, per call):
        # SAPS_MJX_WARP_GRAPH_MODE=NONE|JAX|WARP|WARP_STAGED|WARP_STAGED_EX chooses another.
        mode = os.environ.get("SAPS_MJX_WARP_GRAPH_MODE")
        graph_mode = None if not mode else getattr(wp.JaxCallableGraphMode, mode.upper())
        with contextlib.redirect_stdout(io.StringIO()):
            mx = mjx.put_model(model, device=device, impl="warp", graph_mode=graph_mode)
            one = mjx.make_data(model, device=device, impl="warp", naconmax=self.nconmax, njmax=self.njmax)
        # Overflows are read per episode from the data's bitmask (``retired``), never printed by the kernels.
        self.mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=0)))
        self._one = jax.device_get(one)  # one world's blank data, on the host: the pattern of every slot's
        for path, x in jax.tree_util.tree_flatten_with_path(self._one)[0]:
            name = _field(path)
            if name.startswith("contact__") and x.size and not (x == x.flat[0]).all():
                raise RuntimeError(f"mjx-warp: expected a uniform blank contact field, got {name}")
        self.forward_batch = jax.jit(jax.vmap(lambda d: mjx.forward(self.mx, d)))
        self.step_batch = jax.vmap(lambda d: mjx.step(self.mx, d))  # forward pass and integration: one Warp call
        self.integrate_batch = None  # no separate integration: see physics_steps
        self._put_mx = None  # physics_parts: no kept program
        self.deterministic = device.platform == "cpu"
        self.overflows = {"solver_cap": 0, "capacity": 0}  # episodes with each kind
        self._solver_bits = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
        self.warp_version = wp.__version__

    def auto_batch_size(self, controller, spec, work_left: int) -> int:
        """MJX's choice from free memory, at most :data:`MAX_AUTO_SLOTS`."""
        return min(super().auto_batch_size(controller, spec, work_left), MAX_AUTO_SLOTS)

    # ---- physics --------------------------------------------------------------------------
    def blank_data(self, init: PhysicsInit):
        raise NotImplementedError("mjx-warp: slots' data is made for the whole batch (blank_batch)")

    def blank_batch(self, inits: PhysicsInit) -> mjx.Data:
        """The slots' initial data before the forward pass: what ``jax.vmap`` of ``mjx.make_data(model,
        impl="warp", naconmax=nconmax * slots, njmax=njmax)`` gives, made from one world's blank data
        inside the program (the contact pool as fills, not as constants), with the episodes' states."""
        n = inits.qpos.shape[0]
        pool = self.nconmax * n
        one = self._one.replace(_impl=self._one._impl.replace(naconmax=pool, naccdmax=pool))

        def grow(path, x):
            name = _field(path)
            if name not in self._non_vmap:
                return jnp.broadcast_to(jnp.asarray(x), (n,) + x.shape)
            if name.startswith("contact__") and x.shape[0]:  # the pool: nconmax per slot, uniform when blank
                return jnp.full((pool,) + x.shape[1:], x.flat[0], x.dtype)
            return jnp.asarray(x)

        d = jax.tree_util.tree_map_with_path(grow, one)
        fields = dict(qpos=inits.qpos, qvel=inits.qvel, mocap_pos=inits.mocap_pos, mocap_quat=inits.mocap_quat,
                      ctrl=inits.ctrl)
        return d.replace(**{f: jnp.asarray(v).astype(getattr(d, f).dtype) for f, v in fields.items()})

    def where_data(self, mask: jax.Array, new: mjx.Data, old: mjx.Data) -> mjx.Data:
        """``new``'s rows where ``mask``, else ``old``'s; the fields held once for all slots (the contact
        pool, rebuilt by every forward pass) are ``new``'s."""
        return jax.tree_util.tree_map_with_path(
            lambda path, n, o: n if _field(path) in self._non_vmap else where_rows(mask, n, o), new, old)

    def physics_steps(self, d: mjx.Data, cmd: Command) -> mjx.Data:
        """One control step of every slot: ``n_substeps`` of MuJoCo Warp's ``step`` with the command held."""
        d = d.replace(mocap_pos=cmd.mocap_pos.astype(d.mocap_pos.dtype),
                      mocap_quat=cmd.mocap_quat.astype(d.mocap_quat.dtype), ctrl=cmd.ctrl.astype(d.ctrl.dtype))
        d, _ = jax.lax.scan(lambda d, _: (self.step_batch(d), None), d, None, length=self.scene.n_substeps)
        return d

    def physics_parts(self) -> list | None:
        return None  # Warp's FFI targets cannot be kept in a traced program (see the module docstring)

    @contextlib.contextmanager
    def physics_stood_in(self):
        saved = self.forward_batch, self.step_batch
        self.forward_batch = self.step_batch = lambda d: d
        try:
            yield
        finally:
            self.forward_batch, self.step_batch = saved

    # ---- what the run info says -----------------------------------------------------------
    def retired(self, data: mjx.Data, rows: np.ndarray) -> None:
        """Count the overflows of the episodes that ended in slots ``rows`` (the bits accumulate over an
        episode; a restart clears them)."""
        bits = np.asarray(jax.device_get(data._impl.overflow))[rows]
        self.overflows["solver_cap"] += int(np.count_nonzero(bits & self._solver_bits))
        self.overflows["capacity"] += int(np.count_nonzero(bits & ~self._solver_bits))

    def physics_stats(self) -> dict:
        """For the run info: Warp's version and device, the buffers per slot, and the episodes whose
        solver stopped at its iteration cap (as the C engine's does, silently) or whose contacts or
        constraints overflowed Warp's buffers (physics with contacts left out: none expected)."""
        return {"warp_version": self.warp_version, "warp_device": str(self.devices[0]),
                "warp_nconmax": self.nconmax, "warp_njmax": self.njmax,
                "warp_solver_cap_episodes": self.overflows["solver_cap"],
                "warp_buffer_overflow_episodes": self.overflows["capacity"]}


def available() -> bool:
    """Whether warp-lang is installed (``bench --backend all`` leaves the backend out otherwise)."""
    from saps_mjx.backends import warp_backend

    return warp_backend.available()
