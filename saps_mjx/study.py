"""Study configuration: which scene, variants, methods, operator and policy, how many episodes.

Configs are frozen dataclasses validated where they enter (:meth:`Study.validated`); a bad value is
refused with a one-line ``ValueError`` that names the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from saps_mjx.arbitration import DEFAULT_ALPHA, DEFAULT_EPS, DEFAULT_K, METHOD_IDS, make_method


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """One arbitration method with its parameters; ``label`` names it in results (default: name)."""

    name: str
    k: float = DEFAULT_K
    eps: float = DEFAULT_EPS
    alpha: float = DEFAULT_ALPHA
    label: str = ""
    interface: str = ""  # pair an input device with this method (composable operator): keyboard, gamepad...
    operator_params: dict[str, Any] = dataclasses.field(default_factory=dict)  # this arm's operator overrides

    @property
    def display(self) -> str:
        return self.label or self.name

    def to_method(self):
        return make_method(self.name, k=self.k, eps=self.eps, alpha=self.alpha)


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    scene: str
    methods: tuple[MethodSpec, ...]
    episodes: int = 20
    seed: int = 0
    variants: tuple[str, ...] | None = None  # None: every variant of the scene
    policy: str = "scripted"
    policy_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    operator: str = "goal-directed"
    operator_params: dict[str, Any] = dataclasses.field(default_factory=dict)  # fixed for every episode
    population: str | None = None  # sample the (composable) operator per episode from this population
    description: str = ""

    def replace(self, **changes) -> "Study":
        return dataclasses.replace(self, **changes)

    def validated(self) -> "Study":
        """Check every field; returns self so it chains. Raises ValueError naming the field."""
        if not isinstance(self.episodes, int) or isinstance(self.episodes, bool) or self.episodes <= 0:
            raise ValueError(f"episodes: must be a positive integer, got {self.episodes!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed < 2**31:
            raise ValueError(f"seed: must be an integer in [0, 2^31), got {self.seed!r}")
        if not self.methods:
            raise ValueError("methods: at least one method is needed")
        labels = [m.display for m in self.methods]
        if len(set(labels)) != len(labels):
            raise ValueError(f"methods: labels must be unique, got {labels}")
        for m in self.methods:
            if m.name not in METHOD_IDS:
                raise ValueError(f"method: unknown method {m.name!r}; choose one of {', '.join(METHOD_IDS)}")
            for field in ("k", "eps", "alpha"):
                v = getattr(m, field)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise ValueError(f"{field}: must be a finite number >= 0, got {v!r}")
            m.to_method()  # range checks (alpha <= 1)
        from saps_mjx.policies import policy_params
        from operators import operator_params
        from scenes import get_scene

        scene = get_scene(self.scene)
        scene.select_variants(list(self.variants) if self.variants is not None else None)
        policy_params(self.policy, **self.policy_params)
        operator_params(self.operator, **self.operator_params)
        uses_composable = self.population is not None or any(m.interface for m in self.methods)
        if uses_composable and self.operator != "composable":
            raise ValueError(f"operator: a population or a per-method interface needs operator 'composable', "
                             f"got {self.operator!r}")
        for m in self.methods:
            if m.interface:
                operator_params("composable", interface=m.interface)
            if m.operator_params:
                operator_params(self.operator, **{**self.operator_params, **m.operator_params})
        if self.population is not None:
            from operators.populations import check
            check(self.population)
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
