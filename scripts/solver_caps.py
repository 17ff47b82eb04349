"""What lower solver caps would do to a study's answers, measured on the C engine.

MJX pays its solver's caps in full at large batches (a vmapped while-loop runs its batch's maximum
Newton iterations; a vmapped line search runs all its iterations), so lower caps are the obvious
lever for GPU speed. Before anyone lowers them, this runs the same study under the scene's options
and under each cap and compares the episodes pair by pair (same seed, variant, episode: common random
numbers): success by exact McNemar, time and path by Wilcoxon signed-rank, per method. The C engine
stops early where it converges, so a cap changes only the steps that needed more; MJX's line-search
iterations each try more points than the C engine's, so a line-search cap is a lower bound there.

    python scripts/solver_caps.py [--study libero-distance-proxy] [--episodes 40] \\
        [--cap ls_iterations=4] [--cap iterations=4] [--out DIR]
"""

import argparse
import json
import pathlib
import sys
import time

from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import run_study
from saps_mjx.statistics.comparisons import paired_comparison
from saps_mjx.statistics.rows import group_rows, index_episodes
from saps_mjx.scenes import get_scene
from saps_mjx.core.run_settings import RunSettings

CAPS = ("iterations", "ls_iterations")


def parse_cap(text: str) -> dict:
    field, _, value = text.partition("=")
    if field not in CAPS or not value.isdigit() or int(value) < 1:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(CAPS)} = a positive integer, got {text!r}")
    return {field: int(value)}


def run_with(study, options: dict) -> tuple[list[dict], float]:
    """The study's rows on the C engine with the scene's model options changed (then restored)."""
    opt = get_scene(study.scene).model.opt
    before = {f: getattr(opt, f) for f in options}
    try:
        for f, v in options.items():
            setattr(opt, f, v)
        t0 = time.perf_counter()
        rows, _ = run_study(study, RunSettings(backend="mujoco"))
        return rows, time.perf_counter() - t0
    finally:
        for f, v in before.items():
            setattr(opt, f, v)


def compare(rows: list[dict], base: list[dict]) -> list[dict]:
    """Per method: the capped episodes against the scene's, paired."""
    by_method = group_rows(rows, lambda r: r["method"])
    base_by_method = group_rows(base, lambda r: r["method"])
    out = []
    for method, method_rows in by_method.items():
        c = paired_comparison(index_episodes(method_rows, method), index_episodes(base_by_method[method], method))
        out.append({"method": method, "n_pairs": c["n_pairs"], "success_scene": round(c["baseline_success_rate"], 4),
                    "success_capped": round(c["success_rate"], 4), "success_diff": round(c["success_diff"], 4),
                    "flips": c["mcnemar_b"] + c["mcnemar_c"], "success_p": round(c["success_p"], 4),
                    "time_median_diff_s": c["time_median_diff"], "time_p": c["time_p"],
                    "path_median_diff_m": c["path_median_diff"], "path_p": c["path_p"]})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="libero-distance-proxy")
    ap.add_argument("--episodes", type=int, default=40, help="episodes per (variant, method) cell")
    ap.add_argument("--cap", action="append", type=parse_cap, help="FIELD=N, one option set per flag")
    ap.add_argument("--out", type=pathlib.Path)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        raise SystemExit(f"--episodes: must be a positive integer, got {args.episodes}")
    study = get_study(args.study).replace(episodes=args.episodes)
    caps = args.cap or [{"ls_iterations": 4}, {"iterations": 4}]
    opt = get_scene(study.scene).model.opt
    base, base_s = run_with(study, {})
    result = {"study": study.name, "episodes_per_cell": args.episodes, "backend": "mujoco",
              "scene_options": {f: int(getattr(opt, f)) for f in CAPS}, "scene_wall_s": round(base_s, 1), "caps": []}
    for cap in caps:
        rows, wall = run_with(study, cap)
        result["caps"].append({"options": cap, "wall_s": round(wall, 1), "methods": compare(rows, base)})
    for entry in result["caps"]:
        print(f"\n{entry['options']} against the scene's {result['scene_options']} ({study.name}, "
              f"{args.episodes} episodes per cell, C engine)")
        print("| method | pairs | success scene -> capped | flips | McNemar p | time median diff s | path median diff m |")
        print("|---|---|---|---|---|---|---|")
        for m in entry["methods"]:
            print(f"| {m['method']} | {m['n_pairs']} | {m['success_scene']:.3f} -> {m['success_capped']:.3f} | "
                  f"{m['flips']} | {m['success_p']:.3g} | {m['time_median_diff_s']:+.3f} | {m['path_median_diff_m']:+.4f} |")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "solver_caps.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    sys.exit(main())
