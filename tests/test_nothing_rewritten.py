"""Nothing rewritten: every command that writes into a folder (or file) that may exist already, run
again against one holding its earlier output. Each either leaves every file there byte for byte as
it was (it may add files of its own beside them: a resumed sweep's new chunks, a new log folder), or
refuses in one line with exit status 2 and changes nothing -- unless ``--overwrite`` is given, where
the command has it. Each case is kept small: one episode, one variant, tiny grids."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import shutil

import pytest

from saps_mjx.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
TWO_ARMS = ('name = "two"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = 2\nseed = 3\n'
            '[[methods]]\nname = "policy"\n[[methods]]\nname = "teleop"\n')
RUN = ["run", "oracle", "--variants", "nominal", "--episodes", "1", "--backend", "mujoco", "--no-map", "--quiet"]


def snapshot(*roots: pathlib.Path) -> dict[pathlib.Path, bytes]:
    """Every file under ``roots`` (a root may be a file) with its bytes."""
    files = {}
    for root in roots:
        for path in ([root] if root.is_file() else sorted(root.rglob("*"))):
            if path.is_file() and not path.is_symlink():
                files[path] = path.read_bytes()
    assert files, f"nothing to compare under {roots}"
    return files


def assert_kept(before: dict[pathlib.Path, bytes]) -> None:
    """Every file of ``before`` is still there with the same bytes."""
    gone = [str(p) for p in before if not p.is_file()]
    changed = [str(p) for p, data in before.items() if p.is_file() and p.read_bytes() != data]
    assert not gone and not changed, f"removed: {gone}; rewritten: {changed}"


def assert_refused(capsys, argv: list[str], *words: str) -> str:
    """``saps-mjx ARGV`` ends with exit status 2 and one line on stderr that holds ``words``."""
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1, err
    for word in words:
        assert word in err, err
    return err


def sweep_config(tmp_path) -> pathlib.Path:
    config = tmp_path / "two.toml"
    config.write_text(TWO_ARMS)
    return config


# ---------------------------------------------------------------- run


def test_run_into_its_own_earlier_run_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "res"
    assert main([*RUN, "--out", str(out)]) == 0
    before = snapshot(out)
    assert_refused(capsys, [*RUN, "--out", str(out)], f"--out {out}", "this configuration's run", "--overwrite")
    assert_kept(before)
    assert_refused(capsys, [*RUN, "--episodes", "2", "--out", str(out)], "other episodes", "--overwrite")
    assert_kept(before)
    assert main([*RUN, "--out", str(out), "--overwrite"]) == 0  # as asked: the run again, in its place
    assert (out / "manifest.json").read_bytes() != before[out / "manifest.json"]  # its finishing time


def test_a_run_beside_the_default_folder_keeps_it_and_is_itself_kept(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(RUN) == 0
    before = snapshot(tmp_path / "results")
    assert main([*RUN, "--episodes", "2"]) == 0  # another configuration: beside the default folder
    assert_kept(before)
    beside = [p for p in (tmp_path / "results").iterdir() if p.name.startswith("oracle-")]
    assert len(beside) == 1
    before = snapshot(tmp_path / "results")
    assert_refused(capsys, [*RUN, "--episodes", "2"], beside[0].name, "--overwrite")
    assert_kept(before)


def test_a_second_runs_log_goes_to_a_folder_of_its_own(tmp_path, capsys):
    pytest.importorskip("tensorboard", reason="tensorboard is not installed (the tensorboard extra)")
    out = tmp_path / "res"
    kinds = ["tensorboard"] + (["wandb"] if importlib.util.find_spec("wandb") else [])
    for kind in kinds:
        assert main([*RUN, "--out", str(out), "--log", kind, "--overwrite"]) == 0
    before = snapshot(*(tmp_path / kind for kind in kinds))
    for kind in kinds:
        assert main([*RUN, "--out", str(out), "--log", kind, "--overwrite"]) == 0
    assert_kept(before)
    assert len(snapshot(tmp_path / "tensorboard")) > len([p for p in before if "tensorboard" in p.parts])


# ---------------------------------------------------------------- report


def test_report_again_into_its_budget_folder_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "res"
    assert main([*RUN, "--out", str(out)]) == 0
    run_files = snapshot(out)
    assert main(["report", str(out), "--budget", "0.4"]) == 0
    assert_kept(run_files)  # the run's own files are untouched by its report
    before = snapshot(out)
    assert_refused(capsys, ["report", str(out), "--budget", "0.4"], "budget-0.4", "--overwrite")
    assert_kept(before)
    assert main(["report", str(out), "--budget", "0.4", "--overwrite"]) == 0


# ---------------------------------------------------------------- sweep and screen


def test_a_sweep_run_again_keeps_its_report_and_a_resumed_one_its_chunks(tmp_path, capsys):
    config, out = sweep_config(tmp_path), tmp_path / "sweep"
    argv = ["sweep", str(config), "--out", str(out), "--backend", "mujoco", "--batch-size", "2", "--quiet"]
    assert main(argv) == 0
    before = snapshot(out)
    assert main(argv) == 0  # complete already: its report stays the one of these chunks
    assert "kept as it was" in capsys.readouterr().err
    assert_kept(before)
    chunks = sorted((out / "chunks").glob("chunk_*"))
    assert len(chunks) == 2
    # as an interrupted sweep leaves its store: the first chunk and the header, no report yet
    for path in out.iterdir():
        if path.name not in ("chunks", "sweep.json"):
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    chunks[1].unlink()
    before = snapshot(out)
    assert main(argv) == 0  # resumed: only the missing chunk runs, then the report
    assert_kept(before)
    assert (out / "report.md").is_file() and chunks[1].is_file()


def test_a_sweeps_job_script_is_kept_and_another_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sweep_config(tmp_path)
    argv = ["sweep", "two.toml", "--out", "store", "--backend", "mujoco", "--workers", "2", "--slurm"]
    assert main(argv) == 0
    before = snapshot(tmp_path / "store")
    assert main(argv) == 0  # the same job script: left as it is
    assert_kept(before)
    capsys.readouterr()
    assert main([*argv[:-2], "3", "--slurm"]) == 2  # after the sweep's header line, as its other refusals
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("saps-mjx: error: --out: ") and "holds another job script" in last
    assert_kept(before)


def test_a_finished_screen_run_again_keeps_its_files(tmp_path, capsys):
    config, out = sweep_config(tmp_path), tmp_path / "screen"
    argv = ["screen", str(config), "--out", str(out), "--backend", "mujoco"]
    assert main(argv) == 0
    before = snapshot(out)
    assert main(argv) == 0
    assert "complete already; its files are kept" in capsys.readouterr().out
    assert_kept(before)
    # as an interrupted screen leaves its folder: the rounds' stores, one cell short, no report yet
    for path in out.iterdir():
        if path.name != "rounds":
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    last = sorted((out / "rounds").glob("round_*/chunks/chunk_*"))[-1]
    last.unlink()
    before = snapshot(out)
    assert main(argv) == 0  # resumed: the missing cell runs, then the report
    assert_kept(before)
    assert last.is_file() and (out / "screen.md").is_file()


# ---------------------------------------------------------------- calibrate, sensitivity, validate


def test_a_finished_calibration_is_refused_again(tmp_path, capsys, monkeypatch):
    from saps_mjx.analyses import calibration as C
    from saps_mjx.sim.calibration_file import read_calibration

    shipped = read_calibration(REPO / "experiments/calibrations/fitted/libero-pro-human/calibration.json")

    def fit(config, log=None, progress=None, on_generation=None):  # the fit is the shipped one's: this is
        return shipped                                               # about what the command writes around it
    monkeypatch.setattr(C, "calibrate", fit)
    out = tmp_path / "fit"
    argv = ["calibrate", str(REPO / "experiments/calibrations/libero-pro-human.toml"), "--out", str(out)]
    assert main(argv) == 0
    before = snapshot(out)
    assert_refused(capsys, argv, "finished calibration", "calibration.json")
    assert_kept(before)


def test_a_finished_sensitivity_analysis_is_refused_again(tmp_path, capsys):
    from tests.test_sensitivity import TINY

    config, out = tmp_path / "tiny.toml", tmp_path / "sens"
    config.write_text(TINY)
    assert main(["sensitivity", str(config), "--out", str(out)]) == 0
    before = snapshot(out)
    assert_refused(capsys, ["sensitivity", str(config), "--out", str(out)], "finished sensitivity analysis")
    assert_kept(before)


def test_a_finished_validation_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    # A whole validation is minutes of work: the folder holds what a finished one ends with (its
    # manifest, written last) and the command must stop at it, before calibrating or predicting.
    import saps_mjx.analyses.validate

    def started(*a, **k):
        raise AssertionError("the validation started")
    monkeypatch.setattr(saps_mjx.analyses.validate, "validate", started)
    out = tmp_path / "val"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"study": "libero-distance-human"}))
    (out / "validation.md").write_text("# earlier validation\n")
    before = snapshot(out)
    assert_refused(capsys, ["validate", "libero-distance-human", "--unregistered", "--out", str(out)],
                   "finished validation")
    assert_kept(before)


# ---------------------------------------------------------------- probe, render, bench


def test_a_probe_again_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "probe"
    argv = ["probe", "steerability", "--episodes", "1", "--variants", "nominal", "--probes", "handover",
            "--radii", "0.02", "--backend", "mujoco", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    before = snapshot(out)
    assert_refused(capsys, argv, "earlier probe", "--overwrite")
    assert_kept(before)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_a_render_again_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "render"
    argv = ["render", "oracle", "--variant", "nominal", "--episode", "0", "--methods", "teleop", "--stride", "50",
            "--width", "32", "--height", "32", "--format", "gif", "--out", str(out)]
    assert main(argv) == 0
    before = snapshot(out)
    assert_refused(capsys, argv, "earlier render", "--overwrite")
    assert_kept(before)
    assert main([*argv, "--overwrite"]) == 0


def test_a_bench_again_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--backend", "mujoco", "--batch-sizes", "2", "--steps", "1", "--out", str(out)]
    assert main(argv) == 0
    before = snapshot(out)
    assert_refused(capsys, argv, "earlier bench", "--overwrite")
    assert_kept(before)


# ---------------------------------------------------------------- pilot


def test_the_pilot_keeps_its_session_summary_and_exports(tmp_path, capsys):
    from saps_mjx import pilot
    from saps_mjx.cli import pilot as command
    from saps_mjx.experiments import get_study
    from tests.test_pilot import pilot_command

    # a session folder: its plan is written once, and a second start of the same session keeps it
    session = tmp_path / "session"
    for _ in range(2):
        command.pilot_set_up(pilot_command(["libero-distance", "--method", "teleop", "--variant", "nominal",
                                            "--out", str(session)])[1])
        if _ == 0:
            before = snapshot(session)
    assert_kept(before)
    # traces: the summary of the same traces is the same bytes; an export never goes over another
    traces = tmp_path / "traces"
    traces.mkdir()
    with pilot.PilotEpisode(get_study("libero-distance"), "teleop", "nominal", 0) as episode:
        for keys in [["KeyD"]] * 4 + [[]]:
            episode.step(pilot.keys_to_command(keys))
        pilot.write_episode(traces, episode, entry=pilot.PlanEntry(0, "teleop", "nominal", 0, False, 0),
                            outcome="stopped")
    assert main(["pilot", "--summary", str(traces)]) == 0
    before = snapshot(traces)
    assert main(["pilot", "--summary", str(traces)]) == 0
    assert_kept(before)
    assert main(["pilot", "--export", "lerobot", str(traces)]) == 0
    before = snapshot(traces)
    assert_refused(capsys, ["pilot", "--export", "lerobot", str(traces)], "exists already")
    assert_kept(before)


# ---------------------------------------------------------------- files: schema, train-policy


def test_schema_keeps_its_file_and_refuses_another(tmp_path, capsys):
    out = tmp_path / "sweep.json"
    assert main(["schema", "sweep", "--out", str(out)]) == 0
    before = snapshot(out)
    assert main(["schema", "sweep", "--out", str(out)]) == 0  # the same schema: nothing to write
    assert_kept(before)
    assert_refused(capsys, ["schema", "calibration", "--out", str(out)], "holds other text", "--overwrite")
    assert_kept(before)
    assert main(["schema", "calibration", "--out", str(out), "--overwrite"]) == 0


def test_train_policy_refuses_a_weights_file_there_before_training(tmp_path, capsys, monkeypatch):
    from saps_mjx.analyses import training

    def trained(*a, **k):
        raise AssertionError("training started")
    monkeypatch.setattr(training, "train", trained)
    out = tmp_path / "pick_bc.msgpack"
    out.write_bytes(b"earlier weights")
    before = snapshot(out)
    assert_refused(capsys, ["train-policy", "--scene", "pick", "--out", str(out)], "holds weights", "--overwrite")
    assert_kept(before)
