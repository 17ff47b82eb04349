"""``--backend auto`` after ``bench --study --backend all``: the fastest measured on this machine."""

import json

import pytest

from saps_mjx.backends import measured_choice
from saps_mjx.backends.base import default_backend_choice, resolve_choice
from saps_mjx.core.run_settings import BackendChoice


@pytest.fixture
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SAPS_MJX_CACHE_DIR", str(tmp_path))
    return tmp_path


ROWS = [{"backend": "mujoco", "episodes_per_s": 30.0}, {"backend": "mjx", "episodes_per_s": 3.0},
        {"backend": "mjx+mujoco", "episodes_per_s": 31.5}]


def test_auto_picks_the_fastest_measured_here_and_says_so(own_cache):
    assert measured_choice.fastest() is None  # nothing measured: the figures of each kind of machine
    assert default_backend_choice()[0] == "mujoco" and "CPU" in default_backend_choice()[1]
    measured_choice.record("libero-distance", [{**ROWS[0], "episodes_per_s": 2.0}, *ROWS[1:]])
    name, why = default_backend_choice()
    assert name == "mjx"  # one backend for commands that keep a store: the combination is left out
    assert "bench --study libero-distance" in why and "mjx 3.0" in why
    assert default_backend_choice(combinations=True)[0] == "mjx+mujoco"


def test_a_record_of_another_machine_or_a_broken_file_is_ignored(own_cache):
    where = measured_choice.record("libero-distance", ROWS)
    assert measured_choice.fastest(combinations=True)[0] == "mjx+mujoco"
    kept = json.loads(where.read_text())
    where.write_text(json.dumps({**kept, "signature": {**kept["signature"], "cpu_count": 10_000}}))
    assert measured_choice.fastest(combinations=True) is None
    where.write_text("{not json")
    assert measured_choice.fastest() is None and default_backend_choice()[0] == "mujoco"


def run_auto() -> BackendChoice:
    """What ``saps-mjx run --backend auto`` resolves to here."""
    return resolve_choice(BackendChoice.of("auto", combinations=True))


def test_run_auto_runs_a_measured_combination_and_its_manifest_says_why(own_cache, tmp_path):
    from saps_mjx.cli import main

    assert run_auto().parts == ("mujoco",) and "CPU" in run_auto().why
    measured_choice.record("oracle", [{"backend": "mujoco", "episodes_per_s": 1.0},
                                      {"backend": "mujoco+mujoco", "episodes_per_s": 2.0}])
    out = tmp_path / "run"
    assert main(["run", "oracle", "--episodes", "1", "--variants", "nominal", "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["backend"] == "mujoco+mujoco" and sum(b["episodes"] for b in manifest["backends"].values()) > 0
    assert "bench --study oracle" in manifest["backend_chosen"]
    # its members' slots were sized by the rates kept here, and the manifest says so
    assert manifest["combination_sizing"].startswith("slots by measured episodes/s (bench --study oracle on ")
    assert [b["episodes_per_s_measured"] for b in manifest["backends"].values()] == [1.0, 1.0]
    measured_choice.record("oracle", [{"backend": "mujoco", "episodes_per_s": 1.0}])
    # the fastest is one backend: run picks it as any command, and says why as any command does
    assert run_auto().parts == ("mujoco",) and run_auto().why == resolve_choice("auto").why
