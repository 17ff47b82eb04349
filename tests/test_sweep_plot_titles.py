"""A sweep's figures are titled with what the sweep is, in its own description's words (never its
internal scene name), then what each shows; the title reads at the default size and stays clear of
the legend, as laid out before saving."""

from __future__ import annotations

import pytest

from saps_mjx.reports import run_report, sweep_report
from saps_mjx.reports.figures import TITLE_POINTS
from saps_mjx.statistics.recommendation import recommend
from saps_mjx.statistics.rows import with_arms
from saps_mjx.statistics.summaries import summarize_arms, summarize_variants
from tests.sweep_helpers import synthetic_sweep
from tests.test_figures import legend_clear_of_axes, overlapping_texts, texts_outside
from tests.test_run_report import synthetic_rows

DESCRIPTION = "Cosine arbitration over k x eps, with takeover and blending, on the far box offsets."
MANIFEST = {"sweep": "cosine-k-eps", "study": "cosine-k-eps", "scene": "pick",
            "config": {"name": "cosine-k-eps", "scene": "pick", "description": DESCRIPTION}}
ABOUT = DESCRIPTION.rstrip(".")


def test_a_sweeps_title_is_its_description_and_never_its_scene():
    assert sweep_report.sweep_title(MANIFEST) == ABOUT
    lead = {**MANIFEST, "config": {**MANIFEST["config"], "description": "Scene check: takeover vs cosine; 4 arms."}}
    assert sweep_report.sweep_title(lead) == "Takeover vs cosine"  # the first clause, its label dropped
    assert sweep_report.sweep_title({"sweep": "bare", "scene": "pick", "config": {"scene": "pick"}}) == "sweep bare"


@pytest.fixture(scope="module")
def figures():
    rows = with_arms(synthetic_sweep(episodes=6))
    summary = summarize_arms(rows, n_boot=50)
    about = sweep_report.sweep_title(MANIFEST)
    return {"parameter": sweep_report.parameter_figure(rows, "k", about),
            "heatmap": sweep_report.heatmap_figure(rows, "cosine", "k", "eps", about),
            "pareto": sweep_report.pareto_figure(summary, 0.3, about),
            "operator types": sweep_report.operator_types_figure(recommend(rows, 0.3), about)}


@pytest.mark.parametrize("name", ["parameter", "heatmap", "pareto", "operator types"])
def test_every_sweep_figure_opens_its_title_with_the_sweep_and_lays_it_out_clear(figures, name):
    fig = figures[name]
    title = fig._suptitle
    text = " ".join(title.get_text().split("\n"))
    assert text.startswith(ABOUT + " ") and len(text) > len(ABOUT) + 5  # then what the figure shows
    assert "pick" not in text
    assert title.get_fontsize() >= TITLE_POINTS  # above the tick labels' size, as every report title
    assert not overlapping_texts(fig) and not texts_outside(fig)
    if fig.legends:
        assert legend_clear_of_axes(fig)


def test_a_long_title_stays_clear_of_a_wide_legend():
    # a sweep's per-variant report: two dozen arms make a two-column legend beside a one-panel plot
    rows = [{**r, "method": f"{r['method']}_{i}"} for i in range(5) for r in synthetic_rows()]
    fig = run_report.success_vs_distance_figure(summarize_variants(rows), f"cosine-k-eps: {ABOUT}")
    assert len(fig.legends[0].get_texts()) == len({r["method"] for r in rows}) >= 15
    assert not overlapping_texts(fig) and not texts_outside(fig)
    assert legend_clear_of_axes(fig)
