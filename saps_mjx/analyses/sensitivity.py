"""How sensitive an answer is to its inputs (``saps-mjx sensitivity CONFIG``).

A config (TOML) names a registered study (optionally a subset of its methods and variants, its
episodes and seed), the outputs, and **factors** with ranges:

- a method parameter (any registered one: ``k``, ``eps``, ``alpha``, ``tau``...; :data:`saps_mjx.sim.arbitration.PARAMS`),
  set on every method of the study that takes it -- the user's choice;
- nuisance assumptions: ``policy.FIELD`` (a real-valued stand-in parameter: ``policy.speed``, whose
  ratio to the operator's 0.2 m/s is the speed assumption, ``policy.near_sight_m`` and
  ``policy.rebind_m``, its steerability), ``operator.FIELD`` (an operator parameter fixed for every
  episode, e.g. ``operator.delay_steps``, the reaction delay; integers are rounded),
  ``operator_scale`` with ``fields = [...]`` (a factor on those fields after each episode's operator
  is drawn from the population) and ``variant.confusion`` / ``variant.policy_pull``.

The design comes from SALib (1.6, the maintained Python library of global sensitivity analysis):
Morris elementary effects by default (cheap: ``samples`` trajectories of factors + 1 points, each
factor moved once per trajectory on a ``levels`` grid), or Sobol indices from Saltelli's scheme
(``design = "sobol"``: ``samples`` x (factors + 2) points, first-order and total indices). Every
sample point is one candidate study (:mod:`saps_mjx.rollout.candidates`): all points' episodes run as one
batch with common random numbers, so two points differ only by their factor values. Outputs per
method and point are means over its episodes; intervals are SALib's bootstrap (``resamples``).

A Morris factor *matters* for a method's output when its mu* interval lies above the noise floor:
the mu* that episode noise alone would give (mean of sqrt(2/pi) x the paired standard error of each of
its elementary effects, from the episode-level differences on common random numbers). A Sobol factor
matters when its total index's interval lies above 0.05 (a common screening threshold; a choice).

The **stability of the recommendation**: the study's methods at their own parameters are run at the
nominal nuisance values (the study as it is) and at ``stability_samples`` nuisance points (a Latin
hypercube over the nuisance factors); at each, the sweep's recommendation logic
(:func:`saps_mjx.statistics.recommendation.recommend`) picks the best arm within the budget and the
arms indistinguishable from it. Stability = the share of nuisance points whose indistinguishable set
holds the nominal recommendation (with a Wilson interval).

Output: sensitivity.md, sensitivity.png (mu* or S1/ST with intervals), sensitivity.json, points.csv
and manifest.json (last).
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from typing import Callable, Sequence

import numpy as np

from saps_mjx.io.config_files import read_toml
from saps_mjx.io.config_schema import FactorTable, SensitivityFile, validated
from saps_mjx.sim.fit_parameters import FreeParameter, parameters, start_value, values_to_study
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET
from saps_mjx.io.results import METRIC_COLUMNS
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

SOBOL_MATTERS = 0.05  # total index above which a factor matters (a common screening threshold; a choice)


@dataclasses.dataclass(frozen=True)
class Factor:
    """One input with its range: ``kind`` method (the user's choice) or a nuisance kind (operator, or a
    calibration kind: policy, operator_scale, variant, applied through ``free``)."""
    name: str
    kind: str
    low: float
    high: float
    integer: bool = False
    free: FreeParameter | None = None

    @property
    def nuisance(self) -> bool:
        return self.kind != "method"

    def value(self, x: float):
        return int(round(x)) if self.integer else float(x)


@dataclasses.dataclass(frozen=True)
class SensitivityConfig:
    study: Study             # with the config's methods, variants, episodes and seed
    factors: tuple[Factor, ...]
    outputs: tuple[str, ...]
    design: str = "morris"
    samples: int = 4
    levels: int = 4
    stability_samples: int = 8
    resamples: int = 1000
    confidence: float = 0.95
    budget: float = DEFAULT_BUDGET
    settings: RunSettings = RunSettings()
    source: str = ""
    sha256: str = ""

    @property
    def problem(self) -> dict:
        """The factors as SALib's problem."""
        return {"num_vars": len(self.factors), "names": [f.name for f in self.factors],
                "bounds": [[f.low, f.high] for f in self.factors]}


# ---------------------------------------------------------------- config


def _method_factor(where: str, entry: FactorTable, study: Study) -> Factor:
    from saps_mjx.sim.arbitration import METHODS, PARAMS

    name, low, high = entry.name, entry.low, entry.high
    declared = PARAMS.get(name)
    if low < declared.low or high > declared.high:
        raise UserError(f"{where}.low/high: {name} must stay in [{declared.low:g}, {declared.high:g}]")
    if not any(name in METHODS.get(m.name).params for m in study.methods):
        takers = ", ".join(m for m, d in METHODS.items() if name in d.params)
        raise UserError(f"{where}.name: no method of the study takes {name} (add one of {takers})")
    return Factor(name, "method", float(low), float(high))


def _operator_factor(where: str, entry: FactorTable, study: Study) -> Factor:
    from saps_mjx.operators import operator_params

    field = entry.name.split(".", 1)[1]
    default = getattr(operator_params(study.operator), field, None)
    if not isinstance(default, (int, float)) or isinstance(default, bool):
        raise UserError(f"{where}.name: operator {study.operator!r} has no numeric scalar parameter {field!r}")
    integer = isinstance(default, int)
    for bound in (entry.low, entry.high):
        operator_params(study.operator, **{**study.operator_params, field: int(round(bound)) if integer else bound})
    return Factor(entry.name, "operator", float(entry.low), float(entry.high), integer)


def _factors(where: str, entry: FactorTable, study: Study, scene) -> list[Factor]:
    from saps_mjx.sim.arbitration import PARAMS
    from saps_mjx.policies import POLICIES

    name = entry.name
    if not entry.low < entry.high:
        raise UserError(f"{where}.low/high: low must be below high, got {entry.low!r}, {entry.high!r}")
    if name in PARAMS:
        return [_method_factor(where, entry, study)]
    if name.startswith("operator."):
        return [_operator_factor(where, entry, study)]
    if name.startswith("policy."):
        field = next((f for f in dataclasses.fields(POLICIES.get(study.policy).Params) if f.name == name[7:]), None)
        if field is not None and not field.metadata.get("pytree_node", True):
            raise UserError(f"{where}.name: {name} is static (it fixes the compiled program), so it cannot vary "
                            f"within one batch")
    if not (name.startswith(("policy.", "variant.")) or name == "operator_scale"):
        raise UserError(f"{where}.name: must be a method parameter ({', '.join(PARAMS)}), policy.FIELD, "
                        f"operator.FIELD, operator_scale or variant.FIELD, got {name!r}")
    return [Factor(p.name, p.kind, p.low, p.high, free=p) for p in parameters(where, entry.given(), scene, study)]


def _choose(field: str, names: list[str] | None, known: dict):
    """The entries of ``known`` that ``names`` picks (None: the study's own)."""
    if names is None:
        return None
    for n in names:
        if n not in known:
            raise UserError(f"{field}: no {n!r} here; choose from {', '.join(known)}")
    return [known[n] for n in names]


def _design_rules(config: SensitivityFile, factors: list[Factor]) -> None:
    """What the design needs beyond each field's own range."""
    if config.design == "sobol" and config.samples & (config.samples - 1):
        raise UserError(f"samples: Saltelli's scheme needs a power of 2, got {config.samples}")
    if config.design == "morris" and config.samples < 2:
        raise UserError("samples: Morris needs at least 2 trajectories (mu* needs a spread)")
    if config.stability_samples and not any(f.nuisance for f in factors):
        raise UserError("stability_samples: the stability of the recommendation needs a nuisance factor "
                        "(or set stability_samples = 0)")


def parse_config(config: dict, studies: Callable[[str], Study], source: str = "", sha256: str = "") -> SensitivityConfig:
    """A sensitivity config (a TOML table), validated before any work: one-line errors name the field."""
    from SALib.util import avail_approaches  # noqa: F401 (SALib must be there before anything runs)
    from saps_mjx.scenes import get_scene

    parsed = validated(SensitivityFile, config)
    study = studies(parsed.study)
    scene = get_scene(study.scene)
    methods = _choose("methods", parsed.methods, {m.display: m for m in study.methods})
    variants = _choose("variants", parsed.variants, {v.name: v.name for v in scene.variants})
    study = study.replace(episodes=parsed.episodes, seed=parsed.seed, methods=tuple(methods or study.methods),
                          variants=tuple(variants) if variants else study.variants).validated()
    factors = [f for i, e in enumerate(parsed.factors) for f in _factors(f"factors.{i}", e, study, scene)]
    names = [f.name for f in factors]
    if len(set(names)) != len(names):
        raise UserError(f"factors: each factor at most once, got {', '.join(names)}")
    _design_rules(parsed, factors)
    budget = DEFAULT_BUDGET if parsed.budget is None else parsed.budget
    return SensitivityConfig(study, tuple(factors), tuple(parsed.outputs), parsed.design, parsed.samples,
                             parsed.levels, parsed.stability_samples, parsed.resamples, float(parsed.confidence),
                             float(budget), RunSettings.from_config(config), source, sha256)


def load_config(path, studies: Callable[[str], Study], settings: Sequence[str] = (), **overrides) -> SensitivityConfig:
    """Read a sensitivity TOML; ``overrides`` replace its top-level fields (e.g. from the command line)."""
    from saps_mjx.io.files import portable_path

    config, sha256 = read_toml(path, "sensitivity", overrides, settings)
    return parse_config(config, studies, portable_path(path), sha256)


# ---------------------------------------------------------------- the design


def nominal(config: SensitivityConfig, factor: Factor) -> float:
    """A factor's value in the study as it is (clipped to its range)."""
    from saps_mjx.operators import operator_params
    from saps_mjx.sim.arbitration import METHODS

    study = config.study
    if factor.kind == "method":  # the first method that takes it
        value = next(m.value(factor.name) for m in study.methods if factor.name in METHODS.get(m.name).params)
    elif factor.kind == "operator":
        field = factor.name.split(".", 1)[1]
        value = getattr(operator_params(study.operator, **study.operator_params), field)
    else:
        value = start_value(study, factor.free)
    return min(max(float(value), factor.low), factor.high)


def design_points(config: SensitivityConfig) -> np.ndarray:
    """SALib's sample: one row of factor values per point."""
    from SALib.sample import morris, sobol

    if config.design == "morris":
        return morris.sample(config.problem, config.samples, num_levels=config.levels, seed=config.study.seed)
    return sobol.sample(config.problem, config.samples, calc_second_order=False, seed=config.study.seed)


def nuisance_factors(config: SensitivityConfig) -> list[Factor]:
    return [f for f in config.factors if f.nuisance]


def stability_points(config: SensitivityConfig) -> np.ndarray:
    """Values of the nuisance factors from a Latin hypercube over their ranges (one row per point)."""
    from SALib.sample import latin

    factors = nuisance_factors(config)
    if not config.stability_samples:
        return np.empty((0, len(factors)))
    sub = {"num_vars": len(factors), "names": [f.name for f in factors], "bounds": [[f.low, f.high] for f in factors]}
    return latin.sample(sub, config.stability_samples, seed=config.study.seed + 1)


def base_study(config: SensitivityConfig) -> Study:
    """The study every candidate varies: every operator factor and scaled field present (at its nominal
    value), so all candidates' cells share one structure."""
    study = config.study
    scaled = {f: study.operator_scale.get(f, 1.0) for x in config.factors if x.kind == "operator_scale"
              for f in x.free.fields}
    fixed = {x.name.split(".", 1)[1]: x.value(nominal(config, x)) for x in config.factors if x.kind == "operator"}
    return study.replace(operator_scale={**study.operator_scale, **scaled},
                         operator_params={**study.operator_params, **fixed})


def point_study(study: Study, factors, x) -> Study:
    """``study`` with each factor at its value in ``x``."""
    methods, operator = study.methods, dict(study.operator_params)
    free, free_values = [], []
    for factor, v in zip(factors, x, strict=True):
        v = factor.value(v)
        if factor.kind == "method":
            methods = tuple(m.with_params(**{factor.name: v}) for m in methods)
        elif factor.kind == "operator":
            operator[factor.name.split(".", 1)[1]] = v
        else:
            free.append(factor.free)
            free_values.append(v)
    return values_to_study(study.replace(methods=methods, operator_params=operator), free, free_values)


# ---------------------------------------------------------------- analysis


def output_means(rows: list[dict], methods: list[str], outputs) -> dict[str, dict[str, float]]:
    """Per method label and output: the mean over its episodes."""
    return {m: {o: float(np.mean([float(r[METRIC_COLUMNS[o]]) for r in rows if r["method"] == m])) for o in outputs}
            for m in methods}


def episode_values(rows: list[dict], method: str, output: str) -> np.ndarray:
    """A method's per-episode values in grid order (the same order at every point: paired)."""
    return np.array([float(r[METRIC_COLUMNS[output]]) for r in rows if r["method"] == method])


def morris_noise_floor(config: SensitivityConfig, X: np.ndarray, point_rows: list[list[dict]], method: str,
                       output: str) -> np.ndarray:
    """Per factor, the mu* episode noise alone would give: the mean over its elementary effects of
    sqrt(2/pi) x (paired standard error of the step's difference) / delta."""
    k = len(config.factors)
    delta = config.levels / (2 * (config.levels - 1))  # SALib's Morris step, in units of each range
    floor, steps = np.zeros(k), np.zeros(k)
    for start in range(0, len(X), k + 1):
        for j in range(start, start + k):
            moved = int(np.argmax(np.abs(X[j + 1] - X[j])))
            d = episode_values(point_rows[j + 1], method, output) - episode_values(point_rows[j], method, output)
            se = float(np.std(d, ddof=1)) / math.sqrt(d.size) if d.size > 1 else 0.0
            floor[moved] += math.sqrt(2 / math.pi) * se / delta
            steps[moved] += 1
    return floor / np.maximum(steps, 1)


def indices(config: SensitivityConfig, X: np.ndarray, Y: np.ndarray) -> dict[str, np.ndarray]:
    """SALib's indices of one output with their bootstrap half-widths (zeros for a constant output)."""
    from SALib.analyze import morris, sobol

    k = len(config.factors)
    if config.design == "morris":
        if np.ptp(Y) == 0:
            return {name: np.zeros(k) for name in ("mu", "mu_star", "sigma", "mu_star_conf")}
        res = morris.analyze(config.problem, X, Y, num_resamples=config.resamples, conf_level=config.confidence,
                             num_levels=config.levels, seed=config.study.seed)
        return {name: np.asarray(res[name], float) for name in ("mu", "mu_star", "sigma", "mu_star_conf")}
    if np.ptp(Y) == 0:
        return {name: np.zeros(k) for name in ("S1", "S1_conf", "ST", "ST_conf")}
    res = sobol.analyze(config.problem, Y, calc_second_order=False, num_resamples=config.resamples,
                        conf_level=config.confidence, seed=config.study.seed)
    return {name: np.asarray(res[name], float) for name in ("S1", "S1_conf", "ST", "ST_conf")}


def analyse(config: SensitivityConfig, X: np.ndarray, point_rows: list[list[dict]]) -> list[dict]:
    """One record per (method, output, factor): the indices, their intervals and whether it matters."""
    methods = [m.display for m in config.study.methods]
    means = [output_means(rows, methods, config.outputs) for rows in point_rows]
    out = []
    for method in methods:
        for output in config.outputs:
            Y = np.array([m[method][output] for m in means])
            found = indices(config, X, Y)
            if config.design == "morris":
                floor = morris_noise_floor(config, X, point_rows, method, output)
                matters = found["mu_star"] - found["mu_star_conf"] > floor
            else:
                floor = np.full(len(config.factors), SOBOL_MATTERS)
                matters = found["ST"] - found["ST_conf"] > floor
            for i, f in enumerate(config.factors):
                out.append({"method": method, "output": output, "factor": f.name, "nuisance": f.nuisance,
                            **{name: float(v[i]) for name, v in found.items()}, "noise_floor": float(floor[i]),
                            "matters": bool(matters[i])})
    return out


def stability(config: SensitivityConfig, nominal_rows: list[dict], X: np.ndarray,
              point_rows: list[list[dict]]) -> dict:
    """How often the nominal recommendation stays within the set indistinguishable from the best, over
    the nuisance points ``X`` (rows of the nuisance factors' values)."""
    from saps_mjx.statistics.intervals import wilson_interval
    from saps_mjx.statistics.recommendation import recommend

    reference = recommend(nominal_rows, config.budget, config.confidence)
    chosen = reference["best"]["arm"] if reference["best"] else None
    points = []
    for x, rows in zip(X, point_rows):
        rec = recommend(rows, config.budget, config.confidence)
        same_set = [d["arm"] for d in rec["indistinguishable"]]
        points.append({**{f.name: f.value(v) for f, v in zip(nuisance_factors(config), x)},
                       "best": rec["best"]["arm"] if rec["best"] else None, "indistinguishable": same_set,
                       "holds": chosen is not None and chosen in same_set})
    held = sum(p["holds"] for p in points)
    lo, hi = wilson_interval(held, len(points)) if points else (math.nan, math.nan)
    return {"recommended": chosen, "nominal_indistinguishable": [d["arm"] for d in reference["indistinguishable"]],
            "budget": config.budget, "points": points, "held": held, "n": len(points),
            "share": held / len(points) if points else math.nan, "share_ci": [lo, hi],
            "same_best": sum(p["best"] == chosen for p in points)}


def point_chunks(points: int, episodes_per_point: int, per_call: int) -> list[range]:
    """The points cut into chunks of at least one compiled call's episodes each (so a chunk's file costs
    little against its simulation), in order."""
    size = max(1, -(-per_call // episodes_per_point))
    return [range(lo, min(lo + size, points)) for lo in range(0, points, size)]


def rolled_points(roller, candidates: list[Study], chunks: list[range], progress, log) -> list[list[dict]]:
    """Every candidate's rows, chunk by chunk: a chunk kept by ``progress`` is read back, the others run
    (and kept as each finishes); rows are always as kept, so a resumed run sees what an unbroken one does."""
    kept = {i: progress.load_rows(i) for i in range(len(chunks))} if progress is not None else {}
    done = {i for i, rows in kept.items() if rows is not None}
    if done:
        log(f"resuming: {len(done)} of {len(chunks)} chunks of points kept in {progress.folder}")
    todo = [i for i in range(len(chunks)) if i not in done]
    by_chunk = {i: kept[i] for i in done}
    if todo:
        for j, rows in roller.chunk_rows(candidates, [chunks[i] for i in todo]):
            by_chunk[todo[j]] = progress.save_rows(todo[j], rows) if progress is not None else rows
    return [point for i in range(len(chunks)) for point in by_chunk[i]]


def sensitivity(config: SensitivityConfig, log: Callable[[str], None] = lambda _: None, progress=None) -> dict:
    """Run the design's points, the nominal point and the stability points as one batch; the record.
    With ``progress`` (:class:`saps_mjx.store.progress.Progress`), each chunk of points is kept as it finishes
    and a rerun runs only the chunks not kept, with the same result."""
    from saps_mjx.io.run_metadata import machine, versions
    from saps_mjx.rollout.candidates import CandidateRoller
    from saps_mjx.rollout.setup import set_up_study
    from saps_mjx.scenes import get_scene

    t0 = time.perf_counter()
    study = base_study(config)
    X, S = design_points(config), stability_points(config)
    nuisance = nuisance_factors(config)
    x0 = np.array([nominal(config, f) for f in config.factors])
    # The nominal and stability points keep the study's own method parameters.
    candidates = [point_study(study, nuisance, [nominal(config, f) for f in nuisance]),
                  *[point_study(study, config.factors, x) for x in X], *[point_study(study, nuisance, s) for s in S]]
    cells = len(study.methods) * len(get_scene(study.scene).select_variants(study.variants))
    total = len(candidates) * cells * study.episodes
    log(f"{len(X)} {config.design} points + 1 nominal + {len(S)} stability points: {total} episodes in one batch")
    setup = set_up_study(study, config.settings.backend)
    roller = CandidateRoller(setup, study, total, config.settings, log)
    chunks = point_chunks(len(candidates), cells * study.episodes, roller.compiled)
    point_rows = rolled_points(roller, candidates, chunks, progress, log)
    setup.close()
    wall = time.perf_counter() - t0
    log(f"rolled out {total} episodes in {wall:.0f} s")
    design_rows, stability_rows = point_rows[1:1 + len(X)], point_rows[1 + len(X):]
    methods = [m.display for m in study.methods]
    values = [dict(zip([f.name for f in nuisance], x0[[f.nuisance for f in config.factors]]))]
    values += [{f.name: v for f, v in zip(config.factors, x)} for x in X]
    values += [{f.name: v for f, v in zip(nuisance, x)} for x in S]
    roles = ["nominal"] + ["design"] * len(X) + ["stability"] * len(S)
    points = [{"point": i, "role": role, **{f.name: f.value(x.get(f.name, nominal(config, f))) for f in config.factors},
               "method": m, **means[m], "episodes": sum(r["method"] == m for r in rows)}
              for i, (x, rows, role) in enumerate(zip(values, point_rows, roles))
              for means in [output_means(rows, methods, config.outputs)] for m in methods]
    return {
        "study": study.name, "scene": study.scene, "policy": study.policy, "operator": study.operator,
        "population": study.population, "config": config.source, "config_sha256": config.sha256,
        "design": config.design, "samples": config.samples, "levels": config.levels,
        "confidence": config.confidence, "resamples": config.resamples, "outputs": list(config.outputs),
        "methods": methods, "variants": list(study.variants or []), "episodes_per_cell": study.episodes,
        "seed": study.seed,
        "factors": [{"name": f.name, "kind": f.kind, "nuisance": f.nuisance, "low": f.low, "high": f.high,
                     "integer": f.integer, "nominal": f.value(x)} for f, x in zip(config.factors, x0)],
        "indices": analyse(config, X, design_rows),
        "stability": stability(config, point_rows[0], S, stability_rows) if len(S) else None,
        "points": points,
        "cost": {"episodes": total, "points": len(candidates), "wall_s": round(wall, 1), "backend": setup.backend.name,
                 "batch_size": roller.compiled, "compile_s": round(roller.grid.compile_s, 1)},
        "versions": versions(), "machine": machine(),
    }


# ---------------------------------------------------------------- the report


def write(out: pathlib.Path, record: dict, manifest: dict) -> dict[str, pathlib.Path]:
    """sensitivity.json, sensitivity.md, sensitivity.png, points.csv, and manifest.json last."""
    from saps_mjx.io.files import atomic_write_bytes, write_csv, write_json
    from saps_mjx.reports.page import write_html_beside
    from saps_mjx.reports.sensitivity_report import bar_plot, markdown

    out.mkdir(parents=True, exist_ok=True)
    (out / "manifest.json").unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    paths = {"file": out / "sensitivity.json", "report": out / "sensitivity.md", "plot": out / "sensitivity.png",
             "points": out / "points.csv", "manifest": out / "manifest.json"}
    write_csv(paths["points"], record["points"])
    atomic_write_bytes(paths["plot"], bar_plot(record))
    atomic_write_bytes(paths["report"], markdown(record, SOBOL_MATTERS).encode())
    paths["page"] = write_html_beside(paths["report"])
    write_json(paths["file"], record)
    write_json(paths["manifest"], manifest)
    return paths
