"""``saps-mjx schema KIND``: the JSON Schema of a config file, for editors that check TOML as it is typed."""

from __future__ import annotations

import json

from saps_mjx.cli.common import CLIError

NAME = "schema"
KINDS = ("sweep", "calibration", "sensitivity")


def add_parser(sub) -> None:
    p = sub.add_parser("schema", help="the JSON Schema of a sweep, calibration or sensitivity config",
                       description="Print (or write to --out) the JSON Schema of a config file: every field, "
                                   "its type, range, default and description. Point a TOML editor's schema "
                                   "setting at it (e.g. taplo's `#:schema FILE` first line).")
    p.add_argument("kind", choices=KINDS, help="which config")
    p.add_argument("--out", metavar="FILE", help="write it here instead of printing it")
    p.add_argument("--overwrite", action="store_true", help="replace --out where it holds other text (default: refuse)")


def run(args, argv) -> int:
    from saps_mjx.io.config_schema import json_schema
    from saps_mjx.io.files import atomic_write_bytes

    text = json.dumps(json_schema(args.kind), indent=2) + "\n"
    if args.out is None:
        print(text, end="")
        return 0
    import pathlib

    try:
        there = pathlib.Path(args.out).read_bytes() if pathlib.Path(args.out).is_file() else None
    except OSError:
        there = None
    if there is not None and there != text.encode() and not args.overwrite:
        raise CLIError(f"--out: {args.out} holds other text already; pass --overwrite to replace it, or name "
                       f"another file")
    if there == text.encode():
        return 0  # the same schema is there: nothing to write
    try:
        atomic_write_bytes(args.out, text.encode())
    except OSError as exc:
        raise CLIError(f"--out: cannot write {args.out!r} ({exc.strerror or exc})") from None
    return 0
