"""Sweep report: files written, CSV contents, markdown and its recommendation, the PNGs."""

from __future__ import annotations

import re
import struct
import warnings

import pytest
from matplotlib.colors import to_hex

from saps_mjx.io import files
from saps_mjx.reports import sweep_report
from saps_mjx.statistics.recommendation import recommend
from saps_mjx.statistics.rows import with_arms
from saps_mjx.statistics.summaries import summarize_arms
from tests.sweep_helpers import K_VALUES, TYPES, synthetic_sweep
from tests.test_figures import legend_clear_of_axes, overlapping_texts, texts_outside

MANIFEST = {"sweep": "k-eps-grid", "seed": 7}
EXPECTED_PNGS = {"sweep_k.png", "sweep_eps.png", "heatmap_cosine_k_x_eps.png", "pareto.png", "operator_types.png"}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return out, sweep_report.write_sweep_report(out, synthetic_sweep(), MANIFEST, budget=0.3)


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk (which must come first)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_writes_every_file_and_nothing_else(written):
    out, result = written
    names = {"sweep_summary.csv", "report.md", "report.html", *EXPECTED_PNGS}
    assert {p.rsplit("/", 1)[-1] for p in result["files"]} == names
    assert {p.name for p in out.iterdir()} == names  # no temp files left behind
    assert result["files"][-2].endswith("report.md")  # after every image it links
    assert (out / "report.html").read_text().count("data:image/png;base64,") == len(EXPECTED_PNGS)


def test_every_png_is_a_real_image(written):
    out, _ = written
    for name in EXPECTED_PNGS:
        data = (out / name).read_bytes()
        width, height = png_size(data)
        assert width >= 400 and height >= 300, name
        assert len(data) > 10_000, name  # more than an empty canvas


def test_summary_csv(written):
    out, _ = written
    back = files.read_csv(out / "sweep_summary.csv")
    n_arms = len(K_VALUES) * 3 + 2
    pooled = [r for r in back if r["operator_type"] == "all"]
    assert len(pooled) == n_arms and len(back) == n_arms * (1 + len(TYPES))
    assert list(back[0])[: len(sweep_report.LEAD_COLUMNS)] == sweep_report.LEAD_COLUMNS
    for r in back:
        assert r["success_ci_low"] <= r["success_rate"] <= r["success_ci_high"]
        assert r["intervention_rate_ci_low"] <= r["intervention_rate"] <= r["intervention_rate_ci_high"]


def test_report_md_recommends_the_best_arm(written):
    out, result = written
    md = (out / "report.md").read_text()
    assert result["recommendation"]["best"]["arm"] == "cosine_k12_eps0.01"
    section = md.split("## Pre-screening recommendation", 1)[1]
    assert "**Recommended: `cosine_k12_eps0.01`**" in section
    assert "30.0%" in section and "Holm" in section
    # Three arms within budget cannot be told apart: the report says so instead of calling the choice robust.
    assert "robust" not in section and "not decided" in section
    assert "k 11 to 12" in section  # the range of the indistinguishable arms
    assert "`takeover`" in section.split("over budget", 1)[1]  # 55% intervention is out


def sections(md: str) -> dict[str, str]:
    """Each ``## `` section's text by its heading, in order."""
    parts = md.split("\n## ")[1:]
    return {p.split("\n", 1)[0]: p.split("\n", 1)[1] for p in parts}


def test_report_md_opens_with_the_answer_its_reasons_and_the_caveat(written):
    out, _ = written
    md = (out / "report.md").read_text()
    answer = next(iter(sections(md).items()))
    assert answer[0] == "Answer"
    text = answer[1]
    assert text.lstrip().startswith("**Answer: these episodes cannot decide.** These 3 arms cannot be told apart "
                                    "at 180 episodes per arm")
    considered = text.split("Arms considered", 1)[1].split("Excluded:", 1)[0]
    # Every within-budget arm is named (8 shown, the rest counted), the best first.
    assert considered.index("`cosine_k12_eps0.01`") < considered.index("`cosine_k11_eps0.01`")
    assert "(9 of 14)" in considered and "and 1 more arms within the budget" in considered
    excluded = text.split("Excluded:", 1)[1]
    for arm in ("takeover", "cosine_k2_eps0.1", "cosine_k12_eps0.1"):
        assert f"`{arm}`" in excluded and "over the 30.0% budget" in excluded
    assert "within noise" not in excluded  # 35% and 55% with tight intervals: clearly over
    assert "![Pareto front](pareto.png)" in text and "Simulated operators, not people" in text
    assert "|---" not in text  # the tables come after the answer


def test_a_budget_edge_within_noise_is_flagged(tmp_path):
    # eps = 0.1 gives cosine a mean intervention of about 35%: at a 35% budget its interval holds the budget.
    sweep_report.write_sweep_report(tmp_path, synthetic_sweep(episodes=4), MANIFEST, budget=0.35)
    answer = sections((tmp_path / "report.md").read_text())["Answer"]
    flagged = [line for line in answer.splitlines() if "within noise" in line or "reaches past" in line]
    assert flagged and all("eps0.1" in line for line in flagged)


def test_long_tables_are_collapsed_in_the_page(written):
    out, result = written
    page = (out / "report.html").read_text()
    assert page.count("<details>") >= 3 and f"<summary>All {len(result['summary'])} arms, best first</summary>" in page


def test_report_md_links_only_existing_pngs(written):
    out, _ = written
    md = (out / "report.md").read_text()
    links = set(re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md))
    assert links == EXPECTED_PNGS
    assert all((out / name).exists() for name in links)


def test_operator_sweep_gets_its_own_plot(tmp_path):
    rows = [{**r, "op.delay_steps": d} for d in (0, 3) for r in synthetic_sweep(episodes=4)
            if r["method"] in ("takeover", "policy")]
    result = sweep_report.write_sweep_report(tmp_path, rows, {}, budget=0.6)
    names = {p.rsplit("/", 1)[-1] for p in result["files"]}
    assert "sweep_op_delay_steps.png" in names
    assert "delay_steps=3" in (tmp_path / "report.md").read_text()


def test_no_arm_within_budget(tmp_path):
    rows = [r for r in synthetic_sweep(episodes=4) if r["method"] == "takeover"]
    result = sweep_report.write_sweep_report(tmp_path, rows, {}, budget=0.1)
    assert result["recommendation"]["best"] is None
    md = (tmp_path / "report.md").read_text()
    assert "No arm is within the budget" in md
    assert "operator_types.png" not in md and not (tmp_path / "operator_types.png").exists()


def test_empty_rows(tmp_path):
    result = sweep_report.write_sweep_report(tmp_path, [], {}, budget=0.3)
    assert result["summary"] == [] and result["recommendation"]["best"] is None
    md = (tmp_path / "report.md").read_text()
    assert "No episodes" in md and "![" not in md
    assert {p.name for p in tmp_path.iterdir()} == {"sweep_summary.csv", "report.md", "report.html"}


def test_bad_budget_fails_before_writing(tmp_path):
    with pytest.raises(ValueError, match=r"^budget: .*\[0, 1\]"):
        sweep_report.write_sweep_report(tmp_path / "out", synthetic_sweep(episodes=2), {}, budget=1.3)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_many_arms_stay_readable(tmp_path):
    # 40 method names: legends and labels are capped, a colormap replaces tab10.
    rows = [{**r, "method": f"{r['method']}_{i}", "method_name": f"m{i}"} for i in range(40)
            for r in synthetic_sweep(episodes=2, types=("expert",)) if r["method"].startswith("cosine_k2")]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # e.g. a legend so tall the layout collapses
        result = sweep_report.write_sweep_report(tmp_path, rows, {}, budget=0.5)
    md = (tmp_path / "report.md").read_text()
    assert "Showing the best 20 of 120 rows" in md
    assert png_size((tmp_path / "pareto.png").read_bytes())[0] < 2000
    assert len(result["summary"]) == 120


def test_diverged_episodes_are_counted_per_arm(tmp_path):
    rows = synthetic_sweep()
    arm = rows[0]["method"]
    hit = [r for r in rows if r["method"] == arm][:3]
    for r in hit:
        r["diverged"], r["success"] = True, False
    sweep_report.write_sweep_report(tmp_path, rows, MANIFEST, budget=0.3)
    pooled = {r["arm"]: r for r in files.read_csv(tmp_path / "sweep_summary.csv") if r["operator_type"] == "all"}
    assert pooled[arm]["diverged"] == 3 and sum(r["diverged"] for r in pooled.values()) == 3
    lines = (tmp_path / "report.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| arm | method | episodes |"))
    row = next(line for line in lines if line.startswith(f"| {arm} | {hit[0]['method_name']} |"))
    assert header.rstrip(" |").endswith("diverged") and row.rstrip(" |").endswith("| 3")


# ---------------------------------------------------------------- figures, as laid out before saving


@pytest.fixture(scope="module")
def sweep_rows():
    return with_arms(synthetic_sweep(episodes=6))


def many_methods(n: int) -> list[dict]:
    """The cosine arms of a small sweep, repeated under ``n`` method names."""
    base = [r for r in synthetic_sweep(episodes=2, types=("expert",)) if r["method"].startswith("cosine")]
    return with_arms([{**r, "method": f"{r['method']}_{i}", "method_name": f"method_{i}_long_name"}
                      for i in range(n) for r in base])


def assert_laid_out(fig) -> None:
    assert not overlapping_texts(fig)
    assert not texts_outside(fig)


@pytest.mark.parametrize("n", [2, 30])
def test_parameter_plot_legend_fits_beside_the_axes(n):
    fig = sweep_report.parameter_figure(many_methods(n), "k")
    assert legend_clear_of_axes(fig)
    (legend,) = fig.legends
    assert len(legend.get_texts()) == n
    assert len({to_hex(h.get_color()) for h in legend.legend_handles}) == n  # no colour repeats
    assert_laid_out(fig)


def test_parameter_plot_says_how_many_methods_it_leaves_out():
    fig = sweep_report.parameter_figure(many_methods(sweep_report.MAX_LINES + 2), "k")
    assert len(fig.legends[0].get_texts()) == sweep_report.MAX_LINES
    assert "2 more methods not shown" in fig.get_suptitle().replace("\n", " ")


def test_heatmap_tick_labels_are_rounded(sweep_rows):
    rows = [{**r, "eps": r["eps"] * 1.31607} for r in sweep_rows]
    fig = sweep_report.heatmap_figure(rows, "cosine", "k", "eps")
    (ax, _colour_bar) = fig.axes
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0.00132", "0.0132", "0.132"]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["2", "6", "11", "12"]
    assert_laid_out(fig)


def test_heatmap_colour_bar_is_in_the_cells_units(sweep_rows):
    fig = sweep_report.heatmap_figure(sweep_rows, "cosine", "k", "eps")
    (ax, colour_bar) = fig.axes
    cells = [t.get_text() for t in ax.texts]
    assert colour_bar.get_ylabel() == "success (%)" and colour_bar.get_ylim() == (0.0, 100.0)
    assert max(float(c) for c in cells) > 1  # the annotations are percentages, on the bar's own scale
    image = ax.get_images()[0]
    assert sorted(f"{v:.0f}" for v in image.get_array().compressed()) == sorted(cells)


def test_a_lone_operator_type_bar_is_a_bar_not_the_figure(sweep_rows):
    rows = [r for r in sweep_rows if r["operator_type"] == "novice" and r["method"] in ("policy", "cosine_k12_eps0.01")]
    fig = sweep_report.operator_types_figure(recommend(rows, 0.3))
    (ax,) = fig.axes
    (bar,) = ax.patches
    low, high = sorted(ax.get_ylim())
    assert bar.get_height() / (high - low) < 0.4
    assert_laid_out(fig)


def test_pareto_plot_keeps_its_labels_apart(sweep_rows):
    summary = summarize_arms(sweep_rows, n_boot=50)
    fig = sweep_report.pareto_figure(summary, 0.3)
    assert legend_clear_of_axes(fig)
    assert_laid_out(fig)


def _recommendation(rows, **changes_to_first_type):
    rec = recommend(rows, 0.3)
    first = rec["by_operator_type"][0]
    rec["by_operator_type"][0] = {**first, **changes_to_first_type}
    return rec


def test_operator_types_draw_one_bar_where_a_types_best_is_the_recommended_arm(sweep_rows):
    rec = _recommendation(sweep_rows)
    assert all(t["best"]["arm"] == t["overall_best"]["arm"] for t in rec["by_operator_type"])  # the data's case
    fig = sweep_report.operator_types_figure(rec)
    (ax,) = fig.axes
    assert len(ax.patches) == len(TYPES)  # not two identical bars per type
    values = [t.get_text() for t in ax.texts]
    assert values == [f"{100 * t['best']['success_rate']:.0f}% of {t['best']['episodes']}" for t in rec["by_operator_type"]]
    assert_laid_out(fig)


def test_operator_types_draw_two_bars_where_the_best_differs(sweep_rows):
    other = summarize_arms([r for r in sweep_rows if r["arm"] == "cosine_k11_eps0.01"], n_boot=0)[0]
    rec = _recommendation(sweep_rows, best={**other, "arm": other["arm"]})
    fig = sweep_report.operator_types_figure(rec)
    (ax,) = fig.axes
    assert len(ax.patches) == len(TYPES) + 1
    assert len(fig.legends[0].get_texts()) == 3  # the type's best, the recommended arm, and both in one
    assert_laid_out(fig)
