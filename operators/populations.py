"""Named operator populations: distributions over :class:`ComposableParams`, sampled per episode.

A population is a categorical over operator *types* (weights), each type a set of per-field
distributions (fixed, uniform, log-uniform, integer-uniform). ``sample(name, key)`` is a pure function
of the episode key, so a batch of episodes samples its operators with ``vmap`` and the same episode
key always gets the same operator; it returns the type index so that a study reports results over
the whole population and per type (``type_names(name)``).

Numbers (control at 20 Hz, 50 ms per step; speeds in m/s):

- reaction delay: simple visual reaction times are about 200-250 ms, a choice reaction in a
  teleoperation loop 200-300 ms. expert 3-4 steps (150-200 ms, anticipates), typical 4-6 (200-300 ms),
  novice 6-8 (300-400 ms).
- aim noise (the goal-directed direction/log-speed noise): expert 0.05-0.15, typical 0.15-0.3 (the
  goal-directed default 0.25 is a typical operator), novice 0.3-0.5.
- noticing trouble (EMA rate per step): expert 0.2-0.3 (about 4 steps to react to a clear error),
  typical 0.1-0.2, novice 0.05-0.12; novices also hold on longer once they step in (15-25 steps).
- lag and corruption (the shared-autonomy literature's synthetic pilots): laggy p = 0.8 (Reddy et al.
  2018) and 0.85 (Yoneda et al. 2023); noisy eps = 0.3; bursty Markov corruption with enter and leave
  probabilities 0.1 (half the time corrupt, bursts of 10 steps = 0.5 s on average). Novices get a
  little of both (lag 0.1-0.4, eps 0.02-0.08).
- depth: extra 0.06-0.12 m/s of noise along the agentview camera's line of sight (the SAPS paper's
  poor depth perception in simulation); drifting aim: OU noise 0.03-0.06 m/s, tau 0.3-1 s.
- keyboard: keys of 0.1 m/s (expert: 0.08-0.12, pressed above 0.02-0.03 m/s of wanted speed) or
  0.1-0.2 m/s pressed above 0.03-0.06 (novice: fewer, coarser taps). gamepad: full scale 0.2 m/s,
  dead zone 0.08-0.12 (expert) or 0.1-0.15 (novice, a worn or loosely held stick).

Populations: ``expert``, ``typical``, ``novice`` (one type each), ``mixed`` (30 % expert, 40 % typical,
30 % novice), ``literature`` (laggy-0.8, laggy-0.85, noisy, bursty, depth, drifting, on a typical
operator), and per interface ``keyboard-expert``, ``keyboard-novice``, ``keyboard-mixed``,
``gamepad-expert``, ``gamepad-novice``, ``gamepad-mixed`` (the interface fixed inside the
population; to pair an interface with a method instead, sample any population and apply
:func:`saps_mjx.operators.composable.with_choice`).

Human-limited populations (the ``human`` preset's blocks: camera perception, Fitts submovements with
stop-and-look, signal-dependent noise, watching the executed motion; gamepad unless a study pairs
another device with a method): ``human-expert`` (reaction 200-250 ms, thumbstick 2.2-2.6 bits/s,
keys 1.3-1.7, depth bias 2-3 cm, quick to notice), ``human-novice`` (250-300 ms, 1.8-2.4 and 1.0-1.5
bits/s, 3-4 cm, slower to notice and holding on longer) and ``paper-pilots`` (the SAPS study's two
operators, one without robot experience: half each). Their types set every human field, so they
also sample correctly for the ``composable`` operator.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp

from saps_mjx.operators.composable import CHOICES, ComposableParams, canonical, human_defaults, choice_code, validate
from saps_mjx.core.registry import Registry
from saps_mjx.core.errors import UserError


@dataclasses.dataclass(frozen=True)
class Uniform:
    lo: float
    hi: float

    def spread(self, u):
        return u * (self.hi - self.lo)

    def place(self, spread):
        return self.lo + spread

    def draw(self, u):
        return self.place(self.spread(u))


@dataclasses.dataclass(frozen=True)
class LogUniform:
    lo: float
    hi: float

    def spread(self, u):
        return u * (math.log(self.hi) - math.log(self.lo))

    def place(self, spread):
        return jnp.exp(math.log(self.lo) + spread)

    def draw(self, u):
        return self.place(self.spread(u))


@dataclasses.dataclass(frozen=True)
class IntUniform:
    lo: int
    hi: int  # inclusive

    def spread(self, u):
        return u * (self.hi - self.lo + 1)

    def place(self, spread):
        return jnp.minimum(jnp.floor(self.lo + spread), self.hi).astype(jnp.int32)

    def draw(self, u):
        return self.place(self.spread(u))


@dataclasses.dataclass(frozen=True)
class OperatorType:
    name: str
    weight: float
    fields: dict[str, Any]  # field -> a number, a choice name, or a distribution above


@dataclasses.dataclass(frozen=True)
class Population:
    name: str
    types: tuple[OperatorType, ...]


_FIELDS = tuple(f.name for f in dataclasses.fields(ComposableParams))

EXPERT = {"delay_steps": IntUniform(3, 4), "dir_noise": Uniform(0.05, 0.15), "mag_noise": Uniform(0.05, 0.15),
          "evidence_rate": Uniform(0.2, 0.3), "min_active_steps": IntUniform(8, 12)}
TYPICAL = {"delay_steps": IntUniform(4, 6), "dir_noise": Uniform(0.15, 0.3), "mag_noise": Uniform(0.1, 0.25),
           "evidence_rate": Uniform(0.1, 0.2), "min_active_steps": IntUniform(10, 15)}
NOVICE = {"delay_steps": IntUniform(6, 8), "dir_noise": Uniform(0.3, 0.5), "mag_noise": Uniform(0.2, 0.4),
          "evidence_rate": Uniform(0.05, 0.12), "min_active_steps": IntUniform(15, 25),
          "lag_prob": Uniform(0.1, 0.4), "corruption": "random", "corrupt_prob": Uniform(0.02, 0.08)}
KEYBOARD = {"expert": {"interface": "keyboard", "key_speed": Uniform(0.08, 0.12), "press_threshold": Uniform(0.02, 0.03)},
            "novice": {"interface": "keyboard", "key_speed": Uniform(0.1, 0.2), "press_threshold": Uniform(0.03, 0.06)}}
GAMEPAD = {"expert": {"interface": "gamepad", "full_scale": 0.2, "dead_zone": Uniform(0.08, 0.12)},
           "novice": {"interface": "gamepad", "full_scale": 0.2, "dead_zone": Uniform(0.1, 0.15)}}
LITERATURE = (
    ("laggy-0.8", {"lag_prob": 0.8}),                       # Reddy et al. 2018
    ("laggy-0.85", {"lag_prob": 0.85}),                     # Yoneda et al. 2023
    ("noisy", {"corruption": "random", "corrupt_prob": 0.3}),
    ("bursty", {"corruption": "markov", "enter_prob": 0.1, "leave_prob": 0.1}),
    ("depth", {"noise": "depth", "noise_std": Uniform(0.02, 0.04), "depth_std": Uniform(0.06, 0.12)}),
    ("drifting", {"noise": "ou", "ou_std": Uniform(0.03, 0.06), "ou_tau": LogUniform(0.3, 1.0)}),
)


# People at a screen (the ``human`` preset's blocks, see saps_mjx.operators.composable.human_defaults), with or
# without robot experience; the spreads around the cited centres are choices.
def human_expert() -> dict:
    return {**human_defaults(),
            "delay_steps": IntUniform(4, 5),         # 200-250 ms: a simple visual reaction, 190 ms
            "throughput": Uniform(2.2, 2.6),         # around the thumbstick's 2.4 bits/s
            "key_throughput": Uniform(1.3, 1.7),     # around the keyboard's 1.5 (a choice)
            "depth_bias_m": Uniform(0.02, 0.03),     # used to judging depth from a camera (a choice)
            "evidence_rate": Uniform(0.2, 0.3), "min_active_steps": IntUniform(8, 12)}


def human_novice() -> dict:
    return {**human_defaults(),
            "delay_steps": IntUniform(5, 6),         # 250-300 ms, the slow end of simple reactions
            "throughput": Uniform(1.8, 2.4),         # below the practised thumbstick's 2.4 bits/s
            "key_throughput": Uniform(1.0, 1.5),
            "depth_bias_m": Uniform(0.03, 0.04),
            "evidence_rate": Uniform(0.1, 0.2), "min_active_steps": IntUniform(10, 15)}


def _mixed(prefix, levels, extra=lambda level: {}):
    weights = {"expert": 0.3, "typical": 0.4, "novice": 0.3}
    return tuple(OperatorType(f"{prefix}{lvl}", weights[lvl], {**base, **extra(lvl)}) for lvl, base in levels)


_LEVELS = (("expert", EXPERT), ("typical", TYPICAL), ("novice", NOVICE))


def register_builtin_populations() -> None:
    """The populations that ship, registered on the registry's first use (the human ones read the
    paper's set-up)."""
    human_expert_params, human_novice_params = human_expert(), human_novice()
    for pop in (Population("expert", (OperatorType("expert", 1.0, EXPERT),)),
                Population("typical", (OperatorType("typical", 1.0, TYPICAL),)),
                Population("novice", (OperatorType("novice", 1.0, NOVICE),)),
                Population("mixed", _mixed("", _LEVELS)),
                Population("literature", tuple(OperatorType(n, 1.0, {**TYPICAL, **f}) for n, f in LITERATURE)),
                Population("human-expert", (OperatorType("human-expert", 1.0, human_expert_params),)),
                Population("human-novice", (OperatorType("human-novice", 1.0, human_novice_params),)),
                # the SAPS study's two operators, one without robot experience (its appendix)
                Population("paper-pilots", (OperatorType("pilot-experienced", 1.0, human_expert_params),
                                            OperatorType("pilot-novice", 1.0, human_novice_params)))):
        register_population(pop)
    for iface, spec in (("keyboard", KEYBOARD), ("gamepad", GAMEPAD)):
        for lvl, base in (("expert", EXPERT), ("novice", NOVICE)):
            register_population(Population(f"{iface}-{lvl}", (
                OperatorType(f"{iface}-{lvl}", 1.0, {**base, **spec[lvl]}),)))
        # typical operators get the expert's device skills
        register_population(Population(f"{iface}-mixed", _mixed(
            f"{iface}-", _LEVELS, lambda lvl, s=spec: s["novice" if lvl == "novice" else "expert"])))


POPULATIONS: Registry[Population] = Registry("population", fill=register_builtin_populations)


def register_population(population: Population) -> Population:
    return POPULATIONS.register(population.name, population)


def population_names() -> tuple[str, ...]:
    return POPULATIONS.names()


def get_population(population) -> Population:
    """``population`` itself if it is a Population, else the registered one of that name."""
    return population if isinstance(population, Population) else POPULATIONS.get(population)


def type_names(population) -> tuple[str, ...]:
    """The operator types of ``population``, in the order of ``sample``'s type index."""
    return tuple(t.name for t in get_population(population).types)


DISTRIBUTIONS = (Uniform, LogUniform, IntUniform)


def _type_params(op_type: OperatorType, spreads: dict) -> ComposableParams:
    values = {}
    for name, spec in op_type.fields.items():
        if name not in _FIELDS:
            raise UserError(f"population type {op_type.name!r}: unknown operator field {name!r}")
        if isinstance(spec, DISTRIBUTIONS):
            spec = spec.place(spreads[name])
        elif name in CHOICES:
            spec = choice_code(name, spec)
        values[name] = spec
    return canonical(ComposableParams(**values))


def sample_spreads(population, key) -> tuple[jax.Array, tuple[dict, ...]]:
    """The random half of :func:`sample`: the type index and, per type, each drawn field's
    ``spread`` of its uniform. One uniform per field, the same in every type: types differ only in
    their ranges."""
    pop = get_population(population)
    k_type, k_fields = jax.random.split(key)
    weights = jnp.asarray([t.weight for t in pop.types], jnp.float32)
    index = jax.random.categorical(k_type, jnp.log(weights / weights.sum())).astype(jnp.int32)
    uniform = lambda name: jax.random.uniform(jax.random.fold_in(k_fields, _FIELDS.index(name)))
    spreads = tuple({name: spec.spread(uniform(name)) for name, spec in t.fields.items()
                     if name in _FIELDS and isinstance(spec, DISTRIBUTIONS)} for t in pop.types)
    return index, spreads


def place_spreads(population, index, spreads) -> ComposableParams:
    """The arithmetic half of :func:`sample`: each type's fields placed in their ranges, those of
    type ``index`` kept. Compiled apart from :func:`sample_spreads`, so that the compiler cannot fuse
    a spread's multiply and a place's add into one rounding: the draws are the same bits compiled or
    op by op (:func:`saps_mjx.rollout.grid.chunk_specs`)."""
    per_type = [_type_params(t, s) for t, s in zip(get_population(population).types, spreads)]
    return jax.tree.map(lambda *xs: jnp.stack(xs)[index], *per_type)


def sample(population, key) -> tuple[ComposableParams, jax.Array]:
    """One operator drawn from ``population`` (a name or a Population) with ``key``: (params, type index).

    Pure in ``key``, vmappable over it (``jax.vmap(lambda k: sample("mixed", k))(keys)``).
    """
    index, spreads = sample_spreads(population, key)
    return place_spreads(population, index, spreads), index


def check(population) -> Population:
    """Validate every type of ``population`` at the ends of its ranges (for a study's config check)."""
    pop = get_population(population)
    for t in pop.types:
        for end in (0.0, 1.0 - 1e-6):
            fixed = {k: (v.draw(jnp.float32(end)) if isinstance(v, (Uniform, LogUniform, IntUniform)) else
                         choice_code(k, v) if k in CHOICES else v) for k, v in t.fields.items()}
            validate(ComposableParams(**fixed))
    return pop
