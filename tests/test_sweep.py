"""Sweeps: grid expansion, a results store that resumes after a kill, and device-count independence."""

import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from saps_mjx.store import chunk_store

from saps_mjx.analyses import sweep
from saps_mjx.cli import main
from saps_mjx.core.run_settings import RunSettings

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMALL = """
name = "small"
scene = "pick"
variants = ["nominal", "d0.29_dx-0.08_dy-0.28"]
episodes = 6
seed = 3
[[methods]]
name = "policy"
[[methods]]
name = "cosine"
k = { log = [1, 16, 3] }
eps = [0.001, 0.05]
"""


def _write(tmp_path, text, name="sweep.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_grid_expands_to_uniquely_labelled_arms(tmp_path):
    _, study = sweep.load(_write(tmp_path, SMALL))
    labels = [m.display for m in study.methods]
    assert labels[0] == "policy" and len(labels) == 1 + 3 * 2 and len(set(labels)) == len(labels)
    ks = sorted({m.value("k") for m in study.methods if m.name == "cosine"})
    assert ks == pytest.approx([1.0, 4.0, 16.0])  # log-spaced
    assert sweep.values("alpha", {"range": [0.25, 0.75, 3]}) == [0.25, 0.5, 0.75]


def test_operator_grid_and_population(tmp_path):
    text = SMALL.replace('seed = 3', 'seed = 3\noperator = "composable"\npopulation = "mixed"\n'
                         '[operator_grid]\ndelay_steps = [2, 6]')
    _, study = sweep.load(_write(tmp_path, text))
    assert len(study.methods) == 2 * (1 + 6)
    assert {m.operator_params["delay_steps"] for m in study.methods} == {2, 6}


@pytest.mark.parametrize("text, message", [
    ('name = "x"\nscene = "pick"\n[[methods]]\nname = "cosine"\nk = { log = [0, 1, 3] }',
     r"^methods\.0\.k\.log\.0: must be a positive number"),
    ('name = "x"\nscene = "pick"\n[[methods]]\nname = "cosine"\nkk = 1', r"^methods\.0\.kk: unknown field"),
    ('name = "x"\nscene = "pick"\nmethods = []', r"^methods: must be a non-empty"),
    ('name = "x"\nscene = "pick"\nepisodes = 0\n[[methods]]\nname = "policy"', r"^episodes: must be"),
    ('name = "x"\nscene = "pick"\n[operator_grid]\ndelay_steps = [99]\n[[methods]]\nname = "policy"',
     r"^operator\.delay_steps"),
    ('name = "x" scene', r"not valid TOML"),
])
def test_bad_configs_get_one_line_errors(tmp_path, text, message):
    with pytest.raises(ValueError, match=message) as err:
        sweep.load(_write(tmp_path, text))
    assert "\n" not in str(err.value)


def _episode_key(r):
    return (r["method"], r["variant"], r["episode"])


# Runs the sweep command, but hangs right after the second chunk is in the store, so the kill
# always lands mid-sweep (no race against a poll, however fast the machine).
HANG_AFTER_TWO_CHUNKS = """
import pathlib, sys, time
from saps_mjx.store import chunk_store
from saps_mjx.analyses import sweep
from saps_mjx.cli import main
write_chunk = chunk_store.Store.write_chunk
def write_then_hang(store, header, index, rows):
    write_chunk(store, header, index, rows)
    if len(store.done_chunks()) == 2:
        pathlib.Path(sys.argv[1]).write_text("two chunks written")
        time.sleep(600)
chunk_store.Store.write_chunk = write_then_hang
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.slow  # two sweeps of 84 episodes and a subprocess: about a minute
def test_a_killed_sweep_resumes_without_losing_or_repeating_episodes(tmp_path):
    cfg = _write(tmp_path, SMALL)
    store, marker = tmp_path / "store", tmp_path / "two-chunks"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", HANG_AFTER_TWO_CHUNKS, str(marker), "sweep", str(cfg),
                             "--out", str(store), "--batch-size", "10", "--quiet"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and not marker.exists() and proc.poll() is None:
        time.sleep(0.05)
    assert marker.exists(), "the sweep never wrote two chunks"
    proc.send_signal(signal.SIGKILL)  # mid-sweep: no chance to clean up
    proc.wait()
    before = chunk_store.Store(store).done_chunks()
    assert before == {0, 1}, before  # of 9 chunks: 84 episodes in chunks of 10
    assert not (store / "manifest.json").exists()  # an unfinished store never looks complete

    _, study = sweep.load(cfg)
    with pytest.raises(ValueError, match=r"^--batch-size: this store was run with 10"):
        sweep.run(study, store, settings=RunSettings(backend="mujoco", batch_per_device=32))  # other numbers would be mixed in
    status = sweep.run(study, store)  # the store's backend, batch and chunking
    assert status["complete"] and status["batch_size"] == 10 and status["resumed_from"] == len(before)
    resumed = chunk_store.Store(store).rows()
    fresh = sweep.run(study, tmp_path / "fresh", settings=RunSettings(backend="mujoco", batch_per_device=10))
    assert fresh["complete"]
    uninterrupted = chunk_store.Store(tmp_path / "fresh").rows()
    keys = [_episode_key(r) for r in resumed]
    assert len(keys) == len(set(keys)) == 84  # none lost, none twice
    by_key = {_episode_key(r): r for r in uninterrupted}
    for r in resumed:
        assert r == by_key[_episode_key(r)]


ONE_CELL = 'name = "one"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = 1\nseed = 3\n[[methods]]\nname = "policy"\n'


def test_a_store_refuses_a_changed_config(tmp_path):
    cfg = _write(tmp_path, ONE_CELL)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "s"), "--quiet", "--backend", "mujoco"]) == 0
    assert (tmp_path / "s" / "manifest.json").exists() and (tmp_path / "s" / "report.md").exists()
    changed = _write(tmp_path, ONE_CELL.replace("seed = 3", "seed = 4"), "b.toml")
    assert main(["sweep", str(changed), "--out", str(tmp_path / "s"), "--quiet"]) == 2


@pytest.mark.slow
def test_report_command_writes_another_budgets_report_beside_the_sweeps(tmp_path, capsys):
    cfg = _write(tmp_path, SMALL.replace("episodes = 6", "episodes = 2"))
    store = tmp_path / "s"
    assert main(["sweep", str(cfg), "--out", str(store), "--quiet", "--backend", "mujoco", "--budget", "0.0"]) == 0
    assert "Pre-screening recommendation" in (store / "report.md").read_text()
    assert (store / "pareto.png").stat().st_size > 1000 and (store / "heatmap_cosine_k_x_eps.png").exists()
    made = (store / "report.md").read_text()
    assert main(["report", str(store), "--budget", "1.0"]) == 0
    assert "**100.0%**" in (store / "budget-1" / "report.md").read_text()
    assert (store / "report.md").read_text() == made  # the original report is kept
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no episodes.csv" in capsys.readouterr().err


def test_budget_in_a_config_is_checked_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match=r"^budget: must be a number in \[0, 1\]"):
        sweep.load(_write(tmp_path, "budget = 2\n" + SMALL))
