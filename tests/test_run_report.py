"""Run report: files written, CSV shape, markdown content and the PNG."""

from __future__ import annotations

import random

from rich.console import Console

from saps_mjx.io import files
from saps_mjx.reports import run_report as report
from saps_mjx.reports import tables
from saps_mjx.statistics.summaries import summarize_variants
from tests.test_figures import legend_clear_of_axes, overlapping_texts, texts_outside

METHODS = ["policy", "takeover", "cosine"]
VARIANTS = [("nominal", 0.0), ("d0.08", 0.08)]
# Offsets whose success depends on direction as much as distance: two of them 3 mm apart.
OFFSET_VARIANTS = [("nominal", 0.0), ("d0.19", 0.187), ("d0.20_a", 0.235), ("d0.20_b", 0.2377), ("d0.29", 0.291)]
# LIBERO-PRO-like variants: tasks and swaps, most at distance 0, so no distance series.
TASK_VARIANTS = [("task_bowl", 0.0), ("task_mugs", 0.0), ("task_plate", 0.0), ("swap_juice", 0.05),
                 ("swap_milk", 0.0)]
MANIFEST = {"study": "smoke", "episodes": 10, "seed": 7, "backend": "mjx", "device": "cpu",
            "wall_s": 12.5, "compile_s": 3.0}


def synthetic_rows(scenes=("lift",), episodes=10, variants=VARIANTS):
    rng = random.Random(0)
    rows = []
    for scene in scenes:
        for vi, (variant, d) in enumerate(variants):
            for mi, method in enumerate(METHODS):
                for ep in range(episodes):
                    success = rng.random() < 0.9 - 4 * d + 0.05 * mi
                    rows.append({
                        "scene": scene, "variant": variant, "variant_index": vi, "distance_m": d,
                        "dx_m": d, "dy_m": 0.0, "method": method, "k": 6.0, "eps": 1e-3, "alpha": 0.5,
                        "episode": ep, "seed": 7, "success": success, "diverged": False,
                        "completion_time_s": rng.uniform(3, 8), "intervention_rate": 0.1 * mi,
                        "ee_path_m": rng.uniform(0.5, 1.5), "mean_alpha": 1 - 0.1 * mi, "steps": 200,
                    })
    return rows


def test_write_report_files(tmp_path):
    out = tmp_path / "run"
    result = report.write_report(out, synthetic_rows(), MANIFEST)
    names = {"summary.csv", "success_vs_distance.png", "report.md", "report.html"}
    assert {p.rsplit("/", 1)[-1] for p in result["files"]} == names
    assert "data:image/png;base64," in (out / "report.html").read_text()  # the plot travels inside the page
    assert {p.name for p in out.iterdir()} == names  # no temp files left behind
    assert len(result["summary"]) == 6
    assert [t["method"] for t in result["tests"]] == ["takeover", "cosine"]


def test_summary_csv_parses_back(tmp_path):
    report.write_report(tmp_path, synthetic_rows(), MANIFEST)
    back = files.read_csv(tmp_path / "summary.csv")
    assert len(back) == len(VARIANTS) * len(METHODS)
    header = list(back[0])
    assert header[: len(report.LEAD_COLUMNS)] == report.LEAD_COLUMNS
    assert {"successes", "diverged", "k", "eps", "alpha", "mean_alpha"} <= set(header)
    assert all(r["episodes"] == 10 and 0 <= r["success_rate"] <= 1 for r in back)


def test_report_md_content(tmp_path):
    report.write_report(tmp_path, synthetic_rows(), MANIFEST)
    md = (tmp_path / "report.md").read_text()
    for method in METHODS:
        assert method in md
    assert "![success vs distance](success_vs_distance.png)" in md
    assert "smoke" in md and "12.5 s" in md and "Seed 7" in md
    assert "one-sided" in md


def test_operator_types_pair_within_their_type(tmp_path):
    # A sweep's rows repeat episode indices per operator type; each type pairs with itself.
    rows = [{**r, "operator_type": t} for t in ("expert", "novice") for r in synthetic_rows()]
    result = report.write_report(tmp_path, rows, MANIFEST)
    assert [t["n_pairs"] for t in result["tests"]] == [2 * 10 * len(VARIANTS)] * 2


def test_png_is_real(tmp_path):
    report.write_report(tmp_path, synthetic_rows(scenes=("lift", "push")), MANIFEST)
    png = (tmp_path / "success_vs_distance.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(png) > 5_000


def test_empty_run_and_sparse_manifest(tmp_path):
    result = report.write_report(tmp_path, [], {})
    assert result["summary"] == [] and result["tests"] == []
    assert "unnamed" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "success_vs_distance.png").read_bytes().startswith(b"\x89PNG")


def test_formatting():
    assert tables.fmt_p(0.0390625) == "3.9e-02"
    assert tables.fmt_p(float("nan")) == "n/a"
    assert tables.fmt_signed_pp(0.23) == "+23.0 pp" and tables.fmt_signed_pp(float("nan")) == "n/a"
    s = {"success_rate": 0.85, "success_ci_low": 0.621, "success_ci_high": 0.968, "completion_time_s": 6.3}
    assert tables.fmt_ci_pct(s) == "85.0% [62.1, 96.8]"
    assert tables.fmt_ci_num(s, "completion_time_s") == "6.30 [n/a]"
    assert tables.md_table(["a|b"], [[1]]) == "| a\\|b |\n|---|\n| 1 |"


def test_format_summary_table_renders():
    result_summary = summarize_variants(synthetic_rows())
    table = report.format_summary_table(result_summary)
    assert [c.header for c in table.columns] == ["variant", "distance (m)", "method", "success [95% CI]",
                                                  "intervention", "time (s)", "path (m)"]
    console = Console(width=160, record=True)
    console.print(table)
    text = console.export_text()
    assert "d0.08" in text and "cosine" in text and "%" in text


def test_every_report_says_what_was_set_and_what_is_predicted():
    from saps_mjx.experiments import get_study
    from saps_mjx.reports.provenance import ROLE_OF_POLICY_ONLY, ROLE_OF_SHARED, provenance_markdown

    md = provenance_markdown({"config": get_study("libero-pro-proxy").to_dict()})
    lines = md.splitlines()
    assert lines[0] == "## Provenance: what was set, and what is predicted"
    calibrated = [line for line in lines if "calibrated to the policy's autonomous success" in line]
    assert any(line.startswith("| libero-pro.task_mugs.confusion | 0.95 |") for line in calibrated)
    assert f"| cosine | {ROLE_OF_SHARED} |" in lines and f"| policy | {ROLE_OF_POLICY_ONLY} |" in lines
    assert "| method cosine | eps = 0.001; k = 6 |" in md
    pick = provenance_markdown({"config": get_study("libero-distance").to_dict()})
    assert "libero-pro." not in pick and "setup.distance_offsets" in pick  # only the scene's own inputs


def _joining_lines(ax) -> list:
    """Lines drawn through more than one point (markers-only lines and error bars do not join)."""
    return [line for line in ax.get_lines()
            if line.get_linestyle() not in ("None", "none", "", " ") and len(line.get_xdata()) > 1]


def _method_xs(ax) -> list[list[float]]:
    return [list(container.lines[0].get_xdata()) for container in ax.containers]  # each method's points


def test_variants_along_distance_are_unjoined_dodged_points():
    summary = summarize_variants(synthetic_rows(variants=VARIANTS))
    fig = report.success_vs_distance_figure(summary)
    (ax,) = fig.axes
    assert not _joining_lines(ax)
    assert [container.get_label() for container in ax.containers] == METHODS
    xs = _method_xs(ax)
    for at_one_distance in zip(*xs):
        assert len(set(at_one_distance)) == len(METHODS)  # dodged: no two methods on one x
    for method_xs in xs:  # to scale, by a shift small next to the 8 cm between the distances
        assert max(abs(x - d) for x, (_, d) in zip(method_xs, VARIANTS)) < 0.005
    assert ax.get_xlabel() == "perturbation distance (m)"
    assert not overlapping_texts(fig) and not texts_outside(fig)
    assert legend_clear_of_axes(fig)


def test_offsets_too_close_to_dodge_get_a_slot_each_and_never_interleave():
    # 0.235 m and 0.2377 m: drawn to scale, the methods' points at one would fall among the other's.
    summary = summarize_variants(synthetic_rows(variants=OFFSET_VARIANTS))
    assert report.is_crowded(summary)
    fig = report.success_vs_distance_figure(summary, "smoke: A study")
    (ax,) = fig.axes
    assert not _joining_lines(ax)
    xs = _method_xs(ax)
    at_each_offset = list(zip(*xs))
    for left, right in zip(at_each_offset, at_each_offset[1:]):
        assert max(left) < min(right)  # every point of one offset left of every point of the next
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["0.000\nnominal", "0.187\nd0.19", "0.235\na", "0.238\nb", "0.291\nd0.29"]
    assert "not to scale" in ax.get_xlabel() and fig.get_suptitle() == "smoke: A study"
    assert not overlapping_texts(fig) and not texts_outside(fig)
    assert legend_clear_of_axes(fig)


def test_the_plot_is_titled_from_the_study_description():
    manifest = {"study": "libero-distance", "config": {"description": (
        "The default: the SAPS paper's LIBERO distance study as it ran with people (the human-limited "
        "novice operator); 20 episodes per cell.")}}
    assert report.figure_title(manifest) == "libero-distance: The SAPS paper's LIBERO distance study as it ran with people"
    assert report.figure_title({"study": "bare"}) == "bare"


def test_variants_sharing_a_distance_get_one_bar_per_variant_and_method():
    summary = summarize_variants(synthetic_rows(scenes=("libero-pro",), variants=TASK_VARIANTS))
    fig = report.success_vs_distance_figure(summary)
    (ax,) = fig.axes
    assert len(ax.patches) == len(TASK_VARIANTS) * len(METHODS)
    assert [t.get_text() for t in ax.get_xticklabels()] == [v for v, _ in TASK_VARIANTS]
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == sorted(round(s["success_rate"], 6) for s in summary)
    assert not _joining_lines(ax)
    assert not overlapping_texts(fig) and not texts_outside(fig)
    assert legend_clear_of_axes(fig)


def test_each_scene_gets_its_own_kind_of_panel():
    rows = synthetic_rows(variants=OFFSET_VARIANTS) + synthetic_rows(scenes=("libero-pro",), variants=TASK_VARIANTS)
    fig = report.success_vs_distance_figure(summarize_variants(rows))
    pick, libero = fig.axes
    assert not pick.patches and len(pick.containers) == len(METHODS)
    assert len(libero.patches) == len(TASK_VARIANTS) * len(METHODS)
    assert len(fig.legends) == 1 and len(fig.legends[0].get_texts()) == len(METHODS)  # one legend, each method once


def test_is_distance_series():
    def rows(*distances):
        return [{"variant": f"v{i}", "distance_m": d} for i, d in enumerate(distances)]

    assert report.is_distance_series(rows(0.0, 0.08, 0.187))
    assert not report.is_distance_series(rows(0.0, 0.0, 0.05))  # two variants at one distance
    assert not report.is_distance_series(rows(0.1))  # one variant is no series
    assert not report.is_distance_series(rows(0.0, float("nan")))


def test_report_opens_with_the_answer_its_reasons_and_the_caveat(tmp_path):
    # Cosine's intervention scatters about 31%, just over the 30% budget: excluded, but within noise of it.
    rng = random.Random(1)
    rows = [{**r, "intervention_rate": 0.31 + rng.uniform(-0.08, 0.08)} if r["method"] == "cosine" else r
            for r in synthetic_rows(variants=OFFSET_VARIANTS)]
    report.write_report(tmp_path, rows, {**MANIFEST, "budget": 0.3})
    md = (tmp_path / "report.md").read_text()
    first = md.split("\n## ", 2)[1]
    assert first.startswith("Answer\n") and "**Answer:" in first
    considered = first.split("Arms considered", 1)[1].split("Excluded:", 1)[0]
    assert "(2 of 3)" in considered and "`policy`" in considered and "`takeover`" in considered
    excluded = first.split("Excluded:", 1)[1]
    assert "`cosine`" in excluded and "over the 30.0% budget **but within noise of it**" in excluded
    assert "![success vs distance](success_vs_distance.png)" in first and "Simulated operators, not people" in first
    # The long per-variant table comes after the short ones, folded in the page.
    assert md.index("## Pooled over variants") < md.index("## Success by variant")
    page = (tmp_path / "report.html").read_text()
    assert "<details><summary>Every variant and method (15 rows; also in summary.csv)</summary>" in page
