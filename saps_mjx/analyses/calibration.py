"""Calibrate the policy stand-in and the operator population to cheap measurements (``saps-mjx calibrate``).

The protocol (docs/trust.md): fit only to what a user measures without a
shared-autonomy study -- the policy alone, a short teleoperation pilot -- then *predict* every
shared-autonomy condition. A config (TOML) names a registered study, the **targets** (per method and
variants: a success rate, completion time or intervention rate with its n or standard error) and the
**free parameters**, each with its range:

- ``variant.confusion`` / ``variant.policy_pull`` for listed variants (one free number per variant):
  the scripted stand-in's per-variant constants (``saps_mjx/data/scripted_standin.toml``);
- ``policy.FIELD``: a real-valued parameter of the policy stand-in, for every variant;
- ``operator_scale`` with ``fields = [...]``: one factor multiplying those operator fields after each
  episode's operator is drawn from the population (so the population keeps its spread); a count
  such as ``delay_steps`` is rounded to whole steps.

The loss is the sum over targets of ``(simulated - target)^2 / (se_target^2 + se_simulated^2)``; a
pilot folder's distribution target (``distribution = NAME``) adds ``(W1 / se)^2`` instead, from
every recorded step of the candidates' episodes (:mod:`saps_mjx.core.trace_statistics`).
Parameters and targets split into independent blocks (a variant's constant moves only that variant's
policy-using targets; stand-in parameters never move teleoperation, whose policy action is unused;
operator parameters never move the policy alone), and each block gets its own CMA-ES (``cma``, the
maintained reference implementation by its author: bounded, derivative-free, robust to the
plateaus a success rate over a finite batch makes), so ten per-task constants are ten 1-D searches,
not one 10-D one. Every generation's candidates of every block are rolled out in one batch through
one compiled program, with common random numbers (each candidate sees the same episode keys), so a
candidate's loss is a deterministic function of its parameters.

Output: a calibration file (JSON: the fitted values, the targets and their fit, the cost) that
``run``/``sweep``/``validate`` apply with ``--calibration FILE`` (read and applied by
:mod:`saps_mjx.sim.calibration_file`, which does not import this module), a fit report (markdown: target
against fitted with 95% intervals) and the loss curve (PNG).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import sys
import time
from typing import Callable, Sequence

import numpy as np

from saps_mjx.sim.arbitration import METHODS
from saps_mjx.sim.calibration_file import FORMAT
from saps_mjx.io.config_files import read_toml
from saps_mjx.io.config_schema import CalibrationFile, TargetTable, validated
from saps_mjx.sim.fit_parameters import FreeParameter, parameters, start_value, values_to_study, variants_of
from saps_mjx.io.results import METRIC_COLUMNS, RATE_METRICS
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError



# ---------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class Target:
    """One number to fit: the mean of ``statistic`` over ``method``'s episodes on ``variants``."""
    method: str        # the study's label of the method
    method_name: str   # the registered method it runs
    variants: tuple[str, ...]
    statistic: str
    value: float       # rates as fractions, times in seconds
    se: float          # its standard error
    n: int | None      # episodes behind it, when given
    source: str
    role: str          # input-policy-only, input-teleop-pilot, input-probe (no human), user or outcome
    # A pilot distribution target (saps_mjx.core.trace_statistics): its name, the person's samples it is
    # fitted to and, per distribution, the samples held out of the fit ((name, samples) pairs); its
    # value is the fitted samples' median.
    distribution: str = ""
    samples: tuple = ()
    held_out: tuple = ()

    @property
    def label(self) -> str:
        where = self.variants[0] if len(self.variants) == 1 else f"{len(self.variants)} variants"
        return f"{self.method} {self.statistic} on {where}"


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    study: Study          # the registered study with the config's episodes and seed
    targets: tuple[Target, ...]
    parameters: tuple[FreeParameter, ...]
    generations: int = 6
    population_size: int = 6
    sigma: float = 0.3    # initial CMA-ES step, as a fraction of each parameter's range
    settings: RunSettings = RunSettings()
    source: str = ""      # the config file
    sha256: str = ""


def _rate_se(p: float, n: int) -> float:
    """Binomial standard error with the Agresti-Coull adjustment (never 0, even at 0 of n)."""
    pt = (p * n + 2) / (n + 4)
    return math.sqrt(pt * (1 - pt) / (n + 4))


def _probe_target(where: str, entry: TargetTable, study: Study) -> list[Target]:
    """A probe file's arm (``saps-mjx probe``): its success over the probe's variants, a no-human input."""
    from saps_mjx.io.files import portable_path
    from saps_mjx.analyses.probe import read_probe

    record = read_probe(entry.probe)
    arms = {a["arm"]: a for key in ("handover", "nudge", "authority") for a in record.get(key, [])}
    arm = entry.method
    if arm not in arms:
        raise UserError(f"{where}.method: the probe file has no arm {arm!r}; choose from {', '.join(arms)}")
    labels = {m.display: m.name for m in study.methods}
    if arm not in labels:
        raise UserError(f"{where}.method: study {study.name!r} has no arm {arm!r} (calibrate a probe's arms on "
                        f"the study probe:NAME)")
    missing = [v for v in record["variants"] if v not in (study.variants or record["variants"])]
    if missing:
        raise UserError(f"{where}.probe: variant {missing[0]!r} of the probe is not in study {study.name!r}")
    a = arms[arm]
    return [Target(arm, labels[arm], tuple(record["variants"]), "success_rate", float(a["success_rate"]),
                   _rate_se(a["success_rate"], a["n"]), a["n"], f"probe {portable_path(entry.probe)} [{arm}]",
                   "input-probe")]


def _pilot_target(where: str, entry: TargetTable, scene, study: Study, allow_outcome: bool) -> list[Target]:
    """A pilot trace folder's cell (``saps-mjx pilot``): ``statistic`` of ``method``'s measured
    episodes there. A person teleoperating, or watching the policy alone, is an input (as the
    paper's teleoperation pilot is); a shared-autonomy method's pilot cell is an outcome."""
    from saps_mjx.traces import pilot_traces
    from saps_mjx.io.files import portable_path
    from saps_mjx.pilot import read_manifest

    folder = pathlib.Path(entry.pilot)
    if not (folder / "manifest.json").is_file():
        raise UserError(f"{where}.pilot: {entry.pilot!r} is not a pilot trace folder (no manifest.json)")
    labels = {m.display: m.name for m in study.methods}
    if entry.method not in labels:
        raise UserError(f"{where}.method: study {study.name!r} has no method {entry.method!r}; choose from "
                        f"{', '.join(labels)}")
    if entry.statistic not in pilot_traces.TARGET_STATISTICS:
        raise UserError(f"{where}.statistic: a pilot target is one of {', '.join(pilot_traces.TARGET_STATISTICS)}, "
                        f"got {entry.statistic!r}")
    for name in ("value", "n"):
        if getattr(entry, name) is not None:
            raise UserError(f"{where}.{name}: a pilot target's {name} is read from its traces; leave {name} out")
    variants = variants_of(where, entry.given(), scene) if entry.variants is not None else None
    try:
        traced = read_manifest(folder / "manifest.json")["scene"]
        stats = pilot_traces.pooled(folder, entry.method, variants)
    except ValueError as exc:
        raise UserError(f"{where}.pilot: {str(exc).split(': ', 1)[-1]}") from None
    if traced != scene.name:
        raise UserError(f"{where}.pilot: the traces are of scene {traced!r}, study {study.name!r} of {scene.name!r}")
    if not stats["n"]:
        raise UserError(f"{where}.pilot: {entry.pilot!r} has no measured episode of {entry.method!r}"
                        f"{' on ' + ', '.join(variants) if variants else ''}")
    outside = [v for v in stats["variants"] if study.variants is not None and v not in study.variants]
    if outside:
        raise UserError(f"{where}.pilot: variant {outside[0]!r} of the traces is not in study {study.name!r}")
    spec = METHODS.get(labels[entry.method])
    role = "input-teleop-pilot" if spec.forces_operator_active else ("input-policy-only" if spec.ignores_human
                                                                     else "outcome")
    if role == "outcome" and not allow_outcome:
        raise UserError(f"{where}.method: {entry.method!r} is a shared-autonomy method, whose results are what "
                        f"saps-mjx predicts; calibrate on the policy alone or teleoperation (or set "
                        f"allow_outcome_targets = true, and its predictions are no longer predictions)")
    se = entry.se if entry.se is not None else pilot_traces.rate_or_time_se(entry.statistic, stats, _rate_se)
    if se is None:
        raise UserError(f"{where}: {entry.statistic} over {stats['n']} pilot episode(s) has no spread to give "
                        f"an se; give se")
    return [Target(entry.method, labels[entry.method], stats["variants"], entry.statistic,
                   float(stats[entry.statistic]), float(se), stats["n"],
                   entry.source or f"pilot {portable_path(folder)} [{entry.method}]", role)]


def _pilot_distribution_target(where: str, entry: TargetTable, scene, study: Study,
                               allow_outcome: bool) -> list[Target]:
    """A pilot folder's distribution (``distribution = NAME``) of ``method``'s measured episodes, split
    into the episodes fitted and those held out (:mod:`saps_mjx.core.trace_statistics`)."""
    from saps_mjx.traces import pilot_traces
    from saps_mjx.io.files import portable_path

    labels = {m.display: m.name for m in study.methods}
    if entry.method not in labels:
        raise UserError(f"{where}.method: study {study.name!r} has no method {entry.method!r}; choose from "
                        f"{', '.join(labels)}")
    spec = METHODS.get(labels[entry.method])
    if not spec.forces_operator_active and not spec.ignores_human and not allow_outcome:
        raise UserError(f"{where}.method: {entry.method!r} is a shared-autonomy method, whose results are what "
                        f"saps-mjx predicts; calibrate on the policy alone or teleoperation (or set "
                        f"allow_outcome_targets = true, and its predictions are no longer predictions)")
    variants = variants_of(where, entry.given(), scene) if entry.variants is not None else None
    fields = pilot_traces.distribution_target_fields(where, entry, scene, study, spec, variants)
    return [Target(entry.method, labels[entry.method], statistic=entry.distribution, role="input-teleop-pilot",
                   source=entry.source or f"pilot {portable_path(entry.pilot)} [{entry.method}]", **fields)]


def _target(where: str, entry: TargetTable, scene, study: Study, allow_outcome: bool) -> list[Target]:
    if entry.distribution is not None:
        if entry.pilot is None:
            raise UserError(f"{where}.distribution: a distribution is read from a pilot trace folder; give pilot")
        return _pilot_distribution_target(where, entry, scene, study, allow_outcome)
    if entry.probe is not None:
        return _probe_target(where, entry, study)
    if entry.pilot is not None:
        return _pilot_target(where, entry, scene, study, allow_outcome)
    method = entry.method
    labels = {m.display: m.name for m in study.methods}
    if method not in labels:
        raise UserError(f"{where}.method: study {study.name!r} has no method {method!r}; choose from "
                        f"{', '.join(labels)}")
    if entry.paper is not None:
        return _paper_targets(where, entry, scene, study, labels[method], allow_outcome)
    statistic, value, n, se = entry.statistic, entry.value, entry.n, entry.se
    for name, given in (("statistic", statistic), ("value", value)):
        if given is None:
            raise UserError(f"{where}.{name}: required field is missing (a target gives paper, probe, pilot, or "
                            f"statistic and value)")
    if statistic in RATE_METRICS and not 0 <= value <= 1:
        raise UserError(f"{where}.value: a rate must be in [0, 1] (a fraction, not per cent), got {value!r}")
    if statistic == "completion_time_s" and value < 0:
        raise UserError(f"{where}.value: a completion time must be >= 0 s, got {value!r}")
    if se is None:
        if statistic not in RATE_METRICS or n is None:
            raise UserError(f"{where}: give se (or n, for a rate)")
        se = _rate_se(value, n)
    role = "input-teleop-pilot" if METHODS.get(labels[method]).forces_operator_active else (
        "input-policy-only" if METHODS.get(labels[method]).ignores_human else "outcome")
    if role == "outcome" and not allow_outcome:
        raise UserError(f"{where}.method: {method!r} is a shared-autonomy method, whose results are what "
                        f"saps-mjx predicts; calibrate on the policy alone or teleoperation (or set "
                        f"allow_outcome_targets = true, and its predictions are no longer predictions)")
    return [Target(method, labels[method], variants_of(where, entry.given(), scene), statistic, float(value),
                   float(se), n, entry.source or "the user's measurement", role)]


PAPER_STATISTICS = {"success": "success_rate", "success_far": "success_rate", "intervention": "intervention_rate",
                    "completion_time": "completion_time_s"}


def _paper_targets(where, entry: TargetTable, scene, study, method_name, allow_outcome) -> list[Target]:
    """``paper = "STUDY.BLOCK"``: the paper's numbers for ``method`` (one target per row whose name is a
    variant, or one pooled target over ``variants``/``min_distance_m`` for a block without rows)."""
    from saps_mjx.core.paper_data import paper_values

    name = entry.paper
    block = name.split(".")[1]
    values = [v for v in paper_values() if f"{v.study}.{v.block}" == name and v.method == method_name]
    if not values:
        raise UserError(f"{where}.paper: the paper reports no {name} for method {method_name!r}")
    if block not in PAPER_STATISTICS:
        raise UserError(f"{where}.paper: block {block!r} is not a success, intervention or time statistic")
    role = values[0].role
    if not role.startswith("input-") and not allow_outcome:
        raise UserError(f"{where}.paper: {name} for {method_name!r} is a shared-autonomy outcome (role {role}); "
                        f"only the policy-only and teleoperation numbers may be calibration targets")
    statistic = PAPER_STATISTICS[block]
    scale = 0.01 if values[0].unit == "percent" else 1.0
    known = {v.name for v in scene.variants}
    out = []
    rows = [v for v in values if v.row in known]
    if rows:
        if entry.variants is not None or entry.min_distance_m is not None:
            raise UserError(f"{where}: {name} has one number per task; leave variants out")
        for v in rows:
            se = v.se * scale if v.se else (_rate_se(v.value * scale, v.n) if statistic in RATE_METRICS and v.n
                                            else None)
            if se is None:
                raise UserError(f"{where}.paper: {name} gives no se or n for a time; write the target out with se")
            out.append(Target(entry.method, method_name, (v.row,), statistic, v.value * scale, se, v.n,
                              f"{v.source} [{v.label}]", role))
        return out
    single = [v for v in values if v.row is None]
    if not single:
        raise UserError(f"{where}.paper: {name}'s rows are not variants of scene {scene.name!r}")
    v = single[0]
    variants = variants_of(where, entry.given(), scene)
    n = v.n * len(variants) if v.n else None  # the paper's n is per setup
    if entry.se is not None:
        se = entry.se
    elif statistic in RATE_METRICS and n:
        se = _rate_se(v.value * scale, n)
    else:
        raise UserError(f"{where}: {name} gives no se; add se")
    return [Target(entry.method, method_name, variants, statistic, v.value * scale, float(se), n, f"{v.source} [{v.label}]",
                   role)]


def parse_config(config: dict, studies: Callable[[str], Study], source: str = "", sha256: str = "") -> CalibrationConfig:
    """A calibration config (a TOML table), validated: one-line errors name the field."""
    from saps_mjx.scenes import get_scene

    calibration = validated(CalibrationFile, config)
    study = studies(calibration.study).replace(episodes=calibration.episodes, seed=calibration.seed).validated()
    scene = get_scene(study.scene)
    targets = [t for i, e in enumerate(calibration.targets)
               for t in _target(f"targets.{i}", e, scene, study, calibration.allow_outcome_targets)]
    params = [p for i, e in enumerate(calibration.parameters)
              for p in parameters(f"parameters.{i}", e.given(), scene, study)]
    names = [p.name for p in params]
    if len(set(names)) != len(names):
        raise UserError(f"parameters: each parameter at most once, got {', '.join(names)}")
    for p in params:
        if not any(p.moves(t) for t in targets):
            raise UserError(f"parameters: no target depends on {p.name}")
    return CalibrationConfig(study, tuple(targets), tuple(params), calibration.generations,
                             calibration.population_size, float(calibration.sigma), RunSettings.from_config(config),
                             source, sha256)


def load_config(path, studies: Callable[[str], Study], probe: str | None = None, settings: Sequence[str] = (),
                **overrides) -> CalibrationConfig:
    """Read a calibration TOML; ``overrides`` replace its top-level fields (e.g. from the command line),
    and ``probe`` the probe file of every target that names one (``--probe``)."""
    from saps_mjx.io.files import portable_path

    config, sha256 = read_toml(path, "calibration", overrides, settings)
    if probe is not None:
        named = [t for t in config.get("targets", []) if isinstance(t, dict) and "probe" in t]
        if not named:
            raise UserError(f"--probe: no target of {portable_path(path)} names a probe file")
        for t in named:
            t["probe"] = probe
    return parse_config(config, studies, portable_path(path), sha256)


# ---------------------------------------------------------------- applying values


# ---------------------------------------------------------------- blocks, statistics, loss


@dataclasses.dataclass
class Block:
    """Parameters and the targets only they move: an independent sub-problem with its own CMA-ES."""
    params: list[FreeParameter]
    targets: list[Target]

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(v for t in self.targets for v in t.variants))

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(t.method for t in self.targets))


def blocks_of(params, targets) -> list[Block]:
    """Connected components of the parameter-target dependency graph."""
    parent = list(range(len(params)))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    for t in targets:
        movers = [i for i, p in enumerate(params) if p.moves(t)]
        for i in movers[1:]:
            parent[root(i)] = root(movers[0])
    groups: dict[int, list[int]] = {}
    for i in range(len(params)):
        groups.setdefault(root(i), []).append(i)
    out = []
    for members in groups.values():
        ps = [params[i] for i in members]
        out.append(Block(ps, [t for t in targets if any(p.moves(t) for p in ps)]))
    return out


def target_statistic(target: Target, rows: list[dict]) -> dict:
    """The simulated value of ``target`` over its episodes in ``rows``: mean, se, n and a 95% interval."""
    from saps_mjx.statistics.intervals import bootstrap_ci, wilson_interval

    chosen = [r for r in rows if r["method"] == target.method and r["variant"] in target.variants]
    if target.distribution:
        from saps_mjx.core.trace_statistics import simulated_value
        return simulated_value(target.distribution, target.samples, target.n, chosen)
    x = np.array([float(r[METRIC_COLUMNS[target.statistic]]) for r in chosen])
    n = x.size
    mean = float(x.mean()) if n else math.nan
    if target.statistic == "success_rate":
        se = _rate_se(mean, n)
        lo, hi = wilson_interval(int(x.sum()), n)
    else:
        se = max(float(x.std(ddof=1)) / math.sqrt(n), 1e-3) if n > 1 else math.inf
        lo, hi = bootstrap_ci(x)
    return {"value": mean, "se": se, "n": n, "ci": (lo, hi)}


def block_loss(block: Block, rows: list[dict]) -> tuple[float, list[dict]]:
    stats = [target_statistic(t, rows) for t in block.targets]
    z2 = [s["loss"] if t.distribution else (s["value"] - t.value) ** 2 / (t.se ** 2 + s["se"] ** 2)
          for t, s in zip(block.targets, stats)]
    return float(sum(z2)), stats


# ---------------------------------------------------------------- the fit


def _normalise(p: FreeParameter, x: float) -> float:
    return (x - p.low) / (p.high - p.low)


def _denormalise(p: FreeParameter, u: float) -> float:
    return p.low + float(np.clip(u, 0.0, 1.0)) * (p.high - p.low)


def calibrate(config: CalibrationConfig, log: Callable[[str], None] = lambda _: None, progress=None,
              on_generation: Callable[[dict], None] | None = None) -> dict:
    """Fit ``config``'s parameters to its targets; returns the calibration record (see :func:`write`).
    With ``progress`` (:class:`saps_mjx.store.progress.Progress`), every generation's outcome is kept and a
    rerun resumes after the last one kept, with the same result as an uninterrupted fit.
    ``on_generation`` receives each generation's point of the loss curve as it finishes."""
    from saps_mjx.rollout.candidates import CandidateRoller
    from saps_mjx.rollout.setup import set_up

    t0 = time.perf_counter()
    study = config.study
    # Every candidate's cells must share one structure: every scaled field present, at 1 unless set.
    scaled = {f: study.operator_scale.get(f, 1.0) for p in config.parameters if p.kind == "operator_scale"
              for f in p.fields}
    study = study.replace(operator_scale={**study.operator_scale, **scaled})
    blocks = blocks_of(list(config.parameters), list(config.targets))
    strategies = fresh_strategies(blocks, study, config)
    # Per finished generation, what each block's CMA-ES asked and was told: all a resume needs to
    # bring fresh optimisers to the same state (see replayed).
    history, best, curve = [], [{"loss": math.inf} for _ in blocks], []
    kept = progress.load_state("generations", lambda data: replayed(read_generations(data, blocks, config),
                                                                    strategies)) if progress is not None else None
    if kept is not None:  # checked and replayed before any simulation is set up
        history, best, curve = kept["generations"], kept["best"], kept["curve"]
        log(f"resuming after generation {len(history)}/{config.generations} (kept in {progress.folder})")
    episodes = curve[-1]["episodes"] if curve else 0
    every_variant = tuple(dict.fromkeys(v for b in blocks for v in b.variants))
    labels = {m.display: m for m in study.methods}
    setup = set_up(study.scene, policy=study.policy, operator=study.operator, backend=config.settings.backend,
                   variants=every_variant, time_limit_scale=study.time_limit_scale)

    def block_study(block: Block, values) -> Study:
        s = values_to_study(study, block.params, values)
        return s.replace(variants=block.variants, methods=tuple(labels[m] for m in block.methods))

    per_generation = sum(config.population_size * len(b.variants) * len(b.methods) for b in blocks) * study.episodes
    from saps_mjx.traces.step_records import StepRoller  # distributions need every step: the C engine records them
    roller = (StepRoller if any(t.distribution for t in config.targets) else CandidateRoller)(
        setup, study, per_generation, config.settings, log)
    for g in range(len(history), config.generations):
        asked = [es.ask() for es in strategies]
        owners = [(bi, ci, [_denormalise(p, x) for p, x in zip(b.params, u)])
                  for bi, (b, xs) in enumerate(zip(blocks, asked)) for ci, u in enumerate(xs)]
        by_owner = roller.rows([block_study(blocks[bi], values) for bi, _, values in owners])
        episodes += sum(map(len, by_owner))
        losses = [[math.nan] * len(xs) for xs in asked]
        for k, (bi, ci, values) in enumerate(owners):
            loss, stats = block_loss(blocks[bi], by_owner[k])
            losses[bi][ci] = loss
            if loss < best[bi]["loss"]:
                best[bi] = {"loss": loss, "values": values, "stats": stats, "generation": g}
        # Kept before telling: pycma's tell overwrites a NaN loss in the list it is given.
        history.append({"asked": [[x.tolist() for x in xs] for xs in asked], "told": [list(ls) for ls in losses]})
        for es, xs, ls in zip(strategies, asked, losses):
            es.tell(xs, ls)
        curve.append({"generation": g, "best_loss": sum(b["loss"] for b in best),
                      "generation_min_loss": sum(min(ls) for ls in losses), "episodes": episodes})
        log(f"generation {g + 1}/{config.generations}: loss {curve[-1]['best_loss']:.3f} ({episodes} episodes, "
            f"{time.perf_counter() - t0:.0f} s)")
        if on_generation is not None:
            on_generation(curve[-1])
        if progress is not None:  # going on with what reads back, as a resume would
            kept = progress.save_state("generations", {"generations": history, "best": best, "curve": curve})
            history, best, curve = kept["generations"], kept["best"], kept["curve"]
    setup.close()
    fitted = {p.name: v for b, bb in zip(blocks, best) for p, v in zip(b.params, bb["values"])}
    by_target = {t: s for b, bb in zip(blocks, best) for t, s in zip(b.targets, bb["stats"])}
    final = values_to_study(study, list(config.parameters), [fitted[p.name] for p in config.parameters])
    from saps_mjx.io.run_metadata import machine, versions
    from saps_mjx.traces.step_records import held_out
    return {
        "format": FORMAT, "study": study.name, "scene": study.scene, "policy": study.policy,
        "operator": study.operator, "population": study.population, "config": config.source,
        "config_sha256": config.sha256, "seed": study.seed, "episodes_per_cell": study.episodes,
        "time_limit_scale": study.time_limit_scale,
        "values": {"variant_params": final.variant_params, "policy_params": {
            p.fields[0]: fitted[p.name] for p in config.parameters if p.kind == "policy"},
            "operator_scale": final.operator_scale},
        "parameters": [{"name": p.name, "low": p.low, "high": p.high, "start": start_value(study, p),
                        "fitted": fitted[p.name]} for p in config.parameters],
        "targets": [{"label": t.label, "method": t.method, "variants": list(t.variants), "statistic": t.statistic,
                     "role": t.role, "target": t.value, "target_se": t.se, "target_n": t.n, "source": t.source,
                     "fitted": by_target[t]["value"], "fitted_ci": list(by_target[t]["ci"]),
                     "fitted_n": by_target[t]["n"], **({"distribution": t.distribution} if t.distribution else {})}
                    for t in config.targets],
        "held_out": held_out(final, [t for t in config.targets if t.distribution], roller.compiled),
        "blocks": len(blocks), "loss_curve": curve,
        "cost": {"episodes": episodes, "wall_s": round(time.perf_counter() - t0, 1), "generations": config.generations,
                 "population_size": config.population_size, "backend": roller.backend_name,
                 "batch_size": roller.compiled},
        "versions": versions(), "machine": machine(),
    }


def fresh_strategies(blocks: list[Block], study: Study, config: CalibrationConfig) -> list:
    """One CMA-ES per block, as a fit starts (and a resume, before :func:`replayed`)."""
    import cma

    strategies = []
    for i, b in enumerate(blocks):
        x0 = [min(max(_normalise(p, start_value(study, p)), 0.05), 0.95) for p in b.params]
        # pycma refuses seed 0 (it means "from the clock"): offset the config's seed.
        strategies.append(cma.CMAEvolutionStrategy(x0, config.sigma, {
            "bounds": [0.0, 1.0], "popsize": config.population_size, "seed": config.study.seed + 1 + i,
            # maxstd far above the unit box: pycma 4.5 fails clipping a 1-D step to a tighter one
            "maxstd": 10.0, "verbose": -9}))
    return strategies


def _list(value, n: int, what: str) -> list:
    if not isinstance(value, list) or len(value) != n:
        raise UserError(f"{what} must be a list of {n}")
    return value


def _mapping(value, keys: tuple[str, ...], what: str) -> dict:
    if not isinstance(value, dict) or set(value) != set(keys):
        raise UserError(f"{what} must be a mapping of exactly {', '.join(keys)}")
    return value


def _number(x, what: str, low: float = -math.inf, high: float = math.inf):
    """``x`` when it is a number within ``[low, high]``: unbounded, NaN and the infinities too; an integer
    only within a float's range (pycma and the reports take every number as a float)."""
    bounded = low > -math.inf or high < math.inf
    number = isinstance(x, float) or (type(x) is int and abs(x) <= sys.float_info.max)
    if not number or (bounded and not low <= x <= high):
        raise UserError(f"{what} must be a number" + (f" in [{low:g}, {high:g}]" if bounded else ""))
    return x


def _numbers(value, n: int, what: str, low: float = -math.inf, high: float = math.inf) -> list:
    for i, x in enumerate(_list(value, n, what)):
        _number(x, f"{what}[{i}]", low, high)
    return value


def _count(value, what: str, below: float = math.inf) -> int:
    if type(value) is not int or not 0 <= value < below:
        raise UserError(f"{what} must be a whole number from 0" + (f" below {below}" if below < math.inf else ""))
    return value


def read_generations(data, blocks: list[Block], config: CalibrationConfig) -> dict:
    """A fit's kept progress (JSON: ``generations``, one ``{"asked", "told"}`` per finished generation,
    each a list per block of the population's candidates in the unit box and their losses; ``best``
    per block; ``curve``), checked for the shape of this fit; any other value is a one-line ValueError."""
    state = _mapping(data, ("generations", "best", "curve"), "the state")
    done = state["generations"]
    if not isinstance(done, list) or not 1 <= len(done) <= config.generations:
        raise UserError(f"generations must be a list of 1 to {config.generations}")
    pop = config.population_size
    for g, generation in enumerate(done):
        _mapping(generation, ("asked", "told"), f"generations[{g}]")
        asked = _list(generation["asked"], len(blocks), f"generations[{g}].asked")
        told = _list(generation["told"], len(blocks), f"generations[{g}].told")
        for b, block in enumerate(blocks):
            for c, u in enumerate(_list(asked[b], pop, f"generations[{g}].asked[{b}]")):
                _numbers(u, len(block.params), f"generations[{g}].asked[{b}][{c}]", 0.0, 1.0)  # pycma's bounds
            _numbers(told[b], pop, f"generations[{g}].told[{b}]")  # a loss may be NaN or infinite: CMA-ES copes
    for g, row in enumerate(_list(state["curve"], len(done), "curve")):
        _mapping(row, ("generation", "best_loss", "generation_min_loss", "episodes"), f"curve[{g}]")
        if type(row["generation"]) is not int or row["generation"] != g:
            raise UserError(f"curve[{g}].generation must be {g}")
        _number(row["best_loss"], f"curve[{g}].best_loss")
        _number(row["generation_min_loss"], f"curve[{g}].generation_min_loss")
        _count(row["episodes"], f"curve[{g}].episodes")
    for b, (kept, block) in enumerate(zip(_list(state["best"], len(blocks), "best"), blocks)):
        if kept == {"loss": math.inf}:  # no finite loss yet
            continue
        _mapping(kept, ("loss", "values", "stats", "generation"), f"best[{b}]")
        _number(kept["loss"], f"best[{b}].loss", 0.0, math.inf)  # a sum of squares; a NaN never beats inf
        for p, v in zip(block.params, _list(kept["values"], len(block.params), f"best[{b}].values")):
            _number(v, f"best[{b}].values ({p.name})", p.low, p.high)
        _count(kept["generation"], f"best[{b}].generation", len(done))
        for t, (stats, target) in enumerate(zip(_list(kept["stats"], len(block.targets), f"best[{b}].stats"),
                                                block.targets)):
            what = f"best[{b}].stats[{t}]"
            extra = ("loss", "samples") if target.distribution else ()  # trace_statistics.simulated_value's
            _mapping(stats, ("value", "se", "n", "ci") + extra, what)
            for key in ("value", "se") + extra[:1]:
                _number(stats[key], f"{what}.{key}")
            _numbers(stats["ci"], 2, f"{what}.ci")
            for key in ("n",) + extra[1:]:
                _count(stats[key], f"{what}.{key}")
    return state


def replayed(state: dict, strategies: list) -> dict:
    """``state`` (from :func:`read_generations`) once fresh ``strategies`` are told its generations
    again, in the fit's order. pycma draws from numpy's global generator, which each strategy seeds
    as it is made, so fresh ones asked and told the same come to the very state of the uninterrupted
    fit, random stream included; a recorded ask they do not repeat is a one-line ValueError (progress
    of another fit, or edited)."""
    for g, generation in enumerate(state["generations"]):
        asked = [es.ask() for es in strategies]
        for b, (xs, recorded) in enumerate(zip(asked, generation["asked"])):
            if not np.array_equal(np.asarray(xs, dtype=float), np.asarray(recorded, dtype=float)):
                raise UserError(f"generations[{g}].asked[{b}] differs from what this fit's CMA-ES asks for "
                                f"there: the progress of other work, or edited")
        for es, xs, told in zip(strategies, asked, generation["told"]):
            es.tell(xs, list(told))
    return state


def write(out: pathlib.Path, record: dict) -> dict[str, pathlib.Path]:
    """``calibration.json``, ``calibration.md`` and ``calibration_loss.png`` in ``out`` (atomically)."""
    from saps_mjx.io.files import atomic_write_bytes, write_json
    from saps_mjx.reports.calibration_report import fit_markdown, held_out_plot, loss_plot
    from saps_mjx.reports.page import write_html_beside

    out.mkdir(parents=True, exist_ok=True)
    paths = {"file": out / "calibration.json", "report": out / "calibration.md", "plot": out / "calibration_loss.png"}
    atomic_write_bytes(paths["plot"], loss_plot(record))
    if (held := held_out_plot(record)) is not None:  # a fit to a pilot's distributions
        paths["held_out_plot"] = out / "calibration_held_out.png"
        atomic_write_bytes(paths["held_out_plot"], held)
    atomic_write_bytes(paths["report"], fit_markdown(record).encode())
    paths["page"] = write_html_beside(paths["report"])
    write_json(paths["file"], {k: v for k, v in record.items() if k not in ("path", "sha256")})
    return paths


__all__ = ["CalibrationConfig", "FreeParameter", "Target", "blocks_of", "calibrate", "load_config", "parse_config",
           "values_to_study", "write"]