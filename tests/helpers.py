"""Small shared builders for tests: studies, fake observations, the oracle operator."""

import jax.numpy as jnp

from saps_mjx.rollout.run import run_study
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.scenes.base import Obs

# Noise-free, delay-free, always active: the upper bound used to check that a scene is solvable.
ORACLE_OVERRIDES = {"dir_noise": 0.0, "mag_noise": 0.0, "delay_steps": 0, "always_active": True}


def oracle_operator_params():
    from saps_mjx.operators import operator_params

    return operator_params("goal-directed", **ORACLE_OVERRIDES)


def fake_obs(tcp_pos, objects, n_joints: int = 0, tcp_quat=(0.0, 1.0, 0.0, 0.0)) -> Obs:
    """The gripper open at ``tcp_pos``, ``objects`` (n, 3) at rest, joints at 0: no physics needed."""
    objects = jnp.atleast_2d(jnp.asarray(objects, jnp.float32))
    return Obs(tcp_pos=jnp.asarray(tcp_pos, jnp.float32), tcp_quat=jnp.asarray(tcp_quat, jnp.float32),
               fingers=jnp.full(2, 0.04), objects=objects, object_vels=jnp.zeros_like(objects),
               joints=jnp.zeros(n_joints), finite=jnp.bool_(True))


def small_study(methods=("policy",), variants=None, episodes=4, seed=0, **kw) -> Study:
    return Study(name="test", scene="pick", methods=tuple(MethodSpec(m) for m in methods),
                 variants=variants, episodes=episodes, seed=seed, **kw)


# Two methods x two variants x 3 episodes: small enough for one call of 12 slots (tests/test_run.py).
BATCH_STUDY = small_study(methods=("policy", "cosine"), variants=("nominal", "d0.29_dx-0.08_dy-0.28"), episodes=3)


def load_script(name: str):
    """A module of scripts/ (not a package: loaded from its file), e.g. ``load_script("solver_caps")``."""
    import importlib.util
    import pathlib

    spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rates(rows, method=None):
    """Success rate per variant name (optionally for one method)."""
    out = {}
    for r in rows:
        if method is None or r["method"] == method:
            out.setdefault(r["variant"], []).append(r["success"])
    return {k: sum(v) / len(v) for k, v in out.items()}


def run(study, **kw):
    settings = RunSettings(backend=kw.pop("backend", "mujoco"), batch_per_device=kw.pop("batch_size", None),
                           chunk_size=kw.pop("chunk_size", None))
    return run_study(study, settings, **kw)


def start_states(backend, n: int):
    """``n`` nominal start states of the backend's scene as full physics state vectors, and the
    commands that hold them (controls, mocap position, mocap quaternion per row, as the C engine
    takes them)."""
    import jax
    import numpy as np

    scene = backend.scene
    nominal = jax.tree.map(lambda x: x[0], scene.variant_params())
    inits = jax.device_get(jax.vmap(lambda k: scene.reset(k, nominal))(jax.random.split(jax.random.PRNGKey(0), n)))
    states, _ = backend.initial_states(inits.qpos, inits.qvel, inits.mocap_pos, inits.mocap_quat, inits.ctrl)
    controls = np.concatenate([inits.ctrl, inits.mocap_pos.reshape(n, -1), inits.mocap_quat.reshape(n, -1)],
                              axis=1).astype(np.float64)
    return states, controls
