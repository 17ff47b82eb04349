"""``calibration.md`` and ``calibration_loss.png``: what a calibration fitted, to which inputs, at what cost."""

from __future__ import annotations

from saps_mjx.reports.tables import md_table
from saps_mjx.results import RATE_METRICS


def value_text(target: dict, x: float) -> str:
    """A target's number as it reads: rates in percent, times in seconds."""
    return f"{100 * x:.1f}%" if target["statistic"] in RATE_METRICS else f"{x:.2f} s"


def targets_sentence(record: dict) -> str:
    """What the targets are: inputs only, or (a held-out protocol) shared-autonomy outcomes too."""
    outcomes = sorted({t["method"] for t in record["targets"] if t.get("role") == "outcome"})
    if not outcomes:
        return ("Targets are inputs a user measures without a shared-autonomy study (the policy alone, a "
                "teleoperation pilot, a probe); nothing here is a prediction.")
    return (f"**Held-out protocol**: targets include shared-autonomy outcomes ({', '.join(outcomes)}), so "
            f"{', '.join(outcomes)} on this study are fitted, not predicted; what this fit predicts is elsewhere.")


def fit_markdown(record: dict) -> str:
    pct = value_text
    rows = [[t["label"], t["role"], f"{pct(t, t['target'])} (se {pct(t, t['target_se'])})",
             f"{pct(t, t['fitted'])} [{pct(t, t['fitted_ci'][0])}, {pct(t, t['fitted_ci'][1])}], n = {t['fitted_n']}",
             t["source"]] for t in record["targets"]]
    params = [[p["name"], f"[{p['low']:g}, {p['high']:g}]", f"{p['start']:.4g}", f"{p['fitted']:.4g}"]
              for p in record["parameters"]]
    cost = record["cost"]
    return "\n\n".join([
        f"# Calibration of {record['study']} (scene {record['scene']})",
        targets_sentence(record) + " Fitted values are means over the calibration's own episodes "
        f"(seed {record['seed']}, {record['episodes_per_cell']} per cell and candidate), 95% intervals (Wilson for "
        "success, bootstrap otherwise).",
        md_table(["target", "role", "target value", "fitted (95% interval)", "source"], rows),
        "## Fitted parameters",
        md_table(["parameter", "range", "before", "fitted"], params),
        "## Cost",
        f"{cost['episodes']} episodes simulated in {cost['wall_s']:.0f} s ({cost['generations']} generations of "
        f"CMA-ES, {cost['population_size']} candidates per block, {record['blocks']} independent blocks; backend "
        f"{cost['backend']}, {cost['batch_size']} episodes per call) on {record['machine'].get('device', '')}.",
        "![loss](calibration_loss.png)",
    ]) + "\n"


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
    return lines
