"""The trust protocol as one function: pre-register, calibrate on inputs, predict, gate, check.

``saps-mjx validate`` calls :func:`validate`; a Python user calls it the same way with a study, its
claims, the human study's cells and its calibration config (see ``docs/trust.md``):

1. **pre-register**: the plan (:func:`preregistration`: the study, its config hash, the model's
   version, n, the calibration, the cells, the claims, the metrics and the budget) is committed on
   its own before the run (:mod:`saps_mjx.analyses.preregistration`); the prediction seed is drawn from the
   plan's content, so no one picks a seed that happens to agree, and the run names both commits;
2. **calibrate** on the inputs only (policy alone, teleoperation), on the calibration's own seed;
3. **predict** every condition on the pre-registered seed at the study's n;
4. **gate**: every input re-measured in the prediction run must land inside the human study's
   95% interval (both sides' n); otherwise the shared-autonomy numbers are reported as simulated
   outcomes, not predictions, with the inputs that failed;
5. **check**: the paper's claims, coverage, mean absolute error, rank agreement and decision
   agreement; then the pre-registration is read back and must be unchanged.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import pathlib
from typing import Callable

from saps_mjx.analyses import calibration

from saps_mjx.analyses import claims_check
from saps_mjx.sim.calibration_file import apply_calibration, carried_over, read_calibration
from saps_mjx.reports.dataframes import write_episodes
from saps_mjx.io.files import atomic_write_bytes, write_csv, write_json
from saps_mjx.reports.claims_report import own_study_gate_markdown, validation_markdown
from saps_mjx.reports.page import write_html_beside
from saps_mjx.reports.run_report import write_report
from saps_mjx.rollout.run import run_study
from saps_mjx.analyses.preregistration import with_seed
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

PREREGISTRATION = "preregistration.json"
METRICS = ("skill against the null models (mean absolute error, beta-binomial log score)",
           "equivalence within the margins (TOST)", "inside the study's 95% interval", "not rejected",
           "input gate (Holm, 5% family-wise, with the margins)", "Kendall tau over the shared-autonomy methods",
           "decision under the budget with its resampled probability, against always-X", "claims",
           "intervention on successful episodes")


def study_sha256(study: Study) -> str:
    """The study's configuration, seed left out (the pre-registration chooses it)."""
    config = {k: v for k, v in study.to_dict().items() if k != "seed"}
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def preregistration(study: Study, claims, cells, config: calibration.CalibrationConfig, budget: float,
                    calibration_file: str = "", fitted_methods: tuple[str, ...] = (), carry_over: bool = False,
                    name: str = "") -> dict:
    """What the prediction run will be, before it runs, and the seed drawn from it
    (:func:`saps_mjx.analyses.preregistration.with_seed`): the study and its config, the model's version, the
    calibration, the cells to be predicted, the metrics and the budget. No commit is part of it, so the
    seed moves with the plan and with nothing else."""
    from saps_mjx.operators import operator_params
    from saps_mjx.io.run_metadata import versions

    adapt = getattr(operator_params(study.operator, **study.operator_params), "adapt", None)
    record = {"name": name or study.name, "study": study.name, "config_sha256": study_sha256(study),
              "operator": {"name": study.operator, "population": study.population, "adapts_to_the_rule": adapt},
              "model": {"version": versions()["saps-mjx"]}, "episodes_per_cell": study.episodes, "budget": budget,
              "calibration": {"config": config.source, "config_sha256": config.sha256, "seed": config.study.seed,
                              "study": config.study.name, "carried_over": carry_over, "file": calibration_file},
              "claims": [c.id for c in claims], "cells": cell_names(cells), "metrics": list(METRICS),
              "margins": claims_check.margins(),
              "fitted_methods": list(fitted_methods)}
    return with_seed(record)


def cell_names(cells) -> list[str]:
    """Each study cell to be predicted, as ``TASK/METHOD/METRIC``, in the study's order."""
    return [f"{c.task}/{c.method}/{c.metric}" for c in cells]


def check_preregistration(path: pathlib.Path, written: dict, study: Study, rows: list[dict]) -> dict:
    """Read the pre-registration back after the run: unchanged, and the run (``study`` as planned,
    before its calibration was applied, and its ``rows``) had its seed, n and config."""
    found = json.loads(path.read_text(encoding="utf-8"))
    problems = [name for name, ok in (("the file changed", found == written),
                                      ("the seed differs", study.seed == written["seed"] and
                                       all(r["seed"] == written["seed"] for r in rows)),
                                      ("n differs", study.episodes == written["episodes_per_cell"]),
                                      ("the config differs", study_sha256(study) == written["config_sha256"]))
                if not ok]
    return {"held": not problems, "problems": problems}


def check_prediction_seed(study: Study, config: calibration.CalibrationConfig) -> None:
    if study.seed == config.study.seed:
        raise UserError(f"--seed: the prediction seed must differ from the calibration's ({config.study.seed})")


def gate_on_own_study(config: calibration.CalibrationConfig, record: dict, source_cells, settings: RunSettings,
                      seed: int, on_progress=None) -> dict:
    """A fit carried to another study, gated again on the study it was fitted on: the fitted values
    applied there, and that study's inputs (the policy alone, teleoperation) re-measured at the
    calibration's n on the prediction's seed, which the fit never saw. A carried value that makes the
    policy alone succeed where the real policy failed breaks its own study, and this says so."""
    inputs = [c for c in source_cells if c.role.startswith("input-")]
    methods = {c.method for c in inputs}
    variants = tuple(dict.fromkeys(v for c in inputs for v in c.variants))
    source = apply_calibration(config.study, record)
    source = source.replace(methods=tuple(m for m in source.methods if m.display in methods), variants=variants,
                            seed=seed).validated()
    rows, _ = run_study(source, settings, on_progress=on_progress)
    return {"study": config.study.name, "fitted": dict(record["values"]["policy_params"]),
            **claims_check.input_gate(inputs, rows)}


def validate(study: Study, claims, config: calibration.CalibrationConfig, scene, out: pathlib.Path, *,
             cells=(), settings: RunSettings = RunSettings(), record: dict | None = None, seed: int | None = None,
             budget: float = DEFAULT_BUDGET, fitted_methods: tuple[str, ...] = (), carry_over: bool = False,
             registered: dict | None = None, name: str = "", source_cells=(),
             manifest: Callable[..., dict] = lambda study, **info: {"study": study.name, **info},
             log: Callable[[str], None] = lambda _: None, on_progress=None) -> dict:
    """Run the protocol of the module docstring into ``out`` and return the manifest written.

    ``seed`` None: the pre-registered seed (the protocol); a given seed is used and the report says it
    was chosen by hand. ``fitted_methods``: shared-autonomy methods whose numbers the calibration was
    fitted to (a held-out protocol); their cells are left out of the accuracy and named as fitted.
    ``carry_over``: the calibration is fitted on another study (``config.study``) and only its stand-in
    parameters are applied to ``study`` (:func:`saps_mjx.sim.calibration_file.carried_over`). ``registered``: what
    :func:`saps_mjx.analyses.preregistration.binding` found (the commits); None is an exploratory run, reported
    as not pre-registered. ``name``: the pre-registration's name. ``source_cells``: with
    ``carry_over``, the cells of the study the fit was made on, whose input gate is run again with the
    fitted values (:func:`gate_on_own_study`). ``record``: a calibration
    already read (skips step 2). ``manifest(study,
    **run_info)`` makes the run's record. Writes preregistration.json (first), calibration.json and its
    report, episodes.csv, report.md, claims.csv, cells.csv, validation.md and manifest.json (last)."""
    (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    prereg = preregistration(study, claims, cells, config, budget, record.get("path", "") if record else "",
                             fitted_methods, carry_over, name)
    if registered is not None and registered["sha256"] != prereg["sha256"]:
        raise UserError("validate: the run differs from its pre-registration; pre-register the new plan")
    study = study.replace(seed=prereg["seed"] if seed is None else seed).validated()
    check_prediction_seed(study, config)
    prereg["seed_chosen_by_hand"] = seed is not None
    prereg["binding"] = ({k: registered[k] for k in ("commit", "run_commit", "changed_since")}
                         if registered is not None else None)
    prereg["written_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    write_json(out / PREREGISTRATION, prereg)
    planned = study
    if record is None:
        what = ("its inputs" if not (fitted_methods or carry_over) else
                f"its inputs and {', '.join(fitted_methods)}" if fitted_methods else "outcomes of its own")
        log(f"[bold]1/3 calibrate[/] {config.study.name} on {what} ({len(config.targets)} targets)")
        calibration.write(out, calibration.calibrate(config, log=log))
        record = read_calibration(out / "calibration.json")
    own_study_gate = None
    if carry_over and source_cells:
        log(f"[bold]the fit on its own study[/]: {config.study.name}'s inputs with the fitted values")
        own_study_gate = gate_on_own_study(config, record, source_cells, settings, study.seed, on_progress)
    if carry_over:
        record = carried_over(record, study)
    study = apply_calibration(study, record)
    log(f"[bold]2/3 predict[/]: {study.episodes} episodes per cell, seed {study.seed} (pre-registered"
        f"{'; chosen by hand' if seed is not None else ''})")
    rows, info = run_study(study, settings, on_progress=on_progress)
    log("[bold]3/3 check[/] the inputs, then the paper's claims and the cells")
    gate = claims_check.input_gate(cells, rows)
    results = claims_check.check_claims(claims, rows, scene)
    held_out = [c for c in cells if c.method not in fitted_methods]
    accuracy = claims_check.accuracy(held_out, rows, budget) if cells else None
    if accuracy is not None:
        accuracy["fitted_methods"] = list(fitted_methods)
    check = claims_check.calibration_check(record, rows)
    held = check_preregistration(out / PREREGISTRATION, prereg, planned, rows)
    run_record = manifest(study, **info)
    write_episodes(out, rows)
    write_report(out, rows, run_record)
    write_csv(out / "claims.csv", [claims_check.flat(r) for r in results])
    if accuracy:
        write_csv(out / "cells.csv", [claims_check.flat(c) for c in accuracy["cells"]])
    if gate["inputs"]:  # the inputs as measured, so that the run can be scored again from its files
        write_csv(out / "inputs.csv", [claims_check.flat(c) for c in gate["inputs"]])
    atomic_write_bytes(out / "validation.md", validation_markdown(
        study, record, results, check, info, claims_check.ALPHA, gate=gate, accuracy=accuracy,
        preregistration={**prereg, **held}, own_study_gate=own_study_gate).encode())
    if own_study_gate and own_study_gate["inputs"] and (out / "calibration.md").is_file():
        note = "\n## The fit on its own study\n\n" + own_study_gate_markdown(own_study_gate) + "\n"
        atomic_write_bytes(out / "calibration.md", ((out / "calibration.md").read_text() + note).encode())
    write_html_beside(out / "validation.md")
    written = {**run_record, "claims": results, "calibration_check": check, "input_gate": gate,
               "own_study_gate": own_study_gate,
               "accuracy": accuracy, "preregistration": {**prereg, **held},
               "calibration_file": record.get("path", ""), "calibration_sha256": record.get("sha256", "")}
    write_json(out / "manifest.json", written)
    return written


# ---- the CALVIN chains: a protocol without a calibration -----------------------------------------
CHAIN_METRICS = ("skill against the null models per group of Cosine's cells (success: ST-SR and ST-1..ST-5, "
                 "Mean/5, human share; mean absolute error, success also by the beta-binomial log score)",
                 "input gate on the policy alone and teleoperation (ST-SR, ST-1..ST-5; Holm, 5% family-wise, "
                 "with the success margin)", "paired chains against the policy alone")


def chain_preregistration(study: Study, comparison: Study, decides: str, name: str = "",
                          rule: str = "success") -> dict:
    """The plan of a chain protocol (:func:`validate_chains`): ``study`` and ``comparison`` run on one
    seed drawn from the plan, what is scored, and the rule ``decides`` states before the run."""
    from saps_mjx.operators import operator_params
    from saps_mjx.io.run_metadata import versions
    from saps_mjx.statistics import chains

    def operator(s: Study) -> dict:
        params = operator_params(s.operator, **s.operator_params)
        return {"name": s.operator, "population": s.population, "params": dict(s.operator_params),
                "adapts_to_the_rule": getattr(params, "adapt", None)}

    cells = [f"{m}/{metric}" for m in chains.PREDICTED_METHODS for metric in chains.METRICS]
    inputs = [f"{m}/{metric}" for m in chains.INPUT_METHODS for metric in chains.RATE_METRICS]
    record = {"name": name or study.name, "study": study.name, "config_sha256": study_sha256(study),
              "comparison": {"study": comparison.name, "config_sha256": study_sha256(comparison),
                             "operator": operator(comparison)},
              "operator": operator(study), "model": {"version": versions()["saps-mjx"]},
              "episodes_per_cell": study.episodes,
              "calibration": {"file": "", "seed": None,
                              "note": "none: the paper gives no CALVIN input to calibrate on (no pilot)"},
              "cells": cells, "inputs": inputs, "nulls": dict(chains.NULLS), "metrics": list(CHAIN_METRICS),
              "margins": {"success_rate": claims_check.margins()["success_rate"]},
              "decides": decides, "fitted_methods": []}
    if rule != "success":  # the rule chain_default applies; plans of the default rule are as they were
        record["rule"] = rule
    return with_seed(record)


def validate_chains(study: Study, comparison: Study, out: pathlib.Path, *, decides: str, rule: str = "success",
                    settings: RunSettings = RunSettings(), registered: dict | None = None, name: str = "",
                    manifest: Callable[..., dict] = lambda study, **info: {"study": study.name, **info},
                    log: Callable[[str], None] = lambda _: None, on_progress=None) -> dict:
    """Run a chain protocol into ``out``: ``study`` and ``comparison`` on the plan's seed
    (:func:`chain_preregistration`), each scored against the paper's Table 1 with the null models
    (:func:`saps_mjx.statistics.chains.score_chains`), then the pre-entered rule applied
    (:func:`saps_mjx.statistics.chains.chain_default`). ``registered``: what
    :func:`saps_mjx.analyses.preregistration.binding` found; None is an exploratory run. Writes
    preregistration.json (first), STUDY/episodes.csv and STUDY/report.md for each, chains.json,
    chains.md and manifest.json (last)."""
    import time

    from saps_mjx.core.paper_data import paper_results
    from saps_mjx.statistics import chains

    (out / "manifest.json").unlink(missing_ok=True)
    prereg = chain_preregistration(study, comparison, decides, name, rule)
    if registered is not None and registered["sha256"] != prereg["sha256"]:
        raise UserError("validate: the run differs from its pre-registration; pre-register the new plan")
    prereg["binding"] = ({k: registered[k] for k in ("commit", "run_commit", "changed_since")}
                         if registered is not None else None)
    prereg["written_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    write_json(out / PREREGISTRATION, prereg)
    margin = claims_check.margins()["success_rate"]
    scored, infos, all_rows = {}, {}, {}
    for planned in (study, comparison):
        seeded = planned.replace(seed=prereg["seed"]).validated()
        log(f"[bold]run[/] {seeded.name}: {seeded.episodes} episodes per chain, seed {seeded.seed} (pre-registered)")
        start = time.perf_counter()
        rows, info = run_study(seeded, settings, on_progress=on_progress)
        info["wall_s"] = round(time.perf_counter() - start, 1)
        # the run as planned: the study on the plan's seed, its rows, the file unchanged
        held = check_preregistration(out / PREREGISTRATION, prereg, seeded, rows) if planned is study else None
        sub = out / seeded.name
        sub.mkdir(parents=True, exist_ok=True)
        write_episodes(sub, rows)
        write_report(sub, rows, manifest(seeded, **info))
        scored[seeded.name] = chains.score_chains(rows, paper_results(), margin)
        infos[seeded.name], all_rows[seeded.name] = info, rows
        if held is not None:
            prereg_held = held
    choice = chains.chain_default({n: s["skill"] for n, s in scored.items()}, incumbent=comparison.name, rule=rule,
                                  gate_passed={n: s["input_gate"]["passed"] for n, s in scored.items()})
    record = {"preregistration": {**prereg, **prereg_held}, "scores": scored, "decision": choice,
              "wall_s": {n: i["wall_s"] for n, i in infos.items()}}
    write_json(out / "chains.json", record)
    atomic_write_bytes(out / "chains.md", chains.chains_markdown(record).encode())
    written = {**manifest(study.replace(seed=prereg["seed"]), **infos[study.name]), **record}
    write_json(out / "manifest.json", written)
    return written
