"""``--log wandb`` (run, sweep, screen, calibrate) and ``screen --log tensorboard``: what was logged,
read back from the files the command left. wandb's offline run keeps everything in its transaction
log (``run-ID.wandb``: LevelDB's log format of wandb's own protobuf records; wandb's public reader,
``wandb.Api``, reads runs from the server only), so :func:`read_wandb` parses that file with
wandb's own record definitions."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import struct

import pytest

import saps_mjx
from saps_mjx.cli import main
from saps_mjx.io.files import read_csv

REPO = pathlib.Path(__file__).resolve().parents[1]
needs_wandb = pytest.mark.skipif(importlib.util.find_spec("wandb") is None,
                                 reason="wandb is not installed (the wandb extra: pip install -e '.[wandb]')")
TWO_ARMS = ('name = "two"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = 4\nseed = 3\n'
            '[[methods]]\nname = "policy"\n[[methods]]\nname = "teleop"\n')


@pytest.fixture(autouse=True)
def offline_by_default(monkeypatch):
    """The user's machine as a newcomer's: no W&B mode or project set."""
    for name in ("WANDB_MODE", "WANDB_PROJECT", "WANDB_DIR"):
        monkeypatch.delenv(name, raising=False)


def transaction_records(path: pathlib.Path):
    """The protobuf records of a wandb transaction log: a 7-byte header (``:W&B``, magic, version),
    then LevelDB's log format: 32 KiB blocks of chunks, each a 7-byte header (CRC, length, type: 1
    whole, 2 first, 3 middle, 4 last) and its bytes."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a wandb transaction log"
    pos, block, parts = 7, 32 * 1024, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # a block's tail too short for a header is padding
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0:  # zeroed padding to the end of the block
            pos += left
            continue
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        parts = chunk if kind in (1, 2) else parts + chunk
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(parts)
            yield record


def items(entries) -> dict:
    """A history row's or summary update's values by name (a name with ``/`` is kept as its parts),
    less wandb's own (``_step``, ``_runtime``, ...)."""
    named = {(e.key or "/".join(e.nested_key)): json.loads(e.value_json) for e in entries}
    return {k: v for k, v in named.items() if not k.startswith("_")}


def read_wandb(run_folder: pathlib.Path) -> dict:
    """An offline run's history (one dict per logged row), summary, and each series' x axis."""
    (log,) = run_folder.glob("run-*.wandb")
    history, summary, axes, name = [], {}, {}, None
    for record in transaction_records(log):
        kind = record.WhichOneof("record_type")
        if kind == "history":
            history.append(items(record.history.item))
        elif kind == "summary":
            summary.update(items(record.summary.update))
        elif kind == "metric" and record.metric.step_metric:
            axes[record.metric.name or record.metric.glob_name] = record.metric.step_metric
        elif kind == "run":
            name = record.run.display_name
    return {"history": history, "summary": summary, "axes": axes, "name": name}


def series(log: dict, tag: str) -> list[tuple[int, float]]:
    """(x, value) of every history row holding ``tag``, x on the axis the run defined for it."""
    x = log["axes"].get(tag, tag)  # an x axis itself (progress/episodes_done) is its own
    return [(row[x], row[tag]) for row in log["history"] if tag in row]


def the_run_folder(root: pathlib.Path) -> pathlib.Path:
    """The one offline run wandb made under ``root`` (wandb's layout: ROOT/wandb/offline-run-TIME-ID)."""
    (folder,) = (root / "wandb").iterdir()
    assert folder.name.startswith("offline-run-"), folder  # offline: nothing was sent anywhere
    return folder


@needs_wandb
def test_run_logs_an_offline_wandb_run_holding_the_episodes_numbers(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "oracle", "--variants", "nominal", "--episodes", "1", "--backend", "mujoco",
                 "--log", "wandb", "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    folder = the_run_folder(tmp_path / "wandb" / "run")  # beside the results folder, never in it
    assert f"logging to {folder}" in err.replace("\n", "")
    assert not (tmp_path / "wandb" / "run" / "wandb" / "latest-run").exists()  # no shared link rewritten later
    assert not list(out.rglob("*wandb*"))
    (episode,) = read_csv(out / "episodes.csv")
    log = read_wandb(folder)
    assert log["name"] == "run"
    assert series(log, "success_by_variant/teleop") == [(0, float(episode["success"]))]
    assert log["axes"]["success_by_variant/teleop"] == "variant_index"
    assert series(log, "progress/fraction_done")[-1] == (1, 1.0)
    assert log["summary"]["summary/teleop/success_rate"] == float(episode["success"])
    assert log["summary"]["summary/teleop/intervention_rate"] == pytest.approx(float(episode["intervention_rate"]))


@needs_wandb
def test_a_sweep_logs_its_progress_each_arm_and_the_pick_to_wandb(tmp_path, capsys):
    config = tmp_path / "two.toml"
    config.write_text(TWO_ARMS.replace("episodes = 4", "episodes = 2"))
    out = tmp_path / "sweeps" / "two"
    assert main(["sweep", str(config), "--out", str(out), "--backend", "mujoco", "--log", "wandb", "--quiet"]) == 0
    log = read_wandb(the_run_folder(tmp_path / "sweeps" / "wandb" / "two"))
    assert series(log, "progress/fraction_done")[-1] == (4, 1.0)
    arms = saps_mjx.load_sweep(out).groupby("arm", observed=True).success.mean()
    for arm, success in arms.items():
        assert log["summary"][f"arms/{arm}/success_rate"] == pytest.approx(success)
    from saps_mjx.store.chunk_store import Store
    from saps_mjx.statistics.recommendation import DEFAULT_BUDGET, recommend

    best = recommend(Store(out).rows(), DEFAULT_BUDGET)["best"]  # policy alone: within any budget
    assert log["summary"]["summary/best_within_budget/arm"] == best["arm"]
    assert log["summary"]["summary/best_within_budget/success_rate"] == pytest.approx(best["success_rate"])


@needs_wandb
def test_calibrate_logs_each_generation_to_wandb(tmp_path, monkeypatch):
    from saps_mjx.analyses import calibration as C
    from saps_mjx.sim.calibration_file import read_calibration

    shipped = read_calibration(REPO / "experiments/calibrations/fitted/libero-pro-human/calibration.json")

    def fit(config, log=None, progress=None, on_generation=None):  # the fit itself is the shipped record's
        for point in shipped["loss_curve"]:
            on_generation(point)
        return shipped
    monkeypatch.setattr(C, "calibrate", fit)
    out = tmp_path / "fit"
    assert main(["calibrate", str(REPO / "experiments/calibrations/libero-pro-human.toml"), "--out", str(out),
                 "--log", "wandb"]) == 0
    log = read_wandb(the_run_folder(tmp_path / "wandb" / "fit"))
    assert series(log, "calibrate/best_loss") == [(g["generation"] + 1, pytest.approx(g["best_loss"]))
                                                  for g in shipped["loss_curve"]]
    assert log["axes"]["calibrate/episodes"] == "calibrate/generation"


def screen_record(out: pathlib.Path) -> dict:
    return json.loads((out / "screen.json").read_text())


@needs_wandb
def test_a_screen_logs_its_episodes_rounds_and_pick_to_wandb(tmp_path, capsys):
    config = tmp_path / "two.toml"
    config.write_text(TWO_ARMS)
    out = tmp_path / "screens" / "two"
    assert main(["screen", str(config), "--out", str(out), "--backend", "mujoco", "--log", "wandb"]) == 0
    folder = the_run_folder(tmp_path / "screens" / "wandb" / "two")
    assert f"logging to {folder}" in capsys.readouterr().err.replace("\n", "")
    log, record = read_wandb(folder), screen_record(out)
    spent = series(log, "progress/episodes_done")
    assert spent[-1][1] == record["episodes_spent"] and [s for s, _ in spent] == sorted(s for s, _ in spent)
    assert series(log, "screen/arms_raced") == [(r["round"] + 1, r["arms"]) for r in record["rounds"]]
    best = record["recommendation"]["best"]
    assert log["summary"]["summary/best_within_budget/arm"] == best["arm"]
    assert log["summary"]["summary/best_within_budget/success_rate"] == pytest.approx(best["success_rate"])


def test_a_screen_logs_to_tensorboard(tmp_path, capsys):
    pytest.importorskip("tensorboard", reason="tensorboard is not installed (the tensorboard extra)")
    from tests.test_run_videos_and_log import read_scalars

    config = tmp_path / "two.toml"
    config.write_text(TWO_ARMS)
    out = tmp_path / "screens" / "two"
    assert main(["screen", str(config), "--out", str(out), "--backend", "mujoco", "--log", "tensorboard"]) == 0
    (logdir,) = (tmp_path / "screens" / "tensorboard" / "two").iterdir()
    scalars, record = read_scalars(logdir), screen_record(out)
    assert scalars["progress/episodes_done"][-1][1] == record["episodes_spent"]
    assert scalars["progress/fraction_of_full_grid"][-1][1] == pytest.approx(
        record["episodes_spent"] / record["episodes_full_grid"])
    assert [s for s, _ in scalars["screen/arms_dropped"]] == [r["round"] + 1 for r in record["rounds"]]
    best = record["recommendation"]["best"]
    assert scalars["summary/best_within_budget/success_rate"] == [(0, pytest.approx(best["success_rate"]))]


@pytest.mark.parametrize("command", ["run", "sweep", "screen", "calibrate"])
def test_a_missing_wandb_is_one_line_naming_the_install_before_any_work(tmp_path, capsys, monkeypatch, command):
    import saps_mjx.store.run_log

    monkeypatch.setattr(saps_mjx.store.run_log, "missing_package", lambda kind: kind)
    config = tmp_path / "two.toml"
    config.write_text(TWO_ARMS)
    target = {"run": "oracle", "sweep": str(config), "screen": str(config),
              "calibrate": str(REPO / "experiments/calibrations/libero-pro-human.toml")}[command]
    out = tmp_path / "out"
    assert main([command, target, "--log", "wandb", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--log wandb: needs the wandb extra" in err and 'pip install -e ".[wandb]"' in err
    assert not out.exists() and not (tmp_path / "wandb").exists()


def test_wandb_stays_offline_unless_the_user_sets_its_mode(monkeypatch):
    from saps_mjx.store.run_log import wandb_mode

    assert wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_MODE", "online")
    assert wandb_mode() == "online"
