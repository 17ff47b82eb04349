"""Behaviour cloning of the learned policy stand-in (:mod:`saps_mjx.policies.learned`) on expert demos.

Demonstrations come from the scripted expert (the noise-free operator teleoperating) in the
*training distribution only*: object starts within ``train_radius_m`` of the nominal layout. The
chunk MLP is fitted with Adam on the mean squared error of whole action chunks.

``saps-mjx train-policy`` retrains the shipped weights (``saps_mjx/weights/<scene>_bc.msgpack``)
reproducibly from a seed; training runs on a CPU in a minute or two. This module sits above the
policies package: it rolls out a controller, which the runtime policies never need.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from operators import operator_params
from saps_mjx.arbitration import make_method
from saps_mjx.controller import EpisodeSpec
from saps_mjx.policies import policy_params
from saps_mjx.policies.base import features
from saps_mjx.policies.learned import VEL_SCALE, ChunkMLP
from saps_mjx.rollout import set_up
from scenes import get_scene
from scenes.base import stage_row

STD_FLOOR = 0.02     # normalisation floor, so near-constant inputs do not blow up off-distribution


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
    """The variants a policy stand-in is trained on (the scene's ``training_variants``)."""
    return scene.select_variants(list(scene.training_variants))


def _demo_specs(scene, cfg: TrainConfig, key):
    """Teleop episodes by a noisy, delay-free, always-active operator, cycling over the training
    variants; where a variant has an object ``offset`` (the pick scene) it is jittered within
    ``train_radius_m`` so the demos cover a small neighbourhood of the training layout."""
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
    scene = get_scene(cfg.scene)
    specs = _demo_specs(scene, cfg, jax.random.PRNGKey(cfg.seed))
    # The C engine records every step (what the demonstrator saw and did).
    setup = set_up(cfg.scene, policy="scripted", operator="goal-directed", backend="mujoco",
                   variants=scene.training_variants)
    trace: list = []
    with setup:
        results = setup.rollout()(specs, trace=trace)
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
