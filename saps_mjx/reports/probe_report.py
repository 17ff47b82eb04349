"""``probe.md`` and ``probe.png``: the policy's steerability without people, as curves with intervals."""

from __future__ import annotations

import math

from saps_mjx.reports.figures import ERRORBAR_STYLE, SUCCESS_LABEL, new_figure, png_bytes, success_points
from saps_mjx.reports.tables import md_table


def pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.0f}%"


def _row(point: dict, first: str) -> list[str]:
    lo, hi = point["ci"]
    return [first, f"{point['successes']}/{point['n']}", f"{pct(point['success_rate'])} [{pct(lo)}, {pct(hi)}]",
            f"{point['active_s_mean']:.1f} s", str(point["never_reached"])]


def markdown(record: dict) -> str:
    alone = record["policy_alone"]
    head = ["", "successes", "success (Wilson 95%)", "operator active", "never got there"]
    parts = [f"# Probes of policy `{record['policy']}` on scene `{record['scene']}`",
             f"No human is involved: a scripted operator (the hand-over operator) drives the gripper and lets go. "
             f"{record['episodes']} episodes per arm and variant over {len(record['variants'])} variants "
             f"({', '.join(record['variants'])}), seed {record['seed']}, every arm on the same episodes. The "
             f"policy alone: {alone['successes']}/{alone['n']} ({pct(alone['success_rate'])}).",
             "A probe file is a calibration input (like the policy's autonomous success): the stand-in's "
             "steerability parameters may be fitted to it; nothing here is a shared-autonomy outcome."]
    if "handover" in record:
        parts += ["## Hand-over curve: success after the operator brings the gripper within r and lets go",
                  md_table(["r", *head[1:]], [_row(p, f"{100 * p['radius_m']:g} cm") for p in record["handover"]])]
    if "nudge" in record:
        parts += ["## Nudge and release: success after a push of T seconds toward the instructed object",
                  md_table(["T", *head[1:]], [_row(p, f"{p['push_s']:g} s") for p in record["nudge"]])]
    if "authority" in record:
        parts += [f"## Blend authority: how long a held command needs to bring the gripper within "
                  f"{100 * record['authority'][0]['radius_m']:g} cm against the policy, under each rule",
                  md_table(["rule", *head[1:]], [_row(p, p["rule"]) for p in record["authority"]]),
                  "Takeover's active time is the operator's own; a rule that mixes in the policy needs more, and "
                  "'never got there' counts episodes whose push lasted to the time limit."]
    if "stages" in record:
        (point,) = record["stages"]
        per_task = [[v, pct(arms["policy"]), pct(arms[point["arm"]])] for v, arms in record["per_variant"].items()]
        parts += ["## Carry-over: success after the operator does the first stage and lets go as the second begins",
                  md_table(["", *head[1:]], [_row(point, "released at the second stage")]),
                  md_table(["variant", "policy alone", "released at the second stage"], per_task),
                  "A policy whose correction carries binds the second stage as the first was done and finishes "
                  "it; one that reads it from its prior again finishes about as often as it binds the "
                  "instructed row alone. On a one-stage task the operator does the whole task."]
    parts.append("![probes](probe.png)")
    return "\n\n".join(parts) + "\n"


def plot(record: dict) -> bytes:
    """Success against r (hand-over) and against T (nudge), with the policy alone as a line."""
    curves = [(k, x, label) for k, x, label in (("handover", "radius_m", "hand-over radius r (m)"),
                                                ("nudge", "push_s", "push before release T (s)")) if k in record]
    fig, axes = new_figure(4.2 * max(1, len(curves)), 3.2, ncols=max(1, len(curves)), sharey=True)
    alone = record["policy_alone"]["success_rate"]
    for ax, (key, x, label) in zip(axes, curves):
        xs, ys, err = success_points({p[x]: (p["successes"], p["n"]) for p in record[key]})
        ax.errorbar(xs, ys, yerr=err, **ERRORBAR_STYLE, label=key)
        ax.axhline(alone, color="grey", ls="--", lw=1, label="policy alone")
        ax.set_xscale("log")
        ax.set_xticks(xs, [f"{v:g}" for v in xs])
        ax.minorticks_off()  # the log axis's own minor labels would overlap the points' ticks
        ax.set_xlabel(label)
        ax.set_ylim(-0.03, 1.03)
        ax.legend(fontsize=8, loc="lower right")
    axes[0].set_ylabel(SUCCESS_LABEL)
    fig.suptitle(f"probes of {record['policy']} on {record['scene']}", fontsize=10)
    return png_bytes(fig)
