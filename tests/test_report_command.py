"""``saps-mjx report`` on a run folder: a run report beside the results, every existing byte kept."""

from __future__ import annotations

import hashlib

import pytest

from saps_mjx.cli import main
from saps_mjx.reports.dataframes import write_episodes
from saps_mjx.io.files import write_json
from saps_mjx.reports.run_report import write_report
from tests.test_run_report import MANIFEST, OFFSET_VARIANTS, synthetic_rows


def digests(folder) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    """A results folder as ``run`` leaves it: episodes, its report, its manifest (written the same way)."""
    folder = tmp_path_factory.mktemp("results") / "libero-distance"
    folder.mkdir()
    rows = [{**r, "stages_done": int(r["success"]), "n_stages": 1} for r in synthetic_rows(variants=OFFSET_VARIANTS)]
    write_episodes(folder, rows)
    record = {**MANIFEST, "budget": 0.3}
    write_report(folder, rows, record)
    write_json(folder / "manifest.json", record)
    return folder


@pytest.mark.parametrize("argv, budget", [([], "0.3"), (["--budget", "0.15"], "0.15")])
def test_report_on_a_run_folder_keeps_every_file_and_writes_a_run_report_beside(run_folder, capsys, argv, budget):
    before = digests(run_folder)
    assert main(["report", str(run_folder), *argv]) == 0
    after = digests(run_folder)
    assert {name: after[name] for name in before} == before  # nothing the run wrote is touched
    new = sorted(set(after) - set(before))
    assert all(name.startswith(f"budget-{budget}/") for name in new)
    assert {"report.md", "report.html", "summary.csv", "success_vs_distance.png"} <= {n.split("/")[-1] for n in new}
    md = (run_folder / f"budget-{budget}" / "report.md").read_text()
    # A run report: the policy alone as the baseline, the per-variant table, the answer at this budget.
    assert md.startswith("# SAPS-MJX report: smoke\n") and "sweep report" not in md
    assert "## Paired tests vs policy-only" in md and "## Success by variant" in md and "| d0.19 |" in md
    assert f"within the {100 * float(budget):.1f}% intervention budget" in md.split("## What ran")[0]
    assert f"budget-{budget}/report.html" in capsys.readouterr().out

