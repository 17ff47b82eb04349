"""scripts/plot_slots.py: episodes/s against slots from run manifests, a stopped run named, not drawn."""

import csv
import json

from helpers import load_script

plot_slots = load_script("plot_slots")


def write_run(folder, slots, episodes, wall_s, compile_s, nested=True):
    folder.mkdir()
    info = {"backend": "mjx-warp", "batch_size": slots, "episodes_total": episodes,
            "wall_s": wall_s, "compile_s": compile_s}
    (folder / "manifest.json").write_text(json.dumps({"run": info} if nested else info))


def test_rows_sorted_by_slots_with_the_rate_over_the_rollout(tmp_path, capsys):
    write_run(tmp_path / "big", 16384, 50000, 25.0, 5.0)
    write_run(tmp_path / "small", 4096, 50000, 50.0, 10.0, nested=False)
    (tmp_path / "stopped").mkdir()
    out, table = tmp_path / "slots.png", tmp_path / "slots.csv"
    code = plot_slots.main([str(tmp_path / "big"), str(tmp_path / "small"), str(tmp_path / "stopped"),
                            "--out", str(out), "--csv", str(table)])
    assert code == 0
    assert out.stat().st_size > 1000
    rows = list(csv.DictReader(table.open()))
    assert [int(r["slots"]) for r in rows] == [4096, 16384]
    assert [float(r["episodes_per_s"]) for r in rows] == [1250.0, 2500.0]  # 50,000 / (wall - compile)
    assert "stopped has no manifest" in capsys.readouterr().err


def test_no_manifest_at_all_is_exit_2(tmp_path, capsys):
    (tmp_path / "stopped").mkdir()
    assert plot_slots.main([str(tmp_path / "stopped"), "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_rows_from_a_table_csv_get_their_rate_recomputed(tmp_path):
    table = tmp_path / "table.csv"
    table.write_text("run,backend,slots,episodes,wall_s,compile_s,rollout_s\n"
                     "b,mjx-warp,8192,50000,27.5,3.4,25.0\na,mjx-warp,4096,1000,,,2.0\n")
    out_csv = tmp_path / "out.csv"
    assert plot_slots.main([str(table), "--out", str(tmp_path / "s.png"), "--csv", str(out_csv)]) == 0
    rows = list(csv.DictReader(out_csv.open()))
    assert [(int(r["slots"]), float(r["episodes_per_s"])) for r in rows] == [(4096, 500.0), (8192, 2000.0)]
