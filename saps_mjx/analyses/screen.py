"""Adaptive pre-screening (``saps-mjx screen CONFIG``): a sweep's answer from fewer episodes.

A screen reads a sweep config (the same TOML; an optional ``[screen]`` table sets ``rounds``, the
cumulative episodes per cell after each round, default doubling from 2 up to the sweep's
``episodes``, and ``confidence``, default 0.95) and races its arms: round ``r`` runs episodes
``[rounds[r-1], rounds[r])`` of every variant for the arms still in, on common random numbers (the
episode keys of the full sweep, so every arm meets the same initial states and operator noise, and on
the C engine the very episodes the sweep would run). After each round but the last, two kinds of arm
are dropped:

- **clearly worse** than the current best (the within-budget arm ranked best so far, as the sweep's
  recommendation ranks): a one-sided exact McNemar test on the paired successes;
- **clearly over the intervention budget**: a one-sided Wilcoxon signed-rank test of its episodes'
  intervention rates against the budget.

Multiplicity: at each look, Holm over every test of that look (all arms, both kinds), each look at
(1 - confidence) / (number of looks) (Bonferroni over looks), so the chance of dropping any arm
wrongly over the whole screen stays below 1 - confidence. The screen stops when one arm is left or
after the last round; its decision is the sweep's recommendation
(:func:`saps_mjx.statistics.recommendation.recommend`) over the remaining arms' episodes.

Resumable like a sweep: each round is a results store of :mod:`saps_mjx.analyses.sweep` (``rounds/round_NN``,
one verified chunk per (variant, arm) cell, written atomically as the cell finishes). A round's arms
are a pure function of the earlier rounds' stored episodes, so a resumed screen rebuilds the same
rounds, runs only the cells whose chunks are missing (none lost, none twice) and refuses a store made
with another config, schedule, backend, batch or versions.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any, Callable

import numpy as np

from saps_mjx.io.config_schema import ScreenTable, validated
from saps_mjx.io.results import METRIC_COLUMNS
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError

ROUNDS = "rounds"


@dataclasses.dataclass(frozen=True)
class ScreenConfig:
    study: Study                  # the sweep's grid: every arm, variant and episode of the full sweep
    budget: float
    rounds: tuple[int, ...]       # cumulative episodes per cell after each round; the last is study.episodes
    confidence: float = 0.95

    @property
    def alpha_per_look(self) -> float:
        return (1 - self.confidence) / max(len(self.rounds) - 1, 1)


def default_rounds(episodes: int) -> tuple[int, ...]:
    """2, 4, 8, ... episodes per cell, ending at ``episodes`` (a choice: successive halving's doubling)."""
    out = [2]
    while out[-1] * 2 < episodes:
        out.append(out[-1] * 2)
    return tuple(r for r in out if r < episodes) + (episodes,)


def parse(config: dict, study: Study, budget: float) -> ScreenConfig:
    """The ``[screen]`` table of a sweep config, validated (one-line errors name the field)."""
    table = validated(ScreenTable, config.get("screen", {}), "screen")
    rounds = list(default_rounds(study.episodes)) if table.rounds is None else table.rounds
    if any(b <= a for a, b in zip(rounds, rounds[1:])) or rounds[-1] != study.episodes:
        raise UserError(f"screen.rounds: must increase and end at the sweep's episodes ({study.episodes}), "
                        f"got {rounds!r}")
    return ScreenConfig(study, float(budget), tuple(rounds), float(table.confidence))


# ---------------------------------------------------------------- the decision after a round


def look(rows: list[dict], alive: list[str], config: ScreenConfig) -> list[dict]:
    """The tests of one look over the arms in ``alive`` (their rows so far): one dict per test with the
    arm, the kind (worse / over-budget), the p-value, its Holm-adjusted value and whether it drops."""
    from saps_mjx.statistics.rows import group_rows, index_episodes, success_array
    from saps_mjx.statistics.significance import holm, mcnemar_exact, wilcoxon_p

    by_arm = group_rows([r for r in rows if r["method"] in alive], lambda r: r["method"])
    best = current_best(rows, alive, config.budget)
    tests = []
    if best is not None:
        base = index_episodes(by_arm[best], best)
        for arm in alive:
            if arm == best:
                continue
            index = index_episodes(by_arm[arm], arm)
            keys = [k for k in index if k in base]
            sa, sb = success_array(index[k] for k in keys), success_array(base[k] for k in keys)
            # one-sided: the best succeeds where this arm fails more often than the reverse
            tests.append({"arm": arm, "kind": "worse", "against": best,
                          "p": mcnemar_exact(int(np.sum(~sa & sb)), int(np.sum(sa & ~sb)))[1]})
    for arm in alive:
        x = np.array([float(r["intervention_rate"]) for r in by_arm[arm]])
        p, _ = wilcoxon_p(x - config.budget, "greater")
        tests.append({"arm": arm, "kind": "over-budget", "against": f"budget {config.budget:g}",
                      "p": 1.0 if math.isnan(p) else p})
    for t, p in zip(tests, holm([t["p"] for t in tests])):
        t["p_holm"] = p
        t["drops"] = p < config.alpha_per_look
    return tests


def current_best(rows: list[dict], alive: list[str], budget: float) -> str | None:
    """The arm the sweep's recommendation would rank best among ``alive`` within ``budget``, or None."""
    from saps_mjx.statistics.comparisons import rank_key
    from saps_mjx.statistics.rows import group_rows

    by_arm = group_rows([r for r in rows if r["method"] in alive], lambda r: r["method"])
    means = [{"arm": arm, **{f: float(np.mean([float(r[c]) for r in group])) for f, c in METRIC_COLUMNS.items()}}
             for arm, group in by_arm.items()]
    within = [m for m in means if m["intervention_rate"] <= budget]
    return min(within, key=rank_key)["arm"] if within else None


# ---------------------------------------------------------------- rounds in stores


def round_identity(config: ScreenConfig, index: int, alive: list[str], backend: str, batch: int) -> dict:
    """What round ``index``'s episodes depend on (the sweep's identity, the schedule and its arms)."""
    from saps_mjx.store import chunk_store

    first = config.rounds[index - 1] if index else 0
    ident = chunk_store.identity(config.study, backend, batch, config.rounds[index] - first)
    return {**ident, "screen": {"round": index, "episodes": [first, config.rounds[index]], "arms": alive,
                                "rounds": list(config.rounds), "confidence": config.confidence,
                                "budget": config.budget}}


def open_round(store, ident: dict, cells: int) -> dict:
    """The round's verified header (new or resumed); a store made with other settings is refused."""
    from saps_mjx.store import chunk_store

    header = store.header()
    if header is None:
        if store.done_chunks():
            raise UserError(f"--out {store.root}: has chunks but no {chunk_store.SWEEP_JSON}; use another folder")
        return store.new_header(ident, cells * ident["chunk_size"])
    stored, here = header["identity"], chunk_store.canonical(ident)
    if stored != here:
        changed = sorted(k for k in here if stored.get(k) != here[k])
        raise UserError(f"--out: {store.root} holds a screen made with other {', '.join(changed)} (config, schedule, "
                        f"backend, batch or versions); use another folder")
    return header


class Screen:
    """Runs (or resumes) a screen into ``out``; the rows of every round so far are in :attr:`rows`."""

    def __init__(self, config: ScreenConfig, out, settings: RunSettings = RunSettings(),
                 log: Callable[[str], None] = lambda _: None,
                 on_progress: Callable[[int, int], None] | None = None,
                 on_round: Callable[[dict], None] | None = None):
        """``log`` receives the lines a console shows; ``on_progress(spent, full_grid)`` the episodes
        held so far (every round's, resumed ones included) as each cell finishes, against the full
        grid's; ``on_round`` each finished round's entry of :meth:`run`'s ``rounds``."""
        from saps_mjx.backends import backend_class, resolve_backend_name
        from saps_mjx.scenes import get_scene

        self.config, self.out, self.log = config, pathlib.Path(out), log
        self.on_progress, self.on_round = on_progress, on_round
        self.backend = resolve_backend_name(settings.backend)
        self.variants = [v.name for v in get_scene(config.study.scene).select_variants(config.study.variants)]
        self.arms = [m.display for m in config.study.methods]
        self.batch = min(int(settings.batch_per_device or backend_class(self.backend).default_batch_size()),
                         len(self.arms) * len(self.variants) * config.study.episodes)
        self.grid = None
        self.rows: list[dict] = []

    def cells(self, alive: list[str]) -> list[int]:
        """Grid cell indices (variant-major, as :func:`saps_mjx.rollout.grid.build_cells` lays them) of ``alive``."""
        return [v * len(self.arms) + a for v in range(len(self.variants)) for a, arm in enumerate(self.arms)
                if arm in alive]

    def roller(self):
        """The full grid's roller, compiled once, on the first round with work left."""
        if self.grid is None:
            from saps_mjx.rollout.run import GridRoller
            from saps_mjx.rollout.grid import build_cells
            from saps_mjx.rollout.setup import set_up_study

            study = self.config.study
            self.setup = set_up_study(study, self.backend)
            cells, meta = build_cells(study, self.setup.scene)
            self.grid = GridRoller(self.setup, cells, meta, study, self.batch * self.setup.backend.n_devices)
            self.log(f"compiled the rollout in {self.grid.compile_s:.1f} s")
        return self.grid

    def run_round(self, index: int, alive: list[str]) -> dict:
        """Round ``index`` for ``alive`` into its store; returns what it ran and holds."""
        from saps_mjx.store import chunk_store

        store = chunk_store.Store(self.out / ROUNDS / f"round_{index:02d}")
        ident = round_identity(self.config, index, alive, self.backend, self.batch)
        cells = self.cells(alive)
        header = open_round(store, ident, len(cells))
        found = store.check(header)
        if found.foreign:
            raise UserError(f"--out: {found.foreign[0]} is not a chunk of this screen; remove it and run again")
        for i in found.damaged:
            store.set_aside(i)
        first, n = ident["screen"]["episodes"][0], ident["chunk_size"]
        episodes = self.config.study.episodes
        todo = [(c * episodes + first, n) for i, c in enumerate(cells) if i not in found.valid]
        chunk_of = {c * episodes + first: i for i, c in enumerate(cells)}
        held = len(self.rows) + len(found.valid) * n  # the earlier rounds' episodes and this one's resumed
        self.progress(held)
        if todo:
            for start, rows in self.roller().stream(todo):
                store.write_chunk(header, chunk_of[start], rows)
                held += n
                self.progress(held)
        rows = store.rows()
        self.rows += rows
        return {"round": index, "episodes": ident["screen"]["episodes"], "arms": len(alive), "ran": len(todo) * n,
                "resumed": len(found.valid) * n, "repaired": found.damaged, "rows": len(rows)}

    def full_grid(self) -> int:
        """The episodes of the full sweep this screen answers for."""
        return len(self.arms) * len(self.variants) * self.config.study.episodes

    def progress(self, held: int) -> None:
        if self.on_progress is not None:
            self.on_progress(held, self.full_grid())

    def run(self) -> dict:
        """Every round (stopping early when one arm is left) and the decision."""
        from saps_mjx.store import chunk_store
        from saps_mjx.statistics.recommendation import recommend

        config, alive, rounds = self.config, list(self.arms), []
        with chunk_store.Store(self.out).locked():
            for index in range(len(config.rounds)):
                done = self.run_round(index, alive)
                last = index == len(config.rounds) - 1 or len(alive) == 1
                tests = [] if last else look(self.rows, alive, config)
                dropped = sorted({t["arm"] for t in tests if t["drops"]}, key=self.arms.index)
                rounds.append({**done, "tests": tests, "dropped": dropped})
                if self.on_round is not None:
                    self.on_round(rounds[-1])
                self.log(f"round {index + 1}/{len(config.rounds)}: {done['arms']} arms to "
                         f"{done['episodes'][1]} episodes per cell; dropped {len(dropped)}")
                alive = [a for a in alive if a not in dropped]
                if last or len(alive) == 1:
                    break
        if self.grid is not None:
            self.setup.close()
        full = self.full_grid()
        return {"arms": self.arms, "variants": self.variants, "rounds": rounds, "remaining": alive,
                "episodes_spent": len(self.rows), "episodes_full_grid": full,
                "recommendation": recommend([r for r in self.rows if r["method"] in alive], config.budget,
                                            config.confidence),
                "multiplicity": f"Holm over each look's tests, each look at (1 - {config.confidence:g}) / "
                                f"{max(len(config.rounds) - 1, 1)} (Bonferroni over looks)"}


def arm_means(rows: list[dict], arms: list[str]) -> list[dict]:
    """Each of ``arms``' means over its screened episodes (:data:`~saps_mjx.io.results.METRIC_COLUMNS`),
    with how many episodes it ran: what ``--log`` keeps of the race's end."""
    out = []
    for arm in arms:
        mine = [r for r in rows if r["method"] == arm]
        if mine:
            out.append({"arm": arm, "episodes": len(mine),
                        **{f: float(np.mean([float(r[c]) for r in mine])) for f, c in METRIC_COLUMNS.items()}})
    return out


# ---------------------------------------------------------------- against the full sweep


def compare_with_sweep(result: dict, rows: list[dict], sweep_rows: list[dict], budget: float,
                       confidence: float) -> dict:
    """Whether the screen's decision matches the full sweep's recommendation on ``sweep_rows``, and whether
    the screen's episodes ``rows`` are the sweep's own (same numbers for the same arm, variant and episode)."""
    from saps_mjx.statistics.recommendation import recommend

    full = recommend(sweep_rows, budget, confidence)
    mine = result["recommendation"]
    best, full_best = (r["best"]["arm"] if r["best"] else None for r in (mine, full))
    same_set = [d["arm"] for d in full["indistinguishable"]]
    key = lambda r: (r["method"], r["variant"], int(r["episode"]))
    theirs = {key(r): r for r in sweep_rows}
    fields = ("success", "intervention_rate", "completion_time_s", "ee_path_m")
    identical = all(key(r) in theirs and all(r[f] == theirs[key(r)][f] for f in fields) for r in rows)
    return {"full_best": full_best, "full_indistinguishable": same_set, "screen_best": best,
            "same_best": best == full_best, "screen_best_in_full_set": best in same_set,
            "full_best_kept": full_best in result["remaining"], "episodes_identical": identical}


def is_complete(out: pathlib.Path) -> bool:
    """Whether ``out`` holds a finished screen's files (:func:`write` puts its manifest last)."""
    return (pathlib.Path(out) / "manifest.json").is_file() and (pathlib.Path(out) / "screen.json").is_file()


def write(out: pathlib.Path, record: dict, rows: list[dict], manifest: dict[str, Any]) -> dict[str, pathlib.Path]:
    """episodes.csv (every screened episode), screen.json, screen.md, screen.png, and manifest.json last."""
    from saps_mjx.reports.dataframes import write_episodes
    from saps_mjx.io.files import atomic_write_bytes, write_json
    from saps_mjx.reports.page import write_html_beside
    from saps_mjx.reports.screen_report import markdown, race_png

    paths = {"episodes": out / "episodes.csv", "file": out / "screen.json", "report": out / "screen.md",
             "plot": out / "screen.png", "manifest": out / "manifest.json"}
    paths["manifest"].unlink(missing_ok=True)  # a half-rewritten folder must not look complete
    write_episodes(out, rows)
    write_json(paths["file"], record)
    atomic_write_bytes(paths["plot"], race_png(record, rows))  # before the report that shows it
    atomic_write_bytes(paths["report"], markdown(record).encode())
    paths["page"] = write_html_beside(paths["report"])
    write_json(paths["manifest"], manifest)
    return paths
