import json

import pytest

from saps_mjx.cli import main
from saps_mjx.io.files import read_csv

SUMMARY_COLUMNS = ["scene", "variant", "distance_m", "method", "episodes", "success_rate", "success_ci_low",
                   "success_ci_high", "intervention_rate", "completion_time_s", "ee_path_m"]


@pytest.mark.parametrize("argv, field", [
    (["run", "--episodes", "0"], "--episodes"),
    (["run", "--episodes", "x"], "--episodes"),
    (["run", "--k", "nan"], "--k"),
    (["run", "--eps", "-1"], "--eps"),
    (["run", "--alpha", "1.5"], "--alpha"),
    (["run", "--methods", "policy,bogus"], "--methods"),
    (["run", "nosuchstudy"], "study"),
    (["run", "--variants", "nowhere"], "variant"),
    (["run", "--backend", "physx"], "--backend"),
    (["bench", "--scene", "kitchen"], "scene"),
])
def test_bad_input_is_one_line_nonzero_and_writes_nothing(argv, field, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(argv + ["--out", str(out)] if argv[0] == "run" else argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    rc = main(["run", "--episodes", "1", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--out" in err and len(err.splitlines()) == 1


def test_list_prints_every_registry_one_unwrapped_line_per_entry(capsys):
    from saps_mjx.experiments import STUDIES
    from saps_mjx.operators import OPERATORS, operator_blocks
    from saps_mjx.operators.populations import POPULATIONS
    from saps_mjx.sim.arbitration import METHODS
    from saps_mjx.policies import POLICIES
    from saps_mjx.scenes import SCENES

    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()  # captured, i.e. piped: nothing may wrap
    names = [*SCENES, *STUDIES, *METHODS, *OPERATORS, *POPULATIONS, *POLICIES, "mujoco", "mjx",
             *(name for names in operator_blocks().values() for name in names)]
    for name in names:
        assert any(line.strip() == name or line.strip().startswith(f"{name}:") or f" {name}," in line
                   or line.rstrip().endswith(f" {name}") for line in lines), name
    long_description = next(line for line in lines if line.strip().startswith("libero-distance:"))
    assert long_description.rstrip().endswith("cosine]")  # the whole description on one line


def test_run_writes_a_complete_results_folder(tmp_path, capsys):
    out = tmp_path / "res"
    rc = main(["run", "--episodes", "2", "--seed", "3", "--methods", "policy,cosine", "--variants",
               "nominal,d0.29_dx-0.08_dy-0.28", "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    episodes = read_csv(out / "episodes.csv")
    assert len(episodes) == 2 * 2 * 2
    summary = read_csv(out / "summary.csv")
    assert len(summary) == 4 and list(summary[0])[:len(SUMMARY_COLUMNS)] == SUMMARY_COLUMNS
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == 3 and manifest["backend"] == "mujoco"
    assert manifest["versions"]["mujoco"] == "3.17.0" and manifest["compile_s"] > 0
    assert manifest["config"]["episodes"] == 2
    assert manifest["provenance"]["methods"]["cosine"].startswith("predictions")
    assert any(e["kind"] == "paper-setup" and e["name"] == "setup.cosine_k" for e in manifest["provenance"]["inputs"])
    report = (out / "report.md").read_text()
    assert "cosine" in report and "success_vs_distance.png" in report
    assert (out / "success_vs_distance.png").read_bytes()[:4] == b"\x89PNG"
    assert not [p for p in out.iterdir() if p.name.startswith(".") or p.suffix == ".tmp"]


def test_a_failed_rewrite_leaves_the_previous_results_untouched(tmp_path, monkeypatch, capsys):
    out = tmp_path / "res"
    argv = ["run", "--episodes", "1", "--methods", "policy", "--variants", "nominal", "--out", str(out), "--quiet"]
    assert main(argv) == 0 and (out / "manifest.json").exists()
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    from saps_mjx.reports import run_report

    def broken(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(run_report, "write_report", broken)
    with pytest.raises(OSError):
        main([*argv, "--overwrite"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # written elsewhere, moved in only when done
    assert [p.name for p in tmp_path.iterdir()] == ["res"]  # and the staging folder is gone


@pytest.mark.slow
def test_bench_writes_csv_and_plot(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--backend", "mujoco", "--batch-sizes", "4,8", "--steps", "2", "--out", str(out)]) == 0
    rows = read_csv(out / "bench.csv")
    assert [r["batch"] for r in rows] == [4, 8]
    for col in ("backend", "scene", "batch", "raw_physics_steps_per_s", "loop_physics_steps_per_s", "ratio",
                "compile_s", "peak_mem_mb"):
        assert col in rows[0]
    assert all(r["raw_physics_steps_per_s"] > 0 and r["loop_physics_steps_per_s"] > 0 for r in rows)
    assert (out / "bench.png").read_bytes()[:4] == b"\x89PNG"


def test_another_policy_keeps_the_study_s_settings_it_also_declares():
    from saps_mjx.cli import build_parser
    from saps_mjx.cli.common import study_from_args
    from saps_mjx.experiments import get_study

    args = lambda policy: build_parser().parse_args(["run", "libero-pro", "--policy", policy])
    assert get_study("libero-pro").policy_params == {"retry_correction": 1.0}
    assert study_from_args(args("goal-choice")).policy_params == {"retry_correction": 1.0}
    assert study_from_args(args("learned")).policy_params == {}  # it has no belief to correct


@pytest.mark.parametrize("raised, status, says", [
    (lambda: __import__("saps_mjx.core.errors").core.errors.UserError("--k: must be a number"), 2, "saps-mjx: error: --k: must be a number\n"),
    (lambda: ValueError("a bug deep inside"), 1, "internal error: this is a bug of saps-mjx"),
    (lambda: KeyError("x"), 1, "internal error: this is a bug of saps-mjx"),
])
def test_only_bad_input_is_one_line_a_bug_shows_its_traceback(monkeypatch, capsys, raised, status, says):
    from saps_mjx import cli

    def command(args, argv):
        raise raised()
    monkeypatch.setitem(cli.COMMANDS, "list", command)
    assert main(["list"]) == status
    err = capsys.readouterr().err
    assert says in err
    assert ("Traceback" in err) == (status == 1) and (err.count("\n") == 1) == (status == 2)


def test_shared_options_are_declared_once():
    import pathlib
    import re

    cli = pathlib.Path(__file__).resolve().parents[1] / "saps_mjx" / "cli"
    for option in ("--backend", "--batch-size", "--set", "--seed"):
        places = [f"{p.name}:{i}" for p in sorted(cli.glob("*.py")) for i, line in enumerate(p.read_text().splitlines())
                  if re.search(rf"add_argument\(\s*\"{option}\"", line)]
        assert len(places) == 1 and places[0].startswith("common.py:"), (option, places)
