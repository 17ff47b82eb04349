"""The ``saps-mjx`` command line: the entry point and the parser, one module per command.

Each command is a module of this package with ``NAME``, ``add_parser(sub)`` and ``run(args, argv) ->
exit status``; what they share (one-line errors, argument types, the manifest) is in
:mod:`saps_mjx.cli.common`. Method-parameter options (``--k``, ``--eps``, ``--alpha``, and any
parameter a user's method declares) are generated from the method registry; ``saps-mjx --import
my_rules.py ...`` imports a user's module (which may register methods, policies, scenes...) before
the arguments are parsed.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import importlib.util
import os
import pathlib
import sys
import traceback

import saps_mjx
from saps_mjx.cli import (
    bench,
    calibrate,
    listing,
    pilot,
    probe,
    render,
    report,
    run,
    schema,
    screen,
    sensitivity,
    sweep,
    train_policy,
    validate,
)
from saps_mjx.cli.common import PROG, CLIError, Parser, callback_error, method_params
from saps_mjx.core.errors import UserError
from saps_mjx.core.faults import EpisodeFault

# In the order ``saps-mjx --help`` lists them.
COMMAND_MODULES = (run, listing, bench, render, pilot, sweep, screen, probe, calibrate, sensitivity, validate, report,
                   schema, train_policy)
COMMANDS = {m.NAME: m.run for m in COMMAND_MODULES}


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


def build_parser() -> Parser:
    p = Parser(prog=PROG, description="Pre-screen shared-autonomy arbitration methods with synthetic "
                                      "operators in batched MuJoCo / MJX simulation.")
    p.add_argument("--import", dest="imports", action="append", metavar="MODULE_OR_FILE",
                   help="import a Python module or .py file first (e.g. one that calls register_method)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in COMMAND_MODULES:
        module.add_parser(sub)
    return p


# The commands that keep what they finished in their output folder, so that running them again
# resumes; every other command writes its folder whole at the end, or not at all.
RESUMABLE = {"sweep", "calibrate", "sensitivity", "validate"}


def kept_on_failure(command: str | None) -> str:
    """What a failed or interrupted ``command`` left, in words for its last line."""
    if command in RESUMABLE:
        return "what was finished is kept: run the same command again to resume"
    return "nothing was written: run the same command again"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    saps_mjx.use_deterministic_gpu_kernels()  # before a user's module or a command starts JAX
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    command = None
    try:
        import_user_modules(argv)
        args = build_parser().parse_args(argv)
        command = args.command
        args.method_params = method_params(args)
        from saps_mjx.backends import xla_cache
        xla_cache.enable()  # and keeps MJX programs: a second run of a study compiles in 1-3 s
        with contextlib.ExitStack() as claims:  # the output folders this command holds (cli.common.claim_out)
            args.claims = claims
            return COMMANDS[args.command](args, argv)
    except UserError as exc:  # bad input (CLIError included): its one line
        print(f"{PROG}: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except EpisodeFault as exc:  # a user's policy failed in an episode: what, and where
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:  # a user's host policy failed inside a jitted step: its own message
        reason = callback_error(exc)
        if reason is None:
            raise
        print(f"{PROG}: error: {reason}", file=sys.stderr)
        return 1
    except RecursionError:  # a value nested deeper than any check could see (configs are checked first)
        print(f"{PROG}: error: an input is nested too deeply to read", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, an unreadable file: said in one line (every write is atomic)
        from saps_mjx.store.chunk_store import NO_SPACE

        where = f" ({exc.filename})" if exc.filename else ""
        if exc.errno in NO_SPACE:
            print(f"{PROG}: error: the filesystem is full ({os.strerror(exc.errno)}{where}); "
                  f"{kept_on_failure(command)} once space is freed", file=sys.stderr)
            return 1
        if exc.errno in (errno.EACCES, errno.EPERM, errno.ENAMETOOLONG, errno.EROFS):
            print(f"{PROG}: error: {os.strerror(exc.errno)}{where}; {kept_on_failure(command)}", file=sys.stderr)
            return 1
        raise
    except KeyboardInterrupt:  # a sweep says what it kept (cli.sweep)
        print(f"{PROG}: interrupted; {kept_on_failure(command)}", file=sys.stderr)
        return 130
    except Exception:  # not the input: a bug of saps-mjx, shown whole
        traceback.print_exc()
        print(f"{PROG}: internal error: this is a bug of saps-mjx, not of your input; please report it with the "
              f"command and the traceback above ({kept_on_failure(command)})", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
