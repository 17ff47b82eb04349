"""A sweep's report: sweep_summary.csv, PNGs over the swept parameters and report.md with advice.

Every file is written atomically; report.md goes last and links only the PNGs that were written,
so a reader never follows a dangling link. With many arms the figures cap their labels and colour
by method name.
"""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
from matplotlib.figure import Figure

from saps_mjx.io import files
from saps_mjx.reports.answer import answer_markdown
from saps_mjx.reports.figures import (ERRORBAR_STYLE, SUCCESS_LABEL, colours, hide_overlapping, label_rotation,
                                      legend_entries, markers, new_figure, outside_legend, png_bytes, set_suptitle,
                                      set_title, success_points, tick_labels)
from saps_mjx.reports.page import write_html_beside
from saps_mjx.reports.run_report import description_clause
from saps_mjx.reports.tables import collapsed, fmt_ci_num, fmt_ci_pct, fmt_num, fmt_p, fmt_pct, fmt_signed_pp, md_table, unique
from saps_mjx.statistics.comparisons import compare_with_baseline, rank_key
from saps_mjx.statistics.intervals import bootstrap_ci
from saps_mjx.statistics.recommendation import DEFAULT_BUDGET, check_budget, pareto_front, recommend
from saps_mjx.statistics.rows import ARM, fmt_value, group_rows, is_finite, swept_columns, with_arms
from saps_mjx.reports.provenance import provenance_markdown
from saps_mjx.statistics.summaries import summarize_arms
from saps_mjx.statistics.trends import distance_trends

SUMMARY_CSV = "sweep_summary.csv"
PARETO_PNG = "pareto.png"
OPERATOR_PNG = "operator_types.png"
REPORT_MD = "report.md"

MAX_TABLE_ROWS = 20  # longer tables are cut to their best rows, with a note
# Method lines per parameter plot, and methods the Pareto legend names: past about 30 even colours
# that never repeat look alike next to each other (a choice).
MAX_LINES = 30
MAX_PARAM_PLOTS = 8  # a report of dozens of figures buries the ones that matter
MAX_HEATMAPS = 6  # likewise, one per pair of parameters swept together
MAX_POINT_LABELS = 8  # labelled Pareto-front points per panel
LABEL_CHARS = 28  # arm labels are cut here so figure annotations stay inside the axes

# Figure sizes in inches, each a choice; a legend beside the axes widens its figure further.
PARAMETER_WIDTH = 11.0  # the two panels of a parameter or Pareto plot
PARAMETER_HEIGHT = 4.2
PARETO_HEIGHT = 4.5
HEATMAP_CELL_WIDTH = 0.6
HEATMAP_CELL_HEIGHT = 0.45
HEATMAP_MARGIN = 2.5  # a heatmap's colour bar and axis labels
OPERATOR_WIDTH = 7.5
OPERATOR_BAR_HEIGHT = 0.4  # per bar of the operator-type plot
OPERATOR_MIN_SLOTS = 2.5  # the operator-type axis spans at least this many bar slots (a choice)
OPERATOR_MARGIN = 1.6  # the operator-type plot's axis labels and title
POINT_LABEL_POINTS = 8  # Pareto point labels: the smallest size that reads at the page's width (a choice)
HEATMAP_TEXT_POINTS = 9  # a heatmap cell's value (a choice: fits a 0.6 x 0.45 inch cell)

LEAD_COLUMNS = ["operator_type", ARM, "method_name", "episodes", "successes", "success_rate", "success_ci_low",
                "success_ci_high", "diverged", "intervention_rate", "intervention_rate_ci_low", "intervention_rate_ci_high",
                "completion_time_s", "completion_time_s_ci_low", "completion_time_s_ci_high", "ee_path_m",
                "ee_path_m_ci_low", "ee_path_m_ci_high"]


# ---------------------------------------------------------------- helpers


def _short(label: str, n: int = LABEL_CHARS) -> str:
    return label if len(label) <= n else label[: n - 1] + "…"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_") or "x"


def _log_scale(values: list[float]) -> bool:
    """A log axis when every value is positive and they span at least a factor of 20 (eps)."""
    return bool(values) and min(values) > 0 and max(values) / min(values) >= 20


def _sort_values(values) -> list:
    nums = [v for v in values if is_finite(v)]
    return sorted(set(nums)) if len(nums) == len(values) else sorted(set(map(str, values)))


def _ranked(summary: list[dict]) -> list[dict]:
    return sorted(summary, key=rank_key)


# ---------------------------------------------------------------- figures


def _pooled_points(rows: list[dict], param: str) -> tuple[list, list, list, list, list]:
    """Per value of ``param``: success with Wilson error, mean intervention with bootstrap error."""
    by_value = group_rows([r for r in rows if is_finite(r.get(param))], lambda r: float(r[param]))
    xs, ys, yerr = success_points({v: (sum(bool(r["success"]) for r in g), len(g)) for v, g in by_value.items()})
    ms, mlo, mhi = [], [], []
    for value in xs:
        inter = [float(r["intervention_rate"]) for r in by_value[value]]
        mean = float(np.mean(inter))
        blo, bhi = bootstrap_ci(inter)
        ms.append(mean)
        mlo.append(max(mean - blo, 0.0))
        mhi.append(max(bhi - mean, 0.0))
    return xs, ys, yerr, ms, [mlo, mhi]


def sweep_title(manifest: dict) -> str:
    """What a sweep's figures are about, on their first title line: the first clause of the sweep's
    description in its own words, else its name."""
    return description_clause(manifest) or f"sweep {manifest.get('sweep', manifest.get('study', 'unnamed'))}"


def parameter_figure(rows: list[dict], param: str, about: str = "") -> Figure:
    """Success (Wilson) and intervention (bootstrap) against ``param``, a line per method_name.

    Each point pools every arm of that method at that value (other parameters marginalised). A
    method with one value of ``param`` is drawn as a dashed reference line. The methods share one
    legend beside the panels, so it covers no data however many there are; past
    :data:`MAX_LINES` the title says how many were left out. ``rows`` as
    :func:`~saps_mjx.statistics.rows.with_arms` returns them (every plot here expects that).
    ``about`` (:func:`sweep_title`) is the title's first line, in every figure here.
    """
    fig, (ax_s, ax_i) = new_figure(PARAMETER_WIDTH, PARAMETER_HEIGHT, ncols=2)
    names = unique(r["method_name"] for r in rows)
    all_x = sorted({float(r[param]) for r in rows if is_finite(r.get(param))})
    by_name = group_rows(rows, lambda r: r["method_name"])
    swept = [n for n in names if len({r.get(param) for r in by_name[n] if is_finite(r.get(param))}) > 1]
    shown = (swept + [n for n in names if n not in swept])[:MAX_LINES]
    colour, marker = colours(shown), markers(shown)
    for name in shown:
        xs, ys, yerr, ms, merr = _pooled_points(by_name[name], param)
        if not xs:
            continue
        if name in swept:
            style = {**ERRORBAR_STYLE, "marker": marker[name], "color": colour[name], "label": name}
            ax_s.errorbar(xs, ys, yerr=yerr, **style)
            ax_i.errorbar(xs, ms, yerr=merr, **style)
        else:  # one value: a reference level across the axis
            ax_s.axhline(ys[0], color=colour[name], ls="--", lw=1.2, label=f"{name} (fixed)")
            ax_i.axhline(ms[0], color=colour[name], ls="--", lw=1.2, label=f"{name} (fixed)")
    for ax, ylabel in ((ax_s, SUCCESS_LABEL), (ax_i, "mean intervention rate (bootstrap 95% CI)")):
        if _log_scale(all_x):
            ax.set_xscale("log")
        ax.set_xlabel(param)
        ax.set_ylabel(ylabel)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(True, alpha=0.3)
    extra = len(names) - len(shown)
    set_suptitle(fig, about,
                 f"success and intervention vs {param}" + (f" ({extra} more methods not shown)" if extra > 0 else ""))
    outside_legend(fig, *legend_entries((ax_s, ax_i)), title="method")
    return fig


def plot_parameter(rows: list[dict], param: str, about: str = "") -> bytes:
    """PNG bytes of :func:`parameter_figure`."""
    return png_bytes(parameter_figure(rows, param, about))


def heatmap_figure(rows: list[dict], method_name: str, p1: str, p2: str, about: str = "") -> Figure:
    """Success rate of ``method_name`` over a ``p1`` x ``p2`` grid, cells annotated."""
    group = [r for r in rows if r["method_name"] == method_name]
    xs = _sort_values([r[p1] for r in group])
    ys = _sort_values([r[p2] for r in group])
    grid = np.full((len(ys), len(xs)), np.nan)
    cells = group_rows(group, lambda r: (r[p1] if is_finite(r[p1]) else str(r[p1]),
                                         r[p2] if is_finite(r[p2]) else str(r[p2])))
    for (x, y), cell in cells.items():
        grid[ys.index(y), xs.index(x)] = 100 * np.mean([bool(r["success"]) for r in cell])  # percent, as annotated
    width = max(4.5, HEATMAP_CELL_WIDTH * len(xs) + HEATMAP_MARGIN)
    fig, (ax,) = new_figure(width, max(3.5, HEATMAP_CELL_HEIGHT * len(ys) + 1.8))
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=100)
    fig.colorbar(image, ax=ax, label="success (%)")
    step_x, step_y = max(1, len(xs) // 15), max(1, len(ys) // 15)  # at most ~15 tick labels per axis
    x_labels = tick_labels(xs)[::step_x]
    spacing = step_x * (width - HEATMAP_MARGIN) / max(len(xs), 1)
    ax.set_xticks(range(0, len(xs), step_x), x_labels, rotation=label_rotation(x_labels, spacing))
    ax.set_yticks(range(0, len(ys), step_y), tick_labels(ys)[::step_y])
    if grid.size <= 200:  # annotations become unreadable beyond this
        for (j, i), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(i, j, f"{v:.0f}", ha="center", va="center", fontsize=HEATMAP_TEXT_POINTS,
                        color="black" if v > 60 else "white")  # viridis is light above about 60%
    ax.set_xlabel(p1)
    ax.set_ylabel(p2)
    set_suptitle(fig, about, f"{method_name}: success (%) over {p1} x {p2}")
    return fig


def plot_heatmap(rows: list[dict], method_name: str, p1: str, p2: str, about: str = "") -> bytes:
    """PNG bytes of :func:`heatmap_figure`."""
    return png_bytes(heatmap_figure(rows, method_name, p1, p2, about))


def _distinct_points(front: list[dict], x_field: str) -> list[dict]:
    """The front's arms worth a label, most successful first: one per point (tied arms share it)."""
    by_point = {(s[x_field], s["success_rate"]): s for s in reversed(front)}
    return sorted(by_point.values(), key=lambda s: -s["success_rate"])[:MAX_POINT_LABELS]


def _front_label(ax, s: dict, x: float):
    """An arm's name beside its point, on the side that keeps it inside the axes."""
    low, high = ax.get_xlim()
    left = x > (low + high) / 2
    return ax.annotate(_short(s[ARM], 22), (x, s["success_rate"]), fontsize=POINT_LABEL_POINTS,
                       ha="right" if left else "left",
                       xytext=(-3 if left else 3, -8), textcoords="offset points")


def _draw_front(ax, summary: list[dict], x_field: str, colour: dict, x_scale: float) -> list:
    """Every arm as a point coloured by method, the Pareto front as a connected line; returns the
    front's arm labels, best first."""
    for name in colour:
        pts = [s for s in summary if s["method_name"] == name and is_finite(s[x_field])]
        ax.scatter([x_scale * s[x_field] for s in pts], [s["success_rate"] for s in pts], s=22,
                   color=colour[name], label=name, alpha=0.8, edgecolors="none")
    front = pareto_front(summary, minimise=(x_field,))
    labels = []
    if front:
        ax.plot([x_scale * s[x_field] for s in front], [s["success_rate"] for s in front], color="black",
                lw=1.2, drawstyle="steps-post", zorder=0, label="Pareto front")
        labels = [_front_label(ax, s, x_scale * s[x_field]) for s in _distinct_points(front, x_field)]
    ax.set_ylim(-0.03, 1.03)
    ax.grid(True, alpha=0.3)
    return labels


def pareto_figure(summary: list[dict], budget: float, about: str = "") -> Figure:
    """Success vs intervention rate (budget marked) and success vs completion time, every arm a
    point coloured by method (the first :data:`MAX_LINES` methods named in the legend)."""
    fig, (ax_i, ax_t) = new_figure(PARAMETER_WIDTH, PARETO_HEIGHT, ncols=2)
    names = unique(s["method_name"] for s in summary)
    colour = colours(names)
    labels = _draw_front(ax_i, summary, "intervention_rate", colour, 100.0)
    labels += _draw_front(ax_t, summary, "completion_time_s", colour, 1.0)
    ax_i.axvline(100 * budget, color="red", ls=":", lw=1.2, label=f"budget {100 * budget:.0f}%")
    ax_i.set_xlabel("mean intervention rate (%)")
    ax_t.set_xlabel("mean completion time (s)")
    ax_i.set_ylabel("success rate")
    handles, entries = legend_entries((ax_i, ax_t))
    keep = [i for i, label in enumerate(entries) if label not in names or names.index(label) < MAX_LINES]
    extra = len(names) - MAX_LINES
    set_suptitle(fig, about, "arms and their Pareto front (maximise success, minimise intervention / time)"
                 + (f"; legend shows {MAX_LINES} of {len(names)} methods" if extra > 0 else ""))
    outside_legend(fig, [handles[i] for i in keep], [entries[i] for i in keep])
    hide_overlapping(fig, labels)  # crowded front points keep the label of the more successful arm
    return fig


def plot_pareto(summary: list[dict], budget: float, about: str = "") -> bytes:
    """PNG bytes of :func:`pareto_figure`."""
    return png_bytes(pareto_figure(summary, budget, about))


# Bar roles in the operator-type figure: legend text and colour.
TYPE_BEST = ("best within budget for this type", "tab:blue")
RECOMMENDED = ("recommended arm (best overall)", "tab:orange")
BOTH = ("this type's best is the recommended arm", "tab:green")


def _operator_bars(recommendation: dict) -> list[tuple[str, tuple[str, str], dict]]:
    """(operator type, role, arm brief) per bar. Where a type's best is the recommended arm the two
    would be the same arm on the same episodes, so identical by construction: one bar says so."""
    bars = []
    for t in recommendation["by_operator_type"]:
        best, overall = t["best"], t["overall_best"]
        if best and overall and best[ARM] == overall[ARM]:
            bars.append((t["operator_type"], BOTH, best))
            continue
        bars += [(t["operator_type"], role, s) for role, s in ((TYPE_BEST, best), (RECOMMENDED, overall)) if s]
    return bars


def operator_types_figure(recommendation: dict, about: str = "") -> Figure:
    """Per operator type, its best within-budget arm and the recommended arm as horizontal bars
    with Wilson whiskers, each named on the axis and its success written beside it."""
    bars = _operator_bars(recommendation)
    # Height grows with the bars, so a single bar is a bar's height, not the whole figure's.
    fig, (ax,) = new_figure(OPERATOR_WIDTH, OPERATOR_BAR_HEIGHT * max(len(bars), 2) + OPERATOR_MARGIN)
    ys, labelled = [], set()
    for i, (op_type, (role, colour), s) in enumerate(bars):
        # A half-slot gap before each new type keeps a type's bars together.
        y = i + 0.5 * len(unique(b[0] for b in bars[: i + 1])) - 0.5
        ys.append(y)
        rate = s["success_rate"]
        ax.barh(y, rate, 0.8, color=colour, alpha=0.8, label=None if role in labelled else role,
                xerr=[[rate - s["success_ci_low"]], [s["success_ci_high"] - rate]], capsize=3)
        labelled.add(role)
        ax.text(s["success_ci_high"] + 0.01, y, f"{100 * rate:.0f}% of {s['episodes']}", va="center", fontsize=8)
    ax.set_yticks(ys, [f"{op_type}: {_short(s[ARM])}" for op_type, _, s in bars], fontsize=8)
    low, high = min(ys) - 0.6, max(ys) + 0.6
    room = max(0.0, OPERATOR_MIN_SLOTS - (high - low)) / 2  # a lone bar keeps a bar's thickness
    ax.set_ylim(high + room, low - room)  # reversed: the first type on top, as in the table
    ax.set_xlim(0, 1.25)  # room right of a full whisker for its value
    ax.set_xticks(np.linspace(0, 1, 6))  # no tick past a rate of 1
    ax.set_xlabel(SUCCESS_LABEL)
    ax.grid(True, axis="x", alpha=0.3)
    set_suptitle(fig, about, f"best arms per operator type (budget {100 * recommendation['budget']:.0f}% intervention)")
    outside_legend(fig, *legend_entries((ax,)))
    return fig


def plot_operator_types(recommendation: dict, about: str = "") -> bytes:
    """PNG bytes of :func:`operator_types_figure`."""
    return png_bytes(operator_types_figure(recommendation, about))


def _heatmap_specs(rows: list[dict]) -> list[tuple[str, str, str]]:
    """(method_name, p1, p2) for each pair of parameters swept within one method name."""
    specs = []
    for name, group in group_rows(rows, lambda r: r["method_name"]).items():
        specs += [(name, p1, p2) for p1, p2 in itertools.combinations(swept_columns(group), 2)]
    return specs[:MAX_HEATMAPS]


# ---------------------------------------------------------------- markdown


def _arms_table(summary: list[dict]) -> str:
    header = ["arm", "method", "episodes", "success [95% CI]", "intervention [95% CI]", "time (s) [95% CI]",
              "path (m) [95% CI]", "diverged"]
    rows = [[s[ARM], s["method_name"], s["episodes"], fmt_ci_pct(s, "success_rate"),
             fmt_ci_pct(s, "intervention_rate"), fmt_ci_num(s, "completion_time_s"),
             fmt_ci_num(s, "ee_path_m", 3), s["diverged"]] for s in _ranked(summary)[:MAX_TABLE_ROWS]]
    return md_table(header, rows) + _cut_note(len(summary))


def _cut_note(n: int) -> str:
    return f"\n\n_Showing the best {MAX_TABLE_ROWS} of {n} rows; all are in the CSV._" if n > MAX_TABLE_ROWS else ""


def _comparisons_table(comparisons: list[dict]) -> str:
    header = ["arm", "test", "pairs", "Δ success", "Cohen's h", "b / c", "success p (Holm)",
              "Δ median time (s)", "time p (Holm)", "time r", "Δ median intervention", "intervention p (Holm)",
              "intervention r"]
    ordered = sorted(comparisons, key=lambda c: -c["success_diff"] if is_finite(c["success_diff"]) else math.inf)
    rows = [[c[ARM], c["test"], c["n_pairs"], fmt_signed_pp(c["success_diff"]), fmt_num(c["cohens_h"]),
             f"{c['mcnemar_b']} / {c['mcnemar_c']}", fmt_p(c["success_p_holm"]), fmt_num(c["time_median_diff"]),
             fmt_p(c["time_p_holm"]), fmt_num(c["time_effect"]), fmt_signed_pp(c["intervention_median_diff"]),
             fmt_p(c["intervention_p_holm"]), fmt_num(c["intervention_effect"])]
            for c in ordered[:MAX_TABLE_ROWS]]
    return md_table(header, rows) + _cut_note(len(comparisons))


def _trends_table(trends: list[dict]) -> str:
    shown = [t for t in trends if is_finite(t["pearson_r"])]
    header = ["arm", "variants", "Pearson r", "p (Holm)", "Spearman ρ", "p (Holm)"]
    rows = [[t[ARM], t["n_variants"], fmt_num(t["pearson_r"], 3), fmt_p(t["pearson_p_holm"]),
             fmt_num(t["spearman_rho"], 3), fmt_p(t["spearman_p_holm"])] for t in shown[:MAX_TABLE_ROWS]]
    return md_table(header, rows) + _cut_note(len(shown))


def _front_table(front: list[dict]) -> str:
    header = ["arm", "method", "success [95% CI]", "intervention [95% CI]", "time (s)"]
    rows = [[s[ARM], s["method_name"], fmt_ci_pct(s, "success_rate"), fmt_ci_pct(s, "intervention_rate"),
             fmt_num(s["completion_time_s"])] for s in front[:MAX_TABLE_ROWS]]
    return md_table(header, rows) + _cut_note(len(front))


def _operator_table(rec: dict) -> str:
    header = ["operator type", "best arm (within budget)", "its success [95% CI]", "overall best there",
              "overall best indistinguishable?"]
    rows = []
    for t in rec["by_operator_type"]:
        best, ob = t["best"], t["overall_best"]
        verdict = "yes" if t["overall_best_indistinguishable"] else (
            "no (over budget here)" if ob and not t["overall_best_within_budget"] else "no")
        rows.append([t["operator_type"], best[ARM] if best else "none within budget",
                     fmt_ci_pct(best, "success_rate") if best else "n/a",
                     fmt_ci_pct(ob, "success_rate") if ob else "n/a", verdict if rec["best"] else "n/a"])
    return md_table(header, rows)


def _range_text(ranges: dict[str, dict], swept: dict[str, list[str]]) -> list[str]:
    """One line per method name: the swept parameters' ranges over the indistinguishable arms."""
    lines = []
    for name, params in ranges.items():
        parts = []
        for p in swept.get(name, []):
            if p in params:
                r = params[p]
                values = ", ".join(fmt_value(v) for v in r["values"][:8]) + (", …" if len(r["values"]) > 8 else "")
                low, high = fmt_value(r["min"]), fmt_value(r["max"])
                span = low if low == high else f"{low} to {high}"
                parts.append(f"{p} {span} (values {values})")
        lines.append(f"- **{name}**: " + ("; ".join(parts) if parts else "no swept parameters"))
    return lines


def recommendation_markdown(rec: dict, swept: dict[str, list[str]]) -> str:
    """The "Pre-screening recommendation" section in plain words, with the numbers."""
    budget, conf = rec["budget"], rec["confidence"]
    level = f"{100 * conf:.0f}%"
    lines = ["## Pre-screening recommendation, in detail", ""]
    if rec["n_arms"] == 0:
        return "\n".join(lines + ["No episodes, so no recommendation."])
    lines.append(f"Intervention budget: a mean intervention rate (fraction of steps with an active human) of at "
                 f"most **{fmt_pct(budget)}**. {len(rec['within_budget'])} of {rec['n_arms']} arms are within it.")
    best = rec["best"]
    if best is None:
        lines.append("")
        lines.append("**No arm is within the budget**, so there is nothing to recommend at this budget; raise it "
                     "or sweep methods that hand over less.")
        return "\n".join(lines)
    lines += ["", f"**Recommended: `{best[ARM]}`** ({best['method_name']}): "
              f"success {fmt_ci_pct(best, 'success_rate')} "
              f"(Wilson {level}), intervention {fmt_ci_pct(best, 'intervention_rate')} (bootstrap {level}), "
              f"time {fmt_num(best['completion_time_s'])} s, over {best['episodes']} episodes."]
    others = [d for d in rec["indistinguishable"] if not d["is_best"]]
    lines += ["", f"Statistically indistinguishable from it on success (paired McNemar on common random numbers, "
                  f"Holm-adjusted p ≥ {1 - conf:.2f}): "
              + (f"{len(others)} other arm(s)." if others else "no other arm; it is better than every other "
                                                                "within-budget arm.")]
    for d in others[:MAX_TABLE_ROWS]:
        lines.append(f"- `{d[ARM]}`: success {fmt_ci_pct(d, 'success_rate')}, intervention "
                     f"{fmt_pct(d['intervention_rate'])}, Holm p {fmt_p(d['success_p_holm'])}")
    if len(others) > MAX_TABLE_ROWS:
        lines.append(f"- … and {len(others) - MAX_TABLE_ROWS} more")
    lines += ["", "Parameter ranges spanned by the best and its indistinguishable arms, per method:"]
    lines += _range_text(rec["ranges"], swept)
    if rec["over_budget"]:
        shown = ", ".join(f"`{a}`" for a in rec["over_budget"][:10])
        more = f" and {len(rec['over_budget']) - 10} more" if len(rec["over_budget"]) > 10 else ""
        lines += ["", f"Excluded as over budget: {shown}{more}."]
    lines += ["", "Robustness across operator types:"]
    for t in rec["by_operator_type"]:
        tb = t["best"]
        where = f"best there is `{tb[ARM]}` at {fmt_ci_pct(tb, 'success_rate')}" if tb else "no arm is within budget"
        if t["overall_best_indistinguishable"]:
            verdict = "the recommended arm is indistinguishable from it"
        elif not t["overall_best_within_budget"]:
            verdict = "the recommended arm exceeds the budget for this type"
        else:
            verdict = "the recommended arm is significantly worse there"
        lines.append(f"- {t['operator_type']}: {where}; {verdict}.")
    n_types = len(rec["by_operator_type"])
    if rec["robust"] and len(rec["indistinguishable"]) == 1:
        lines += ["", f"**The choice is robust**: for all {n_types} operator type(s) the recommended arm is within "
                      f"budget and not distinguishable from that type's best."]
    elif rec["robust"]:
        lines += ["", f"For all {n_types} operator type(s) the recommended arm is within budget and not "
                      f"distinguishable from that type's best, but {len(rec['indistinguishable'])} arms are "
                      "indistinguishable overall: at this many episodes the choice among them is not decided."]
    else:
        lines += ["", "**The choice is not robust across operator types**: check the types above before fixing "
                      "one setting, or prefer an arm of the indistinguishable set that holds up for every type."]
    return "\n".join(lines)


def _description(manifest: dict, rows: list[dict], summary: list[dict], swept: list[str], budget: float) -> str:
    scenes = unique(r["scene"] for r in rows)
    types = unique(str(r.get("operator_type", "")) for r in rows)
    methods = unique(s["method_name"] for s in summary)
    return (f"Sweep **{manifest.get('sweep', manifest.get('study', 'unnamed'))}**: {len(rows)} episodes over "
            f"{len(summary)} arm(s) of {len(methods)} method(s) ({', '.join(methods) or 'none'}) on scene(s) "
            f"{', '.join(f'`{s}`' for s in scenes) or '(none)'}, {len(types)} operator type(s) "
            f"({', '.join(types) or 'none'}). Swept parameters: {', '.join(swept) or 'none'}. "
            f"Seed {manifest.get('seed', 'n/a')}. Intervention budget for the recommendation: {fmt_pct(budget)}.")


HOW_TO_READ = (
    "**How to read this.** An arm is one method with one parameter setting. Arms are compared with the "
    "best arm on the same episodes (same scene, variant, episode, operator type and seed share initial "
    "state and operator noise): exact McNemar for success (b: arm-only successes, c: best-only), Wilcoxon "
    "signed-rank for time and intervention, with matched-pairs rank-biserial r (negative: the arm needs "
    "less); arms with no common episodes use Fisher exact and Mann-Whitney U. p-values are Holm-adjusted "
    "across arms, per metric. Success intervals are Wilson, mean intervals percentile bootstrap, all 95%. "
    "Parameter plots pool all arms of a method at each value."
)


# ---------------------------------------------------------------- the report


def _figures(rows: list[dict], summary: list[dict], rec: dict, budget: float,
             about: str = "") -> list[tuple[str, str, bytes]]:
    """(file name, caption, PNG bytes) for every figure the data supports, each titled ``about`` first."""
    figures = []
    for param in swept_columns(rows)[:MAX_PARAM_PLOTS]:
        figures.append((f"sweep_{_slug(param)}.png", f"success and intervention vs {param}",
                        plot_parameter(rows, param, about)))
    for name, p1, p2 in _heatmap_specs(rows):
        figures.append((f"heatmap_{_slug(name)}_{_slug(p1)}_x_{_slug(p2)}.png", f"{name}: success over {p1} x {p2}",
                        plot_heatmap(rows, name, p1, p2, about)))
    if summary:
        figures.append((PARETO_PNG, "Pareto front", plot_pareto(summary, budget, about)))
    if rec["best"] is not None and rec["by_operator_type"]:
        figures.append((OPERATOR_PNG, "best arms per operator type", plot_operator_types(rec, about)))
    return figures


def render_markdown(manifest: dict, rows: list[dict], summary: list[dict], comparisons: list[dict],
                    trends: list[dict], front: list[dict], rec: dict, figures: list[tuple[str, str]],
                    budget: float) -> str:
    """The full text of report.md: the answer with the Pareto plot first, then the reasoning, the
    other figures and the tables (collapsed in HTML); ``figures`` are (file, caption) of the PNGs written."""
    swept_all = swept_columns(rows)
    swept_by_name = {n: swept_columns(g) for n, g in group_rows(rows, lambda r: r["method_name"]).items()}
    best = comparisons[0]["baseline"] if comparisons else None
    main = next(((name, caption) for name, caption in figures if name == PARETO_PNG), None)
    others = [(name, caption) for name, caption in figures if name != PARETO_PNG]
    parts = [
        f"# SAPS-MJX sweep report: {manifest.get('sweep', manifest.get('study', 'unnamed'))}",
        answer_markdown(rec, summary, main),
        "## What ran",
        _description(manifest, rows, summary, swept_all, budget),
        recommendation_markdown(rec, swept_by_name),
    ]
    if others:
        parts += ["## Figures", "\n\n".join(f"![{caption}]({name})" for name, caption in others)]
    parts += ["## Arms (pooled over scenes, variants and operator types)",
              collapsed(f"All {len(summary)} arms, best first", _arms_table(summary)) if summary else "_No episodes._",
              f"## Paired comparisons vs the best arm (`{best}`)" if best else "## Paired comparisons",
              collapsed(f"{len(comparisons)} comparisons", _comparisons_table(comparisons)) if comparisons
              else "_Fewer than two arms: nothing to compare._"]
    if any(is_finite(t["pearson_r"]) for t in trends):
        parts += ["## Success vs perturbation distance", collapsed("Trend per arm", _trends_table(trends))]
    parts += ["## Pareto front (success vs intervention rate)",
              collapsed(f"{len(front)} arms on the front", _front_table(front)) if front
              else "_No arms with finite success and intervention._"]
    if rec["by_operator_type"] and rec["best"] is not None:
        parts += ["## Per operator type", _operator_table(rec)]
    parts += [provenance_markdown(manifest), HOW_TO_READ]
    return "\n\n".join(parts) + "\n"


def _csv_rows(rows: list[dict], summary: list[dict]) -> list[dict]:
    """Per-arm rows pooled over operator types ("all"), then per (operator type, arm) if several types."""
    pooled = [{"operator_type": "all", **s} for s in summary]
    types = unique(str(r.get("operator_type", "")) for r in rows)
    if len(types) < 2:
        return pooled
    return pooled + summarize_arms(rows, by=("operator_type", ARM))


def write_sweep_report(out_dir, rows: list[dict], manifest: dict, budget: float = DEFAULT_BUDGET) -> dict:
    """Write sweep_summary.csv, the PNGs and report.md (last) into ``out_dir``.

    Returns ``{"summary", "comparisons", "trends", "pareto", "recommendation", "files"}``.
    """
    check_budget(budget)
    out = files.check_writable_dir(out_dir)
    rows = with_arms(rows)
    summary = summarize_arms(rows)
    comparisons = compare_with_baseline(rows, baseline="best")
    trends = distance_trends(rows)
    front = pareto_front(summary)
    rec = recommend(rows, budget)

    csv_rows = _csv_rows(rows, summary)
    columns = LEAD_COLUMNS + [c for c in (csv_rows[0] if csv_rows else {}) if c not in LEAD_COLUMNS]
    written = [out / SUMMARY_CSV]
    files.write_csv(written[0], csv_rows, columns=columns)
    figures = _figures(rows, summary, rec, budget, sweep_title(manifest))
    for name, _, png in figures:
        files.atomic_write_bytes(out / name, png)
        written.append(out / name)
    # Last, so the markdown never links to an image that is not there yet.
    md = render_markdown(manifest, rows, summary, comparisons, trends, front, rec,
                         [(name, caption) for name, caption, _ in figures], budget)
    files.atomic_write_text(out / REPORT_MD, md)
    written += [out / REPORT_MD, write_html_beside(out / REPORT_MD)]
    return {"summary": summary, "comparisons": comparisons, "trends": trends, "pareto": front,
            "recommendation": rec, "files": [str(p) for p in written]}


__all__ = ["write_sweep_report", "recommendation_markdown", "plot_parameter", "plot_heatmap", "plot_pareto",
           "plot_operator_types"]
