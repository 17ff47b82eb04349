"""The proxy check: one study on the project's ``libero-pro`` scene and on the real
LIBERO-PRO tasks (``libero-pro-real``, host backend), side by side per task and method.

The study is ``libero-pro-human`` (the paper's paired methods, the human operator sampled from the
paper's pilots, the scripted stand-in) with its scene swapped; ``--time-limit-scale`` overrides its
3x limits (the real tasks step about 30 times slower). Writes ``proxy.md`` (the table and what
agrees) and both scenes' episode rows. Needs the libero extra and ``LIBERO_CONFIG_PATH``::

    LIBERO_CONFIG_PATH=$(mktemp -d) python -m saps_mjx.experiments.proxy.proxy_check --episodes 2 --workers 2 \\
        --variants task_choco,swap_juice --out experiments/proxy
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import numpy as np

from saps_mjx.experiments import get_study
from saps_mjx.statistics.summaries import summarize
from saps_mjx.core.run_settings import RunSettings

SCENES = ("libero-pro", "libero-pro-real")
MEANS = ("intervention_rate", "completion_time_s")


def run_scene(study, scene: str, n_workers: int) -> tuple[list[dict], float]:
    """The study's rows on ``scene`` (the real one on the host backend) and the wall time."""
    from saps_mjx.rollout.run import run_study

    t0 = time.perf_counter()
    if scene != "libero-pro-real":
        return run_study(study.replace(scene=scene))[0], time.perf_counter() - t0
    from saps_mjx.backends.host_backend import HostBackend
    from saps_mjx.scenes import get_scene

    backend = HostBackend(get_scene(scene), n_workers=n_workers)
    try:
        rows = run_study(study.replace(scene=scene), settings=RunSettings(backend=backend))[0]
    finally:
        backend.close()
    return rows, time.perf_counter() - t0


def cell_summaries(rows: list[dict]) -> dict[tuple, dict]:
    """(variant, method) -> success with its Wilson interval, mean intervention and time with bootstrap ones."""
    return {(s["variant"], s["method"]): s for s in summarize(rows, ("variant", "method"), means=MEANS, n_boot=1000)}


def fmt_cell(s: dict | None) -> str:
    if s is None:
        return "-"
    ci = lambda f, d: f"{s[f]:.{d}f} [{s[f + '_ci_low']:.{d}f}, {s[f + '_ci_high']:.{d}f}]"
    succ = f"{s['successes']}/{s['episodes']} [{s['success_ci_low']:.2f}, {s['success_ci_high']:.2f}]"
    return f"{succ} | {ci('intervention_rate', 2)} | {ci('completion_time_s', 1)}"


def kendall_tau(a: list[float], b: list[float]) -> float:
    """Kendall's tau-b of two score lists (NaN when either is constant)."""
    pairs = [(np.sign(a[i] - a[j]), np.sign(b[i] - b[j])) for i in range(len(a)) for j in range(i + 1, len(a))]
    concordant = sum(x * y for x, y in pairs)
    n_a, n_b = sum(x != 0 for x, _ in pairs), sum(y != 0 for _, y in pairs)
    return concordant / np.sqrt(n_a * n_b) if n_a and n_b else float("nan")


def agreement(proxy: dict, real: dict, variants, methods) -> list[dict]:
    """Per task: each scene's best method, the rank agreement of success rates, and each method's effect
    (success difference against policy-only) on both."""
    out = []
    for v in variants:
        p = [proxy[(v, m)]["success_rate"] for m in methods]
        r = [real[(v, m)]["success_rate"] for m in methods]
        best = lambda rates: methods[int(np.argmax(rates))] if max(rates) > 0 else "none succeeds"
        out.append({"variant": v, "best_proxy": best(p), "best_real": best(r),
                    "tau": kendall_tau(p, r),
                    "effects": {m: (p[i] - p[0], r[i] - r[0]) for i, m in enumerate(methods) if i}})
    return out


def report(proxy_rows, real_rows, study, walls=None) -> str:
    proxy, real = cell_summaries(proxy_rows), cell_summaries(real_rows)
    variants = list(dict.fromkeys(r["variant"] for r in real_rows))
    methods = list(dict.fromkeys(r["method"] for r in real_rows))
    header = (f"Study `{study.name}` ({study.operator} operator, population {study.population}, "
              f"{study.policy} stand-in), {study.episodes} episodes per cell, time limit x{study.time_limit_scale:g}, "
              f"seed {study.seed}." + (f" Wall: proxy {walls[0]:.0f} s, real {walls[1]:.0f} s." if walls else ""))
    real_steps = sum(int(float(r.get("steps", 0))) for r in real_rows)
    if walls and real_steps:
        header += f" Real env steps: {real_steps} ({real_steps / walls[1]:.1f} per second of wall, compile included)."
    lines = [header, "",
             ("proxy: the project's libero-pro scene (C engine); real: libero-pro-real (LIBERO itself, host backend). "
              "Success: successes/n [Wilson 95%]; intervention rate and completion time: mean [bootstrap 95%]."), ""]
    for v in variants:
        lines += [f"### {v}", "", "| method | " + " | ".join(f"{s} success | {s} intervention | {s} time s"
                                                         for s in ("proxy", "real")) + " |", "|---" * 7 + "|"]
        lines += [f"| {m} | {fmt_cell(proxy.get((v, m)))} | {fmt_cell(real.get((v, m)))} |" for m in methods]
        lines.append("")
    lines += ["### Agreement", "", "| task | best (proxy) | best (real) | Kendall tau of success | "
              + " | ".join(f"{m} - policy (proxy / real)" for m in methods[1:]) + " |",
              "|---|---|---|---|" + "---|" * (len(methods) - 1)]
    for a in agreement(proxy, real, variants, methods):
        effects = " | ".join(f"{p:+.2f} / {r:+.2f}" for p, r in a["effects"].values())
        lines.append(f"| {a['variant']} | {a['best_proxy']} | {a['best_real']} | {a['tau']:.2f} | {effects} |")
    pooled_p = summarize(proxy_rows, ("method",), means=MEANS)
    pooled_r = summarize(real_rows, ("method",), means=MEANS)
    lines += ["", "Pooled over these tasks (success rate, proxy / real): "
              + ", ".join(f"{p['method']} {p['success_rate']:.2f} / {r['success_rate']:.2f}"
                          for p, r in zip(pooled_p, pooled_r)) + "."]
    return "\n".join(lines) + "\n"


def read_rows(path: str) -> list[dict]:
    """Episode rows written by :func:`write_rows`, with the fields the table reads as numbers again."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["success"] = r["success"] == "True"
        r.update({m: float(r[m]) for m in MEANS})
    return rows


def write_rows(path: str, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--variants", default="", help="comma-separated; default the study's ten perturbed tasks")
    ap.add_argument("--time-limit-scale", type=float, default=None, help="default the study's own")
    ap.add_argument("--workers", type=int, default=2, help="LIBERO worker processes")
    ap.add_argument("--out", default=os.path.dirname(__file__))
    ap.add_argument("--from-csv", action="store_true", help="only redo table.md from the episode rows in --out")
    args = ap.parse_args(argv)
    study = get_study("libero-pro-human").replace(episodes=args.episodes)
    if args.variants:
        study = study.replace(variants=tuple(args.variants.split(",")))
    if args.time_limit_scale is not None:
        study = study.replace(time_limit_scale=args.time_limit_scale)
    paths = [os.path.join(args.out, f"{s}_episodes.csv") for s in ("proxy", "real")]
    if args.from_csv:
        (proxy_rows, real_rows), walls = [read_rows(p) for p in paths], None
    else:
        (proxy_rows, proxy_s), (real_rows, real_s) = (run_scene(study, s, args.workers) for s in SCENES)
        for path, rows in zip(paths, (proxy_rows, real_rows)):
            write_rows(path, rows)
        walls = (proxy_s, real_s)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(report(proxy_rows, real_rows, study, walls))


if __name__ == "__main__":
    main()
