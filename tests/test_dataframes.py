"""saps_mjx.load / load_sweep: a results folder as a typed DataFrame, from Parquet or from the CSV alone."""

from __future__ import annotations

import pandas as pd
import pytest

import saps_mjx
from saps_mjx.reports.dataframes import write_episodes
from saps_mjx.io.files import write_json
from tests.sweep_helpers import synthetic_sweep


@pytest.fixture
def folder(tmp_path):
    rows = synthetic_sweep(episodes=3)
    write_episodes(tmp_path, rows)
    write_json(tmp_path / "manifest.json", {"study": "synthetic"})
    return tmp_path, rows


def test_load_gives_typed_columns_and_the_manifest(folder):
    path, rows = folder
    frame = saps_mjx.load(path)
    assert len(frame) == len(rows)
    assert frame["success"].dtype == bool and frame["diverged"].dtype == bool  # not 0/1 as in the CSV
    assert frame["episode"].dtype == "int64" and frame["completion_time_s"].dtype == "float64"
    assert isinstance(frame["method"].dtype, pd.CategoricalDtype)
    assert frame["success"].sum() == sum(r["success"] for r in rows)
    assert frame.attrs["manifest"] == {"study": "synthetic"}


def test_a_folder_with_only_the_csv_loads_the_same(folder):
    path, _ = folder
    from_parquet = saps_mjx.load(path)
    (path / "episodes.parquet").unlink()
    pd.testing.assert_frame_equal(saps_mjx.load(path), from_parquet)


def test_load_sweep_names_the_swept_parameters(folder):
    path, _ = folder
    frame = saps_mjx.load_sweep(path)
    assert frame.attrs["parameters"] == ["k", "eps"]  # alpha and the rest take one value
    table = frame.groupby(["k", "eps"]).success.mean()
    assert table.loc[(12.0, 0.01)] > table.loc[(2.0, 0.001)]  # the synthetic sweep's success rises with k
    assert set(frame["arm"]) >= {"policy", "takeover", "cosine_k12_eps0.01"}


def test_a_folder_without_episodes_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no episodes.parquet or episodes.csv"):
        saps_mjx.load(tmp_path)
