"""A command's progress and results streamed where researchers already watch long jobs: TensorBoard's
event files (``--log tensorboard``), written by TensorBoard's own writer, or a Weights & Biases run
(``--log wandb``), written by wandb's own client, offline unless ``WANDB_MODE`` says otherwise.

The results folder stays the record (written atomically, once); the log is a view of it as it
happens, so it goes to a folder of its own beside the results, one run per invocation, that is
never written again (a failed or replaced run keeps its log):

- ``RESULTS_PARENT/tensorboard/NAME/UTC-TIME`` (``tensorboard --logdir results/tensorboard``);
- ``RESULTS_PARENT/wandb/NAME/wandb/offline-run-TIME-ID``, wandb's own layout under the root
  ``RESULTS_PARENT/wandb/NAME`` (``wandb sync`` uploads it later; nothing leaves the machine
  before). ``WANDB_MODE=online`` streams to the server as well; ``WANDB_PROJECT`` names the
  project (default ``saps-mjx``).

What is logged, by tag (the same in both; in wandb each series has its own x axis, named below,
and the values of the last item go to the run's summary):

- ``progress/episodes_done`` and ``progress/fraction_done`` as the episodes finish (the step counts
  episodes, over every phase of the command: the study, then its decision map); a screen, whose
  total is not known ahead, logs ``progress/fraction_of_full_grid`` instead;
- ``success_by_variant/METHOD`` (and ``intervention_by_variant/METHOD``) with the variant's index
  as the step (wandb: ``variant_index``): one point per cell;
- a calibration's ``calibrate/best_loss``, ``generation_min_loss`` and ``episodes`` per generation
  (wandb: ``calibrate/generation``); a screen's ``screen/arms_raced`` and ``screen/arms_dropped``
  per round (wandb: ``screen/round``);
- at the end (TensorBoard: step 0; wandb: the run's summary): ``summary/METHOD/success_rate``,
  ``intervention_rate`` and ``completion_time_s`` pooled over the variants (a sweep's and a
  screen's ``arms/ARM/...``), and ``summary/best_within_budget/success_rate`` for the arm the
  answer picks (wandb also keeps its name, ``summary/best_within_budget/arm``).
"""

from __future__ import annotations

import datetime as _dt
import importlib.util
import os
import pathlib
import warnings

from saps_mjx.io.results import METRIC_COLUMNS
from saps_mjx.core.errors import UserError

LOGGERS = {"tensorboard": "tensorboard", "wandb": "wandb"}  # --log choice -> the package it needs
WANDB_PROJECT = "saps-mjx"  # the project of a wandb run unless WANDB_PROJECT names one

# What each kind of step counts, as the series wandb plots it against (TensorBoard's step itself).
AXES = {"episodes": "progress/episodes_done", "variant": "variant_index", "generation": "calibrate/generation",
        "round": "screen/round"}


def missing_package(kind: str) -> str | None:
    """The package ``--log kind`` needs when it is not installed, else None."""
    package = LOGGERS[kind]
    return None if importlib.util.find_spec(package) else package


def install_hint(kind: str) -> str:
    """The one line that refuses ``--log kind`` without its package: what to install."""
    return (f"--log {kind}: needs the {kind} extra (pip install -e \".[{kind}]\"); "
            f"{LOGGERS[kind]} is not installed")


def log_folder(results: pathlib.Path, kind: str, now: _dt.datetime | None = None) -> pathlib.Path:
    """Where ``kind``'s log of the command writing ``results`` goes (see the module docstring): the
    TensorBoard run folder, or the root wandb makes its run folder in."""
    results = pathlib.Path(results)
    if kind == "wandb":
        return results.parent / "wandb" / results.name
    stamp = (now or _dt.datetime.now(_dt.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
    return results.parent / "tensorboard" / results.name / stamp


class TensorBoardSink:
    """Scalars into a TensorBoard event file, through TensorBoard's own writer."""

    def __init__(self, folder: pathlib.Path):
        from tensorboard.summary import Writer

        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.writer = Writer(str(folder))

    def scalars(self, values: dict, step: int, axis: str) -> None:
        for tag, value in values.items():
            self.writer.add_scalar(tag, float(value), int(step))

    def final(self, values: dict) -> None:
        """End-of-run numbers, at step 0 (names and other text have no place in a scalar series)."""
        self.scalars({k: v for k, v in values.items() if not isinstance(v, str)}, 0, "final")

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def wandb_mode() -> str:
    """``WANDB_MODE`` where the user set it, else offline: no account, no network."""
    return os.environ.get("WANDB_MODE") or "offline"


class WandbSink:
    """Scalars into a Weights & Biases run made under ``root`` by wandb's own client: offline (see
    :func:`wandb_mode`), quiet on the console, and without what wandb gathers by default beside the
    numbers (system metrics, git state, code, requirements, the shared ``latest-run`` links)."""

    def __init__(self, root: pathlib.Path, name: str):
        mode, unset = wandb_mode(), "WANDB_MODE" not in os.environ
        os.environ["WANDB_MODE"] = mode  # while wandb sets up: offline, its own telemetry stays off too
        try:
            with warnings.catch_warnings():  # wandb's own imports of opentelemetry modules it deprecated
                warnings.simplefilter("ignore", DeprecationWarning)
                import wandb

            root.mkdir(parents=True, exist_ok=True)
            settings = wandb.Settings(silent=True, console="off", x_disable_stats=True, x_disable_meta=True,
                                      disable_git=True, save_code=False, disable_code=True,
                                      x_save_requirements=False, symlink=False)
            self.run = wandb.init(project=os.environ.get("WANDB_PROJECT") or WANDB_PROJECT, name=name, group=name,
                                  dir=str(root), mode=mode, settings=settings, reinit="create_new")
        finally:
            if unset:
                os.environ.pop("WANDB_MODE", None)
        sync_dir = getattr(self.run.settings, "sync_dir", None)
        self.folder = pathlib.Path(sync_dir) if sync_dir and os.path.isdir(sync_dir) else root
        self.axes: dict[str, str] = {}  # each series logged so far -> its x axis

    def scalars(self, values: dict, step: int, axis: str) -> None:
        """One row of the run's history: ``values`` with their x axis (:data:`AXES`) at ``step``."""
        x = AXES[axis]
        for tag in values:
            if tag != x and tag not in self.axes:
                self.run.define_metric(tag, step_metric=x)
                self.axes[tag] = x
        self.run.log({x: int(step), **{k: float(v) for k, v in values.items()}})

    def final(self, values: dict) -> None:
        """End-of-run numbers (and the pick's name) into the run's summary."""
        for tag, value in values.items():
            self.run.summary[tag] = value if isinstance(value, str) else float(value)

    def flush(self) -> None:
        pass  # wandb's client writes each row as it comes

    def close(self) -> None:
        """Finish the run and, unless another run of this process is still going, wait until wandb's
        service has written all of it to disk (``finish`` returns before that)."""
        import wandb

        self.run.finish()
        if wandb.run is None:
            wandb.teardown()


class RunLog:
    """What a command streams (module docstring) into one sink."""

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
        step = self.offset + done
        values = {"progress/episodes_done": step}
        if total:
            values["progress/fraction_done"] = done / total
        self.sink.scalars(values, step, "episodes")
        self.sink.flush()

    def results(self, summary: list[dict], pooled: list[dict], recommendation: dict | None) -> None:
        """Per-cell success and intervention (:func:`~saps_mjx.statistics.summaries.summarize_variants`),
        the per-method summary (``summarize_methods``) and the answer's pick."""
        for s in summary:
            self.sink.scalars({f"success_by_variant/{s['method']}": s["success_rate"],
                               f"intervention_by_variant/{s['method']}": s["intervention_rate"]},
                              int(s["variant_index"]), "variant")
        self.sink.final({f"summary/{s['method']}/{metric}": s[metric] for s in pooled for metric in METRIC_COLUMNS})
        self.pick(recommendation)

    def arm_results(self, arms: list[dict], recommendation: dict | None) -> None:
        """A sweep's per-arm means (:func:`~saps_mjx.statistics.summaries.summarize_arms`) and the answer's pick."""
        self.sink.final({f"arms/{s['arm']}/{metric}": s[metric] for s in arms for metric in METRIC_COLUMNS
                         if metric in s})
        self.pick(recommendation)

    def pick(self, recommendation: dict | None) -> None:
        """The answer's pick: the success of the best arm within the budget, where there is one."""
        best = (recommendation or {}).get("best")
        if best:
            self.sink.final({"summary/best_within_budget/success_rate": best["success_rate"],
                             "summary/best_within_budget/arm": str(best.get("arm", ""))})
        self.sink.flush()

    def generation(self, point: dict) -> None:
        """One finished generation of a calibration: its best and its own least loss, and the episodes so far."""
        names = ("best_loss", "generation_min_loss", "episodes")
        self.sink.scalars({f"calibrate/{name}": point[name] for name in names}, int(point["generation"]) + 1,
                          "generation")
        self.sink.flush()

    def screen_progress(self, spent: int, full_grid: int) -> None:
        """A screen's episodes so far, over every round, and their share of the full sweep's grid."""
        values = {"progress/episodes_done": spent}
        if full_grid:
            values["progress/fraction_of_full_grid"] = spent / full_grid
        self.sink.scalars(values, spent, "episodes")
        self.sink.flush()

    def screen_round(self, done: dict) -> None:
        """One finished round of a screen (its entry in :meth:`saps_mjx.analyses.screen.Screen.run`'s rounds)."""
        self.sink.scalars({"screen/arms_raced": done["arms"], "screen/arms_dropped": len(done["dropped"])},
                          int(done["round"]) + 1, "round")
        self.sink.flush()

    def close(self) -> None:
        self.sink.close()


def open_run_log(kind: str, results: pathlib.Path) -> RunLog:
    """A :class:`RunLog` of ``kind`` (one of :data:`LOGGERS`) for the command writing ``results``."""
    if kind not in LOGGERS:
        raise UserError(f"--log: {kind!r} is not one of {', '.join(LOGGERS)}")
    if missing_package(kind):
        raise UserError(install_hint(kind))
    folder = log_folder(results, kind)
    if kind == "wandb":
        return RunLog(WandbSink(folder, pathlib.Path(results).name))
    return RunLog(TensorBoardSink(folder))
