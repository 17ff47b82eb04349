"""Two backends' runs of the same study and seed, compared episode by episode.

    python scripts/paired_check.py RESULTS_A RESULTS_B [--out check.json]

Each argument is a results folder (or its episodes.csv) of ``saps-mjx run`` with the same study,
seed and episodes. Printed per method: episodes, success of each, the discordant pairs (A succeeded
and B failed, and the reverse), the exact McNemar p-value of those flips, and the largest difference
of each continuous metric over the episodes both completed identically; then how many rows are equal
in every column. A backend whose physics differs only at rounding level shows few flips and no
significant McNemar test; a wrong one shows either.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import pandas as pd

from saps_mjx.statistics.significance import mcnemar_exact

KEY = ["variant", "method", "episode", "seed"]
CONTINUOUS = ["completion_time_s", "intervention_rate", "ee_path_m", "mean_alpha", "steps"]


def episodes(path: str) -> pd.DataFrame:
    p = pathlib.Path(path)
    return pd.read_csv(p / "episodes.csv" if p.is_dir() else p)


def compare(a: pd.DataFrame, b: pd.DataFrame) -> dict:
    """Per method: success of both, flips, McNemar, largest metric differences; and equal rows."""
    if len(a) != len(b):
        raise ValueError(f"episodes: {len(a)} rows against {len(b)}; run the same study, seed and episodes")
    both = a.merge(b, on=KEY, suffixes=("_a", "_b"), validate="one_to_one")
    if len(both) != len(a):
        raise ValueError("episodes: the two runs do not hold the same (variant, method, episode, seed) rows")
    methods = {}
    for method, rows in both.groupby("method", sort=False):
        a_only = int(((rows.success_a == 1) & (rows.success_b == 0)).sum())
        b_only = int(((rows.success_a == 0) & (rows.success_b == 1)).sum())
        agree = rows[rows.success_a == rows.success_b]
        methods[method] = {
            "episodes": len(rows), "success_a": float(rows.success_a.mean()), "success_b": float(rows.success_b.mean()),
            "a_only": a_only, "b_only": b_only, "mcnemar_p": mcnemar_exact(a_only, b_only)[0],
            "diverged_a": int(rows.diverged_a.sum()), "diverged_b": int(rows.diverged_b.sum()),
            "max_abs_diff": {m: float((agree[f"{m}_a"] - agree[f"{m}_b"]).abs().max()) for m in CONTINUOUS},
        }
    columns = [c for c in a.columns if c not in KEY]
    equal = (both[[f"{c}_a" for c in columns]].to_numpy() == both[[f"{c}_b" for c in columns]].to_numpy()).all(axis=1)
    return {"methods": methods, "rows": len(both), "rows_equal": int(equal.sum())}


def table(check: dict) -> str:
    lines = ["| method | episodes | success A | success B | A only | B only | McNemar p | diverged A/B | "
             "max |d| time s | max |d| path m |", "|---|---|---|---|---|---|---|---|---|---|"]
    for method, m in check["methods"].items():
        d = m["max_abs_diff"]
        lines.append(f"| {method} | {m['episodes']} | {m['success_a']:.1%} | {m['success_b']:.1%} | {m['a_only']} | "
                     f"{m['b_only']} | {m['mcnemar_p']:.3g} | {m['diverged_a']}/{m['diverged_b']} | "
                     f"{d['completion_time_s']:.3g} | {d['ee_path_m']:.3g} |")
    lines.append(f"\n{check['rows_equal']} of {check['rows']} rows equal in every column.")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a")
    parser.add_argument("b")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    try:
        check = compare(episodes(args.a), episodes(args.b))
    except (OSError, ValueError) as e:
        print(f"paired_check: {e}", file=sys.stderr)
        return 2
    print(table(check))
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(check, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
