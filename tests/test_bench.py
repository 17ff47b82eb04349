"""``saps-mjx bench --study``: the row of a whole study's throughput, its table and the command."""

import json

import pytest

from saps_mjx.analyses import bench
from saps_mjx.cli import main
from saps_mjx.io.files import csv_text, read_csv
from saps_mjx.scenes import get_scene
from tests.helpers import small_study

STUDY_COLUMNS = ("backend", "study", "batch", "episodes", "episodes_per_s", "useful_physics_steps_per_s",
                 "raw_physics_steps_per_s", "ratio", "live_share", "compile_s", "cache_hit", "peak_mem_mb")


def _info(**kw):
    return {"backend": "mujoco", "batch_size": 4, "devices": 1, "horizon": 240, "wall_s": 12.0, "compile_s": 2.0,
            "cache_hit": False, **kw}


def test_study_row_counts_only_live_steps_against_the_rollout_time():
    scene = get_scene("pick")
    rows = [{"steps": 120}, {"steps": 240}, {"steps": 60}, {"steps": 60}]
    r = bench.study_row(small_study(), scene, rows, _info(), raw_rate=1000.0)
    assert r["rollout_s"] == 10.0 and r["episodes_per_s"] == 0.4  # compile time is not rollout time
    assert r["useful_physics_steps_per_s"] == 480 * scene.n_substeps / 10.0
    assert r["ratio"] == r["useful_physics_steps_per_s"] / 1000.0
    assert r["live_share"] == 480 / (4 * 240)
    assert set(STUDY_COLUMNS) <= set(r)
    assert r["physics_share"] is None  # the backend did not time its physics apart
    assert r["stepped_share"] is None and r["compile_cached_s"] is None  # nor counted its slots' steps
    streamed = bench.study_row(small_study(), scene, rows, _info(slot_steps=960, compile_cached_s=0.5), raw_rate=1e3)
    assert streamed["stepped_share"] == 0.5 and streamed["compile_cached_s"] == 0.5
    timed = bench.study_row(small_study(), scene, rows, _info(physics_s=8.0), raw_rate=1000.0)
    assert timed["physics_share"] == 0.8 and timed["loop_physics_steps_per_s"] == 480 * scene.n_substeps / 8.0
    assert "saps-mjx bench --study" in str(bench.format_study_rows([r, timed]).title)
    together = {**r, "episodes_by_backend": "mjx-warp 3, mujoco 1"}  # as bench_together fills it in
    assert "mjx-warp 3, mujoco 1" in csv_text([r, together])  # bench all's csv: a combination after a backend


@pytest.mark.parametrize("argv, field", [
    (["bench", "--episodes", "3"], "--episodes"),
    (["bench", "--study", "nosuchstudy"], "study"),
])
def test_bad_study_bench_input_is_one_line(argv, field, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err


@pytest.mark.slow
def test_study_bench_writes_its_rows(tmp_path):
    out = tmp_path / "bench"
    assert main(["bench", "--study", "oracle", "--episodes", "1", "--backend", "mujoco", "--batch-sizes", "4",
                 "--steps", "2", "--out", str(out)]) == 0
    rows = read_csv(out / "study_bench.csv")
    assert len(rows) == 1 and rows[0]["study"] == "oracle" and rows[0]["batch"] == 4
    assert rows[0]["episodes"] == len(get_scene("pick").variants)
    assert all(rows[0][c] > 0 for c in ("episodes_per_s", "useful_physics_steps_per_s", "raw_physics_steps_per_s",
                                        "ratio", "peak_mem_mb"))
    row = json.loads((out / "study_bench.json").read_text())["rows"][0]
    # the C engine's programs compiled again in the same process come from the persistent cache
    assert row["compile_cached_hit"] is True and row["compile_cached_s"] > 0, row
