"""Episodes/s against slots, from runs of one study at several ``--batch-size`` values.

    python scripts/plot_slots.py RUN_DIR [RUN_DIR ...] --out slots.png [--csv slots.csv] [--title TEXT]
    python scripts/plot_slots.py ROWS.csv --out slots.png

Each RUN_DIR is a results folder of ``saps-mjx run`` (``STEPS=slots bash scripts/gpu_backends.sh``
writes them as ``mjxwarp_slots_N``). Read from each manifest: the slots (``batch_size``), the episodes,
the run's time and its compile time; episodes/s is over the rollout (the run's time less the compile),
as in docs/benchmarks.md. A run that wrote no manifest (it stopped) is left out and named. A ``.csv``
argument holds rows this script wrote before (``--csv``), or the same columns copied from a table.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys


def slots_row(run_dir: pathlib.Path) -> dict | None:
    """One run's slots, episodes and rates, or None where it left no manifest."""
    try:
        manifest = json.loads((run_dir / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    info = manifest.get("run", manifest)
    episodes = int(info.get("episodes_total") or manifest.get("episodes_total") or 0)
    rollout_s = float(info["wall_s"]) - float(info.get("compile_s", 0.0))
    return {"run": run_dir.name, "backend": info.get("backend", ""), "slots": int(info["batch_size"]),
            "episodes": episodes, "wall_s": round(float(info["wall_s"]), 1),
            "compile_s": round(float(info.get("compile_s", 0.0)), 1), "rollout_s": round(rollout_s, 1),
            "episodes_per_s": round(episodes / rollout_s, 1) if rollout_s > 0 else float("nan")}


def csv_rows(path: pathlib.Path) -> list[dict]:
    """Rows kept as CSV (at least ``slots``, ``episodes`` and ``rollout_s``), rates recomputed."""
    rows = []
    for r in csv.DictReader(path.open()):
        slots, episodes, rollout_s = int(r["slots"]), int(r["episodes"]), float(r["rollout_s"])
        rows.append({"run": r.get("run") or path.stem, "backend": r.get("backend", ""), "slots": slots,
                     "episodes": episodes, "wall_s": float(r.get("wall_s") or "nan"),
                     "compile_s": float(r.get("compile_s") or "nan"), "rollout_s": rollout_s,
                     "episodes_per_s": round(episodes / rollout_s, 1)})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, required=True, help="the figure (.png)")
    parser.add_argument("--csv", type=pathlib.Path, help="also the rows as CSV")
    parser.add_argument("--title", default="Episodes/s over the rollout against slots")
    args = parser.parse_args(argv)
    rows = []
    for run in args.runs:
        if run.suffix == ".csv":
            rows.extend(csv_rows(run))
            continue
        row = slots_row(run)
        if row is None:
            print(f"plot_slots: {run} has no manifest (the run stopped); left out", file=sys.stderr)
        else:
            rows.append(row)
    if not rows:
        print("plot_slots: no run had a manifest", file=sys.stderr)
        return 2
    rows.sort(key=lambda r: r["slots"])
    if args.csv:
        with args.csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    slots = [r["slots"] for r in rows]
    rates = [r["episodes_per_s"] for r in rows]
    ax.plot(slots, rates, marker="o")
    for r in rows:
        ax.annotate(f"{r['episodes_per_s']:,.0f}", (r["slots"], r["episodes_per_s"]),
                    textcoords="offset points", xytext=(0, 6), ha="center", fontsize=8)
    ax.set_xscale("log", base=2)
    ax.set_xticks(slots, [f"{s:,}" for s in slots])
    ax.set_xlabel("slots (episodes in flight)")
    ax.set_ylabel("episodes/s over the rollout")
    ax.set_ylim(0, max(rates) * 1.15)
    ax.set_title(args.title, fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    for r in rows:
        print(f"{r['slots']:>7,} slots  {r['episodes']:,} episodes  rollout {r['rollout_s']} s  "
              f"{r['episodes_per_s']:,.1f} episodes/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
