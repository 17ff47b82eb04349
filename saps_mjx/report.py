"""Run report: summary.csv, a success-vs-distance plot and report.md, all written atomically.

The plot uses matplotlib's object API on an Agg canvas (no pyplot), so it never touches the
process-wide backend or needs a display, and is rendered to bytes before anything is written.
"""

from __future__ import annotations

import io as _bytesio
import math
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from rich.table import Table

from saps_mjx import files, stats

SUMMARY_CSV = "summary.csv"
PLOT_PNG = "success_vs_distance.png"
REPORT_MD = "report.md"

# summary.csv leads with what a reader looks at first; every other summary key follows.
LEAD_COLUMNS = [
    "scene", "variant", "distance_m", "method", "episodes", "success_rate", "success_ci_low",
    "success_ci_high", "intervention_rate", "completion_time_s", "ee_path_m",
]


# ---------------------------------------------------------------- formatting helpers


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def fmt_p(p: float) -> str:
    """p-value as ``3.9e-02``; ``n/a`` when undefined."""
    return f"{p:.1e}" if _finite(p) else "n/a"


def fmt_num(x: float, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if _finite(x) else "n/a"


def fmt_pct(x: float) -> str:
    return f"{100 * x:.1f}%" if _finite(x) else "n/a"


def fmt_success(s: dict) -> str:
    """``85.0% [62.1, 96.8]``: success rate with its Wilson interval, in percent."""
    lo, hi = s["success_ci_low"], s["success_ci_high"]
    ci = f"[{100 * lo:.1f}, {100 * hi:.1f}]" if _finite(lo) and _finite(hi) else "[n/a]"
    return f"{fmt_pct(s['success_rate'])} {ci}"


def _md_cell(x: Any) -> str:
    # A "|" in a method or variant name would otherwise split the markdown cell.
    return str(x).replace("|", "\\|")


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(_md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _unique(values) -> list:
    return list(dict.fromkeys(values))


# ---------------------------------------------------------------- tables


def _summary_cells(s: dict) -> list[str]:
    return [
        fmt_success(s),
        fmt_pct(s["intervention_rate"]),
        fmt_num(s["completion_time_s"]),
        fmt_num(s["ee_path_m"], 3),
    ]


def summary_markdown(summary: list[dict]) -> str:
    header = ["scene", "variant", "distance (m)", "method", "episodes", "success [95% CI]",
              "intervention", "time (s)", "path (m)", "diverged"]
    rows = [
        [s["scene"], s["variant"], fmt_num(s["distance_m"], 3), s["method"], s["episodes"],
         *_summary_cells(s), s["diverged"]]
        for s in summary
    ]
    return md_table(header, rows)


def pooled_markdown(pooled: list[dict]) -> str:
    header = ["scene", "method", "episodes", "success [95% CI]", "intervention", "time (s)",
              "path (m)", "diverged"]
    rows = [[s["scene"], s["method"], s["episodes"], *_summary_cells(s), s["diverged"]] for s in pooled]
    return md_table(header, rows)


def tests_markdown(tests: list[dict]) -> str:
    header = ["scene", "method", "pairs", "success", "baseline", "Δ success", "b / c",
              "McNemar p", "McNemar p (better)", "Δ median time (s)", "time Wilcoxon p",
              "variant Wilcoxon p (better)", "note"]
    rows = [
        [t["scene"], t["method"], t["n_pairs"], fmt_pct(t["success_rate"]),
         f"{fmt_pct(t['baseline_success_rate'])} ({t['baseline']})",
         f"{100 * t['success_diff']:+.1f} pp" if _finite(t["success_diff"]) else "n/a",
         f"{t['mcnemar_b']} / {t['mcnemar_c']}", fmt_p(t["mcnemar_p"]), fmt_p(t["mcnemar_p_greater"]),
         fmt_num(t["time_median_diff_s"]), fmt_p(t["time_wilcoxon_p"]),
         fmt_p(t["variant_wilcoxon_p_greater"]), t["note"]]
        for t in tests
    ]
    return md_table(header, rows)


def trends_markdown(trends: list[dict]) -> str:
    header = ["scene", "method", "variants", "Pearson r", "p (two-sided)"]
    rows = [[t["scene"], t["method"], t["n_variants"], fmt_num(t["r"], 3), fmt_p(t["p"])] for t in trends]
    return md_table(header, rows)


def format_summary_table(summary: list[dict]) -> Table:
    """A rich table of the per-variant summary for the terminal.

    A scene column is added only when the summary spans several scenes.
    """
    several_scenes = len(_unique(s["scene"] for s in summary)) > 1
    table = Table(title="success by variant")
    if several_scenes:
        table.add_column("scene")
    table.add_column("variant")
    table.add_column("distance (m)", justify="right")
    table.add_column("method")
    table.add_column("success [95% CI]", justify="right")
    table.add_column("intervention", justify="right")
    table.add_column("time (s)", justify="right")
    table.add_column("path (m)", justify="right")
    for s in summary:
        cells = [str(s["variant"]), fmt_num(s["distance_m"], 3), str(s["method"]), *_summary_cells(s)]
        table.add_row(*([str(s["scene"])] if several_scenes else []), *cells)
    return table


# ---------------------------------------------------------------- plot


def _curve(summary: list[dict], scene: str, method: str) -> tuple[list[float], list[float], list[float], list[float]]:
    """(distance, rate, lower err, upper err) for one method, pooling variants of equal distance.

    Several variants may share a distance (different directions); pooling their episodes gives
    one point per distance instead of a zig-zag line.
    """
    counts: dict[float, list[int]] = {}
    for s in summary:
        if s["scene"] == scene and s["method"] == method and _finite(s["distance_m"]):
            c = counts.setdefault(float(s["distance_m"]), [0, 0])
            c[0] += s["successes"]
            c[1] += s["episodes"]
    xs, ys, lo, hi = [], [], [], []
    for d in sorted(counts):
        k, n = counts[d]
        low, high = stats.wilson_interval(k, n)
        xs.append(d)
        ys.append(k / n)
        lo.append(k / n - low)
        hi.append(high - k / n)
    return xs, ys, lo, hi


def plot_success_vs_distance(summary: list[dict]) -> bytes:
    """PNG bytes: success rate vs perturbation distance, one line per method, one panel per scene."""
    scenes = _unique(s["scene"] for s in summary) or ["(no episodes)"]
    methods = _unique(s["method"] for s in summary)
    fig = Figure(figsize=(5.5 * len(scenes), 4.2), dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(scenes), sharey=True, squeeze=False)[0]
    distances = sorted({float(s["distance_m"]) for s in summary if _finite(s["distance_m"])})
    gaps = [b - a for a, b in zip(distances, distances[1:])]
    # Shift methods sideways a little so their error bars do not sit on top of each other.
    dodge = 0.12 * min(gaps) / max(len(methods), 1) if gaps else 0.0
    for ax, scene in zip(axes, scenes):
        for i, method in enumerate(methods):
            xs, ys, lo, hi = _curve(summary, scene, method)
            if not xs:
                continue
            shift = dodge * (i - (len(methods) - 1) / 2)
            ax.errorbar([x + shift for x in xs], ys, yerr=[lo, hi], marker="o", ms=4, capsize=3,
                        lw=1.5, label=method)
        ax.set_title(scene)
        ax.set_xlabel("perturbation distance (m)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(True, alpha=0.3)
        if methods:
            ax.legend(fontsize="small", title="method")
    axes[0].set_ylabel("success rate (Wilson 95% CI)")
    buf = _bytesio.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# ---------------------------------------------------------------- report


def _run_description(manifest: dict, summary: list[dict], n_rows: int) -> str:
    scenes = _unique(s["scene"] for s in summary)
    methods = _unique(s["method"] for s in summary)
    variants = _unique(s["variant"] for s in summary)
    # Fall back to what the data shows when the manifest does not say.
    episodes = manifest.get("episodes", max((s["episodes"] for s in summary), default=0))
    wall, compile_s = manifest.get("wall_s"), manifest.get("compile_s")
    timing = f"wall time {fmt_num(wall, 1)} s" if _finite(wall) else "wall time not recorded"
    if _finite(compile_s):
        timing += f" (of which {fmt_num(compile_s, 1)} s compiling)"
    return (
        f"Study **{manifest.get('study', 'unnamed')}** on scene{'s' if len(scenes) != 1 else ''} "
        f"{', '.join(f'`{s}`' for s in scenes) or '(none)'}: {len(methods)} method(s) "
        f"({', '.join(map(str, methods))}) × {len(variants)} variant(s), {episodes} episodes per cell, "
        f"{n_rows} episodes in total. Seed {manifest.get('seed', 'n/a')}, backend "
        f"`{manifest.get('backend', 'unknown')}` on {manifest.get('device', 'unknown device')}; {timing}."
    )


HOW_TO_READ = (
    "**How to read this.** Episodes with the same scene, variant and episode index share their "
    "initial state and operator noise, so every method is compared with policy-only on the same "
    "episodes. McNemar uses only the discordant pairs (b: method succeeded where policy-only "
    "failed; c: the reverse); \"(better)\" columns are one-sided tests that the method beats "
    "policy-only, as is the Wilcoxon test over per-variant success rates. Δ median time is method "
    "minus policy-only (negative = faster). Intervals are Wilson 95% intervals; p-values are not "
    "corrected for multiple comparisons."
)


def chain_section(rows: list[dict]) -> list[str]:
    """The paper's CALVIN long-horizon table, when the episodes include five-subtask chains."""
    from saps_mjx.chains import N_POSITIONS, chain_table, format_chain_table

    chains = [r for r in rows if int(r.get("n_stages", 1)) == N_POSITIONS]
    if not chains:
        return []
    return ["## Long-horizon chains (CALVIN columns)", format_chain_table(chain_table(chains)),
            "ST-SR: subtasks succeeded / attempted; Mean/5: subtasks completed per chain; ST-k: chains "
            "that completed at least k subtasks; EE path and timesteps per attempted subtask."]


def render_markdown(manifest: dict, summary: list[dict], pooled: list[dict], tests: list[dict],
                    trends: list[dict], n_rows: int, rows: list[dict] | None = None) -> str:
    """The full text of report.md."""
    parts = [
        f"# SAPS-MJX report: {manifest.get('study', 'unnamed')}",
        _run_description(manifest, summary, n_rows),
        "## Success by variant",
        summary_markdown(summary),
        "## Pooled over variants",
        pooled_markdown(pooled),
        *chain_section(rows or []),
        "## Paired tests vs policy-only",
        tests_markdown(tests) if tests else "_No paired tests: no policy-only baseline in these episodes._",
        "## Success vs perturbation distance",
        trends_markdown(trends),
        f"![success vs distance]({PLOT_PNG})",
        HOW_TO_READ,
    ]
    return "\n\n".join(parts) + "\n"


def write_report(out_dir, rows: list[dict], manifest: dict) -> dict:
    """Write summary.csv, success_vs_distance.png and report.md into ``out_dir``.

    Returns ``{"summary", "pooled", "tests", "trends", "files"}`` for the CLI to print.
    """
    out = files.check_writable_dir(out_dir)
    summary = stats.summarize(rows)
    pooled = stats.summarize_methods(rows)
    tests = stats.paired_tests(rows, baseline="policy")
    trends = [
        stats.distance_trend(summary, method, scene=scene)
        for scene in _unique(s["scene"] for s in summary)
        for method in _unique(s["method"] for s in summary if s["scene"] == scene)
    ]

    columns = LEAD_COLUMNS + [c for c in (summary[0] if summary else {}) if c not in LEAD_COLUMNS]
    paths = [out / SUMMARY_CSV, out / PLOT_PNG, out / REPORT_MD]
    files.write_csv(paths[0], summary, columns=columns)
    files.atomic_write_bytes(paths[1], plot_success_vs_distance(summary))
    # Last, so the markdown never links to an image that is not there yet.
    files.atomic_write_text(paths[2], render_markdown(manifest, summary, pooled, tests, trends, len(rows), rows))
    return {"summary": summary, "pooled": pooled, "tests": tests, "trends": trends,
            "files": [str(p) for p in paths]}
