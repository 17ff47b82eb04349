"""``sensitivity.md`` and ``sensitivity.png``: which factors move which output of which method, and
whether the recommendation survives the nuisance assumptions."""

from __future__ import annotations

from typing import Callable

import numpy as np

from saps_mjx.reports.answer import CAVEAT
from saps_mjx.reports.tables import collapsed, md_table


def index_columns(design: str) -> tuple[list[str], Callable[[dict], list[str]]]:
    if design == "morris":
        return (["mu* (95% interval)", "mu", "sigma", "noise floor"],
                lambda r: [f"{r['mu_star']:.3g} ± {r['mu_star_conf']:.2g}", f"{r['mu']:.3g}", f"{r['sigma']:.3g}",
                           f"{r['noise_floor']:.2g}"])
    return (["S1 (95% interval)", "ST (95% interval)"],
            lambda r: [f"{r['S1']:.2f} ± {r['S1_conf']:.2f}", f"{r['ST']:.2f} ± {r['ST_conf']:.2f}"])


def mattering(record: dict, method: str, output: str) -> list[str]:
    """The factors that matter for ``method``'s ``output``, largest index first."""
    key = "mu_star" if record["design"] == "morris" else "ST"
    rows = [r for r in record["indices"] if r["output"] == output and r["method"] == method and r["matters"]]
    return [r["factor"] for r in sorted(rows, key=lambda r: -r[key])]


def _stability_sentence(st: dict) -> str:
    lo, hi = st["share_ci"]
    return (f"At the nominal assumptions the recommendation within an intervention budget of {st['budget']:.0%} "
            f"is **{st['recommended'] or 'none (no arm within budget)'}** (indistinguishable: "
            f"{', '.join(st['nominal_indistinguishable']) or 'none'}). Over {st['n']} nuisance points (a Latin "
            f"hypercube over the nuisance factors, method parameters as in the study) it stays within the set "
            f"indistinguishable from the best at {st['held']} of {st['n']} ({st['share']:.0%}, Wilson 95% "
            f"[{lo:.0%}, {hi:.0%}]) and is the best itself at {st['same_best']}.")


def markdown(record: dict, sobol_matters: float) -> str:
    """The report, the answer first: which inputs matter, how stable the recommendation is, the plot
    and the caveat; then the design, the indices per output (folded in HTML) and the cost.
    ``sobol_matters``: the total index above which a factor matters (Sobol designs)."""
    heads, cells = index_columns(record["design"])
    st = record["stability"]
    parts = [f"# Sensitivity of {record['study']} (scene {record['scene']})",
             "## Answer",
             "**Which inputs matter:**",
             "\n".join(f"- {o}: " + "; ".join(f"{m}: {', '.join(mattering(record, m, o)) or 'none'}"
                                              for m in record["methods"]) for o in record["outputs"]),
             *([_stability_sentence(st)] if st else []),
             "![sensitivity](sensitivity.png)",
             CAVEAT,
             "## What ran",
             f"{record['design'].capitalize()} design from SALib over {len(record['factors'])} factors "
             f"({record['cost']['points']} points with the nominal and stability points, {record['episodes_per_cell']} "
             f"episodes per cell and point, seed {record['seed']}, common random numbers across points); "
             f"{round(100 * record['confidence'])}% bootstrap intervals ({record['resamples']} resamples). "
             + ("mu* is an output's mean absolute change over a factor's whole range (one elementary effect per "
                "trajectory); a factor *matters* when mu*'s interval lies above the noise floor, the mu* that "
                "episode noise alone would give." if record["design"] == "morris" else
                f"A factor *matters* when its total index's interval lies above {sobol_matters}."),
             md_table(["factor", "kind", "range", "nominal"],
                      [[f["name"], "method (a choice)" if not f["nuisance"] else f"nuisance ({f['kind']})",
                        f"[{f['low']:g}, {f['high']:g}]", f"{f['nominal']:g}"] for f in record["factors"]])]
    for output in record["outputs"]:
        rows = [r for r in record["indices"] if r["output"] == output]
        parts += [f"## {output}",
                  collapsed(f"Indices of {output} ({len(rows)} rows)",
                            md_table(["method", "factor", *heads, "matters"],
                                     [[r["method"], r["factor"], *cells(r), "yes" if r["matters"] else ""]
                                      for r in rows]))]
    nuisance = [f["name"] for f in record["factors"] if f["nuisance"]]
    if st:
        parts += ["## Stability of the recommendation", _stability_sentence(st),
                  collapsed(f"Every nuisance point ({st['n']})",
                            md_table([*nuisance, "best", "indistinguishable", "holds"],
                                     [[f"{p[n]:.3g}" for n in nuisance]
                                      + [p["best"] or "none", ", ".join(p["indistinguishable"]), "yes" if p["holds"] else "no"]
                                      for p in st["points"]]))]
    cost = record["cost"]
    parts += ["## Cost", f"{cost['episodes']} episodes in {cost['wall_s']:.0f} s (compile {cost['compile_s']:.0f} s; "
                         f"backend {cost['backend']}, {cost['batch_size']} episodes per call) on "
                         f"{record['machine'].get('device', '')}."]
    return "\n\n".join(parts) + "\n"


def bar_plot(record: dict) -> bytes:
    """One panel per output: per factor, a bar per method (mu*, or ST with S1 hatched) with its interval."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, methods = [f["name"] for f in record["factors"]], record["methods"]
    value, conf = ("mu_star", "mu_star_conf") if record["design"] == "morris" else ("ST", "ST_conf")
    panels = len(record["outputs"])
    fig, axes = plt.subplots(panels, 1, figsize=(max(6, 0.9 * len(names) + 2), 2.6 * panels), dpi=110, squeeze=False)
    width = 0.8 / len(methods)
    for ax, output in zip(axes[:, 0], record["outputs"]):
        for j, m in enumerate(methods):
            rows = {r["factor"]: r for r in record["indices"] if r["output"] == output and r["method"] == m}
            x = np.arange(len(names)) + (j - (len(methods) - 1) / 2) * width
            ax.bar(x, [rows[n][value] for n in names], width, yerr=[rows[n][conf] for n in names], capsize=2, label=m)
            if record["design"] == "sobol":
                ax.bar(x, [rows[n]["S1"] for n in names], width, fill=False, hatch="//", edgecolor="k", linewidth=0)
        ax.set_xticks(np.arange(len(names)), names, rotation=20, fontsize=8)
        ax.set_ylabel({"mu_star": "mu*", "ST": "ST (S1 hatched)"}[value])
        ax.set_title(output, fontsize=9)
    axes[0, 0].legend(fontsize=7, ncol=len(methods))
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()
