"""A run's progress and results streamed where researchers already watch long jobs: TensorBoard's
event files (``--log tensorboard``), written by TensorBoard's own writer.

The results folder stays the record (written atomically, once); the log is a view of it as it
happens, so it goes to a folder of its own, one run per invocation, that a dashboard can watch:
``RESULTS_PARENT/tensorboard/NAME/UTC-TIME`` (``tensorboard --logdir results/tensorboard``).

What is logged, by tag:

- ``progress/episodes_done`` and ``progress/fraction_done`` as the episodes finish (the step counts
  episodes, over every phase of the command: the study, then its decision map);
- ``success_by_variant/METHOD`` (and ``intervention_by_variant/METHOD``) with the variant's index
  as the step: one point per cell;
- ``summary/METHOD/success_rate``, ``intervention_rate`` and ``completion_time_s`` pooled over the
  variants, and ``summary/best_within_budget/success_rate`` for the arm the answer picks.
"""

from __future__ import annotations

import datetime as _dt
import importlib.util
import pathlib

from saps_mjx.results import METRIC_COLUMNS
from saps_mjx.errors import UserError

LOGGERS = {"tensorboard": "tensorboard"}  # --log choice -> the package it needs


def missing_package(kind: str) -> str | None:
    """The package ``--log kind`` needs when it is not installed, else None."""
    package = LOGGERS[kind]
    return None if importlib.util.find_spec(package) else package


def log_folder(results: pathlib.Path, kind: str, now: _dt.datetime | None = None) -> pathlib.Path:
    """Where ``kind``'s log of the run writing ``results`` goes (see the module docstring)."""
    results = pathlib.Path(results)
    stamp = (now or _dt.datetime.now(_dt.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
    return results.parent / "tensorboard" / results.name / stamp


class TensorBoardSink:
    """Scalars into a TensorBoard event file, through TensorBoard's own writer."""

    def __init__(self, folder: pathlib.Path):
        from tensorboard.summary import Writer

        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.writer = Writer(str(folder))

    def scalar(self, tag: str, value: float, step: int) -> None:
        self.writer.add_scalar(tag, float(value), int(step))

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class RunLog:
    """What a run streams (module docstring) into one sink."""

    def __init__(self, sink):
        self.sink = sink
        self.offset = 0  # episodes of the phases before this one (the study before its decision map)
        self.last = (0, 0)

    @property
    def folder(self) -> pathlib.Path:
        return self.sink.folder

    def progress(self, done: int, total: int) -> None:
        if done < self.last[0]:  # a new phase counts from zero again
            self.offset += self.last[1]
        self.last = (int(done), int(total or 0))
        self.sink.scalar("progress/episodes_done", self.offset + done, self.offset + done)
        if total:
            self.sink.scalar("progress/fraction_done", done / total, self.offset + done)
        self.sink.flush()

    def results(self, summary: list[dict], pooled: list[dict], recommendation: dict | None) -> None:
        """Per-cell success and intervention (:func:`~saps_mjx.statistics.summaries.summarize_variants`),
        the per-method summary (``summarize_methods``) and the answer's pick."""
        for s in summary:
            self.sink.scalar(f"success_by_variant/{s['method']}", s["success_rate"], int(s["variant_index"]))
            self.sink.scalar(f"intervention_by_variant/{s['method']}", s["intervention_rate"], int(s["variant_index"]))
        for s in pooled:
            for metric in METRIC_COLUMNS:
                self.sink.scalar(f"summary/{s['method']}/{metric}", s[metric], 0)
        self.pick(recommendation)

    def arm_results(self, arms: list[dict], recommendation: dict | None) -> None:
        """A sweep's per-arm means (:func:`~saps_mjx.statistics.summaries.summarize_arms`) and the answer's pick."""
        for s in arms:
            for metric in METRIC_COLUMNS:
                if metric in s:
                    self.sink.scalar(f"arms/{s['arm']}/{metric}", s[metric], 0)
        self.pick(recommendation)

    def pick(self, recommendation: dict | None) -> None:
        """The answer's pick: the success of the best arm within the budget, where there is one."""
        best = (recommendation or {}).get("best")
        if best:
            self.sink.scalar("summary/best_within_budget/success_rate", best["success_rate"], 0)
        self.sink.flush()

    def generation(self, point: dict) -> None:
        """One finished generation of a calibration: its best and its own least loss, and the episodes so far."""
        step = int(point["generation"]) + 1
        for name in ("best_loss", "generation_min_loss", "episodes"):
            self.sink.scalar(f"calibrate/{name}", point[name], step)
        self.sink.flush()

    def close(self) -> None:
        self.sink.close()


def open_run_log(kind: str, results: pathlib.Path) -> RunLog:
    """A :class:`RunLog` of ``kind`` (one of :data:`LOGGERS`) for the run writing ``results``."""
    if kind not in LOGGERS:
        raise UserError(f"--log: {kind!r} is not one of {', '.join(LOGGERS)}")
    folder = log_folder(results, kind)
    return RunLog(TensorBoardSink(folder))
