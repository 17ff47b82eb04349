"""Sweep report: files written, CSV contents, markdown and its recommendation, the PNGs."""

from __future__ import annotations

import re
import struct
import warnings

import pytest

from saps_mjx import files
from saps_mjx.reports import sweep_report
from tests.sweep_helpers import K_VALUES, TYPES, synthetic_sweep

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
    names = {"sweep_summary.csv", "report.md", *EXPECTED_PNGS}
    assert {p.rsplit("/", 1)[-1] for p in result["files"]} == names
    assert {p.name for p in out.iterdir()} == names  # no temp files left behind
    assert result["files"][-1].endswith("report.md")  # written last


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
    assert "These 3 arms cannot be told apart at 180 episodes per arm" in section.split("## Conclusion", 1)[1]
    assert "k 11 to 12" in section  # the range of the indistinguishable arms
    assert "`takeover`" in section.split("over budget", 1)[1]  # 55% intervention is out
    # The recommendation closes the report.
    assert md.rstrip().endswith("that test._")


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
    assert {p.name for p in tmp_path.iterdir()} == {"sweep_summary.csv", "report.md"}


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
