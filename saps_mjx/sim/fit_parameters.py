"""The free parameters that ``calibrate`` fits and ``sensitivity`` varies: what a config may name
(a per-variant stand-in constant, a real-valued policy parameter, a factor on operator fields), its
checks, its value before fitting and a study with values set.
"""

from __future__ import annotations

import dataclasses

from saps_mjx.sim.arbitration import METHODS
from saps_mjx.io.config_files import check_keys, is_number
from saps_mjx.sim.study import CALIBRATED_VARIANT_FIELDS, OPERATOR_SCALE_RANGE, Study, check_operator_scale
from saps_mjx.core.errors import UserError

PARAMETER_FIELDS = {"name", "variants", "fields", "low", "high"}


@dataclasses.dataclass(frozen=True)
class FreeParameter:
    """One free number: ``kind`` variant/policy/operator_scale, the fields it sets, its range."""
    kind: str
    fields: tuple[str, ...]
    variant: str | None
    low: float
    high: float

    @property
    def name(self) -> str:
        if self.kind == "variant":
            return f"variant.{self.variant}.{self.fields[0]}"
        return f"{self.kind}.{'+'.join(self.fields)}"

    def moves(self, target) -> bool:
        """Whether this parameter can change ``target`` (see the module docstring)."""
        method = METHODS.get(target.method_name)
        if self.kind == "operator_scale":
            return not method.ignores_human
        uses_policy = not method.forces_operator_active  # teleoperation ignores the policy's action
        return uses_policy and (self.kind == "policy" or self.variant in target.variants)



def parameters(where: str, entry: dict, scene, study: Study) -> list[FreeParameter]:
    from saps_mjx.operators import operator_params
    from saps_mjx.policies import POLICIES

    check_keys(where, entry, PARAMETER_FIELDS)
    name = entry.get("name")
    low, high = entry.get("low"), entry.get("high")
    if not is_number(low) or not is_number(high) or not low < high:
        raise UserError(f"{where}.low/high: must be numbers with low < high, got {low!r}, {high!r}")
    if isinstance(name, str) and name.startswith("variant."):
        field = name.split(".", 1)[1]
        if field not in CALIBRATED_VARIANT_FIELDS:
            raise UserError(f"{where}.name: variant.{field} is not a calibratable stand-in constant; choose "
                            f"from {', '.join('variant.' + f for f in CALIBRATED_VARIANT_FIELDS)}")
        lo, hi = CALIBRATED_VARIANT_FIELDS[field]
        if low < lo or high > hi:
            raise UserError(f"{where}.low/high: {field} must stay in [{lo:g}, {hi:g}]")
        return [FreeParameter("variant", (field,), v, float(low), float(high))
                for v in variants_of(where, entry, scene)]
    if isinstance(name, str) and name.startswith("policy."):
        field = name.split(".", 1)[1]
        declared = {f.name: f for f in dataclasses.fields(POLICIES.get(study.policy).Params)}
        if field not in declared or not isinstance(declared[field].default, float):
            raise UserError(f"{where}.name: policy {study.policy!r} has no real-valued parameter {field!r}")
        return [FreeParameter("policy", (field,), None, float(low), float(high))]
    if name == "operator_scale":
        fields = entry.get("fields")
        if not isinstance(fields, list) or not fields or not all(isinstance(f, str) for f in fields):
            raise UserError(f"{where}.fields: must be a non-empty list of operator fields")
        check_operator_scale(operator_params(study.operator), {f: 1.0 for f in fields})
        lo, hi = OPERATOR_SCALE_RANGE
        if low < lo or high > hi:
            raise UserError(f"{where}.low/high: an operator factor must stay in [{lo:g}, {hi:g}]")
        return [FreeParameter("operator_scale", tuple(fields), None, float(low), float(high))]
    raise UserError(f"{where}.name: must be variant.confusion, variant.policy_pull, policy.FIELD or "
                    f"operator_scale, got {name!r}")



def variants_of(where: str, entry: dict, scene) -> tuple[str, ...]:
    if "variants" in entry and "min_distance_m" in entry:
        raise UserError(f"{where}: give variants or min_distance_m, not both")
    if "min_distance_m" in entry:
        d = entry["min_distance_m"]
        if not is_number(d) or d < 0:
            raise UserError(f"{where}.min_distance_m: must be a non-negative number, got {d!r}")
        chosen = tuple(v.name for v in scene.variants if v.distance_m >= d)
        if not chosen:
            raise UserError(f"{where}.min_distance_m: no variant of scene {scene.name!r} is {d:g} m or farther")
        return chosen
    names = entry.get("variants")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise UserError(f"{where}.variants: must be a non-empty list of variant names, got {names!r}")
    known = {v.name for v in scene.variants}
    for n in names:
        if n not in known:
            raise UserError(f"{where}.variants: scene {scene.name!r} has no variant {n!r}")
    return tuple(names)



def start_value(study: Study, p: FreeParameter) -> float:
    """The parameter's value before calibration (what the study would run with), clipped to its range."""
    from saps_mjx.policies import policy_params
    from saps_mjx.scenes import get_scene

    if p.kind == "variant":
        v = next(v for v in get_scene(study.scene).variants if v.name == p.variant)
        value = float(study.variant_params.get(p.variant, {}).get(p.fields[0], v.params[p.fields[0]]))
    elif p.kind == "policy":
        value = float(getattr(policy_params(study.policy, **study.policy_params), p.fields[0]))
    else:
        value = float(study.operator_scale.get(p.fields[0], 1.0))
    return min(max(value, p.low), p.high)


def values_to_study(study: Study, params, values) -> Study:
    """``study`` with each free parameter set to its value."""
    variant_params = {k: dict(v) for k, v in study.variant_params.items()}
    policy, scale = dict(study.policy_params), dict(study.operator_scale)
    for p, x in zip(params, values, strict=True):
        x = float(x)
        if p.kind == "variant":
            variant_params.setdefault(p.variant, {})[p.fields[0]] = x
        elif p.kind == "policy":
            policy[p.fields[0]] = x
        else:
            scale.update({f: x for f in p.fields})
    return study.replace(variant_params=variant_params, policy_params=policy, operator_scale=scale)
