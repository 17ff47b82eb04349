"""The trust protocol as one function: calibrate on inputs, predict on an unseen seed, check the claims.

``saps-mjx validate`` calls :func:`validate`; a Python user calls it the same way with a study, its
claims and its calibration config (see ``docs/trust.md``). Nothing it fits is a shared-autonomy
outcome: the calibration config may name only inputs, and the prediction runs on another seed.
"""

from __future__ import annotations

import pathlib
from typing import Callable

from saps_mjx import calibration, claims_check
from saps_mjx.files import atomic_write_bytes, write_csv, write_json
from saps_mjx.reports.claims_report import validation_markdown
from saps_mjx.reports.run_report import write_report
from saps_mjx.run import run_study
from saps_mjx.run_settings import RunSettings
from saps_mjx.study import Study


def check_prediction_seed(study: Study, config: calibration.CalibrationConfig) -> None:
    if study.seed == config.study.seed:
        raise ValueError(f"--seed: the prediction seed must differ from the calibration's ({config.study.seed})")


def validate(study: Study, claims, config: calibration.CalibrationConfig, scene, out: pathlib.Path, *,
             settings: RunSettings = RunSettings(), record: dict | None = None,
             manifest: Callable[..., dict] = lambda study, **info: {"study": study.name, **info},
             log: Callable[[str], None] = lambda _: None, on_progress=None) -> dict:
    """Calibrate ``config`` (unless ``record``, a calibration already read, is given), predict ``study``
    with it, check ``claims`` on the predicted episodes, and write into ``out``: calibration.json and
    its report, episodes.csv, report.md, claims.csv, validation.md and manifest.json (last).
    ``manifest(study, **run_info)`` makes the run's record. Returns the manifest written."""
    check_prediction_seed(study, config)
    (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    if record is None:
        log(f"[bold]1/3 calibrate[/] {study.name} on its inputs ({len(config.targets)} targets)")
        calibration.write(out, calibration.calibrate(config, log=log))
        record = calibration.read_calibration(out / "calibration.json")
    study = calibration.apply_calibration(study, record)
    log(f"[bold]2/3 predict[/]: {study.episodes} episodes per cell, seed {study.seed}")
    rows, info = run_study(study, settings, on_progress=on_progress)
    log("[bold]3/3 check[/] the paper's claims")
    results = claims_check.check_claims(claims, rows, scene)
    check = claims_check.calibration_check(record, rows)
    run_record = manifest(study, **info)
    write_csv(out / "episodes.csv", rows)
    write_report(out, rows, run_record)
    write_csv(out / "claims.csv", [claims_check.flat(r) for r in results])
    atomic_write_bytes(out / "validation.md", validation_markdown(study, record, results, check, info,
                                                                  claims_check.ALPHA).encode())
    written = {**run_record, "claims": results, "calibration_check": check,
               "calibration_file": record.get("path", ""), "calibration_sha256": record.get("sha256", "")}
    write_json(out / "manifest.json", written)
    return written
