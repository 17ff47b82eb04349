"""MJX backend: the whole batch of episodes as one jitted program (scan over control steps)."""

from __future__ import annotations

import contextlib
import io

import jax
import numpy as np

with contextlib.redirect_stdout(io.StringIO()):  # mujoco-mjx prints a note when warp is absent
    from mujoco import mjx

from saps_mjx.backends.base import Backend
from saps_mjx.controller import Controller, EpisodeSpec
from scenes.base import Command, PhysicsInit


class MJXBackend(Backend):
    name = "mjx"

    def __init__(self, scene, devices=None):
        super().__init__(scene)
        self.mx = mjx.put_model(scene.model)
        # Episodes are independent: shard the batch axis over every local device (data parallel).
        self.devices = list(devices or jax.local_devices())
        self.n_devices = len(self.devices)
        mesh = jax.sharding.Mesh(np.asarray(self.devices), ("episodes",))
        self.sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("episodes"))

    def place(self, specs):
        """Put a batch of specs on the devices, split along the episode axis."""
        if self.n_devices == 1:
            return specs
        return jax.device_put(specs, self.sharding)

    # ---- physics --------------------------------------------------------------------------
    def init_data(self, init: PhysicsInit) -> mjx.Data:
        d = mjx.make_data(self.mx)
        d = d.replace(qpos=init.qpos, qvel=init.qvel, mocap_pos=init.mocap_pos, mocap_quat=init.mocap_quat,
                      ctrl=init.ctrl)
        return mjx.forward(self.mx, d)

    def physics_step(self, d: mjx.Data, cmd: Command) -> mjx.Data:
        d = d.replace(mocap_pos=cmd.mocap_pos, mocap_quat=cmd.mocap_quat, ctrl=cmd.ctrl)

        def substep(d, _):
            return mjx.step(self.mx, d), None

        d, _ = jax.lax.scan(substep, d, None, length=self.scene.n_substeps)
        return d

    # ---- episodes -------------------------------------------------------------------------
    def make_rollout(self, controller: Controller, horizon: int | None = None):
        """A function ``specs -> results`` for a batch of :class:`EpisodeSpec` (leading axis)."""
        scene = self.scene
        horizon = horizon or scene.horizon

        def one_episode(spec: EpisodeSpec):
            d = self.init_data(scene.reset(jax.random.fold_in(spec.key, 0), spec.variant))
            state = controller.init(spec, d.sensordata)

            def body(carry, _):
                d, state = carry
                state, cmd = controller.step(spec, state, d.sensordata)
                return (self.physics_step(d, cmd), state), None

            (d, state), _ = jax.lax.scan(body, (d, state), None, length=horizon)
            return controller.finish(spec, state, d.sensordata)

        return jax.jit(jax.vmap(one_episode))

    def compile(self, rollout, specs):
        """Ahead-of-time compile for this batch shape (so compile time is measured apart)."""
        return rollout.lower(specs).compile()

    def raw_physics(self, batch: int, n_control_steps: int):
        """Fixed-control physics only, same substeps, for the benchmark's baseline."""
        scene = self.scene
        nominal = jax.tree.map(lambda x: x[0], scene.variant_params())

        def run(keys):
            def one(key):
                init = scene.reset(key, nominal)
                d = self.init_data(init)
                cmd = Command(mocap_pos=init.mocap_pos, mocap_quat=init.mocap_quat, ctrl=init.ctrl)

                def body(d, _):
                    return self.physics_step(d, cmd), None

                d, _ = jax.lax.scan(body, d, None, length=n_control_steps)
                return d.qpos
            return jax.vmap(one)(keys)

        return jax.jit(run)
