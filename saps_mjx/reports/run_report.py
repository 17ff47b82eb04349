"""A run's report: summary.csv, a success-vs-distance plot and report.md, all written atomically."""

from __future__ import annotations

import re

from matplotlib.figure import Figure
from rich.table import Table

from saps_mjx.io import files
from saps_mjx.reports.answer import answer_markdown
from saps_mjx.reports.figures import (POINTS_STYLE, SUCCESS_LABEL, colours, label_rotation, legend_entries, new_figure,
                                      outside_legend, png_bytes, set_suptitle, set_title, success_points, tally)
from saps_mjx.reports.page import write_html_beside
from saps_mjx.reports.provenance import provenance_markdown
from saps_mjx.reports.tables import (collapsed, fmt_ci_pct, fmt_num, fmt_p, fmt_pct, fmt_signed_pp, md_table,
                                     unique)
from saps_mjx.statistics.chains import N_POSITIONS, chain_table
from saps_mjx.statistics.comparisons import compare_with_baseline
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET, recommend
from saps_mjx.statistics.rows import is_finite
from saps_mjx.statistics.summaries import summarize_arms, summarize_methods, summarize_variants
from saps_mjx.statistics.trends import distance_trends

SUMMARY_CSV = "summary.csv"
PLOT_PNG = "success_vs_distance.png"
REPORT_MD = "report.md"
BASELINE = "policy"  # every method is tested against policy-only, as in the SAPS paper

# summary.csv leads with what a reader looks at first; every other summary key follows.
LEAD_COLUMNS = [
    "scene", "variant", "distance_m", "method", "episodes", "success_rate", "success_ci_low",
    "success_ci_high", "intervention_rate", "completion_time_s", "ee_path_m",
]


# ---------------------------------------------------------------- tables


def _summary_cells(s: dict) -> list[str]:
    return [fmt_ci_pct(s), fmt_pct(s["intervention_rate"]), fmt_num(s["completion_time_s"]),
            fmt_num(s["ee_path_m"], 3)]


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
         f"{fmt_pct(t['baseline_success_rate'])} ({t['baseline']})", fmt_signed_pp(t["success_diff"]),
         f"{t['mcnemar_b']} / {t['mcnemar_c']}", fmt_p(t["success_p"]), fmt_p(t["success_p_greater"]),
         fmt_num(t["time_median_diff"]), fmt_p(t["time_p"]), fmt_p(t["variant_p_greater"]), t["note"]]
        for t in tests
    ]
    return md_table(header, rows)


def trends_markdown(trends: list[dict]) -> str:
    header = ["scene", "method", "variants", "Pearson r", "p (two-sided)", "note"]
    rows = [[t["scene"], t["method"], t["n_variants"], fmt_num(t["pearson_r"], 3), fmt_p(t["pearson_p"]),
             t.get("note", "")] for t in trends]
    return md_table(header, rows)


def format_chain_table(table: list[dict]) -> str:
    """The CALVIN chain columns as markdown, in the paper's column order."""
    header = ["Method", "Chains", "ST-SR", "Mean/5", *(f"ST-{k}" for k in range(1, N_POSITIONS + 1)),
              "EE path (m)", "Timesteps", "Human %"]
    rows = [[t["method"], t["chains"], f"{100 * t['st_sr']:.2f}%", f"{t['mean_completed']:.3f}",
             *(f"{100 * t[f'st_{k}']:.2f}%" for k in range(1, N_POSITIONS + 1)),
             f"{t['ee_path_m']:.3f}", f"{t['timesteps']:.1f}", f"{t['human_pct']:.2f}%"] for t in table]
    return md_table(header, rows)


def chain_section(rows: list[dict]) -> list[str]:
    """The paper's CALVIN long-horizon table, when the episodes include five-subtask chains."""
    chains = [r for r in rows if int(r.get("n_stages", 1)) == N_POSITIONS]
    if not chains:
        return []
    return ["## Long-horizon chains (CALVIN columns)", format_chain_table(chain_table(chains)),
            "ST-SR: subtasks succeeded / attempted; Mean/5: subtasks completed per chain; ST-k: chains "
            "that completed at least k subtasks; EE path and timesteps per attempted subtask."]


def format_summary_table(summary: list[dict]) -> Table:
    """A rich table of the per-variant summary for the terminal.

    A scene column is added only when the summary spans several scenes.
    """
    several_scenes = len(unique(s["scene"] for s in summary)) > 1
    table = Table(title="success by variant")
    if several_scenes:
        table.add_column("scene")
    table.add_column("variant")
    table.add_column("distance (m)", justify="right")
    table.add_column("method")
    for name in ("success [95% CI]", "intervention", "time (s)", "path (m)"):
        table.add_column(name, justify="right")
    for s in summary:
        cells = [str(s["variant"]), fmt_num(s["distance_m"], 3), str(s["method"]), *_summary_cells(s)]
        table.add_row(*([str(s["scene"])] if several_scenes else []), *cells)
    return table


# ---------------------------------------------------------------- plot


PANEL_WIDTH = 5.5  # inches per scene panel at the least (a choice: room for ten distances)
PANEL_HEIGHT = 4.2  # inches (a choice)
BAR_INCHES = 0.16  # width each bar of a per-variant panel gets (a choice: neighbouring whiskers stay apart)
GROUP_SHARE = 0.8  # share of a variant's slot its bars fill; the rest separates variants (a choice)
# Sideways step between methods at one distance, as a share of the distance range (a choice: enough to
# keep error bars apart, small next to the gaps between distances).
DODGE_SHARE = 0.012


def is_distance_series(scene_summary: list[dict]) -> bool:
    """Whether a scene's variants are points along distance: two or more, each at a finite distance
    no other variant has. Variants that share a distance (tasks, swaps, layouts at 0 m) are not:
    their success depends on what changed, not on how far."""
    distance_of = {s["variant"]: s["distance_m"] for s in scene_summary}
    distances = list(distance_of.values())
    return (len(distances) >= 2 and all(is_finite(d) for d in distances)
            and len({float(d) for d in distances}) == len(distances))


def _distances(scene_summary: list[dict]) -> list[float]:
    return sorted({float(s["distance_m"]) for s in scene_summary})


def _dodge_step(distances: list[float]) -> float:
    return DODGE_SHARE * (distances[-1] - distances[0])


def is_crowded(scene_summary: list[dict]) -> bool:
    """Whether two distances lie closer than the methods' dodged points spread at one distance, so
    that drawn to scale their points and whiskers would interleave."""
    distances = _distances(scene_summary)
    n_methods = len(unique(s["method"] for s in scene_summary))
    footprint = _dodge_step(distances) * n_methods  # one step per method, and one step's gap
    return min(b - a for a, b in zip(distances, distances[1:])) < footprint


def _panel_width(scene_summary: list[dict]) -> float:
    if is_distance_series(scene_summary) and not is_crowded(scene_summary):
        return PANEL_WIDTH
    bars = len(unique(s["variant"] for s in scene_summary)) * len(unique(s["method"] for s in scene_summary))
    return max(PANEL_WIDTH, bars * BAR_INCHES / GROUP_SHARE)


_DISTANCE_PREFIX = re.compile(r"^d\d+(\.\d+)?_")  # a variant named for its distance: d0.18_dx+0.18_dy-0.05


def offset_label(variant: str, distance: float) -> str:
    """A crowded slot's tick: the exact distance, then what else tells the offset apart (its direction)."""
    named_for_distance = _DISTANCE_PREFIX.match(variant)
    rest = variant[named_for_distance.end():].replace("_", "\n") if named_for_distance else variant
    return f"{distance:.3f}\n{rest}" if rest else f"{distance:.3f}"


def _draw_distance_panel(ax, scene_summary: list[dict], methods: list[str], colour: dict, width: float) -> None:
    """Success per distance as points with Wilson bars, unjoined: nearby distances may differ in
    direction, so a line between them would claim a trend the variants do not share. Where two
    distances are too close for the methods' points to stay apart (:func:`is_crowded`), each
    distance gets a slot of its own, in order, labelled with its distance and direction."""
    distances = _distances(scene_summary)
    crowded = is_crowded(scene_summary)
    if crowded:
        where, step = {d: float(i) for i, d in enumerate(distances)}, GROUP_SHARE / max(len(methods), 1)
    else:
        where, step = {d: d for d in distances}, _dodge_step(distances)
    for i, method in enumerate(methods):
        counts: dict[float, tuple[int, int]] = {}
        for s in scene_summary:
            if s["method"] == method:
                tally(counts, float(s["distance_m"]), s["successes"], s["episodes"])
        if counts:
            xs, ys, yerr = success_points(counts)
            shift = step * (i - (len(methods) - 1) / 2)  # methods side by side, centred on the distance
            ax.errorbar([where[x] + shift for x in xs], ys, yerr=yerr, color=colour[method], label=method,
                        **POINTS_STYLE)
    if not crowded:
        ax.set_xlabel("perturbation distance (m)")
        return
    name_at = {float(s["distance_m"]): s["variant"] for s in scene_summary}
    labels = [offset_label(name_at[d], d) for d in distances]
    lines = [line for label in labels for line in label.split("\n")]  # a tick's lines are stacked, not side by side
    ax.set_xticks(range(len(distances)), labels, rotation=label_rotation(lines, width / len(distances)))
    ax.set_xlim(-0.5, len(distances) - 0.5)
    ax.set_xlabel("perturbation distance (m) and direction, in order of distance (not to scale)")


def _draw_variant_panel(ax, scene_summary: list[dict], methods: list[str], colour: dict, width: float) -> None:
    """Success per variant as grouped bars, one per method, with Wilson whiskers."""
    variants = [v for _, v in sorted({(int(s["variant_index"]), s["variant"]) for s in scene_summary})]
    bar = GROUP_SHARE / max(len(methods), 1)
    for i, method in enumerate(methods):
        counts: dict[int, tuple[int, int]] = {}
        for s in scene_summary:
            if s["method"] == method:
                tally(counts, variants.index(s["variant"]), s["successes"], s["episodes"])
        if counts:
            slots, ys, yerr = success_points(counts)
            xs = [j + bar * (i - (len(methods) - 1) / 2) for j in slots]
            ax.bar(xs, ys, bar, yerr=yerr, color=colour[method], label=method, capsize=2, error_kw={"lw": 1})
    spacing = width / max(len(variants), 1)
    ax.set_xticks(range(len(variants)), variants, rotation=label_rotation(variants, spacing))
    ax.set_xlim(-0.5, len(variants) - 0.5)
    ax.set_xlabel("variant")


_LEAD_LABEL = re.compile(r"^[^:()]{1,20}: ")  # "The default: ", "Scene check: " before what the study is
_FIRST_CLAUSE = re.compile(r" \(|;|\. ")


def description_clause(manifest: dict) -> str:
    """The first clause of the study's (or sweep's) description, capitalised: what was run, in its
    own words ("" where it has none)."""
    description = (manifest.get("config") or {}).get("description") or ""
    what = _FIRST_CLAUSE.split(_LEAD_LABEL.sub("", str(description).strip()), maxsplit=1)[0].rstrip(".")
    return f"{what[:1].upper()}{what[1:]}"


def figure_title(manifest: dict) -> str:
    """The study's name and the first clause of its description: what was run, in its own words."""
    study = manifest.get("study", "unnamed")
    what = description_clause(manifest)
    return f"{study}: {what}" if what else study


def success_vs_distance_figure(summary: list[dict], title: str = "") -> Figure:
    """Success per variant and method, one panel per scene, methods in one legend beside them,
    under ``title`` (the study's, :func:`figure_title`); a panel is titled with its scene only when
    there are several.

    A scene whose variants are a distance series (:func:`is_distance_series`) is drawn as points
    against distance, the others as bars per variant.
    """
    scenes = unique(s["scene"] for s in summary) or ["(no episodes)"]
    methods = unique(s["method"] for s in summary)
    colour = colours(methods)
    by_scene = {scene: [s for s in summary if s["scene"] == scene] for scene in scenes}
    widths = [_panel_width(by_scene[scene]) for scene in scenes]
    fig, axes = new_figure(sum(widths), PANEL_HEIGHT, ncols=len(scenes), dpi=150, sharey=True, width_ratios=widths)
    for ax, scene, width in zip(axes, scenes, widths):
        along_distance = is_distance_series(by_scene[scene])
        if along_distance:
            _draw_distance_panel(ax, by_scene[scene], methods, colour, width)
        elif by_scene[scene]:
            _draw_variant_panel(ax, by_scene[scene], methods, colour, width)
        if len(scenes) > 1:
            set_title(ax, f"scene {scene}")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(True, axis="both" if along_distance else "y", alpha=0.3)  # bars need no vertical lines
    axes[0].set_ylabel(SUCCESS_LABEL)
    if title:
        set_suptitle(fig, title)
    outside_legend(fig, *legend_entries(axes), title="method")
    return fig


def plot_success_vs_distance(summary: list[dict], title: str = "") -> bytes:
    """PNG bytes of :func:`success_vs_distance_figure`."""
    return png_bytes(success_vs_distance_figure(summary, title))


# ---------------------------------------------------------------- report


def _run_description(manifest: dict, summary: list[dict], n_rows: int) -> str:
    scenes = unique(s["scene"] for s in summary)
    methods = unique(s["method"] for s in summary)
    variants = unique(s["variant"] for s in summary)
    # Fall back to what the data shows when the manifest does not say.
    episodes = manifest.get("episodes", max((s["episodes"] for s in summary), default=0))
    wall, compile_s = manifest.get("wall_s"), manifest.get("compile_s")
    timing = f"wall time {fmt_num(wall, 1)} s" if is_finite(wall) else "wall time not recorded"
    if is_finite(compile_s):
        timing += f" (of which {fmt_num(compile_s, 1)} s compiling)"
    warned = manifest.get("mujoco_warnings") or {}
    if warned:  # MuJoCo reset these states; the controller ended their episodes as diverged
        timing += "; MuJoCo warned " + ", ".join(f"{n} x \"{kind}\"" for kind, n in sorted(warned.items()))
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
    "corrected for multiple comparisons. Intervention is the share of control steps whose human "
    "command exceeds eps (the paper's definition), so even teleoperation stays below 100%: steps "
    "where the operator holds still (its reaction time, waiting for the gripper to close) count as idle."
)


def write_decision_maps(out, decision_maps: list[dict]) -> list:
    """Each map's rows (decision_map.csv, one file for every map) and plot; the paths written."""
    from saps_mjx.reports.decision_map_report import MAP_CSV, MAP_PNG, map_plot, map_rows

    if not decision_maps:
        return []
    paths = [out / MAP_CSV]
    files.write_csv(paths[0], [{"axis": m["axis"]["name"], **{k: v for k, v in r.items() if k != m["axis"]["name"]},
                                "value": r[m["axis"]["name"]]} for m in decision_maps for r in map_rows(m)])
    for i, m in enumerate(decision_maps):
        paths.append(out / (MAP_PNG if i == 0 else f"decision_map_{i}.png"))
        files.atomic_write_bytes(paths[-1], map_plot(m))
    return paths


def render_markdown(manifest: dict, summary: list[dict], pooled: list[dict], tests: list[dict],
                    trends: list[dict], n_rows: int, rows: list[dict] | None = None,
                    decision_maps: list[dict] = (), rec: dict | None = None, videos: list[dict] = ()) -> str:
    """The full text of report.md: the answer first, then the tables (the long per-variant one
    collapsed in HTML). ``decision_maps``: :func:`saps_mjx.analyses.decision_map.run_map` results; ``rec``:
    :func:`~saps_mjx.statistics.recommendation.recommend` of ``rows`` (default: at the manifest's budget);
    ``videos``: :func:`saps_mjx.traces.render.write_videos` results, linked in their own section."""
    from saps_mjx.reports.decision_map_report import MAP_PNG, map_markdown
    from saps_mjx.reports.videos import videos_markdown

    maps = ([f"## What the answer rests on"]
            + [map_markdown(m, MAP_PNG if i == 0 else f"decision_map_{i}.png") for i, m in enumerate(decision_maps)]
            if decision_maps else [])
    if rows and rec is None:
        rec = recommend(rows, manifest.get("budget", DEFAULT_BUDGET))
    answer = (answer_markdown(rec, summarize_arms(rows), (PLOT_PNG, "success vs distance"))
              if rows else "## Answer\n\n_No episodes._")
    parts = [
        f"# SAPS-MJX report: {manifest.get('study', 'unnamed')}",
        answer,
        "## What ran",
        _run_description(manifest, summary, n_rows),
        "## Pooled over variants",
        pooled_markdown(pooled),
        "## Paired tests vs policy-only",
        tests_markdown(tests) if tests else "_No paired tests: no policy-only baseline in these episodes._",
        *chain_section(rows or []),
        *videos_markdown(list(videos)),
        *maps,
        "## Success by variant",
        collapsed(f"Every variant and method ({len(summary)} rows; also in {SUMMARY_CSV})", summary_markdown(summary)),
        "## Success vs perturbation distance",
        trends_markdown(trends),
        provenance_markdown(manifest),
        HOW_TO_READ,
    ]
    return "\n\n".join(parts) + "\n"


def write_report(out_dir, rows: list[dict], manifest: dict, decision_maps: list[dict] = (),
                 budget: float | None = None, videos: list[dict] = ()) -> dict:
    """Write summary.csv, success_vs_distance.png and report.md into ``out_dir`` (with each decision
    map's CSV, plot and section when ``decision_maps`` are given); the answer is for ``budget``
    (default: the manifest's, else :data:`DEFAULT_BUDGET`); ``videos`` (already written into
    ``out_dir``, :func:`saps_mjx.traces.render.write_videos`) get a section linking them.

    Returns ``{"summary", "pooled", "tests", "trends", "recommendation", "files"}`` for the CLI to
    print (``recommendation`` is None without episodes); ``tests``
    are :func:`~saps_mjx.statistics.comparisons.compare_with_baseline` rows per scene against
    policy-only (time is the one metric compared, plus the test across variants), ``trends`` are
    :func:`~saps_mjx.statistics.trends.distance_trends` rows per (scene, method).
    """
    out = files.check_writable_dir(out_dir)
    summary = summarize_variants(rows)
    pooled = summarize_methods(rows)
    tests = compare_with_baseline(rows, BASELINE, label="method", within=("scene",),
                                  metrics={"time": "completion_time_s"}, by_variant=True)
    trends = distance_trends(rows, label="method", within=("scene",))
    rec = recommend(rows, manifest.get("budget", DEFAULT_BUDGET) if budget is None else budget) if rows else None

    columns = LEAD_COLUMNS + [c for c in (summary[0] if summary else {}) if c not in LEAD_COLUMNS]
    paths = [out / SUMMARY_CSV, out / PLOT_PNG, out / REPORT_MD]
    files.write_csv(paths[0], summary, columns=columns)
    files.atomic_write_bytes(paths[1], plot_success_vs_distance(summary, figure_title(manifest)))
    paths += write_decision_maps(out, decision_maps)
    # Last, so the markdown never links to an image that is not there yet.
    report = paths.index(out / REPORT_MD)
    files.atomic_write_text(paths[report], render_markdown(manifest, summary, pooled, tests, trends, len(rows), rows,
                                                           decision_maps, rec, videos))
    paths.append(write_html_beside(paths[report]))
    return {"summary": summary, "pooled": pooled, "tests": tests, "trends": trends, "recommendation": rec,
            "files": [str(p) for p in paths]}
