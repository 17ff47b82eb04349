"""The MJX and MuJoCo C-engine backends step the same physics from the same state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.backends.mjx_backend import MJXBackend
from saps_mjx.backends.mujoco_backend import MuJoCoBackend
from scenes import get_scene

STEPS = 12


def _commands(scene):
    """Move the tcp down and sideways at 0.1 m/s, closing the gripper half way through."""
    tcp, quat = scene.start_target()
    out = []
    for t in range(STEPS):
        tcp = tcp + jnp.array([0.0, -0.1, -0.1]) * scene.ctrl_dt
        out.append(scene.command(tcp, quat, jnp.float32(1.0 if t >= STEPS // 2 else 0.0)))
    return out


@pytest.mark.slow
def test_backends_agree_over_a_short_horizon():
    scene = get_scene("pick")
    variant = jax.tree.map(lambda x: x[0], scene.variant_params())
    init = scene.reset(jax.random.PRNGKey(0), variant)
    cmds = _commands(scene)

    cpu = MuJoCoBackend(scene, nthread=1)
    np_init = jax.device_get(init)
    states, sensors = cpu.initial_states(*(np.asarray(x)[None] for x in
                                           (np_init.qpos, np_init.qvel, np_init.mocap_pos, np_init.mocap_quat,
                                            np_init.ctrl)))
    buffers = cpu._buffers(1)
    c_traj = []
    for cmd in cmds:
        controls = np.concatenate([np.asarray(cmd.ctrl), np.asarray(cmd.mocap_pos).ravel(),
                                   np.asarray(cmd.mocap_quat).ravel()])[None].astype(np.float64)
        states, sensors = cpu.physics_step(states, controls, *buffers)
        states, sensors = states.copy(), sensors.copy()
        c_traj.append(sensors[0])
    cpu.close()

    mjx_be = MJXBackend(scene)
    step = jax.jit(mjx_be.physics_step)
    d = jax.jit(mjx_be.init_data)(init)
    m_traj = []
    for cmd in cmds:
        d = step(d, cmd)
        m_traj.append(np.asarray(d.sensordata))

    c_obs = [scene.observe(jnp.asarray(s)) for s in c_traj]
    m_obs = [scene.observe(jnp.asarray(s)) for s in m_traj]
    tcp_err = max(float(jnp.linalg.norm(a.tcp_pos - b.tcp_pos)) for a, b in zip(c_obs, m_obs))
    obj_err = max(float(jnp.linalg.norm(a.objects - b.objects)) for a, b in zip(c_obs, m_obs))
    finger_err = max(float(jnp.max(jnp.abs(a.fingers - b.fingers))) for a, b in zip(c_obs, m_obs))
    # Stated tolerance: 2 mm for the tcp and the box, 1 mm for the fingers over 0.6 s.
    assert tcp_err < 2e-3 and obj_err < 2e-3 and finger_err < 1e-3, (tcp_err, obj_err, finger_err)
    # and the motion was real (the test would pass trivially if nothing moved)
    assert float(jnp.linalg.norm(c_obs[-1].tcp_pos - c_obs[0].tcp_pos)) > 0.05
