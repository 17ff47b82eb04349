"""MuJoCo C-engine backend: ``mujoco.rollout`` steps the whole batch once per control step.

The controller (policy, operator, arbitration, metrics) is the same JAX code as on MJX, jitted for
the batch; only physics runs in C, on a persistent thread pool. The loop over control steps is in
Python, one iteration per control step for the whole batch -- never per episode.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

from saps_mjx.backends.base import Backend
from saps_mjx.controller import Controller, EpisodeSpec

CONTROL_SPEC = (mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_MOCAP_POS
                | mujoco.mjtState.mjSTATE_MOCAP_QUAT)
STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
EARLY_EXIT_EVERY = 10  # control steps between checks that the whole batch is done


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

    def __init__(self, scene, nthread: int | None = None):
        super().__init__(scene)
        self.model = scene.model
        self.nthread = nthread or default_threads()
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.pool = rollout.Rollout(nthread=self.nthread)
        self.nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)

    def close(self):
        self.pool.close()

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
        self.pool.rollout(models, self.datas, states, held, control_spec=CONTROL_SPEC,
                          nstep=self.scene.n_substeps, skip_checks=True, state=out_state,
                          sensordata=out_sensor)
        return out_state[:, -1], out_sensor[:, -1]

    def _buffers(self, batch):
        n = self.scene.n_substeps
        return (np.empty((batch, n, self.nstate)), np.empty((batch, n, self.model.nsensordata)))

    # ---- episodes -------------------------------------------------------------------------
    def make_rollout(self, controller: Controller, horizon: int | None = None):
        scene = self.scene
        horizon = horizon or scene.horizon
        reset = jax.jit(jax.vmap(lambda spec: scene.reset(jax.random.fold_in(spec.key, 0), spec.variant)))
        init = jax.jit(jax.vmap(controller.init))

        @jax.jit
        def step(specs, state, sensordata):
            state, cmd = jax.vmap(controller.step)(specs, state, sensordata)
            controls = jnp.concatenate([cmd.ctrl, cmd.mocap_pos.reshape(cmd.ctrl.shape[0], -1),
                                        cmd.mocap_quat.reshape(cmd.ctrl.shape[0], -1)], axis=-1)
            return state, controls

        finish = jax.jit(jax.vmap(controller.finish))

        def run(specs: EpisodeSpec, n_steps: int = horizon, trace: list | None = None):
            """Roll out; with ``trace`` (a list), append one :func:`trace_step` dict per control step."""
            phys = jax.device_get(reset(specs))
            states, sensors = self.initial_states(phys.qpos, phys.qvel, phys.mocap_pos, phys.mocap_quat,
                                                  phys.ctrl)
            state = init(specs, jnp.asarray(sensors, jnp.float32))
            out_state, out_sensor = self._buffers(states.shape[0])
            for t in range(n_steps):
                observed, physics = sensors, states
                state, controls = step(specs, state, jnp.asarray(sensors, jnp.float32))
                if trace is not None:
                    trace.append(trace_step(observed, physics, state))
                states, sensors = self.physics_step(states, np.asarray(controls, np.float64),
                                                    out_state, out_sensor)
                states, sensors = states.copy(), sensors.copy()
                # Finished episodes hold still and their metrics are frozen, so once every episode
                # of the batch is done the remaining steps cannot change a result: stop early.
                if t % EARLY_EXIT_EVERY == EARLY_EXIT_EVERY - 1 and bool(np.all(np.asarray(state.metrics.done))):
                    break
            return finish(specs, state, jnp.asarray(sensors, jnp.float32))

        return run

    def compile(self, run, specs):
        """Compile the jitted pieces (a one-step episode); returns ``run`` itself."""
        jax.block_until_ready(run(specs, 1))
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
