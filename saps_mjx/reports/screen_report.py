"""``screen.md`` and ``screen.png``: which arms a screen dropped at which look, what it recommends
and what it spent against the full grid."""

from __future__ import annotations

from saps_mjx.reports.answer import short_answer_markdown
from saps_mjx.reports.figures import colours, new_figure, png_bytes
from saps_mjx.reports.tables import md_table
from saps_mjx.statistics.intervals import wilson_interval


PLOT_PNG = "screen.png"


def markdown(record: dict) -> str:
    """screen.md: the answer (with the race plot and the caveat) first, then how the screen got there."""
    rec, cmp = record["recommendation"], record.get("comparison")
    best = rec["best"]
    parts = [f"# Screen of {record['study']} (scene {record['scene']})",
             short_answer_markdown(rec, (PLOT_PNG, "success of every arm after each round")),
             "## What ran",
             f"{len(record['arms'])} arms x {len(record['variants'])} variants, rounds to "
             f"{', '.join(map(str, record['schedule']))} episodes per cell on common random numbers; intervention "
             f"budget {record['budget']:g}. Dropped: arms clearly worse than the current best (one-sided exact "
             f"McNemar) or clearly over the budget (one-sided Wilcoxon against it); multiplicity: "
             f"{record['multiplicity']}.",
             f"**Episodes: {record['episodes_spent']} of the full grid's {record['episodes_full_grid']} "
             f"({record['episodes_spent'] / record['episodes_full_grid']:.0%}).**",
             md_table(["round", "episodes per cell", "arms in", "episodes run here", "dropped"],
                      [[r["round"] + 1, f"{r['episodes'][0]}-{r['episodes'][1]}", r["arms"], r["rows"],
                        ", ".join(r["dropped"]) or "-"] for r in record["rounds"]]),
             "## Decision",
             (f"Best within the budget: **{best['arm']}** (success {best['success_rate']:.1%} "
              f"[{best['success_ci_low']:.1%}, {best['success_ci_high']:.1%}], intervention "
              f"{best['intervention_rate']:.1%}, {best['episodes']} episodes); indistinguishable from it: "
              f"{', '.join(d['arm'] for d in rec['indistinguishable'])}." if best else
              "No remaining arm is within the budget.") + f" Remaining arms: {', '.join(record['remaining'])}."]
    if cmp:
        parts += ["## Against the full sweep",
                  f"Full sweep's best: **{cmp['full_best']}** (indistinguishable: "
                  f"{', '.join(cmp['full_indistinguishable'])}). Same best: {'yes' if cmp['same_best'] else 'no'}; the "
                  f"screen's best within the full sweep's indistinguishable set: "
                  f"{'yes' if cmp['screen_best_in_full_set'] else 'no'}; the full sweep's best kept to the end: "
                  f"{'yes' if cmp['full_best_kept'] else 'no'}; the screen's episodes equal the sweep's own: "
                  f"{'yes' if cmp['episodes_identical'] else 'no'}."]
    tests = [[r["round"] + 1, t["arm"], t["kind"], t["against"], f"{t['p']:.2g}", f"{t['p_holm']:.2g}",
              "dropped" if t["drops"] else ""] for r in record["rounds"] for t in r["tests"] if t["p"] < 0.5]
    parts += ["## Tests with p < 0.5", md_table(["after round", "arm", "test", "against", "p", "p (Holm)", ""], tests)
              if tests else "none"]
    return "\n\n".join(parts) + "\n"


def race(record: dict, rows: list[dict]) -> dict[str, list[tuple[int, int, int]]]:
    """Each arm's course: ``(episodes per cell so far, successes, episodes)`` after every round it ran."""
    out: dict[str, list[tuple[int, int, int]]] = {arm: [] for arm in record["arms"]}
    for r in record["rounds"]:
        upto = r["episodes"][1]
        for arm in out:
            mine = [x for x in rows if x["method"] == arm and int(x["episode"]) < upto]
            if mine and (not out[arm] or out[arm][-1][2] < len(mine)):
                out[arm].append((upto, sum(bool(x["success"]) for x in mine), len(mine)))
    return out


def race_png(record: dict, rows: list[dict]) -> bytes:
    """Success of every arm after each round, each line ending where its arm was dropped (x); the
    best's Wilson 95% band."""
    course = race(record, rows)
    colour = colours(record["arms"])
    best = (record["recommendation"].get("best") or {}).get("arm")
    fig, (ax,) = new_figure(7.5, 4.2)
    for arm, points in course.items():
        xs = [p[0] for p in points]
        ys = [p[1] / p[2] for p in points]
        if arm == best or len(course) <= 4:  # more bands than that hide the lines
            ci = [wilson_interval(p[1], p[2]) for p in points]
            ax.fill_between(xs, [c[0] for c in ci], [c[1] for c in ci], color=colour[arm], alpha=0.15, lw=0)
        ax.plot(xs, ys, "-o", ms=3, color=colour[arm], lw=2.5 if arm == best else 1,
                label=arm if arm == best or len(course) <= 10 else None)
        if arm not in record["remaining"]:
            ax.plot(xs[-1:], ys[-1:], "x", ms=8, color=colour[arm])
    ax.set(xlabel="episodes per cell", ylabel="success rate", ylim=(-0.02, 1.02),
           title=f"screen of {record['study']}: {record['episodes_spent']} of {record['episodes_full_grid']} "
                 "episodes (x: dropped)")
    ax.legend(fontsize=7, loc="lower right")
    return png_bytes(fig)
