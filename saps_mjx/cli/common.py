"""What every ``saps-mjx`` command shares: one-line errors, argument types, the console, the results
manifest, and turning the command line into a study and its run settings."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pathlib
import sys

from saps_mjx.core.faults import callback_error  # noqa: F401  (the commands' one-line errors use it)
from saps_mjx.core.errors import UserError
from saps_mjx.core.run_settings import RunSettings

PROG = "saps-mjx"


class CLIError(UserError):
    """A user error found by the command line itself: printed as one line, exit status 2."""


def claim_out(args, requested, parent, name: str, in_place: bool = True) -> pathlib.Path:
    """The folder a command writes: ``--out`` (``requested``), else ``parent/name`` (``name`` a plain
    name, the folder inside ``parent``), checked writable and claimed for the rest of the command, so
    that a second command into it at the same time is refused before any work."""
    from saps_mjx.io import results_folder
    from saps_mjx.io.files import default_folder

    folder = pathlib.Path(requested) if requested else default_folder(parent, name)
    return args.claims.enter_context(results_folder.claimed(folder, in_place=in_place))


def csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def console(stderr: bool = False):
    """A rich console that never wraps lines when piped (so ``| grep NAME`` finds every name)."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, width=None if stream.isatty() else 10_000, soft_wrap=not stream.isatty())


class LazyProgress:
    """A rich progress bar that appears with the first progress report, so that whatever a command
    refuses before its work starts is said alone, in one line."""

    def __init__(self, out):
        self.out, self.bar, self.task = out, None, None

    def update(self, done: int, total: int) -> None:
        if self.bar is None:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), console=self.out,
                                transient=False)
            self.task = self.bar.add_task("episodes", total=None)
            self.bar.start()
        self.bar.update(self.task, completed=done, total=total)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def progress_bar(out, quiet: bool):
    """(context manager, on_progress callback): a bar with an ETA from the first report, or nothing when quiet."""
    if quiet:
        return contextlib.nullcontext(), None
    bar = LazyProgress(out)
    return bar, bar.update


def manifest(study, argv, **extra) -> dict:
    """The results manifest (:func:`saps_mjx.workflows.manifest`) of a run this command line made."""
    from saps_mjx.workflows import manifest as results_manifest

    return results_manifest(study, " ".join([PROG] + list(argv)), **extra)


def shared_policy_params(study, policy: str) -> dict:
    """``study``'s policy settings that ``policy`` declares too (a user's unregistered policy: none)."""
    import dataclasses

    from saps_mjx.policies import POLICIES

    if policy not in POLICIES:
        return {}
    declared = {f.name for f in dataclasses.fields(POLICIES.get(policy).Params)}
    return {k: v for k, v in study.policy_params.items() if k in declared}


def study_from_args(args):
    """The named study with the command line's overrides, validated."""
    from saps_mjx.experiments import DEFAULT_STUDY, get_study

    study = get_study(args.study or DEFAULT_STUDY)
    changes = {}
    if args.episodes is not None:
        changes["episodes"] = args.episodes
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.policy is not None:  # the study's settings the other policy also declares carry over
        changes["policy"], changes["policy_params"] = args.policy, shared_policy_params(study, args.policy)
    if args.variants:
        changes["variants"] = tuple(args.variants)
    methods = study.methods
    if args.methods:
        by_label = {m.display: m for m in methods}
        unknown = [m for m in args.methods if m not in by_label]
        if unknown:
            raise CLIError(f"--methods: unknown method {unknown[0]!r} in study {study.name!r}; "
                           f"choose from {', '.join(by_label)}")
        methods = tuple(by_label[m] for m in args.methods)
    overrides = {p: v for p, v in (getattr(args, "method_params", None) or {}).items() if v is not None}
    if overrides:
        methods = tuple(m.with_params(**overrides) for m in methods)
    changes["methods"] = methods
    study = study.replace(**changes).validated()
    return with_calibration(study, getattr(args, "calibration", None))


def with_calibration(study, path):
    """``study`` with the calibration file at ``path`` applied (unchanged when ``path`` is None)."""
    if path is None:
        return study
    from saps_mjx.sim.calibration_file import apply_calibration, for_study, read_calibration

    return apply_calibration(study, for_study(read_calibration(path), study))


def print_recommendation(out, rec: dict) -> None:
    best = rec.get("best")
    if not best:
        out.print(f"no arm stays within the intervention budget {rec['budget']:.0%}")
        return
    same = [a["arm"] if isinstance(a, dict) else str(a) for a in rec.get("indistinguishable", [])]
    out.print(f"best within an intervention budget of {rec['budget']:.0%}: [bold]{best.get('arm')}[/] "
              f"(success {best.get('success_rate', float('nan')):.1%}); statistically indistinguishable: "
              f"{', '.join(same[:8]) or 'none'}{' ...' if len(same) > 8 else ''}")


def read_manifest(root: pathlib.Path) -> dict:
    """A results folder's manifest.json (a bare record when there is none); a damaged one is refused."""
    path = root / "manifest.json"
    if not path.is_file():
        return {"study": root.name}
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CLIError(f"RESULTS {path}: damaged (not JSON: {exc})") from None
    if not isinstance(record, dict):
        raise CLIError(f"RESULTS {path}: damaged (not a JSON object)")
    return record


def offscreen_gl() -> None:
    """Choose EGL for offscreen rendering (no display) where the machine has it; mujoco reads
    MUJOCO_GL once, at import. Without an EGL library it is left alone, as forcing it would break
    ``import mujoco`` itself."""
    import ctypes.util

    if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


class Parser(argparse.ArgumentParser):
    """argparse, but errors are one line (no usage dump) and go through CLIError."""

    def error(self, message):
        raise CLIError(message)


# ---- argument types (argparse prefixes the option name to their messages) -------------------------
def int_in(low: int, high: int = 2**31 - 1):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or not low <= v <= high:
            allowed = f"an integer >= {low}" if high == 2**31 - 1 else f"an integer in [{low}, {high}]"
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return v
    return parse


def float_in(low: float = 0.0, high: float = math.inf):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(v) or not low <= v <= high:
            allowed = f"in [{low:g}, {high:g}]" if math.isfinite(high) else f">= {low:g}"
            raise argparse.ArgumentTypeError(f"must be a finite number {allowed}, got {text!r}")
        return v
    return parse


def backend_name(*extra: str, combinations: bool = False):
    """A registered backend's name, ``auto``, or one of ``extra`` (e.g. ``all``); with ``combinations``
    also two or more different physics backends joined by ``+`` (``warp+mujoco``: one grid, both run it)."""
    def parse(text):
        from saps_mjx.backends import BACKENDS
        from saps_mjx.backends.base import physics_backends

        allowed = ("auto", *extra, *BACKENDS.names())
        if combinations and "+" in text:
            parts = text.split("+")
            physics = physics_backends()
            bad = [p for p in parts if p not in physics]
            if bad or len(set(parts)) != len(parts):
                raise argparse.ArgumentTypeError(
                    f"a combination joins different backends of {', '.join(physics)} with '+', got {text!r}")
            return text
        if text not in allowed:
            more = " or a combination such as warp+mujoco" if combinations else ""
            raise argparse.ArgumentTypeError(f"choose one of {', '.join(allowed)}{more}, got {text!r}")
        return text
    return parse


PARAM_DEST = "method_param__"


def add_method_param_options(parser) -> None:
    """One ``--NAME`` option per declared method parameter (applied to the methods that take it)."""
    from saps_mjx.sim.arbitration import METHODS, PARAMS

    for name, p in PARAMS.items():
        takers = ", ".join(m for m, d in METHODS.items() if name in d.params)
        parser.add_argument(f"--{name}", type=float_in(p.low, p.high), dest=PARAM_DEST + name, metavar=name.upper(),
                            help=f"override {p.doc or name} for {takers}")


def method_params(args) -> dict:
    return {k[len(PARAM_DEST):]: v for k, v in vars(args).items() if k.startswith(PARAM_DEST)}


def name_list(text):
    """Comma-separated names, at least one (``,`` alone must not mean "all")."""
    names = csv_list(text)
    if not names:
        raise argparse.ArgumentTypeError(f"give at least one name (comma-separated), got {text!r}")
    return names


def int_list():
    def parse(text):
        out = [int_in(1)(t) for t in csv_list(text)]
        if not out:
            raise argparse.ArgumentTypeError("give at least one positive integer")
        return out
    return parse


# ---- options several commands share, declared once -------------------------------------------------

BATCH_HELP = "episodes per device per call"


def add_backend_option(p, *, default: str | None = "auto", extra: tuple[str, ...] = (), combinations: bool = False,
                       help: str = "auto or a backend name") -> None:
    """``--backend``: ``auto``, a registered backend's name (and ``extra`` words, and ``A+B`` with
    ``combinations``), checked by name before any work."""
    p.add_argument("--backend", default=default, type=backend_name(*extra, combinations=combinations), help=help)


def add_batch_size_option(p, help: str = BATCH_HELP) -> None:
    """``--batch-size``: a positive whole number of episodes per device per call."""
    p.add_argument("--batch-size", type=int_in(1), help=help)


def add_set_option(p) -> None:
    """``--set KEY=VALUE`` (repeatable) into ``args.settings``: one field of a TOML config changed."""
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="change one field of the config (TOML value; dotted keys for tables, e.g. "
                        "episodes=20 or screen.confidence=0.9); repeatable")


def add_seed_option(p, help: str | None = None, default: int | None = None) -> None:
    """``--seed``: a non-negative whole number."""
    p.add_argument("--seed", type=int_in(0), default=default, help=help)


def add_log_option(p, what: str = "progress, per-cell success and the summary") -> None:
    """``--log tensorboard|wandb``: stream ``what`` to a log beside the results (:mod:`saps_mjx.store.run_log`)."""
    from saps_mjx.store.run_log import LOGGERS

    p.add_argument("--log", choices=tuple(LOGGERS),
                   help=f"also stream {what} beside the results folder: tensorboard = event files in "
                        "tensorboard/NAME/TIME; wandb = an offline Weights & Biases run in wandb/NAME "
                        "(WANDB_MODE=online to upload as it runs; otherwise `wandb sync` it later); "
                        "each needs its extra (pip install 'saps-mjx[tensorboard]' or '[wandb]')")


def check_log_option(args) -> None:
    """Refuse ``--log KIND`` before any work when its package is not installed."""
    kind = getattr(args, "log", None)
    if kind:
        from saps_mjx.store.run_log import install_hint, missing_package

        if missing_package(kind):
            raise CLIError(install_hint(kind))


def run_settings(args, backend=None) -> RunSettings:
    """``--backend`` (or ``backend``, one the command made) and ``--batch-size`` as the run's settings."""
    return RunSettings(backend=args.backend if backend is None else backend, batch_per_device=args.batch_size)
