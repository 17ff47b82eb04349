"""The sweep store proves itself: every chunk carries its index, row count, checksum and the
store's fingerprint and is verified on every open; the fingerprint covers everything that changes
numbers; a second run into a store is refused; a huge grid is walked lazily."""

import json
import textwrap

import pytest

from saps_mjx import sweep
from saps_mjx.cli import main
from saps_mjx.run_settings import RunSettings
from sweep_helpers import synthetic_sweep

TINY = """
name = "tiny"
scene = "pick"
variants = ["nominal"]
episodes = 2
seed = 1
[[methods]]
name = "policy"
[[methods]]
name = "takeover"
"""
IDENTITY = {"study": {}, "backend": "mujoco", "batch_size": 3, "chunk_size": 3, "versions": {}}


def _config(tmp_path, text=TINY):
    path = tmp_path / "tiny.toml"
    path.write_text(textwrap.dedent(text))
    return path


def _synthetic_store(tmp_path, total=10):
    """A finished store of synthetic rows: 4 chunks of 3, 3, 3 and 1 rows (no simulation)."""
    rows = synthetic_sweep(episodes=1)[:total]
    store = sweep.Store(tmp_path / "store")
    header = store.new_header(IDENTITY, total)
    for i in range(header["chunks_total"]):
        store.write_chunk(header, i, rows[3 * i:3 * i + 3])
    return store, header, rows


def _edit_json(path, **changes):
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, **changes}))


# Each damage is (what it does to chunk 1, or a new file); "missing" chunks are absent, not damaged.
DAMAGES = {
    "empty": lambda s, h: s.chunk_path(1).write_text(""),
    "no rows": lambda s, h: _edit_json(s.chunk_path(1), values=[]),
    "truncated": lambda s, h: s.chunk_path(1).write_bytes(s.chunk_path(1).read_bytes()[:200]),
    "one cell changed": lambda s, h: s.chunk_path(1).write_text(
        s.chunk_path(1).read_text().replace("true", "false", 1)),
    "another store's": lambda s, h: _edit_json(s.chunk_path(1), fingerprint="0" * 16),
    "another index's": lambda s, h: s.chunk_path(1).write_bytes(s.chunk_path(2).read_bytes()),
    "not JSON": lambda s, h: s.chunk_path(1).write_bytes(b"\xff\xfe garbage"),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_chunk_is_detected_and_never_used(tmp_path, damage):
    store, header, rows = _synthetic_store(tmp_path)
    assert store.check(header).valid == {0, 1, 2, 3} and store.rows() == rows
    DAMAGES[damage](store, header)
    found = store.check(header)
    assert found.valid == {0, 2, 3} and list(found.damaged) == [1] and not found.foreign
    with pytest.raises(ValueError, match=r"chunk_000001\.json: .*run the sweep again to repair it$"):
        store.rows()


def test_missing_and_extra_chunk_files(tmp_path):
    store, header, rows = _synthetic_store(tmp_path)
    store.chunk_path(2).unlink()
    found = store.check(header)
    assert found.valid == {0, 1, 3} and not found.damaged  # a missing chunk is simply to be run
    assert store.rows() == rows[:6] + rows[9:]  # an unfinished store reports what it has
    (store.chunk_dir / "chunk_000004.json").write_bytes(store.chunk_path(3).read_bytes())  # past the last
    assert [p.name for p in store.check(header).foreign] == ["chunk_000004.json"]
    with pytest.raises(ValueError, match="chunk_000004.json is not a chunk of this sweep"):
        store.rows()


def test_a_hand_edited_or_malformed_sweep_json_is_refused(tmp_path):
    store, header, _ = _synthetic_store(tmp_path)
    _edit_json(store.header_path, identity={**IDENTITY, "batch_size": 4})
    with pytest.raises(ValueError, match="fingerprint does not match its contents"):
        store.header()
    store.header_path.write_text('{"format": 2, "identity"')
    with pytest.raises(ValueError, match=r"sweep\.json: damaged \(not JSON"):
        store.header()
    assert main(["report", str(store.root)]) == 2  # the CLI says it in one line, no traceback


def test_the_fingerprint_covers_what_changes_numbers(tmp_path, monkeypatch):
    _, study = sweep.load(_config(tmp_path))
    base = sweep.identity(study, "mujoco", 2, 2)
    changed = [sweep.identity(study, "mjx", 2, 2), sweep.identity(study, "mujoco", 3, 2),
               sweep.identity(study, "mujoco", 2, 4), sweep.identity(study.replace(seed=2), "mujoco", 2, 2)]
    monkeypatch.setattr(sweep, "result_versions", lambda: {**base["versions"], "jax": "0.0.1"})
    changed.append(sweep.identity(study, "mujoco", 2, 2))
    prints = {sweep.fingerprint(i) for i in [base, *changed]}
    assert len(prints) == 1 + len(changed)
    monkeypatch.undo()
    assert sweep.identity(study.replace(description="other words"), "mujoco", 2, 2) == base  # free text
    assert set(base["versions"]) == {"saps-mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx"}


def _started_store(tmp_path, study, backend="mujoco", batch=1):
    """A store as a run with ``backend`` and ``batch`` leaves it after its first chunk (rows faked)."""
    store = sweep.Store(tmp_path / "store")
    header = store.new_header(sweep.identity(study, backend, batch, batch), 4)
    store.write_chunk(header, 0, synthetic_sweep(episodes=1)[:1])
    return store


@pytest.mark.parametrize("change, message", [
    ({"backend": "mjx"}, r"^--backend: this store was run with mujoco"),
    ({"batch_size": 2}, r"^--batch-size: this store was run with 1"),
    ({"versions": True}, r"^--out: written with other versions \(jax "),
    ({"seed": 5}, r"^--out: holds results of a different sweep config"),
])
def test_a_resume_that_would_mix_numbers_is_refused_before_any_work(tmp_path, monkeypatch, change, message):
    _, study = sweep.load(_config(tmp_path))
    store = _started_store(tmp_path, study)
    if change.get("versions"):
        here = sweep.result_versions()
        monkeypatch.setattr(sweep, "result_versions", lambda: {**here, "jax": "9.9.9"})
    if "seed" in change:
        study = study.replace(seed=change["seed"])
    import saps_mjx.run
    monkeypatch.setattr(saps_mjx.run, "run_study", lambda *a, **k: pytest.fail("ran before refusing"))
    with pytest.raises(ValueError, match=message):
        sweep.run(study, store.root, settings=RunSettings(backend=change.get("backend", "auto"), batch_per_device=change.get("batch_size")))


def test_a_second_run_into_a_store_is_refused_while_one_runs(tmp_path, capsys):
    cfg, out = _config(tmp_path), tmp_path / "store"
    with sweep.Store(out).locked():
        assert main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "pid " in err and "is running this sweep into it" in err
    with sweep.Store(out).locked(0, 2):  # hosts of a multi-host sweep hold their own shares
        with sweep.Store(out).locked(1, 2):
            with pytest.raises(ValueError, match="is running this sweep"):
                with sweep.Store(out).locked(1, 2):
                    pass


@pytest.mark.slow  # a compile and one episode: about 10 s
def test_a_huge_grid_is_walked_lazily(tmp_path, monkeypatch):
    """2^31 - 1 episodes in chunks of one: the first chunk starts at once (no list of 2^31 indices)."""
    _, study = sweep.load(_config(tmp_path, TINY.replace("episodes = 2", f"episodes = {2**31 - 1}")))
    started = []

    def stop(store, header, index, rows):
        started.append((index, len(rows), header["chunks_total"]))
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep.Store, "write_chunk", stop)
    progress = []
    with pytest.raises(KeyboardInterrupt):
        sweep.run(study, tmp_path / "store", settings=RunSettings(backend="mujoco", batch_per_device=1), on_progress=lambda done, total: progress.append((done, total)))
    assert started == [(0, 1, 2 * (2**31 - 1))] and progress[0] == (0, 2 * (2**31 - 1))


@pytest.mark.slow
def test_fault_injection_repairs_exactly_the_damaged_chunks(tmp_path):
    """Corrupt, truncate, empty, delete and misplace chunk files in a finished store, and add a stray
    one: the stray file is refused, the rest are re-run (only they) and episodes.csv is unchanged."""
    cfg, out = _config(tmp_path), tmp_path / "store"
    argv = ["sweep", str(cfg), "--out", str(out), "--quiet", "--backend", "mujoco", "--batch-size", "1"]
    assert main(argv) == 0
    undamaged = (out / "episodes.csv").read_bytes()
    store = sweep.Store(out)
    assert store.done_chunks() == {0, 1, 2, 3}
    kept = store.chunk_path(3).read_bytes()

    store.chunk_path(0).unlink()                                                    # deleted
    store.chunk_path(1).write_text(store.chunk_path(1).read_text().replace("1", "2", 3))  # corrupted
    store.chunk_path(2).write_bytes(b"")                                            # emptied
    (store.chunk_dir / "chunk_000009.json").write_bytes(kept)                       # added, out of range
    assert main(argv) == 2  # refused: something that is no chunk of this sweep is in it
    (store.chunk_dir / "chunk_000009.json").unlink()

    status = sweep.run(sweep.load(cfg)[1], out)
    assert status["complete"] and sorted(status["repaired"]) == [1, 2] and status["chunks_run"] == 3
    assert store.chunk_path(3).read_bytes() == kept  # the whole chunk was not run again

    store.chunk_path(2).write_bytes(kept)                                           # misplaced
    store.chunk_path(1).write_bytes(store.chunk_path(1).read_bytes()[:-40])         # truncated
    assert main(argv) == 0
    assert (out / "episodes.csv").read_bytes() == undamaged
    assert sorted(p.name for p in store.chunk_dir.glob("*.bad")) == ["chunk_000001.json.bad",
                                                                    "chunk_000002.json.bad"]
