"""A learned stand-in for the pretrained policy: a small flax MLP behaviour-cloned on expert demos.

Demonstrations come from the scripted expert (the noise-free operator teleoperating) in the
*training distribution only*: object starts within ``train_radius_m`` of the nominal layout. The
network maps the state observation (tcp pose, fingers, object and fixture positions, joint
positions, the task row) to an action chunk of ``chunk_len`` 7-D actions; the policy executes the
first ``exec_steps`` and replans, as pi0.5 does. Nothing is told to it about perturbations: its
brittleness away from the training layout comes from the data alone.

``saps-mjx train-policy`` retrains the shipped weights (``saps_mjx/weights/<scene>_bc.msgpack``)
reproducibly from a seed; training runs on a CPU in a minute or two.
"""

from __future__ import annotations

import dataclasses
import os
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import serialization, struct

from scenes.base import Obs, stage_row

WEIGHTS_DIR = os.path.join(os.path.dirname(__file__), "weights")
VEL_SCALE = 0.3      # m/s: velocities are learned in units of this
STD_FLOOR = 0.02     # normalisation floor, so near-constant inputs do not blow up off-distribution


def weights_path(scene_name: str) -> str:
    return os.path.join(WEIGHTS_DIR, f"{scene_name}_bc.msgpack")


def features(obs: Obs, row: dict) -> jax.Array:
    """The state observation a learned policy sees, flattened (the task row as numbers)."""
    task = [jnp.ravel(jnp.asarray(v, jnp.float32)) for _, v in sorted(row.items())]
    return jnp.concatenate([obs.tcp_pos, obs.tcp_quat, obs.fingers, jnp.ravel(obs.objects),
                            obs.joints, *task]).astype(jnp.float32)


class ChunkMLP(nn.Module):
    """Observation -> (chunk_len, 7) action chunk."""

    hidden: int = 256
    chunk_len: int = 10

    @nn.compact
    def __call__(self, x):
        for _ in range(3):
            x = nn.gelu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.chunk_len * 7)(x).reshape(x.shape[:-1] + (self.chunk_len, 7))


# ---------------------------------------------------------------- the policy


@struct.dataclass
class LearnedPolicyParams:
    exec_steps: int = struct.field(pytree_node=False, default=5)


@struct.dataclass
class LearnedState:
    chunk: jax.Array
    index: jax.Array
    stage: jax.Array


class LearnedPolicy:
    """Runs the shipped BC weights of its scene (see the module docstring)."""

    name = "learned"
    Params = LearnedPolicyParams

    def __init__(self, scene, path: str | None = None):
        self.scene = scene
        path = path or weights_path(scene.name)
        if not os.path.exists(path):
            raise ValueError(f"policy: no learned weights for scene {scene.name!r} at {path}; "
                             f"train them with `saps-mjx train-policy --scene {scene.name}`")
        self.bundle = load_bundle(path)
        self.net = ChunkMLP(hidden=self.bundle["hidden"], chunk_len=self.bundle["chunk_len"])

    def predict(self, obs: Obs, row: dict) -> jax.Array:
        b = self.bundle
        x = (features(obs, row) - b["obs_mean"]) / b["obs_std"]
        out = self.net.apply({"params": b["params"]}, x)
        vel = out[:, :6] * VEL_SCALE
        grip = jnp.clip(out[:, 6:], 0.0, 1.0)
        return jnp.concatenate([vel, grip], axis=-1)

    def init(self, params: LearnedPolicyParams, key, obs: Obs, variant: dict) -> LearnedState:
        return LearnedState(chunk=jnp.zeros((self.bundle["chunk_len"], 7)), index=jnp.int32(params.exec_steps),
                            stage=jnp.int32(0))

    def act(self, params: LearnedPolicyParams, state: LearnedState, obs: Obs, key, variant: dict, stage):
        replan = (state.index >= params.exec_steps) | (state.stage != stage)
        row = stage_row(variant["task"], stage)
        state = jax.lax.cond(replan, lambda s: LearnedState(chunk=self.predict(obs, row), index=jnp.int32(0),
                                                            stage=jnp.asarray(stage, jnp.int32)),
                             lambda s: s, state)
        return state.replace(index=state.index + 1), state.chunk[state.index]


# ---------------------------------------------------------------- weights on disk


def save_bundle(path: str, bundle: dict) -> None:
    from saps_mjx.files import atomic_write_bytes

    os.makedirs(os.path.dirname(path), exist_ok=True)
    arrays = {k: jax.tree.map(np.asarray, v) for k, v in bundle.items() if k in ("params", "obs_mean", "obs_std")}
    atomic_write_bytes(path, serialization.msgpack_serialize({**bundle, **arrays}))


def load_bundle(path: str) -> dict:
    with open(path, "rb") as f:
        try:
            raw = serialization.msgpack_restore(f.read())
        except Exception as exc:
            raise ValueError(f"policy weights {path}: not a saps-mjx weights file ({type(exc).__name__})") from None
    for key in ("params", "obs_mean", "obs_std", "hidden", "chunk_len"):
        if key not in raw:
            raise ValueError(f"policy weights {path}: missing {key!r}")
    out = dict(raw)
    out["hidden"], out["chunk_len"] = int(raw["hidden"]), int(raw["chunk_len"])
    out["params"] = jax.tree.map(jnp.asarray, raw["params"])
    out["obs_mean"], out["obs_std"] = jnp.asarray(raw["obs_mean"]), jnp.asarray(raw["obs_std"])
    return out


# ---------------------------------------------------------------- demonstrations and training


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    scene: str = "pick"
    demos: int = 400
    train_radius_m: float = 0.04   # object starts within this of the nominal layout
    demo_dir_noise: float = 0.15   # the demonstrator's direction noise: state diversity for BC
    steps: int = 6000
    batch: int = 512
    lr: float = 1e-3
    hidden: int = 256
    chunk_len: int = 10
    seed: int = 0


def training_variants(scene) -> tuple:
    """The variants a policy stand-in was trained on: the scene's declared ones, else its first."""
    names = getattr(scene, "training_variants", None) or (scene.variants[0].name,)
    return scene.select_variants(list(names))


def _demo_specs(scene, cfg: TrainConfig, key):
    """Teleop episodes by a noisy, delay-free, always-active operator, cycling over the training
    variants; where a variant has an object ``offset`` (the pick scene) it is jittered within
    ``train_radius_m`` so the demos cover a small neighbourhood of the training layout."""
    from operators import operator_params
    from saps_mjx.arbitration import make_method
    from saps_mjx.controller import EpisodeSpec
    from saps_mjx.policies import policy_params

    train = training_variants(scene)
    per_demo = [train[i % len(train)].params for i in range(cfg.demos)]
    variant = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *per_demo)
    k_off, k_ep = jax.random.split(key)
    angle = jax.random.uniform(k_off, (cfg.demos,), maxval=2 * jnp.pi)
    radius = cfg.train_radius_m * jnp.sqrt(jax.random.uniform(jax.random.fold_in(k_off, 1), (cfg.demos,)))
    offsets = jnp.stack([radius * jnp.cos(angle), radius * jnp.sin(angle), jnp.zeros(cfg.demos)], -1)
    if "offset" in variant:
        variant["offset"] = variant["offset"] + offsets
    op = operator_params(dir_noise=cfg.demo_dir_noise, mag_noise=0.0, delay_steps=0, always_active=True)
    batch = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (cfg.demos,) + jnp.shape(x)), tree)
    return EpisodeSpec(key=jax.random.split(k_ep, cfg.demos), variant=variant,
                       method=batch(make_method("teleop")), policy=batch(policy_params("scripted")),
                       operator=batch(op), operator_type=jnp.zeros(cfg.demos, jnp.int32))


def collect_demos(cfg: TrainConfig):
    """(features, action chunks) from successful demonstrations, in the training distribution."""
    from operators import get_operator
    from saps_mjx.backends.mujoco_backend import MuJoCoBackend
    from saps_mjx.controller import Controller
    from saps_mjx.policies import get_policy
    from scenes import get_scene

    scene = get_scene(cfg.scene)
    specs = _demo_specs(scene, cfg, jax.random.PRNGKey(cfg.seed))
    be = MuJoCoBackend(scene)
    controller = Controller(scene, get_policy("scripted", scene), get_operator("goal-directed", scene))
    trace: list = []
    horizon = max(int(v.params["time_limit"]) for v in training_variants(scene))
    results = be.make_rollout(controller, horizon=min(horizon, scene.horizon))(specs, trace=trace)
    be.close()
    sensors = np.stack([t["sensordata"] for t in trace], 1)  # (E, T, S)
    actions = np.stack([t["action"] for t in trace], 1)      # (E, T, 7)
    done = np.stack([t["done"] for t in trace], 1)           # (E, T)
    stages = np.stack([t["stage"] for t in trace], 1)        # (E, T)
    ok = np.asarray(results["success"])
    featurize = jax.jit(jax.vmap(jax.vmap(lambda s, v, st: features(scene.observe(s), stage_row(v["task"], st)),
                                          in_axes=(0, None, 0))))
    feats = np.asarray(featurize(jnp.asarray(sensors), specs.variant, jnp.asarray(stages)))
    xs, ys = [], []
    T, L = actions.shape[1], cfg.chunk_len
    for e in np.flatnonzero(ok):
        live = int(np.argmax(done[e])) if done[e].any() else T
        for t in range(live):
            idx = np.minimum(np.arange(t, t + L), live - 1)  # past the end: hold the last action
            xs.append(feats[e, t])
            ys.append(actions[e, idx])
    return np.asarray(xs, np.float32), np.asarray(ys, np.float32), float(ok.mean())


def train(cfg: TrainConfig, log=print) -> dict:
    """Collect demos, fit the chunk MLP with Adam on mean squared error; returns the bundle."""
    t0 = time.perf_counter()
    xs, ys, demo_success = collect_demos(cfg)
    log(f"{len(xs)} samples from {cfg.demos} demos (demo success {demo_success:.1%}) "
        f"in {time.perf_counter() - t0:.1f} s")
    mean, std = xs.mean(0), np.maximum(xs.std(0), STD_FLOOR)
    x = jnp.asarray((xs - mean) / std)
    y = jnp.asarray(np.concatenate([ys[..., :6] / VEL_SCALE, ys[..., 6:]], -1))
    net = ChunkMLP(hidden=cfg.hidden, chunk_len=cfg.chunk_len)
    key = jax.random.PRNGKey(cfg.seed)
    params = net.init(key, x[:1])["params"]
    opt = optax.adam(optax.cosine_decay_schedule(cfg.lr, cfg.steps))
    opt_state = opt.init(params)

    @jax.jit
    def update(params, opt_state, key):
        idx = jax.random.randint(key, (cfg.batch,), 0, x.shape[0])

        def loss_fn(p):
            return jnp.mean((net.apply({"params": p}, x[idx]) - y[idx]) ** 2)

        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    for i in range(cfg.steps):
        params, opt_state, loss = update(params, opt_state, jax.random.fold_in(key, i))
        if (i + 1) % max(1, cfg.steps // 5) == 0:
            log(f"step {i + 1}/{cfg.steps}: loss {float(loss):.4f}")
    log(f"trained in {time.perf_counter() - t0:.1f} s")
    return {"params": params, "obs_mean": mean, "obs_std": std, "hidden": cfg.hidden,
            "chunk_len": cfg.chunk_len, "config": dataclasses.asdict(cfg), "final_loss": float(loss)}
