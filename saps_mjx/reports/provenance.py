"""The provenance section of every report: what a run's numbers rest on, and which are predictions.

Inputs are everything set before the run: the methods' parameters, the paper's set-up, the policy
stand-in's constants (each marked as calibrated to the policy's autonomous success, or a choice, in
``saps_mjx/data/scripted_standin.toml``) and the operator. Nothing in them was fitted to a
shared-autonomy result, so every shared-autonomy number in a report is a prediction.
"""

from __future__ import annotations

from saps_mjx.sim.arbitration import METHODS
from saps_mjx.core.paper_data import KINDS, provenance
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
STUDY_SETTING = "this study's setting"


def calibrated_kind(config: dict) -> str:
    """What a calibrated value is: fitted to inputs, or to the shared-autonomy results it names."""
    outcomes = config.get("calibrated_on_outcomes") or ""
    if not outcomes:
        return CALIBRATED
    return f"fitted to {outcomes}: those are fitted, not predicted; every other result is held out"


def _params(params: dict) -> str:
    return "; ".join(f"{k} = {_value(v)}" for k, v in sorted(params.items())) or "defaults"


def _calibration_rows(config: dict, hand_set: dict) -> list[list[str]]:
    """The values a calibration file (saps_mjx.analyses.calibration) or the study set per variant and per
    operator field, each once: a hand-set constant they replace is named beside the value that ran."""
    calibrated = set(config.get("calibrated") or ())
    file = config.get("calibration", "")
    rows = []
    for variant, fields in sorted((config.get("variant_params") or {}).items()):
        for field, value in sorted(fields.items()):
            by_calibration = f"variant.{variant}.{field}" in calibrated or (file and not calibrated)
            replaced = hand_set.get(f"{config.get('scene')}.{variant}.{field}")
            source = f"calibration {file}" if by_calibration else "the study config (see manifest.json)"
            if replaced is not None:
                source += f"; replaces the hand-set {_value(replaced.value)}"
            rows.append([f"{variant}.{field}", f"{value:.4g}", calibrated_kind(config) if by_calibration else STUDY_SETTING,
                         source])
    for field, factor in sorted((config.get("operator_scale") or {}).items()):
        by_calibration = f"operator_scale.{field}" in calibrated or (file and not calibrated)
        rows.append([f"operator field {field} x", f"{factor:.4g}",
                     calibrated_kind(config) if by_calibration else STUDY_SETTING,
                     f"calibration {file}" if by_calibration else "the study config (see manifest.json)"])
    return rows


def _agent_rows(config: dict) -> list[list[str]]:
    policy = config.get("policy", "scripted")
    operator = config.get("population") and f"population {config['population']}" or config.get("operator", "")
    params = config.get("policy_params") or {}
    calibrated = [k for k in sorted(params) if f"policy.{k}" in (config.get("calibrated") or ())]
    kind = KINDS["choice"] + (f"; {', '.join(calibrated)} calibrated (its row below)" if calibrated else "")
    return [
        [f"policy stand-in {policy}", _params(params), kind,
         f"saps_mjx/policies/ (each default commented with its origin; the rows policy.{policy}.* below)"],
        [f"operator {operator}", _params(config.get("operator_params") or {}), KINDS["choice"],
         "operators/ (each block's constants cite the human-factors literature or say 'a choice')"],
    ]


def _input_row(e, config: dict) -> list[str]:
    """One stand-in or set-up constant as it ran: a policy parameter a calibration set says so."""
    policy = config.get("policy", "scripted")
    field = e.name.removeprefix(f"policy.{policy}.")
    if field != e.name and f"policy.{field}" in (config.get("calibrated") or ()):
        return [e.name, _value(e.value), calibrated_kind(config), e.source.replace(
            "set by the study's policy_params", f"set by calibration {config.get('calibration', '')}")]
    return [e.name, _value(e.value), KINDS[e.kind], e.source]


def input_rows(config: dict, scene: str | None) -> list[list[str]]:
    """Every input of a run, once, at the value it ran with."""
    entries = run_inputs(config, scene)
    replaced = {f"{config.get('scene')}.{v}.{f}" for v, fields in (config.get("variant_params") or {}).items()
                for f in fields}
    hand_set = {e.name: e for e in entries if e.name in replaced}
    return (_method_rows(config) + _calibration_rows(config, hand_set) + _agent_rows(config)
            + [_input_row(e, config) for e in entries if e.name not in replaced])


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
    inputs = input_rows(config, scene)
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
                            "operator_scale": config.get("operator_scale") or {},
                            "kind": calibrated_kind(config)}
            if config.get("calibration") else None,
            "methods": {m["name"]: _role(m["name"]) for m in config.get("methods", [])}}
