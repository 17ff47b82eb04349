"""``calibration.md`` and ``calibration_loss.png``: what a calibration fitted, to which inputs, at what cost."""

from __future__ import annotations

from saps_mjx.reports.answer import CAVEAT
from saps_mjx.reports.tables import md_table
from saps_mjx.io.results import RATE_METRICS
from saps_mjx.core.trace_statistics import DISTRIBUTIONS


def value_text(target: dict, x: float) -> str:
    """A target's number as it reads: rates in percent, times in seconds, a distribution's median in
    its unit."""
    if target.get("distribution"):
        return unit_text(DISTRIBUTIONS[target["distribution"]].unit, x)
    return f"{100 * x:.1f}%" if target["statistic"] in RATE_METRICS else f"{x:.2f} s"


def unit_text(unit: str, x) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.1f}%" if unit == "fraction" else f"{x:.3f} {unit}"


def held_out_markdown(record: dict) -> list[str]:
    """The held-out section: per distribution of each pilot cell, the person's held-out episodes
    against the fitted operator's fresh ones (quantiles, W1, KS p), and which it does not reproduce."""
    from saps_mjx.core.trace_statistics import HELD_OUT_EVERY, KS_LEVEL

    held = record.get("held_out") or []
    if not held:
        return []
    qs = held[0]["quantiles"]
    rows = []
    for h in held:
        blank = ["-"] * len(qs)
        rows.append([h["label"], "yes" if h.get("fitted") else "no", "person (held out)", str(h["person_n"]),
                     *([unit_text(h["unit"], q) for q in h["person_quantiles"]] or blank),
                     unit_text(h["unit"], h["w1"]), f"{h['ks_p']:.3g}" if h["ks_p"] is not None else "-"])
        rows.append(["", "", "fitted operator", str(h["operator_n"]),
                     *([unit_text(h["unit"], q) for q in h["operator_quantiles"]] or blank), "", ""])
    missed = lambda fitted: [h["label"] for h in held if not h["reproduced"] and bool(h.get("fitted")) == fitted]
    lines = []
    for fitted, what in ((True, "fitted to"), (False, "not fitted to (no target)")):
        if missed(fitted):
            lines.append(f"Of the distributions it was {what}, the fitted operator does **not** reproduce: "
                         f"{', '.join(missed(fitted))} (KS p < {KS_LEVEL:g}, or no samples on one side).")
    if not lines:
        lines.append(f"The fitted operator reproduces every held-out distribution here (KS p >= {KS_LEVEL:g}); with "
                     f"few episodes that is weak evidence, not agreement shown.")
    return ["## Held out: the person against the fitted operator",
            f"The person's distributions are calibration inputs (teleoperation). One in {HELD_OUT_EVERY} measured "
            f"episodes of each cell (the 2nd, 4th, ... in session order) was held out of the fit; the fitted "
            f"operator is rolled out on the next {record['episodes_per_cell']} episodes of each cell (same seed, "
            f"never seen by the fit). Every distribution is shown, fitted or not. Samples pooled per step or per "
            f"submovement are not independent, so their KS p-values overstate a difference.",
            md_table(["statistic", "fitted", "who", "n", *[f"q{round(100 * q)}" for q in qs], "W1", "KS p"], rows),
            *lines,
            "![held out](calibration_held_out.png)"]


def held_out_plot(record: dict) -> bytes | None:
    """Empirical quantile curves of each held-out distribution, person against fitted operator."""
    import io

    held = record.get("held_out") or []
    if not held:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(len(held), 4)
    rows = -(-len(held) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 2.8 * rows), dpi=100, squeeze=False)
    for ax in axes.ravel()[len(held):]:
        ax.axis("off")
    for ax, h in zip(axes.ravel(), held):
        nan = [float("nan")] * len(h["quantiles"])
        ax.plot(h["quantiles"], h["person_quantiles"] or nan, "o-", label="person (held out)")
        ax.plot(h["quantiles"], h["operator_quantiles"] or nan, "s--", label="fitted operator")
        ax.set_xlabel("quantile", fontsize=8)
        ax.set_ylabel(h["unit"], fontsize=8)
        ax.set_title(f"{h['label']}{'' if h.get('fitted') else ' (not fitted)'}", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def targets_sentence(record: dict) -> str:
    """What the targets are: inputs only, or (a held-out protocol) shared-autonomy outcomes too."""
    outcomes = sorted({t["method"] for t in record["targets"] if t.get("role") == "outcome"})
    if not outcomes:
        return ("Targets are inputs a user measures without a shared-autonomy study (the policy alone, a "
                "teleoperation pilot, a probe); nothing here is a prediction.")
    return (f"**Held-out protocol**: targets include shared-autonomy outcomes ({', '.join(outcomes)}), so "
            f"{', '.join(outcomes)} on this study are fitted, not predicted; what this fit predicts is elsewhere.")


def fit_markdown(record: dict) -> str:
    """calibration.md: the fitted parameters, the loss and the caveat first; then the targets against the fit."""
    pct = value_text
    rows = [[t["label"], t["role"], f"{pct(t, t['target'])} (se {pct(t, t['target_se'])})",
             f"{pct(t, t['fitted'])} [{pct(t, t['fitted_ci'][0])}, {pct(t, t['fitted_ci'][1])}], n = {t['fitted_n']}",
             t["source"]] for t in record["targets"]]
    params = [[p["name"], f"[{p['low']:g}, {p['high']:g}]", f"{p['start']:.4g}", f"{p['fitted']:.4g}"]
              for p in record["parameters"]]
    cost = record["cost"]
    return "\n\n".join([
        f"# Calibration of {record['study']} (scene {record['scene']})",
        "## Fitted parameters",
        md_table(["parameter", "range", "before", "fitted"], params),
        targets_sentence(record),
        "![loss](calibration_loss.png)",
        CAVEAT,
        "## Targets against the fit",
        "Fitted values are means over the calibration's own episodes "
        f"(seed {record['seed']}, {record['episodes_per_cell']} per cell and candidate), 95% intervals (Wilson for "
        "success, bootstrap otherwise).",
        md_table(["target", "role", "target value", "fitted (95% interval)", "source"], rows),
        *distribution_note(record),
        *held_out_markdown(record),
        "## Cost",
        f"{cost['episodes']} episodes simulated in {cost['wall_s']:.0f} s ({cost['generations']} generations of "
        f"CMA-ES, {cost['population_size']} candidates per block, {record['blocks']} independent blocks; backend "
        f"{cost['backend']}, {cost['batch_size']} episodes per call) on {record['machine'].get('device', '')}.",
    ]) + "\n"


def distribution_note(record: dict) -> list[str]:
    """How a distribution target's row reads (its value is a median, its interval a 10-90% range)."""
    if not any(t.get("distribution") for t in record["targets"]):
        return []
    return ["A distribution target (a calibration input from the person's pilot traces) shows the median of the "
            "person's fitted episodes, and the simulated median with its 10-90% range instead of an interval; its "
            "loss is (W1 / se)^2, the Wasserstein-1 distance in standard errors of a difference of means."]


def loss_plot(record: dict) -> bytes:
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curve = record["loss_curve"]
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=110)
    ax.plot([c["episodes"] for c in curve], [c["best_loss"] for c in curve], "o-", label="best so far")
    ax.plot([c["episodes"] for c in curve], [c["generation_min_loss"] for c in curve], ".--", label="generation's best")
    ax.set_xlabel("episodes simulated")
    ax.set_ylabel("loss (sum of squared z)")
    losses = [c["generation_min_loss"] for c in curve] + [c["best_loss"] for c in curve]
    if max(losses) > 20 * max(min(losses), 1.0):  # a log axis only where the loss spans decades
        ax.set_yscale("symlog", linthresh=1.0)
    ax.legend()
    ax.set_title(f"calibration of {record['study']}")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def summary_lines(record: dict) -> list[str]:
    pct = value_text
    lines = [f"{p['name']}: {p['start']:.4g} -> {p['fitted']:.4g}" for p in record["parameters"]]
    lines += [f"{t['label']}: target {pct(t, t['target'])}, fitted {pct(t, t['fitted'])}" for t in record["targets"]]
    lines += [f"held out {h['label']}{'' if h.get('fitted') else ' (not fitted)'}: W1 "
              f"{unit_text(h['unit'], h['w1'])}, KS p {'-' if h['ks_p'] is None else format(h['ks_p'], '.3g')}, "
              f"{'reproduced' if h['reproduced'] else 'NOT reproduced'}" for h in record.get("held_out") or []]
    return lines
