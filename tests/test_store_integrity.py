"""The sweep store proves itself: every chunk (Parquet) carries its index, row count, checksum and the
store's fingerprint and is verified on every open; the fingerprint covers everything that changes
numbers; an older store of JSON chunks is refused; a huge grid is walked lazily."""

import json
import textwrap

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from saps_mjx.store import chunk_store

from saps_mjx.analyses import sweep
from saps_mjx.cli import main
from saps_mjx.core.run_settings import RunSettings
from sweep_helpers import synthetic_sweep, tiny_sweep_toml

TINY = tiny_sweep_toml(2)
IDENTITY = {"study": {}, "backend": "mujoco", "batch_size": 3, "chunk_size": 3, "versions": {}}


def _config(tmp_path, text=TINY):
    path = tmp_path / "tiny.toml"
    path.write_text(textwrap.dedent(text))
    return path


def _synthetic_store(tmp_path, total=10):
    """A finished store of synthetic rows: 4 chunks of 3, 3, 3 and 1 rows (no simulation)."""
    rows = synthetic_sweep(episodes=1)[:total]
    store = chunk_store.Store(tmp_path / "store")
    header = store.new_header(IDENTITY, total)
    for i in range(header["chunks_total"]):
        store.write_chunk(header, i, rows[3 * i:3 * i + 3])
    return store, header, rows


def _edit_json(path, **changes):
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, **changes}))


def _proof(path):
    return json.loads(pq.read_schema(path).metadata[chunk_store.PROOF_KEY])


def _rewrite_chunk(path, edit=lambda table: table, **proof_changes):
    """Rewrite a chunk file with its table edited and its proof changed (a well-formed Parquet file)."""
    table = pq.read_table(path)
    path.write_bytes(chunk_store.chunk_bytes(edit(table), {**_proof(path), **proof_changes}))


def _first_success_flipped(table):
    success = table["success"].to_pylist()
    success[0] = not success[0]
    return table.set_column(table.column_names.index("success"), "success", pa.array(success))


# Each damage is (what it does to chunk 1, or a new file); "missing" chunks are absent, not damaged.
DAMAGES = {
    "empty": lambda s, h: s.chunk_path(1).write_text(""),
    "no rows": lambda s, h: _rewrite_chunk(s.chunk_path(1), lambda t: t.slice(0, 0)),
    "truncated": lambda s, h: s.chunk_path(1).write_bytes(s.chunk_path(1).read_bytes()[:200]),
    "one cell changed": lambda s, h: _rewrite_chunk(s.chunk_path(1), _first_success_flipped),
    "another store's": lambda s, h: _rewrite_chunk(s.chunk_path(1), fingerprint="0" * 16),
    "another index's": lambda s, h: s.chunk_path(1).write_bytes(s.chunk_path(2).read_bytes()),
    "no proof": lambda s, h: s.chunk_path(1).write_bytes(
        chunk_store.chunk_bytes(pq.read_table(s.chunk_path(1)), {})),
    "not Parquet": lambda s, h: s.chunk_path(1).write_bytes(b"\xff\xfe garbage"),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_chunk_is_detected_and_never_used(tmp_path, damage):
    store, header, rows = _synthetic_store(tmp_path)
    assert store.check(header).valid == {0, 1, 2, 3} and store.rows() == rows
    DAMAGES[damage](store, header)
    found = store.check(header)
    assert found.valid == {0, 2, 3} and list(found.damaged) == [1] and not found.foreign
    with pytest.raises(ValueError, match=r"chunk_000001\.parquet: .*run the sweep again to repair it$"):
        store.rows()


def test_missing_and_extra_chunk_files(tmp_path):
    store, header, rows = _synthetic_store(tmp_path)
    store.chunk_path(2).unlink()
    found = store.check(header)
    assert found.valid == {0, 1, 3} and not found.damaged  # a missing chunk is simply to be run
    assert store.rows() == rows[:6] + rows[9:]  # an unfinished store reports what it has
    (store.chunk_dir / "chunk_000004.parquet").write_bytes(store.chunk_path(3).read_bytes())  # past the last
    assert [p.name for p in store.check(header).foreign] == ["chunk_000004.parquet"]
    with pytest.raises(ValueError, match="chunk_000004.parquet is not a chunk of this sweep"):
        store.rows()
    (store.chunk_dir / "chunk_000004.parquet").unlink()
    (store.chunk_dir / "chunk_000000.json").write_text("{}")  # an older store's chunk
    assert [p.name for p in store.check(header).foreign] == ["chunk_000000.json"]


def test_a_chunk_is_typed_parquet_with_its_proof_in_the_schema(tmp_path):
    store, header, rows = _synthetic_store(tmp_path)
    table = pq.read_table(store.chunk_path(1))
    assert table.schema.field("success").type == pa.bool_() and table.schema.field("episode").type == pa.int64()
    assert table.schema.field("method").type == pa.string() and table.schema.field("k").type == pa.float64()
    proof = _proof(store.chunk_path(1))
    # the checksum is of the rows (their CSV text), not of the file: the same in any format
    assert proof == {"index": 1, "rows": 3, "fingerprint": header["fingerprint"],
                     "sha256": chunk_store.rows_digest(rows[3:6], list(rows[0]))}


def test_ints_among_floats_read_back_as_the_floats_they_are_stored_as(tmp_path):
    store, header, rows = _synthetic_store(tmp_path, total=3)
    mixed = [{**r, "k": 1} if i == 0 else r for i, r in enumerate(rows)]  # a TOML k = 1 beside k = 6.0
    kept = store.write_chunk(header, 0, mixed)
    assert kept[0]["k"] == 1.0 and isinstance(kept[0]["k"], float)
    assert store.read_chunk(header, 0) == kept and store.check(header).valid == {0}
    with pytest.raises(ValueError, match=r"^column 'k': values of types \['float', 'str'\] share no"):
        store.write_chunk(header, 0, [{**rows[0], "k": "six"}, rows[1]])


def test_a_store_of_json_chunks_from_an_older_version_is_refused(tmp_path, capsys):
    store = chunk_store.Store(tmp_path / "old")
    content = {"format": 2, "identity": IDENTITY, "episodes_total": 2, "chunks_total": 1}
    store.chunk_dir.mkdir(parents=True)
    store.header_path.write_text(json.dumps({**content, "fingerprint": chunk_store.fingerprint(content)}))
    (store.chunk_dir / "chunk_000000.json").write_text("{}")
    with pytest.raises(ValueError, match=r"older saps-mjx \(JSON chunks\).*rerun the sweep into a new --out$"):
        store.header()
    assert main(["sweep", str(_config(tmp_path)), "--out", str(store.root), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "rerun the sweep into a new --out" in err[-1] and len(err) == 2  # the banner and the error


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
    base = chunk_store.identity(study, "mujoco", 2, 2)
    changed = [chunk_store.identity(study, "mjx", 2, 2), chunk_store.identity(study, "mujoco", 3, 2),
               chunk_store.identity(study, "mujoco", 2, 4), chunk_store.identity(study.replace(seed=2), "mujoco", 2, 2)]
    monkeypatch.setattr(chunk_store, "result_versions", lambda: {**base["versions"], "jax": "0.0.1"})
    changed.append(chunk_store.identity(study, "mujoco", 2, 2))
    prints = {chunk_store.fingerprint(i) for i in [base, *changed]}
    assert len(prints) == 1 + len(changed)
    monkeypatch.undo()
    assert chunk_store.identity(study.replace(description="other words"), "mujoco", 2, 2) == base  # free text
    assert set(base["versions"]) == {"saps-mjx", "jax", "jaxlib", "mujoco", "mujoco-mjx"}


def _started_store(tmp_path, study, backend="mujoco", batch=1):
    """A store as a run with ``backend`` and ``batch`` leaves it after its first chunk (rows faked)."""
    store = chunk_store.Store(tmp_path / "store")
    header = store.new_header(chunk_store.identity(study, backend, batch, batch), 4)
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
        here = chunk_store.result_versions()
        monkeypatch.setattr(chunk_store, "result_versions", lambda: {**here, "jax": "9.9.9"})
    if "seed" in change:
        study = study.replace(seed=change["seed"])
    import saps_mjx.rollout.run
    monkeypatch.setattr(saps_mjx.rollout.run, "run_study", lambda *a, **k: pytest.fail("ran before refusing"))
    with pytest.raises(ValueError, match=message):
        sweep.run(study, store.root, settings=RunSettings(backend=change.get("backend", "auto"), batch_per_device=change.get("batch_size")))


def test_a_second_process_holding_a_store_is_refused(tmp_path):
    """The lock a screen holds over its rounds (a sweep's workers share a store through claims)."""
    out = tmp_path / "store"
    with chunk_store.Store(out).locked():
        with pytest.raises(ValueError, match=r"pid \d+ is running into it"):
            with chunk_store.Store(out).locked():
                pass
    with chunk_store.Store(out).locked():  # released with its holder
        pass


@pytest.mark.slow  # a compile and one episode: about 10 s
def test_a_huge_grid_is_walked_lazily(tmp_path, monkeypatch):
    """2^31 - 1 episodes in chunks of one: the first chunk starts at once (no list of 2^31 indices)."""
    _, study = sweep.load(_config(tmp_path, TINY.replace("episodes = 2", f"episodes = {2**31 - 1}")),
                          max_episodes=2**33)  # far over the default limit, raised as a user would
    started = []

    def stop(store, header, index, rows):
        started.append((index, len(rows), header["chunks_total"]))
        raise KeyboardInterrupt

    monkeypatch.setattr(chunk_store.Store, "write_chunk", stop)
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
    store = chunk_store.Store(out)
    assert store.done_chunks() == {0, 1, 2, 3}
    kept = store.chunk_path(3).read_bytes()

    store.chunk_path(0).unlink()                                                    # deleted
    _rewrite_chunk(store.chunk_path(1), _first_success_flipped)                      # corrupted
    store.chunk_path(2).write_bytes(b"")                                            # emptied
    (store.chunk_dir / "chunk_000009.parquet").write_bytes(kept)                       # added, out of range
    assert main(argv) == 2  # refused: something that is no chunk of this sweep is in it
    (store.chunk_dir / "chunk_000009.parquet").unlink()

    status = sweep.run(sweep.load(cfg)[1], out)
    assert status["complete"] and sorted(status["repaired"]) == [1, 2] and status["chunks_run"] == 3
    assert store.chunk_path(3).read_bytes() == kept  # the whole chunk was not run again

    store.chunk_path(2).write_bytes(kept)                                           # misplaced
    store.chunk_path(1).write_bytes(store.chunk_path(1).read_bytes()[:-40])         # truncated
    assert main(argv) == 0
    assert (out / "episodes.csv").read_bytes() == undamaged
    assert sorted(p.name for p in store.chunk_dir.glob("*.bad")) == ["chunk_000001.parquet.bad",
                                                                    "chunk_000002.parquet.bad"]
