"""MuJoCo Warp backend: the C engine's loop and slots, with each control step's physics on MuJoCo Warp.

MuJoCo Warp (the ``mujoco_warp`` that mujoco-mjx bundles, on NVIDIA's ``warp-lang``) steps
thousands of worlds at once in GPU kernels, built for contact-rich scenes. Everything around the
physics is the C engine backend's: the same jitted controller, the same continuous batching and
shared physics (:class:`~saps_mjx.backends.mujoco_backend.EngineRollout`), the same full physics
state vectors (``mjSTATE_FULLPHYSICS``) between control steps. Only :meth:`WarpBackend.physics_step`
differs: the live rows' states and commands go into a fixed set of Warp worlds, ``n_substeps`` of
``mujoco_warp.step`` run (one captured CUDA graph on a GPU), and the states and sensors come back.

Warp computes in float32 where the C engine computes in float64, and its collision and solver
kernels are its own, so its episodes are not the C engine's bit for bit: ``scripts/warp_check.py``
compares the two on paired episodes (success flips per method) and checks run-to-run reproducibility.
On a CPU Warp runs its kernels through LLVM: correct, and far slower than the C engine (a check, not
a way to run studies).
"""

from __future__ import annotations

import contextlib
import functools
import io
import time

import mujoco
import numpy as np

from saps_mjx.backends.mujoco_backend import CONTROL_SPEC, STATE_SPEC, MuJoCoBackend

INSTALL_HINT = "backend warp: needs warp-lang (pip install -e '.[warp]'); choose another with --backend"


@functools.cache
def warp_modules():
    """``(warp, mujoco_warp)``, imported once and quietly (Warp prints a banner at initialisation)."""
    try:
        import warp as wp
    except ImportError as e:
        raise RuntimeError(INSTALL_HINT) from e
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING  # no line per kernel module compiled or loaded
    with contextlib.redirect_stdout(io.StringIO()):
        wp.init()
        import mujoco.mjx.third_party.mujoco_warp as mjw  # the MuJoCo Warp that matches this mujoco-mjx
    return wp, mjw


class WarpBackend(MuJoCoBackend):
    name = "warp"

    def __init__(self, scene, device: str | None = None, share_physics: bool = True):
        # The C engine's data serves the resets (one mj_forward per episode at its start, as there).
        super().__init__(scene, nthread=1, share_physics=share_physics)
        wp, mjw = warp_modules()
        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device) if device else wp.get_preferred_device()
        self.on_gpu = self.device.is_cuda
        with wp.ScopedDevice(self.device):
            self.wmodel = mjw.put_model(scene.model)
        # Overflows are counted per row from the data's bitmask (see ``physics_stats``), never printed
        # from inside the kernels as lines in the user's terminal.
        self.wmodel.opt.warn_overflow = 0
        self.overflows = {"solver_cap": 0, "capacity": 0}  # live row control steps with each kind
        self._solver_bits = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
        self.nctrl = mujoco.mj_stateSize(scene.model, CONTROL_SPEC)
        self.worlds = None  # the Warp data and transfer buffers, made for the first batch (see ``_buffers``)
        # Warp's atomics (contact lists, constraint assembly) can order floating-point sums differently
        # from run to run on a GPU; on a CPU its kernels run one world after another.
        self.deterministic = not self.on_gpu
        self.warp_version = wp.__version__

    @staticmethod
    def default_batch_size() -> int:
        # A choice: a GPU's substep costs about the same for a few thousand worlds as for one, so
        # slots are cheap there; on a CPU, Warp is a correctness check and small batches suffice.
        return 8192 if cuda_available() else 64

    # ---- physics --------------------------------------------------------------------------
    def _buffers(self, batch):
        """The rollout's output buffers (only a control step's last substep is kept), and Warp
        worlds for ``batch`` rows (made again only when a larger batch comes)."""
        if self.worlds is None or self.worlds.n < batch:
            self.worlds = Worlds(self, batch)
        return (np.empty((batch, 1, self.nstate)), np.empty((batch, 1, self.model.nsensordata)))

    def physics_step(self, states: np.ndarray, controls: np.ndarray, out_state, out_sensor):
        """One control step for the rows given: ``n_substeps`` Warp steps with the controls held.
        Worlds past the given rows step whatever they held; their results are never read."""
        k = states.shape[0]
        t0 = time.perf_counter()
        overflow = self.worlds.step(states, controls, out_state[:k, -1], out_sensor[:k, -1])
        self.physics_s += time.perf_counter() - t0
        self.overflows["solver_cap"] += int(np.count_nonzero(overflow & self._solver_bits))
        self.overflows["capacity"] += int(np.count_nonzero(overflow & ~self._solver_bits))
        return out_state[:k, -1], out_sensor[:k, -1]

    def physics_stats(self) -> dict:
        """For the run info: Warp's version and device, and the live row control steps whose solver
        stopped at its iteration cap (as the C engine's does, silently) or whose contact or constraint
        buffers overflowed (physics with contacts left out: none expected at the default sizes)."""
        return {**super().physics_stats(), "warp_version": self.warp_version, "warp_device": str(self.device),
                "warp_solver_cap_row_steps": self.overflows["solver_cap"],
                "warp_buffer_overflow_row_steps": self.overflows["capacity"]}


class Worlds:
    """A fixed number of Warp worlds with their input and output arrays, and the program of one
    control step on them (reset, set state and controls, a forward pass, ``n_substeps`` steps, read
    state and sensors), captured as one CUDA graph on a GPU."""

    def __init__(self, backend: WarpBackend, n: int):
        wp, mjw, scene = backend.wp, backend.mjw, backend.scene
        self.backend, self.n = backend, n
        with wp.ScopedDevice(backend.device):
            self.data = mjw.make_data(scene.model, nworld=n)
            pinned = backend.on_gpu
            self.host_in = wp.zeros((n, backend.nstate), dtype=float, device="cpu", pinned=pinned)
            self.host_ctrl = wp.zeros((n, backend.nctrl), dtype=float, device="cpu", pinned=pinned)
            self.host_out = wp.zeros((n, backend.nstate), dtype=float, device="cpu", pinned=pinned)
            self.host_sensor = wp.zeros((n, scene.model.nsensordata), dtype=float, device="cpu", pinned=pinned)
            self.host_overflow = wp.zeros(n, dtype=int, device="cpu", pinned=pinned)
            self.state_in = wp.zeros((n, backend.nstate), dtype=float)
            self.ctrl_in = wp.zeros((n, backend.nctrl), dtype=float)
            self.state_out = wp.zeros((n, backend.nstate), dtype=float)
            # The worlds start from the model's reference state, so that unused ones step sane physics.
            ref = mujoco.MjData(scene.model)
            mujoco.mj_forward(scene.model, ref)
            start = np.empty(backend.nstate)
            mujoco.mj_getState(scene.model, ref, start, STATE_SPEC)
            self.host_in.numpy()[:] = start
            self.graph = None
            if backend.on_gpu:
                self._program()  # compile every kernel before capturing (a capture cannot compile)
                with wp.ScopedCapture() as capture:
                    self._program()
                self.graph = capture.graph

    def _program(self):
        """A control step on every world, from ``state_in`` and ``ctrl_in`` to ``state_out`` and the
        data's sensors (MuJoCo's order: a step's sensors are those of its forward pass)."""
        be, mjw = self.backend, self.backend.mjw
        # A world's data holds more than the state vector: the solver's warm start, and velocities of
        # the last step that a step reads before it recomputes them (cvel and cdof_dot, found by
        # copying fields between worlds). Reset, set the state, and compute everything from it (one
        # forward pass), so that a row's physics depends only on its state and command, never on the
        # world it was given: rows move between worlds from one control step to the next.
        mjw.reset_data(be.wmodel, self.data)
        mjw.set_state(be.wmodel, self.data, self.state_in, int(STATE_SPEC))
        mjw.set_state(be.wmodel, self.data, self.ctrl_in, int(CONTROL_SPEC))
        mjw.forward(be.wmodel, self.data)
        for _ in range(be.scene.n_substeps):
            mjw.step(be.wmodel, self.data)
        mjw.get_state(be.wmodel, self.data, self.state_out, int(STATE_SPEC))

    def step(self, states, controls, out_state, out_sensor) -> np.ndarray:
        wp, k = self.backend.wp, states.shape[0]
        with wp.ScopedDevice(self.backend.device):
            self.host_in.numpy()[:k] = states
            self.host_ctrl.numpy()[:k] = controls
            wp.copy(self.state_in, self.host_in)
            wp.copy(self.ctrl_in, self.host_ctrl)
            if self.graph is not None:
                wp.capture_launch(self.graph)
            else:
                self._program()
            wp.copy(self.host_out, self.state_out)
            wp.copy(self.host_sensor, self.data.sensordata)
            wp.copy(self.host_overflow, self.data.overflow)
            wp.synchronize_device(self.backend.device)
            out_state[:] = self.host_out.numpy()[:k]
            out_sensor[:] = self.host_sensor.numpy()[:k]
            # Unused worlds keep stepping their own last state, never a stale copy of another's.
            self.host_in.numpy()[k:] = self.host_out.numpy()[k:]
            return self.host_overflow.numpy()[:k].copy()  # this step's overflow bits (reset clears them)


def available() -> bool:
    """Whether warp-lang is installed (``bench --backend all`` leaves the backend out otherwise)."""
    try:
        warp_modules()
    except RuntimeError:
        return False
    return True


@functools.cache
def cuda_available() -> bool:
    """Whether Warp sees an NVIDIA GPU (its kernels' fast path)."""
    try:
        wp, _ = warp_modules()
    except RuntimeError:
        return False
    return wp.get_cuda_device_count() > 0
