"""The calibration file (``calibration.json``, what ``saps-mjx calibrate`` writes): read it, apply it to a
study, carry a fit over to another study, name it.

Every ``--calibration FILE`` and every shipped calibrated study (``experiments/calibrated.py``) goes
through here; the fit that makes the file is :mod:`saps_mjx.analyses.calibration`, which this module never
imports (nor its optimiser). The file holds ``format`` (:data:`FORMAT`), the ``study``, ``scene`` and
``time_limit_scale`` it was fitted on, its free ``parameters``, its ``targets`` with their fit, and
``values``: ``variant_params`` (per-variant stand-in constants), ``policy_params`` (stand-in fields for
every variant) and ``operator_scale`` (factors on the drawn operator's fields).
"""

from __future__ import annotations

import hashlib
import json
import pathlib

from saps_mjx.core.errors import UserError
from saps_mjx.sim.study import Study

FORMAT = "saps-mjx-calibration/1"


def read_calibration(path) -> dict:
    """A calibration file, checked: its format and the three tables of values."""
    from saps_mjx.io.files import read_format_json

    path = pathlib.Path(path)
    record = read_format_json(path, "--calibration", "calibration", FORMAT)
    values = record.get("values")
    if not isinstance(values, dict) or not all(isinstance(values.get(k), dict) for k in
                                                   ("variant_params", "policy_params", "operator_scale")):
        raise UserError(f"--calibration {path}: values must hold variant_params, policy_params, operator_scale")
    from saps_mjx.io.files import file_sha256, portable_path

    record["path"], record["sha256"] = portable_path(path), file_sha256(path)
    return record


def apply_calibration(study: Study, record: dict) -> Study:
    """``study`` with a calibration's values (a one-line error if it was made for another scene)."""
    if record["scene"] != study.scene:
        raise UserError(f"--calibration {record.get('path', '')}: made for scene {record['scene']!r}, "
                        f"not {study.scene!r}")
    # A fit made at other time limits holds for other episodes (what times out changes); older files lack it.
    scale = record.get("time_limit_scale", study.time_limit_scale)
    if scale != study.time_limit_scale:
        raise UserError(f"--calibration {record.get('path', '')}: made at time_limit_scale {scale:g}, "
                        f"not the study's {study.time_limit_scale:g}; calibrate again")
    values = record["values"]
    variant_params = {**study.variant_params, **values["variant_params"]}
    return study.replace(variant_params=variant_params,
                         policy_params={**study.policy_params, **values["policy_params"]},
                         operator_scale={**study.operator_scale, **values["operator_scale"]},
                         calibration=calibration_label(record),
                         calibrated=tuple(sorted({*study.calibrated, *calibrated_names(values)})),
                         calibrated_on_outcomes=fitted_outcomes(record)).validated()


def fitted_outcomes(record: dict) -> str:
    """The shared-autonomy results a calibration was fitted to, in words ("" for a fit to inputs alone)."""
    methods = sorted({t["method"] for t in record.get("targets", []) if t.get("role") == "outcome"})
    if not methods:
        return ""
    source = (record.get("carried_over_from") or {}).get("study", record.get("study", ""))
    return f"the shared-autonomy results of {', '.join(methods)} on study {source}"


def calibrated_names(values: dict) -> list[str]:
    """The parameter names a calibration's ``values`` set, as its parameters name them."""
    return ([f"policy.{f}" for f in values["policy_params"]]
            + [f"variant.{v}.{f}" for v, fields in values["variant_params"].items() for f in fields]
            + [f"operator_scale.{f}" for f in values["operator_scale"]])


def carried_over(record: dict, study: Study) -> dict:
    """A fit made on another study, as a calibration of ``study``: only its stand-in parameters
    (``policy.FIELD``, one value for every variant) carry over; per-variant constants and operator
    factors belong to the scene they were fitted on, so ``study`` keeps its own."""
    foreign = [p["name"] for p in record["parameters"] if not p["name"].startswith("policy.")]
    if foreign:
        raise UserError(f"--calibration {record.get('path', '')}: only policy.FIELD parameters carry over to "
                        f"another study, not {', '.join(foreign)}")
    return {**record, "scene": study.scene, "time_limit_scale": study.time_limit_scale,
            "carried_over_from": {"study": record["study"], "scene": record["scene"]},
            "values": {"variant_params": {}, "policy_params": dict(record["values"]["policy_params"]),
                       "operator_scale": {}}}


def for_study(record: dict, study: Study) -> dict:
    """A calibration as ``study`` can take it: as it is when made for the study's scene, else carried
    over (:func:`carried_over`) when it fitted only the stand-in's ``policy.*`` parameters."""
    if record["scene"] == study.scene:
        return record
    if record["parameters"] and all(p["name"].startswith("policy.") for p in record["parameters"]):
        return carried_over(record, study)
    raise UserError(f"--calibration {record.get('path', '')}: made for scene {record['scene']!r}, not "
                    f"{study.scene!r}; only a fit of policy.FIELD parameters alone carries over to another scene")


def calibration_label(record: dict) -> str:
    """How a study names the calibration it applied: the file's name and a digest of its values."""
    digest = hashlib.sha256(json.dumps(record["values"], sort_keys=True).encode()).hexdigest()[:12]
    source = record.get("carried_over_from")
    carried = f", carried over from study {source['study']}" if source else ""
    return f"{pathlib.Path(record.get('path', 'calibration')).name} ({digest}{carried})"


__all__ = ["FORMAT", "apply_calibration", "calibrated_names", "calibration_label", "carried_over", "fitted_outcomes",
           "for_study", "read_calibration"]
