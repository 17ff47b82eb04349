"""Behaviour cloning of the learned policy stand-in (:mod:`saps_mjx.policies.learned`) on expert demos.

Demonstrations come from the scripted expert teleoperating in the *training distribution only*:
object starts within ``train_radius_m`` of the nominal layout (where a variant has an ``offset``).
They are DART-style (Laskey et al. 2017, "DART: noise injection for robust imitation learning"): the
demonstrator *executes* its command plus temporally correlated noise (an Ornstein-Uhlenbeck drift of
``dart_noise_std`` m/s per axis, correlation time ``dart_noise_tau_s``), so the demos visit states
off the expert's own path, while each *label* is the clean command the expert gives in the state
actually visited (:func:`clean_actions` replays the expert's subgoal machine over the recorded
observations). The chunk MLP is fitted with Adam on the mean squared error of whole action chunks,
its inputs the agent-view and wrist features the policy sees at run time
(:func:`saps_mjx.policies.learned.sighted_features`, camera errors drawn from each demo's key).

``saps-mjx train-policy --scene S`` retrains the shipped weights (``saps_mjx/weights/S_bc.msgpack``)
bit for bit from :func:`default_config` (``SCENE_DEFAULTS`` holds what differs per scene); training
runs on a CPU in a few minutes. This module sits above the policies package: it rolls out a
controller, which the runtime policies never need.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from saps_mjx.operators.composable import ComposableOperator, composable_params
from saps_mjx.operators.blocks import proportional_intent
from saps_mjx.sim.arbitration import make_method
from saps_mjx.backends import make_backend
from saps_mjx.sim.controller import Controller, EpisodeSpec
from saps_mjx.policies import get_policy, policy_params
from saps_mjx.policies.learned import (DEFAULT_SIGHT, FORMAT, VEL_SCALE, ChunkMLP, sighted_features, view_bias,
                                       view_error)
from saps_mjx.rollout.setup import RolloutSetup, horizon_for
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.base import Phase, stage_row

STD_FLOOR = 0.02     # normalisation floor, so near-constant inputs do not blow up off-distribution


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    scene: str = "pick"
    demos: int = 400
    train_radius_m: float = 0.04   # object starts within this of the nominal layout
    # DART noise on the executed command (a choice): a drift of 5 cm/s per axis over 0.5 s moves the
    # gripper a few cm off the expert's path, the size of v1's errors near the training layout (its
    # chunks were off by ~0.02 m/s per axis on its own training data: sqrt(final loss) x 0.3 m/s).
    dart_noise_std: float = 0.05   # m/s per axis, stationary std of the OU drift
    dart_noise_tau_s: float = 0.5  # s, its correlation time
    steps: int = 6000
    batch: int = 512
    lr: float = 1e-3
    hidden: int = 256
    chunk_len: int = 10
    seed: int = 0


# What differs per scene from TrainConfig's defaults: a whole number of demos per training variant
# (pick: 400 of its one; libero-pro: 60 of each of its 6 original tasks; calvin: 40 of each of 11 subtasks).
SCENE_DEFAULTS: dict[str, dict] = {"pick": {}, "libero-pro": {"demos": 360}, "calvin": {"demos": 440}}


def default_config(scene: str, **overrides) -> TrainConfig:
    """The config ``saps-mjx train-policy --scene scene`` trains with: TrainConfig's defaults, the
    scene's :data:`SCENE_DEFAULTS`, then ``overrides`` (those given as None are left out)."""
    given = {k: v for k, v in overrides.items() if v is not None}
    return TrainConfig(**{**SCENE_DEFAULTS.get(scene, {}), **given, "scene": scene})


def training_variants(scene) -> tuple:
    """The variants a policy stand-in is trained on (the scene's ``training_variants``)."""
    return scene.select_variants(list(scene.training_variants))


# The demonstrator: the composable operator with these blocks fixed (true state, proportional intent,
# always intervening, no reaction delay) and the OU drift as its noise.
DEMONSTRATOR = {"perception": "true", "intent": "proportional", "noise": "ou", "corruption": "none",
                "interface": "continuous", "trigger": "always"}


def demonstrator_params(cfg: TrainConfig):
    return composable_params(noise="ou", ou_std=cfg.dart_noise_std, ou_tau=cfg.dart_noise_tau_s, delay_steps=0,
                             trigger="always", always_active=True)


def _demo_specs(scene, cfg: TrainConfig, key):
    """Teleop episodes by the demonstrator, cycling over the training variants; where a variant has
    an object ``offset`` (the pick scene) it is jittered within ``train_radius_m`` so the demos cover
    a small neighbourhood of the training layout."""
    train = training_variants(scene)
    per_demo = [train[i % len(train)].params for i in range(cfg.demos)]
    variant = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *per_demo)
    k_off, k_ep = jax.random.split(key)
    angle = jax.random.uniform(k_off, (cfg.demos,), maxval=2 * jnp.pi)
    radius = cfg.train_radius_m * jnp.sqrt(jax.random.uniform(jax.random.fold_in(k_off, 1), (cfg.demos,)))
    offsets = jnp.stack([radius * jnp.cos(angle), radius * jnp.sin(angle), jnp.zeros(cfg.demos)], -1)
    if "offset" in variant:
        variant["offset"] = variant["offset"] + offsets
    batch = lambda tree: jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (cfg.demos,) + jnp.shape(x)), tree)
    return EpisodeSpec(key=jax.random.split(k_ep, cfg.demos), variant=variant,
                       method=batch(make_method("teleop")), policy=batch(policy_params("scripted")),
                       operator=batch(demonstrator_params(cfg)), operator_type=jnp.zeros(cfg.demos, jnp.int32))


def clean_actions(scene, sensors, stages, variant, op) -> jax.Array:
    """The clean expert command at every recorded step of one episode, (T, 7): the demonstrator's
    subgoal machine replayed over its observations (``sensors`` (T, S), task ``stages`` (T,)) without
    the noise -- what it meant, in the state its noisy execution actually reached."""
    def step(phase, inputs):
        sensordata, stage = inputs
        obs = scene.observe(sensordata)
        stage = jnp.minimum(stage, variant["n_stages"] - 1)
        phase, target, grip = scene.expert(phase.follow(stage), obs, obs.objects, stage_row(variant["task"], stage))
        v = proportional_intent(target, obs.tcp_pos, op.gain, op.speed)
        return phase, jnp.concatenate([v, jnp.zeros(3), grip[None]])

    return jax.lax.scan(step, Phase.start(), (sensors, stages))[1]


def record_demos(cfg: TrainConfig):
    """Roll out the demos on the C engine, recording every step; returns the scene, the specs and
    per-episode arrays: sensors (E, T, S), executed actions (E, T, 7), done (E, T), stages (E, T), success (E,)."""
    scene = get_scene(cfg.scene)
    specs = _demo_specs(scene, cfg, jax.random.PRNGKey(cfg.seed))
    controller = Controller(scene, get_policy("scripted", scene), ComposableOperator(scene, DEMONSTRATOR, lag=False))
    setup = RolloutSetup(scene, make_backend("mujoco", scene), controller,
                         horizon_for(scene, scene.training_variants))
    trace: list = []
    with setup:
        results = setup.rollout()(specs, trace=trace)
    stack = lambda k: np.stack([t[k] for t in trace], 1)
    return scene, specs, stack("sensordata"), stack("action"), stack("done"), stack("stage"), \
        np.asarray(results["success"])


def collect_demos(cfg: TrainConfig, sight: dict | None = None):
    """(features, clean action chunks, demo success) from the successful demonstrations."""
    sight = sight or DEFAULT_SIGHT
    scene, specs, sensors, _, done, stages, ok = record_demos(cfg)
    op = demonstrator_params(cfg)
    labels = np.asarray(jax.jit(jax.vmap(lambda s, st, v: clean_actions(scene, s, st, v, op)))(
        jnp.asarray(sensors), jnp.asarray(stages), specs.variant))
    # Camera errors from each demo's own key: a per-episode bias, a fresh error per step.
    k_view = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 7)
    T = sensors.shape[1]

    def episode_features(key, sens, st, v):
        bias = view_bias(jax.random.fold_in(key, 0), v["train_objects"].shape[0], sight)

        def at(t, s, stage):
            obs = scene.observe(s)
            row = stage_row(v["task"], jnp.minimum(stage, v["n_stages"] - 1))
            return sighted_features(obs, row, view_error(bias, jax.random.fold_in(key, t + 1), sight), sight)
        return jax.vmap(at)(jnp.arange(T), sens, st)

    keys = jax.random.split(k_view, cfg.demos)
    feats = np.asarray(jax.jit(jax.vmap(episode_features))(keys, jnp.asarray(sensors), jnp.asarray(stages),
                                                         specs.variant))
    xs, ys = [], []
    L = cfg.chunk_len
    for e in np.flatnonzero(ok):
        live = int(np.argmax(done[e])) if done[e].any() else T
        for t in range(live):
            idx = np.minimum(np.arange(t, t + L), live - 1)  # past the end: hold the last action
            xs.append(feats[e, t])
            ys.append(labels[e, idx])
    return np.asarray(xs, np.float32), np.asarray(ys, np.float32), float(ok.mean())


def train(cfg: TrainConfig, log=print) -> dict:
    """Collect demos, fit the chunk MLP with Adam on mean squared error; returns the bundle."""
    t0 = time.perf_counter()
    sight = dict(DEFAULT_SIGHT)
    xs, ys, demo_success = collect_demos(cfg, sight)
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
    return {"format": FORMAT, "params": params, "obs_mean": mean, "obs_std": std, "hidden": cfg.hidden,
            "chunk_len": cfg.chunk_len, "sight": sight, "config": dataclasses.asdict(cfg),
            "demo_success": demo_success, "final_loss": float(loss)}
