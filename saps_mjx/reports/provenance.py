"""The provenance section of every report: what a run's numbers rest on, and which are predictions.

Inputs are everything set before the run: the methods' parameters, the paper's set-up, the policy
stand-in's constants (each marked as calibrated to the policy's autonomous success, or a choice, in
``saps_mjx/data/scripted_standin.toml``) and the operator. Nothing in them was fitted to a
shared-autonomy result, so every shared-autonomy number in a report is a prediction.
"""

from __future__ import annotations

from saps_mjx.arbitration import METHODS
from saps_mjx.paper_data import KINDS, provenance
from saps_mjx.reports.tables import md_table

# What each kind of method's numbers are, in the calibrate-then-predict protocol.
ROLE_OF_POLICY_ONLY = ("the policy stand-in alone: where its constants are marked calibrated, they were set so "
                       "that this lands near the real policy's autonomous success, so it checks the calibration "
                       "and is not a finding")
ROLE_OF_OPERATOR_ONLY = ("the synthetic operator alone: what a short teleoperation pilot would measure; an "
                         "input where a calibration fitted the operator to it (see the calibrated rows), "
                         "otherwise nothing was fitted to it")
ROLE_OF_SHARED = "predictions: no input was fitted to any shared-autonomy outcome"


def _value(v) -> str:
    text = ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) if isinstance(v, (list, tuple)) else (
        f"{v:g}" if isinstance(v, float) else str(v))
    return text if len(text) <= 60 else text[:57] + "..."


def _method_rows(config: dict) -> list[list[str]]:
    rows = []
    for m in config.get("methods", []):
        # a run's config holds each method's params; a sweep's TOML holds grids beside the name
        given = m.get("params") or {k: v for k, v in m.items() if k not in ("name", "label", "interface",
                                                                            "operator_params", "params")}
        params = "; ".join(f"{k} = {_value(v)}" for k, v in sorted(given.items())) or "defaults"
        device = f"; interface {m['interface']}" if m.get("interface") else ""
        rows.append([f"method {m.get('label') or m['name']}", params + device, "this study's setting",
                     "the study config (see manifest.json); the paper's values are listed below"])
    return rows


CALIBRATED = "calibrated to inputs (policy alone, teleoperation pilot): never to a shared-autonomy result"


def _calibration_rows(config: dict) -> list[list[str]]:
    """The values a calibration file set (saps_mjx.calibration), if the run applied one."""
    if not config.get("calibration"):
        return []
    rows = [[f"{variant}.{field}", f"{value:.4g}", CALIBRATED, f"calibration {config['calibration']}"]
            for variant, fields in sorted((config.get("variant_params") or {}).items())
            for field, value in sorted(fields.items())]
    rows += [[f"operator field {field} x", f"{factor:.4g}", CALIBRATED, f"calibration {config['calibration']}"]
             for field, factor in sorted((config.get("operator_scale") or {}).items())]
    return rows


def _agent_rows(config: dict) -> list[list[str]]:
    policy = config.get("policy", "scripted")
    operator = config.get("population") and f"population {config['population']}" or config.get("operator", "")
    return _calibration_rows(config) + [
        [f"policy stand-in {policy}", _value(config.get("policy_params") or "defaults"), KINDS["choice"],
         "saps_mjx/policies/ (each default commented with its origin)"],
        [f"operator {operator}", _value(config.get("operator_params") or "defaults"), KINDS["choice"],
         "operators/ (each block's constants cite the human-factors literature or say 'a choice')"],
    ]


def _role(method_name: str) -> str:
    d = METHODS.get(method_name) if method_name in METHODS else None
    if d is not None and d.ignores_human:
        return ROLE_OF_POLICY_ONLY
    if d is not None and d.forces_operator_active:
        return ROLE_OF_OPERATOR_ONLY
    return ROLE_OF_SHARED


def run_inputs(config: dict, scene: str | None = None) -> list:
    """What a run with ``config`` set before it started: the paper's set-up and the stand-in's
    constants for its scene (``scene``, else the config's), and its policy's declared assumptions
    at the values it ran with."""
    from saps_mjx.policies import declared_assumptions

    scene = scene or config.get("scene")
    if not scene:
        return []
    return provenance(scene, assumptions=declared_assumptions(config.get("policy", "scripted"),
                                                              config.get("policy_params")))


def provenance_markdown(manifest: dict) -> str:
    """``## Provenance``: the inputs with their sources, then what each method's numbers are."""
    config = manifest.get("config") or {}
    scene = config.get("scene") or manifest.get("scene")
    inputs = _method_rows(config) + _agent_rows(config) + [
        [e.name, _value(e.value), KINDS[e.kind], e.source] for e in run_inputs(config, scene)]
    names = list(dict.fromkeys(m["name"] for m in config.get("methods", [])))
    roles = [[name, _role(name)] for name in names]
    return "\n\n".join([
        "## Provenance: what was set, and what is predicted",
        "Inputs (set before the run):",
        md_table(["input", "value", "kind", "source"], inputs),
        "What each method's numbers are:",
        md_table(["method", "its numbers are"], roles) if roles else "_No method configuration recorded._",
    ])


def provenance_record(config: dict) -> dict:
    """The same for manifest.json: the inputs with kind and source, and each method's role."""
    return {"inputs": [e.__dict__ | {"kind_meaning": KINDS[e.kind]} for e in run_inputs(config)],
            "policy": {"name": config.get("policy"), "params": config.get("policy_params") or {}},
            "operator": {"name": config.get("operator"), "population": config.get("population"),
                         "params": config.get("operator_params") or {}},
            "calibration": {"file": config.get("calibration", ""), "variant_params": config.get("variant_params") or {},
                            "operator_scale": config.get("operator_scale") or {}, "kind": CALIBRATED}
            if config.get("calibration") else None,
            "methods": {m["name"]: _role(m["name"]) for m in config.get("methods", [])}}
