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


def run(args, argv) -> int:
    from saps_mjx.config_schema import json_schema
    from saps_mjx.files import atomic_write_bytes

    text = json.dumps(json_schema(args.kind), indent=2) + "\n"
    if args.out is None:
        print(text, end="")
        return 0
    try:
        atomic_write_bytes(args.out, text.encode())
    except OSError as exc:
        raise CLIError(f"--out: cannot write {args.out!r} ({exc.strerror or exc})") from None
    return 0
