"""Study configuration: which scene, variants, methods, operator and policy, how many episodes.

Configs are frozen dataclasses validated where they enter (:meth:`Study.validated`); a bad value is
refused with a one-line ``ValueError`` that names the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from saps_mjx.sim.arbitration import METHODS, PARAMS, check_method_params, make_method, method_param_names
from saps_mjx.core.errors import UserError
from saps_mjx.core.parameters import Allowed, check_fields, declared, param

# A config read from TOML may hold anything: every field says what it may be.
TEXT = Allowed.of(str, "a string")


@dataclasses.dataclass(frozen=True, init=False)
class MethodSpec:
    """One arbitration method with its parameters; ``label`` names it in results (default: name).

    ``MethodSpec("cosine", k=3.0)``: parameters are keyword arguments, checked against what the
    method declares in :data:`saps_mjx.sim.arbitration.METHODS`; those not given take their defaults.
    """

    name: str = param(allowed=Allowed.of(str, "a method name"))
    # the parameters given (validated); see :meth:`values` for all of them
    params: dict[str, float] = param(allowed=Allowed.of(dict, "a table of method parameters"))
    label: str = param("", TEXT)
    # pair an input device with this method (composable operator): keyboard, gamepad...
    interface: str = param("", Allowed.of(str, "an interface name"))
    # this arm's operator overrides
    operator_params: dict[str, Any] = param(factory=dict, allowed=Allowed.of(dict, "a table of operator parameters"))

    def __init__(self, name: str, *, label: str = "", interface: str = "",
                 operator_params: dict[str, Any] | None = None, params: dict[str, float] | None = None,
                 **values):
        given = {**(params or {}), **values}
        if isinstance(operator_params, dict) or operator_params is None:  # else check_types refuses it
            operator_params = dict(operator_params or {})
        if isinstance(name, str) and name in METHODS:
            check_method_params(name, given)
        for field, value in (("name", name), ("params", given), ("label", label), ("interface", interface),
                             ("operator_params", operator_params)):
            object.__setattr__(self, field, value)

    def check_types(self) -> None:
        check_fields(self, f"methods[{self.display!r}]" if isinstance(self.display, str) else "methods")

    @property
    def display(self) -> str:
        return self.label or self.name

    def value(self, param: str):
        """This method's value of a declared parameter (its default when not given)."""
        return self.params.get(param, PARAMS.get(param).default)

    def values(self) -> dict[str, float]:
        """Every declared method parameter's value, in column order (for result rows)."""
        return {p: self.value(p) for p in method_param_names()}

    def with_params(self, **values) -> "MethodSpec":
        """The same method with ``values`` set, keeping only those this method takes."""
        taken = {p: v for p, v in values.items() if p in METHODS.get(self.name).params}
        return dataclasses.replace(self, params={**self.params, **taken})

    def to_method(self):
        return make_method(self.name, **self.params)


# The policy stand-in's per-variant constants a calibration may set (saps_mjx/data/scripted_standin.toml).
CALIBRATED_VARIANT_FIELDS = {"confusion": (0.0, 1.0), "policy_pull": (0.0, 100.0)}
OPERATOR_SCALE_RANGE = (0.05, 20.0)  # a factor outside this is no longer the population it scales (a choice)


def check_variant_params(scene, table: dict) -> None:
    """``{variant: {field: value}}``: known variants of ``scene``, fields and values in range."""
    known = {v.name for v in scene.variants}
    for variant, fields in table.items():
        if variant not in known:
            raise UserError(f"variant_params.{variant}: scene {scene.name!r} has no such variant")
        Allowed.of(dict, "a table of stand-in constants").check(fields, f"variant_params.{variant}")
        for field, value in fields.items():
            if field not in CALIBRATED_VARIANT_FIELDS:
                raise UserError(f"variant_params.{variant}.{field}: not a calibratable stand-in constant; "
                                f"choose from {', '.join(CALIBRATED_VARIANT_FIELDS)}")
            Allowed(*CALIBRATED_VARIANT_FIELDS[field]).check(value, f"variant_params.{variant}.{field}")


def check_operator_scale(op_params, table: dict) -> None:
    """``{field: factor}``: real-valued fields of the operator's parameters, factors in range."""
    import numpy as np

    from saps_mjx.operators.composable import CHOICES

    for field, factor in table.items():
        value = getattr(op_params, field, None) if isinstance(field, str) else None
        # a count (delay_steps, pause_steps) scales too, rounded to whole steps; a block's code does not
        count = value is not None and not isinstance(value, bool) and np.issubdtype(np.asarray(value).dtype, np.integer)
        if value is None or np.ndim(value) or field in CHOICES or not (
                count or np.issubdtype(np.asarray(value).dtype, np.floating)):
            raise UserError(f"operator_scale.{field}: not a real-valued or count scalar parameter of this operator")
        Allowed(*OPERATOR_SCALE_RANGE, text="a factor in [{:g}, {:g}]".format(*OPERATOR_SCALE_RANGE)).check(
            factor, f"operator_scale.{field}")


@dataclasses.dataclass(frozen=True)
class Study:
    name: str = param(allowed=TEXT)
    scene: str = param(allowed=Allowed.of(str, "a scene name"))
    methods: tuple[MethodSpec, ...] = param(allowed=Allowed.of((tuple, list), "a list of methods"))
    # Episode indices and seeds are folded into 32-bit random keys.
    episodes: int = param(20, Allowed(1, 2**31 - 1, integer=True, text="a positive integer below 2^31"))
    seed: int = param(0, Allowed(0, 2**31 - 1, integer=True, text="an integer in [0, 2^31)"))
    # None: every variant of the scene
    variants: tuple[str, ...] | None = param(None, Allowed.of((tuple, list, type(None)), "a list of variant names"))
    policy: str = param("scripted", Allowed.of(str, "a policy name"))
    policy_params: dict[str, Any] = param(factory=dict, allowed=Allowed.of(dict, "a table of policy parameters"))
    operator: str = param("goal-directed", Allowed.of(str, "an operator name"))
    # fixed for every episode
    operator_params: dict[str, Any] = param(factory=dict, allowed=Allowed.of(dict, "a table of operator parameters"))
    # sample the (composable) operator per episode from this population
    population: str | None = param(None, Allowed.of((str, type(None)), "a population name"))
    description: str = param("", TEXT)
    # A calibration (saps_mjx.analyses.calibration) sets these: per-variant stand-in constants
    # ({variant: {"confusion" | "policy_pull": value}}), and factors on operator fields applied after
    # each episode's operator is drawn ({field: factor}); ``calibration`` names the file they came from.
    variant_params: dict[str, dict[str, float]] = param(
        factory=dict, allowed=Allowed.of(dict, "a table of variant -> stand-in constants"))
    # Every step limit times this (a setup choice: e.g. a human study that ran longer than LIBERO's limits;
    # its range [0.1, 10] a choice).
    time_limit_scale: float = param(1.0, Allowed(0.1, 10))
    operator_scale: dict[str, float] = param(factory=dict,
                                             allowed=Allowed.of(dict, "a table of operator field -> factor"))
    calibration: str = param("", TEXT)
    # The parameters a calibration set ("policy.FIELD", "variant.VARIANT.FIELD", "operator_scale.FIELD"),
    # so that a report marks those values calibrated rather than hand-set.
    calibrated: tuple[str, ...] = param((), Allowed.of((tuple, list), "a list of calibrated parameter names"))
    # The shared-autonomy results the applied calibration was fitted to ("" when it was fitted to
    # inputs alone), so that a report never calls a fit to outcomes a fit to inputs.
    calibrated_on_outcomes: str = param("", TEXT)

    def replace(self, **changes) -> "Study":
        return dataclasses.replace(self, **changes)

    def validated(self) -> "Study":
        """Check every field; returns self so it chains. Raises ValueError naming the field."""
        fields = declared(Study)
        check_fields(self, "", names={name for name, p in fields.items() if p.allowed.types})
        if not self.name:
            raise UserError("name: must be a non-empty string")
        if self.variants is not None and (not self.variants or not all(isinstance(v, str) for v in self.variants)):
            raise UserError(f"variants: must be a non-empty list of variant names (or left out for all), "
                            f"got {list(self.variants)!r}")
        check_fields(self, "", names=("episodes", "seed"))
        if not self.methods:
            raise UserError("methods: at least one method is needed")
        labels = [m.display for m in self.methods]
        if len(set(labels)) != len(labels):
            raise UserError(f"methods: labels must be unique, got {labels}")
        for m in self.methods:
            m.check_types()
            METHODS.check(m.name)
            check_method_params(m.name, m.params)
        from saps_mjx.policies import policy_params
        from saps_mjx.operators import OPERATORS, operator_params
        from saps_mjx.scenes import get_scene

        scene = get_scene(self.scene)
        if self.variants is not None and len(set(self.variants)) != len(self.variants):
            raise UserError(f"variants: each variant at most once, got {', '.join(self.variants)}")
        scene.select_variants(self.variants)
        policy_params(self.policy, **self.policy_params)
        operator_params(self.operator, **self.operator_params)
        uses_composable = self.population is not None or any(m.interface for m in self.methods)
        if uses_composable and not OPERATORS.get(self.operator).takes_populations:
            takers = ", ".join(n for n, e in OPERATORS.items() if e.takes_populations)
            raise UserError(f"operator: a population or a per-method interface needs one of {takers}, "
                            f"got {self.operator!r}")
        for m in self.methods:
            if m.interface:
                operator_params(self.operator, interface=m.interface)
            if m.operator_params:
                operator_params(self.operator, **{**self.operator_params, **m.operator_params})
        if self.population is not None:
            from saps_mjx.operators.populations import check
            check(self.population)
        check_variant_params(scene, self.variant_params)
        check_fields(self, "", names=("time_limit_scale",))
        check_operator_scale(operator_params(self.operator), self.operator_scale)
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
