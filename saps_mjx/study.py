"""Study configuration: which scene, variants, methods, operator and policy, how many episodes.

Configs are frozen dataclasses validated where they enter (:meth:`Study.validated`); a bad value is
refused with a one-line ``ValueError`` that names the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from saps_mjx.arbitration import METHODS, PARAMS, check_method_params, make_method, method_param_names
from saps_mjx.errors import UserError


def require_type(field: str, value, kind, what: str) -> None:
    """A one-line ValueError unless ``value`` is a ``kind`` (a config read from TOML may hold anything)."""
    if not isinstance(value, kind):
        raise UserError(f"{field}: must be {what}, got {value!r}")


@dataclasses.dataclass(frozen=True, init=False)
class MethodSpec:
    """One arbitration method with its parameters; ``label`` names it in results (default: name).

    ``MethodSpec("cosine", k=3.0)``: parameters are keyword arguments, checked against what the
    method declares in :data:`saps_mjx.arbitration.METHODS`; those not given take their defaults.
    """

    name: str
    params: dict[str, float]  # the parameters given (validated); see :meth:`values` for all of them
    label: str = ""
    interface: str = ""  # pair an input device with this method (composable operator): keyboard, gamepad...
    operator_params: dict[str, Any] = dataclasses.field(default_factory=dict)  # this arm's operator overrides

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
        where = f"methods[{self.display!r}]." if isinstance(self.display, str) else "methods."
        require_type(where + "name", self.name, str, "a method name")
        require_type(where + "label", self.label, str, "a string")
        require_type(where + "interface", self.interface, str, "an interface name")
        require_type(where + "operator_params", self.operator_params, dict, "a table of operator parameters")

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


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == x and abs(x) != float("inf")


def check_variant_params(scene, table: dict) -> None:
    """``{variant: {field: value}}``: known variants of ``scene``, fields and values in range."""
    known = {v.name for v in scene.variants}
    for variant, fields in table.items():
        if variant not in known:
            raise UserError(f"variant_params.{variant}: scene {scene.name!r} has no such variant")
        require_type(f"variant_params.{variant}", fields, dict, "a table of stand-in constants")
        for field, value in fields.items():
            if field not in CALIBRATED_VARIANT_FIELDS:
                raise UserError(f"variant_params.{variant}.{field}: not a calibratable stand-in constant; "
                                f"choose from {', '.join(CALIBRATED_VARIANT_FIELDS)}")
            low, high = CALIBRATED_VARIANT_FIELDS[field]
            if not _number(value) or not low <= value <= high:
                raise UserError(f"variant_params.{variant}.{field}: must be a number in [{low:g}, {high:g}], "
                                f"got {value!r}")


def check_operator_scale(op_params, table: dict) -> None:
    """``{field: factor}``: real-valued fields of the operator's parameters, factors in range."""
    import numpy as np

    from saps_mjx.operators.composable import CHOICES

    low, high = OPERATOR_SCALE_RANGE
    for field, factor in table.items():
        value = getattr(op_params, field, None) if isinstance(field, str) else None
        # a count (delay_steps, pause_steps) scales too, rounded to whole steps; a block's code does not
        count = value is not None and not isinstance(value, bool) and np.issubdtype(np.asarray(value).dtype, np.integer)
        if value is None or np.ndim(value) or field in CHOICES or not (
                count or np.issubdtype(np.asarray(value).dtype, np.floating)):
            raise UserError(f"operator_scale.{field}: not a real-valued or count scalar parameter of this operator")
        if not _number(factor) or not low <= factor <= high:
            raise UserError(f"operator_scale.{field}: must be a factor in [{low:g}, {high:g}], got {factor!r}")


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
    # A calibration (saps_mjx.calibration) sets these: per-variant stand-in constants
    # ({variant: {"confusion" | "policy_pull": value}}), and factors on operator fields applied after
    # each episode's operator is drawn ({field: factor}); ``calibration`` names the file they came from.
    variant_params: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    # Every step limit times this (a setup choice: e.g. a human study that ran longer than LIBERO's limits).
    time_limit_scale: float = 1.0
    operator_scale: dict[str, float] = dataclasses.field(default_factory=dict)
    calibration: str = ""
    # The parameters a calibration set ("policy.FIELD", "variant.VARIANT.FIELD", "operator_scale.FIELD"),
    # so that a report marks those values calibrated rather than hand-set.
    calibrated: tuple[str, ...] = ()
    # The shared-autonomy results the applied calibration was fitted to ("" when it was fitted to
    # inputs alone), so that a report never calls a fit to outcomes a fit to inputs.
    calibrated_on_outcomes: str = ""

    _FIELD_TYPES = (("name", str, "a string"), ("scene", str, "a scene name"),
                    ("methods", (tuple, list), "a list of methods"),
                    ("variants", (tuple, list, type(None)), "a list of variant names"),
                    ("policy", str, "a policy name"), ("policy_params", dict, "a table of policy parameters"),
                    ("operator", str, "an operator name"),
                    ("operator_params", dict, "a table of operator parameters"),
                    ("population", (str, type(None)), "a population name"), ("description", str, "a string"),
                    ("variant_params", dict, "a table of variant -> stand-in constants"),
                    ("operator_scale", dict, "a table of operator field -> factor"), ("calibration", str, "a string"),
                    ("calibrated", (tuple, list), "a list of calibrated parameter names"),
                    ("calibrated_on_outcomes", str, "a string"))

    def replace(self, **changes) -> "Study":
        return dataclasses.replace(self, **changes)

    def validated(self) -> "Study":
        """Check every field; returns self so it chains. Raises ValueError naming the field."""
        for field, kind, what in self._FIELD_TYPES:
            require_type(field, getattr(self, field), kind, what)
        if not self.name:
            raise UserError("name: must be a non-empty string")
        if self.variants is not None and (not self.variants or not all(isinstance(v, str) for v in self.variants)):
            raise UserError(f"variants: must be a non-empty list of variant names (or left out for all), "
                            f"got {list(self.variants)!r}")
        # Episode indices are folded into 32-bit random keys.
        if not isinstance(self.episodes, int) or isinstance(self.episodes, bool) or not 0 < self.episodes < 2**31:
            raise UserError(f"episodes: must be a positive integer below 2^31, got {self.episodes!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed < 2**31:
            raise UserError(f"seed: must be an integer in [0, 2^31), got {self.seed!r}")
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
        if not _number(self.time_limit_scale) or not 0.1 <= self.time_limit_scale <= 10:
            raise UserError(f"time_limit_scale: must be a number in [0.1, 10], got {self.time_limit_scale!r}")
        check_operator_scale(operator_params(self.operator), self.operator_scale)
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
