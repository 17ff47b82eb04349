"""Atomic writers: round trips, temp-file cleanup on failure, and the --out writability check."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from saps_mjx.io import files


def _leftovers(folder):
    """Anything in ``folder`` that looks like one of our temp files."""
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_text_and_bytes_round_trip(tmp_path):
    files.atomic_write_text(tmp_path / "a.txt", "héllo\r\nworld\n")
    files.atomic_write_bytes(tmp_path / "b.bin", b"\x00\x89PNG")
    assert (tmp_path / "a.txt").read_bytes() == "héllo\r\nworld\n".encode()
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x89PNG"
    assert _leftovers(tmp_path) == []


def test_overwrite_replaces_whole_file(tmp_path):
    path = tmp_path / "a.txt"
    files.atomic_write_text(path, "x" * 1000)
    files.atomic_write_text(path, "short")
    assert path.read_text() == "short"


def test_written_file_is_not_private(tmp_path):
    # mkstemp makes 0600 files; results should get the usual umask-based mode instead.
    path = tmp_path / "a.txt"
    files.atomic_write_text(path, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_json_round_trip_with_numpy(tmp_path):
    obj = {"b": np.float32(0.5), "a": np.arange(3), "c": {"n": np.int64(7), "flag": np.bool_(True)}}
    files.write_json(tmp_path / "m.json", obj)
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text) == {"a": [0, 1, 2], "b": 0.5, "c": {"flag": True, "n": 7}}
    assert text.index('"a"') < text.index('"b"')  # sort_keys
    assert '\n  "a"' in text  # indent=2


def test_json_failure_midway_leaves_nothing(tmp_path):
    # The first keys serialise (and stream into the temp file) before the bad value is hit.
    obj = {"a": list(range(10_000)), "z": object()}
    with pytest.raises(TypeError):
        files.write_json(tmp_path / "m.json", obj)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_previous_file(tmp_path):
    path = tmp_path / "m.json"
    files.write_json(path, {"ok": 1})
    with pytest.raises(TypeError):
        files.write_json(path, {"ok": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert _leftovers(tmp_path) == []


def test_failed_rename_removes_temp(tmp_path, monkeypatch):
    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        files.atomic_write_bytes(tmp_path / "b.bin", b"data")
    assert list(tmp_path.iterdir()) == []


def test_csv_round_trip(tmp_path):
    rows = [
        {"scene": "lift", "variant": "d0.08", "episode": 3, "success": True, "x": 0.1 + 0.2, "big": 1e-300},
        {"scene": "lift", "variant": "nominal", "episode": np.int64(4), "success": np.bool_(False),
         "x": np.float64(-2.5), "big": float("nan")},
    ]
    files.write_csv(tmp_path / "r.csv", rows)
    back = files.read_csv(tmp_path / "r.csv")
    assert back[0] == {"scene": "lift", "variant": "d0.08", "episode": 3, "success": 1,
                       "x": 0.1 + 0.2, "big": 1e-300}  # repr precision: exact float round trip
    assert back[1]["episode"] == 4 and back[1]["success"] == 0 and back[1]["x"] == -2.5
    assert math.isnan(back[1]["big"])
    assert isinstance(back[0]["episode"], int) and isinstance(back[0]["x"], float)


def test_csv_explicit_columns_order_and_subset(tmp_path):
    files.write_csv(tmp_path / "r.csv", [{"a": 1, "b": 2, "c": 3}], columns=["c", "a"])
    assert (tmp_path / "r.csv").read_text() == "c,a\n3,1\n"


def test_csv_unknown_key_with_default_columns_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="not in the first row"):
        files.write_csv(tmp_path / "r.csv", [{"a": 1}, {"a": 2, "b": 3}])
    assert list(tmp_path.iterdir()) == []


def test_parse_cell_is_strict():
    assert files.parse_cell("12") == 12 and files.parse_cell("-3") == -3
    assert files.parse_cell("1.5e-3") == 1.5e-3 and files.parse_cell("inf") == math.inf
    for text in ["d0.08", "1_000", " 1", "", "nominal"]:
        assert files.parse_cell(text) == text


def test_check_writable_dir_creates_parents(tmp_path):
    out = files.check_writable_dir(tmp_path / "x" / "y")
    assert out.is_dir() and list(out.iterdir()) == []  # probe removed


def test_check_writable_dir_under_a_file_raises(tmp_path):
    (tmp_path / "file.txt").write_text("not a folder")
    bad = tmp_path / "file.txt" / "sub"
    with pytest.raises(ValueError) as err:
        files.check_writable_dir(bad)
    msg = str(err.value)
    assert msg.startswith(f"--out: cannot write to {bad}: ") and "\n" not in msg
