"""A decision map in a report: the sentence per budget first, then the table of picks and the plot
of each method's success and intervention along the axis (:mod:`saps_mjx.analyses.decision_map`)."""

from __future__ import annotations

from saps_mjx.reports.figures import colours, legend_entries, new_figure, outside_legend, png_bytes, set_suptitle
from saps_mjx.reports.tables import md_table

MAP_CSV, MAP_PNG = "decision_map.csv", "decision_map.png"


def map_rows(m: dict) -> list[dict]:
    """One CSV row per point and method: the axis value, success, intervention and the picks."""
    axis = m["axis"]["name"]
    return [{axis: p["value"], "method": method, "success_rate": p["success"][method],
             "intervention_rate": p["intervention"][method],
             **{f"pick_at_{b:g}": c["picks"][b] for b in m["budgets"]}}
            for p, c in zip(m["points"], m["picks"]) for method in m["methods"] if method in p["success"]]


def map_markdown(m: dict, plot: str = MAP_PNG) -> str:
    axis = m["axis"]
    lines = [f"### The answer over {axis['name']}",
             f"{axis['name']} is not fixed by any input of this study ({axis['source']}); the shared-autonomy "
             f"methods were run again at each value ({m['episodes']} episodes per cell, the same seed)"
             + (f"; {axis['fixed_by']} would fix it" if axis["fixed_by"] else "") + "."]
    lines += [f"- under a {b:.0%} intervention budget: {m['sentences'][b]}" for b in m["budgets"]]
    head = [axis["name"]] + [f"pick at {b:.0%}" for b in m["budgets"]] + [f"{meth} success / intervention"
                                                                        for meth in m["methods"]]
    body = [[f"{c['value']:.3g}"] + [c["picks"][b] for b in m["budgets"]]
            + [f"{p['success'][meth]:.0%} / {p['intervention'][meth]:.0%}" if meth in p["success"] else "-"
               for meth in m["methods"]]
            for p, c in zip(m["points"], m["picks"])]
    lines += [md_table(head, body), f"![decision map]({plot})"]
    return "\n\n".join(lines)


def map_plot(m: dict) -> bytes:
    """Success and intervention of each method along the axis, the budgets as dashed lines, this
    run's value as a vertical line."""
    fig, (ax_s, ax_i) = new_figure(8.0, 3.2, ncols=2)
    x = [p["value"] for p in m["points"]]
    colour = colours(m["methods"])
    for method in m["methods"]:
        ax_s.plot(x, [p["success"].get(method, float("nan")) for p in m["points"]], "o-", color=colour[method],
                  label=method)
        ax_i.plot(x, [p["intervention"].get(method, float("nan")) for p in m["points"]], "o-",
                  color=colour[method], label=method)
    for b in m["budgets"]:
        ax_i.axhline(b, ls="--", lw=0.8, color="grey")
        ax_i.annotate(f"budget {b:.0%}", (x[0], b), fontsize="x-small", color="grey", ha="left", va="bottom")
    for ax, what in ((ax_s, "success rate"), (ax_i, "intervention (share of steps)")):
        ax.axvline(m["here"], color="black", lw=0.8)
        ax.set_xlabel(m["axis"]["name"])
        ax.set_ylabel(what)
        ax.set_ylim(-0.02, 1.02)
    outside_legend(fig, *legend_entries([ax_s]))
    set_suptitle(fig, f"The pick over {m['axis']['name']} (black line: this run's value)")
    return png_bytes(fig)
