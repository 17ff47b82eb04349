"""The ``saps-mjx`` command line: argument parsing and the entry point.

The command bodies are in :mod:`saps_mjx.commands`. Method-parameter options (``--k``, ``--eps``,
``--alpha``, and any parameter a user's method declares) are generated from the method registry;
``saps-mjx --import my_rules.py ...`` imports a user's module (which may register methods,
policies, scenes...) before the arguments are parsed.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import math
import os
import pathlib
import sys

from saps_mjx.commands import COMMANDS, PROG, CLIError, csv_list


def offscreen_gl() -> None:
    """Choose EGL for offscreen rendering (no display) where the machine has it; mujoco reads
    MUJOCO_GL once, at import. Without an EGL library it is left alone, as forcing it would break
    ``import mujoco`` itself."""
    import ctypes.util

    if "MUJOCO_GL" not in os.environ and ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


offscreen_gl()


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


def backend_name(*extra: str):
    """A registered backend's name, ``auto``, or one of ``extra`` (e.g. ``all``)."""
    def parse(text):
        from saps_mjx.backends import BACKENDS

        allowed = ("auto", *extra, *BACKENDS.names())
        if text not in allowed:
            raise argparse.ArgumentTypeError(f"choose one of {', '.join(allowed)}, got {text!r}")
        return text
    return parse


PARAM_DEST = "method_param__"


def add_method_param_options(parser) -> None:
    """One ``--NAME`` option per declared method parameter (applied to the methods that take it)."""
    from saps_mjx.arbitration import METHODS, PARAMS

    for name, p in PARAMS.items():
        takers = ", ".join(m for m, d in METHODS.items() if name in d.params)
        parser.add_argument(f"--{name}", type=float_in(p.low, p.high), dest=PARAM_DEST + name, metavar=name.upper(),
                            help=f"override {p.doc or name} for {takers}")


def method_params(args) -> dict:
    return {k[len(PARAM_DEST):]: v for k, v in vars(args).items() if k.startswith(PARAM_DEST)}


def import_user_modules(argv: list[str]) -> None:
    """Import every ``--import MODULE_OR_FILE`` given before the command (they may register things)."""
    for i, arg in enumerate(argv):
        if arg in COMMANDS:
            return
        target = argv[i + 1] if arg == "--import" and i + 1 < len(argv) else (
            arg.split("=", 1)[1] if arg.startswith("--import=") else None)
        if target is None:
            continue
        try:
            if target.endswith(".py"):
                if not pathlib.Path(target).is_file():
                    raise CLIError(f"--import: no such file {target!r}")
                spec = importlib.util.spec_from_file_location(pathlib.Path(target).stem, target)
                module = importlib.util.module_from_spec(spec)
                sys.modules[spec.name] = module
                spec.loader.exec_module(module)
            else:
                importlib.import_module(target)
        except ImportError as exc:
            raise CLIError(f"--import: cannot import {target!r} ({exc})") from None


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


# ---- commands -----------------------------------------------------------------------------
def build_parser() -> Parser:
    p = Parser(prog=PROG, description="Pre-screen shared-autonomy arbitration methods with synthetic "
                                      "operators in batched MuJoCo / MJX simulation.")
    p.add_argument("--import", dest="imports", action="append", metavar="MODULE_OR_FILE",
                   help="import a Python module or .py file first (e.g. one that calls register_method)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)

    r = sub.add_parser("run", help="run a study and write episodes.csv, summary.csv, report.md, manifest.json",
                       description="Run a study (default: libero-distance) and write its results folder.")
    r.add_argument("study", nargs="?", default=None, help="study name (see `saps-mjx list`)")
    r.add_argument("--episodes", type=int_in(1), help="episodes per (variant, method) cell")
    r.add_argument("--seed", type=int_in(0), help="random seed (default 0)")
    r.add_argument("--out", help="output folder (default results/STUDY)")
    r.add_argument("--backend", default="auto", type=backend_name(),
                   help="physics engine: auto = MuJoCo C engine (mujoco) on CPU, MJX (mjx) on GPU/TPU; "
                        "libero = the real LIBERO-PRO tasks (the libero extra)")
    r.add_argument("--camera", action="store_true",
                   help="with --backend libero: render LIBERO's agentview and wrist images for a host policy")
    r.add_argument("--batch-size", type=int_in(1),
                   help="episodes stepped at once per device (results depend on it only with MJX)")
    r.add_argument("--methods", type=name_list, help="comma-separated subset of the study's methods")
    r.add_argument("--variants", type=name_list, help="comma-separated subset of the scene's variants")
    add_method_param_options(r)
    r.add_argument("--policy", help="policy stand-in: scripted or learned (default: the study's)")
    r.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    r.add_argument("--quiet", action="store_true", help="no progress display")

    sub.add_parser("list", help="list scenes, studies, methods, operators, populations, policies, backends",
                   description="List everything the registries hold: scenes (with their variants), studies, "
                               "methods and their parameters, operators and their blocks, populations, policies "
                               "and backends; one line each, unwrapped when piped.")

    b = sub.add_parser("bench", help="physics and full-loop throughput at several batch sizes, or of a whole study",
                       description="Measure raw-physics and full-loop steps/s on this machine; with --study, "
                                   "a whole study's episodes/s and useful physics steps/s against raw physics.")
    b.add_argument("--backend", default="auto", type=backend_name("all"), help="auto, all, or a backend name")
    b.add_argument("--scene", default="pick", help="scene name, comma-separated names, or all (not with --study)")
    b.add_argument("--batch-sizes", type=int_list(), help="comma-separated, e.g. 64,256 (with --study: per device; "
                                                          "default the backend's)")
    b.add_argument("--steps", type=int_in(1), default=20, help="control steps per timed call (of raw physics)")
    b.add_argument("--study", help="time this whole study instead of fixed-length calls")
    b.add_argument("--episodes", type=int_in(1), help="episodes per cell of --study (default: the study's)")
    b.add_argument("--out", help="folder for bench.csv and bench.json (with --study: study_bench.csv/.json)")

    v = sub.add_parser("render", help="GIF of one episode per method side by side, and a plot of alpha",
                       description="Roll out one episode of a study's variant for each method from the same "
                                   "initial state and write episode.gif and alpha.png into --out.")
    v.add_argument("study", nargs="?", default=None, help="study name (default: libero-distance)")
    v.add_argument("--variant", help="which variant (default: the scene's first)")
    v.add_argument("--episode", type=int_in(0), default=0, help="episode index within the cell")
    v.add_argument("--methods", type=name_list, help="comma-separated subset of the study's methods")
    v.add_argument("--seed", type=int_in(0))
    v.add_argument("--policy", help="policy stand-in: scripted or learned")
    v.add_argument("--camera", help="model camera to render from (default: its first)")
    v.add_argument("--stride", type=int_in(1), default=2, help="render every Nth control step")
    v.add_argument("--width", type=int_in(16, 1920), default=320)
    v.add_argument("--height", type=int_in(16, 1080), default=240)
    v.add_argument("--out", help="output folder (default results/STUDY/render)")

    w = sub.add_parser("sweep", help="run a parameter-grid sweep (TOML) into a resumable results store",
                       description="Expand a sweep config into one grid of arms, run it in chunks into --out "
                                   "(resuming where a previous run stopped) and write the report when complete.")
    w.add_argument("config", help="sweep config file (TOML); built-in ones are in experiments/sweeps/")
    w.add_argument("--out", help="results store (default results/sweeps/NAME)")
    w.add_argument("--backend", default="auto", type=backend_name(), help="auto or a backend name")
    w.add_argument("--batch-size", type=int_in(1),
                   help="episodes per device per call; a chunk is that x the devices (both fixed once a store exists)")
    w.add_argument("--budget", type=float_in(0.0, 1.0),
                   help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                        "config's budget, else 0.3)")
    w.add_argument("--coordinator", help="host:port of process 0, to run across hosts with jax.distributed")
    w.add_argument("--num-processes", type=int_in(1), default=1)
    w.add_argument("--process-id", type=int_in(0), default=0)
    w.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")
    w.add_argument("--quiet", action="store_true", help="no progress display")

    sc = sub.add_parser("screen", help="a sweep's recommendation by racing its arms (fewer episodes), resumable",
                        description="Race a sweep config's arms in rounds of episodes on common random numbers, "
                                    "dropping arms clearly worse than the best or clearly over the intervention "
                                    "budget (paired tests, Holm per look, Bonferroni over looks); writes "
                                    "screen.md, screen.json, episodes.csv and manifest.json into --out.")
    sc.add_argument("config", help="sweep config (TOML), optionally with a [screen] table (rounds, confidence)")
    sc.add_argument("--out", help="results store (default results/screens/NAME)")
    sc.add_argument("--backend", default="auto", type=backend_name(), help="auto or a backend name")
    sc.add_argument("--batch-size", type=int_in(1), help="episodes per device per call (fixed once a store exists)")
    sc.add_argument("--budget", type=float_in(0.0, 1.0),
                    help="intervention-rate budget (fraction of steps; default: the config's budget, else 0.3)")
    sc.add_argument("--compare", metavar="SWEEP_DIR",
                    help="a finished sweep of the same config: report whether the screen's decision matches it")
    sc.add_argument("--calibration", metavar="FILE", help="apply a calibration.json from `saps-mjx calibrate`")

    c = sub.add_parser("calibrate", help="fit the policy stand-in and operators to policy-only / teleoperation numbers",
                       description="Fit a config's free parameters (per-variant stand-in constants, policy "
                                   "parameters, operator factors) to its targets by CMA-ES over batched "
                                   "simulations with common random numbers; writes calibration.json (for "
                                   "--calibration), calibration.md and calibration_loss.png into --out.")
    c.add_argument("config", help="calibration config (TOML); built-in ones are in experiments/calibrations/")
    c.add_argument("--out", help="output folder (default results/calibrations/STUDY)")
    c.add_argument("--episodes", type=int_in(1), help="episodes per cell and candidate (default: the config's)")
    c.add_argument("--generations", type=int_in(1), help="CMA-ES generations (default: the config's)")
    c.add_argument("--population-size", type=int_in(2), help="candidates per block and generation")
    c.add_argument("--backend", type=backend_name(), help="auto or a backend name (default: the config's)")
    c.add_argument("--batch-size", type=int_in(1), help="episodes per device per call")

    se = sub.add_parser("sensitivity", help="Morris or Sobol sensitivity of a study's answers, and the "
                                            "recommendation's stability",
                        description="Sample a config's factors (method parameters and nuisance assumptions) with "
                                    "SALib, run every point as one batch with common random numbers, and write "
                                    "sensitivity.md, sensitivity.png, sensitivity.json and points.csv into --out.")
    se.add_argument("config", help="sensitivity config (TOML); built-in ones are in experiments/sensitivity/")
    se.add_argument("--out", help="output folder (default results/sensitivity/STUDY)")
    se.add_argument("--episodes", type=int_in(1), help="episodes per cell and point (default: the config's)")
    se.add_argument("--samples", type=int_in(1),
                    help="Morris trajectories or Sobol base samples (default: the config's)")
    se.add_argument("--backend", type=backend_name(), help="auto or a backend name (default: the config's)")
    se.add_argument("--batch-size", type=int_in(1), help="episodes per device per call")

    va = sub.add_parser("validate", help="calibrate on cheap inputs, predict, and check the paper's claims",
                        description="The protocol of README's 'How far to trust a prediction': calibrate on "
                                    "the policy alone and teleoperation (experiments/calibrations/STUDY.toml), "
                                    "predict every shared-autonomy condition on an unseen seed, and write the "
                                    "paper's claims with predicted values, intervals and verdicts (validation.md).")
    va.add_argument("study", help="a study with claims: libero-distance-human or libero-pro-human")
    va.add_argument("--episodes", type=int_in(1), help="prediction episodes per cell (default: the study's)")
    va.add_argument("--seed", type=int_in(0), default=0, help="prediction seed (must differ from the calibration's)")
    va.add_argument("--calibration", metavar="FILE", help="reuse a calibration.json instead of calibrating")
    va.add_argument("--calibration-episodes", type=int_in(1), help="calibration episodes per cell and candidate")
    va.add_argument("--generations", type=int_in(1), help="CMA-ES generations (default: the config's)")
    va.add_argument("--out", help="output folder (default results/validate/STUDY)")
    va.add_argument("--backend", default="auto", type=backend_name(), help="auto or a backend name")
    va.add_argument("--batch-size", type=int_in(1), help="episodes per device per call")
    va.add_argument("--quiet", action="store_true", help="no progress display")

    rp = sub.add_parser("report", help="statistics, plots and a pre-screening recommendation for results",
                        description="Write report.md with PNGs (parameter curves, heatmaps, Pareto front, "
                                    "per-operator-type breakdown) and the recommendation for an intervention "
                                    "budget, from a run's or a sweep's results folder.")
    rp.add_argument("results", help="a results folder (episodes.csv) or a sweep store")
    rp.add_argument("--calibration", metavar="FILE",
                    help="check that the results were made with this calibration.json (refused otherwise)")
    rp.add_argument("--budget", type=float_in(0.0, 1.0),
                    help="intervention-rate budget for the recommendation (fraction of steps; default: the "
                         "one the results were made with, else 0.3)")

    t = sub.add_parser("train-policy", help="behaviour-clone the learned policy stand-in from expert demos",
                       description="Collect expert demos in the training layout and fit the chunked MLP "
                                   "policy; writes saps_mjx/weights/SCENE_bc.msgpack (or --out).")
    t.add_argument("--scene", default="pick")
    t.add_argument("--demos", type=int_in(1), help="demonstration episodes (default: the scene's, "
                                                   "saps_mjx.training.SCENE_DEFAULTS)")
    t.add_argument("--steps", type=int_in(1), help="optimiser steps (default: the scene's)")
    t.add_argument("--seed", type=int_in(0), default=0)
    t.add_argument("--out", help="weights file to write (default: the shipped one)")
    return p




def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    try:
        import_user_modules(argv)
        args = build_parser().parse_args(argv)
        args.method_params = method_params(args)
        from saps_mjx.backends import xla_cache
        xla_cache.enable()  # and keeps MJX programs: a second run of a study compiles in 1-3 s
        return COMMANDS[args.command](args, argv)
    except CLIError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # validation errors from configs, scenes, models
        print(f"{PROG}: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a sweep says what it kept (commands.cmd_sweep)
        print(f"{PROG}: interrupted; no results were written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
