"""The paper's CALVIN chain columns on hand-made run_study rows."""

import pytest

from saps_mjx.reports.run_report import chain_section, format_chain_table
from saps_mjx.statistics.chains import attempted, chain_table


def _row(method, done, steps=100, path=1.0, human=0.0, n=5):
    return {"method": method, "stages_done": done, "n_stages": n, "steps": steps, "ee_path_m": path,
            "intervention_rate": human}


def test_attempted_counts_the_first_failure():
    assert attempted(_row("p", 0)) == 1
    assert attempted(_row("p", 3)) == 4
    assert attempted(_row("p", 5)) == 5


def test_chain_table_columns():
    rows = [_row("policy", 5, steps=500, path=2.5), _row("policy", 2, steps=300, path=1.5),
            _row("policy", 0, steps=240, path=0.5), _row("policy", 4, steps=700, path=3.0),
            _row("cosine", 5, steps=400, path=2.0, human=0.2), _row("cosine", 5, steps=450, path=2.0, human=0.1)]
    table = chain_table(rows)
    assert [t["method"] for t in table] == ["policy", "cosine"]
    p, c = table
    # policy: done 5, 2, 0, 4 -> attempted 5, 3, 1, 5 = 14
    assert p["chains"] == 4
    assert p["st_sr"] == pytest.approx(11 / 14)
    assert p["mean_completed"] == pytest.approx(11 / 4)
    assert [p[f"st_{k}"] for k in range(1, 6)] == pytest.approx([0.75, 0.75, 0.5, 0.5, 0.25])
    assert p["timesteps"] == pytest.approx(1740 / 14)
    assert p["ee_path_m"] == pytest.approx(7.5 / 14)
    assert p["human_pct"] == 0.0
    assert c["st_sr"] == 1.0 and c["mean_completed"] == 5.0 and c["st_5"] == 1.0
    assert c["human_pct"] == pytest.approx(15.0)
    assert c["timesteps"] == pytest.approx(85.0)


def test_all_failing_at_the_first_subtask():
    t, = chain_table([_row("teleop", 0), _row("teleop", 0)])
    assert t["st_sr"] == 0.0 and t["mean_completed"] == 0.0 and t["st_1"] == 0.0


def test_format_has_the_paper_columns():
    text = format_chain_table(chain_table([_row("policy", 3, human=0.5)]))
    head, sep, line = text.splitlines()
    assert head.count("|") == sep.count("|") == line.count("|")
    for col in ("ST-SR", "Mean/5", "ST-1", "ST-5", "EE path", "Timesteps", "Human %"):
        assert col in head
    assert "75.00%" in line and "3.000" in line and "50.00%" in line


def test_chain_section_only_for_five_subtask_chains():
    assert chain_section([_row("policy", 1, n=2)]) == []
    title, table, legend = chain_section([_row("policy", 1, n=2), _row("policy", 4)])
    assert "CALVIN" in title and table.splitlines()[2].startswith("| policy | 1 |") and "ST-SR" in legend
