"""Claims that cannot block a resume: a claim is published whole or not at all, so an empty or damaged
one holds nothing; a worker ending with chunks (or the report) still with live workers elsewhere exits
75 with one line, never 0 without a report; ``--wait`` stays until they finish or go stale."""

import errno
import json
import os
import textwrap
import threading
import time

import pytest

from saps_mjx.store import chunk_store

from saps_mjx.analyses import sweep
from saps_mjx.cli import main
from saps_mjx.cli.sweep import STILL_WITH_OTHERS
from sweep_helpers import synthetic_sweep, tiny_sweep_toml

ROWS = synthetic_sweep(episodes=1)
TINY = tiny_sweep_toml(3)  # with --batch-size 1: 6 chunks of one episode


@pytest.fixture
def fake_engine(monkeypatch):
    """The engine replaced by synthetic rows (chunk i is always row i), recording the chunks each run pulls."""
    pulled = []

    def roll(study, ident, total, chunks, on_chunk):
        ran = []
        for index in chunks:
            on_chunk(index, [ROWS[index]])
            ran.append(index)
        pulled.append(ran)
        return {"chunks_run": len(ran)}

    monkeypatch.setattr(sweep, "roll_chunks", roll)
    return pulled


@pytest.fixture
def argv(tmp_path):
    """A plain single-process ``saps-mjx sweep`` into ``tmp_path/store``."""
    config = tmp_path / "tiny.toml"
    config.write_text(textwrap.dedent(TINY))
    return ["sweep", str(config), "--out", str(tmp_path / "store"), "--backend", "mujoco", "--batch-size", "1",
            "--quiet"]


def _store(tmp_path):
    store = chunk_store.Store(tmp_path / "store")
    store.chunk_dir.mkdir(parents=True, exist_ok=True)
    return store


def _live_claim(path, token="other"):
    """A claim of a worker on another host, renewed just now (atomically, as a worker renews)."""
    from saps_mjx.io.files import atomic_write_bytes

    atomic_write_bytes(path, json.dumps({"host": "elsewhere", "pid": 1, "token": token, "time": time.time()}).encode())


class OtherWorker(threading.Thread):
    """A worker on another host holding ``path``: it renews its claim until ``until()``, then does
    ``then()`` (leaves, finishes its chunk) or nothing (it died: its claim is left to expire)."""

    def __init__(self, path, until, then=lambda: None):
        super().__init__(daemon=True)
        self.path, self.until, self.then, self.ended_at = path, until, then, None
        _live_claim(path)

    def run(self):
        while not self.until():
            _live_claim(self.path)
            time.sleep(0.02)
        self.ended_at = time.time()
        self.then()


def _share_done(store):
    """Whether this worker has done its share (every chunk but chunk 2, which the other one holds)."""
    return lambda: len(store.done_chunks()) >= 5


def _reported(store):
    return (store.root / "manifest.json").is_file() and sweep.report_is_current(store)


# ---------------------------------------------------------------- a claim is whole or absent

DAMAGED_CLAIMS = {
    "empty": b"",  # what a worker failing on a full disk between create and write left
    "truncated": json.dumps({"host": "elsewhere", "pid": 1, "token": "t", "time": time.time()}).encode()[:20],
    "garbage": b"\xff\xfe\x00 not a claim",
    "not a record": b"[1, 2]",
    "no time": json.dumps({"host": "elsewhere", "pid": 1, "token": "t"}).encode(),
}


@pytest.mark.parametrize("damage", list(DAMAGED_CLAIMS))
def test_a_damaged_claim_does_not_block_a_resume(tmp_path, argv, fake_engine, capsys, damage):
    store = _store(tmp_path)
    store.claim_path(2).write_bytes(DAMAGED_CLAIMS[damage])  # just written: its file's time is now
    assert main(argv) == 0
    assert fake_engine == [[0, 1, 2, 3, 4, 5]] and store.rows() == ROWS[:6] and _reported(store)
    assert not list(store.chunk_dir.glob("*.claim")) and "sweep complete: 6 episodes" in capsys.readouterr().out


def test_an_empty_claim_is_taken_at_once_and_a_whole_one_is_not(tmp_path):
    path = tmp_path / "chunk_000000.claim"
    path.touch()
    taker = chunk_store.Claims()
    assert taker.take(path) and json.loads(path.read_text())["token"] == taker.worker["token"]
    assert not chunk_store.Claims().take(path)  # the claim it published is whole, so it holds
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no draft or takeover lock left


def test_a_claim_this_user_cannot_read_holds_nothing(tmp_path, monkeypatch):
    path = tmp_path / "chunk_000000.claim"
    _live_claim(path)
    real_open = open

    def refusing_open(file, *args, **kwargs):
        if str(file) == str(path):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr("builtins.open", refusing_open)
    seen = chunk_store.seen_claim(path)
    assert seen is not None and seen.text == b""
    assert not chunk_store.claim_is_live(seen, time.time(), "here")


def test_a_full_disk_while_claiming_publishes_no_claim(tmp_path, argv, fake_engine, monkeypatch, capsys):
    """ENOSPC while chunk 2's claim is synced: the command stops with one line and status 1, leaving no
    claim (nor draft) that could hold the chunk; the same command run again with space finishes the store."""
    real_fsync, failed = os.fsync, []

    def full_disk_fsync(fd):
        if ".chunk_000002.claim." in os.readlink(f"/proc/self/fd/{fd}"):
            failed.append(fd)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full_disk_fsync)
    assert main(argv) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert failed and len(err) == 1 and "filesystem is full" in err[0]
    store = chunk_store.Store(argv[3])
    assert sorted(p.name for p in store.chunk_dir.iterdir()) == ["chunk_000000.parquet", "chunk_000001.parquet"]
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert main(argv) == 0 and fake_engine[-1] == [2, 3, 4, 5] and _reported(store)


def test_workers_racing_for_a_free_claim_have_one_winner(tmp_path):
    for attempt in range(20):  # a race: many tries, so a lost exclusivity would show
        path = tmp_path / f"chunk_{attempt:06d}.claim"
        workers = [chunk_store.Claims() for _ in range(8)]
        start, won = threading.Barrier(len(workers)), []

        def race(claims):
            start.wait()
            if claims.take(path):
                won.append(claims.worker["token"])

        threads = [threading.Thread(target=race, args=(c,)) for c in workers]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(won) == 1 and json.loads(path.read_text())["token"] == won[0]
    assert all(p.suffix == ".claim" for p in tmp_path.iterdir())  # every draft removed


def test_a_link_reported_as_existing_that_did_succeed_is_a_claim(tmp_path, monkeypatch):
    """An NFSv2/v3 client may resend a LINK that succeeded and get EEXIST back: the draft's link count
    says the claim is this worker's."""
    real_link = os.link

    def resent_link(src, dst):
        real_link(src, dst)
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST))

    monkeypatch.setattr(os, "link", resent_link)
    path, claims = tmp_path / "chunk_000000.claim", chunk_store.Claims()
    assert claims.take(path) and claims.held == {path}
    assert json.loads(path.read_text())["token"] == claims.worker["token"]


# ---------------------------------------------------------------- never 0 without a report


def test_a_resume_leaving_chunks_with_a_live_worker_exits_75_in_one_line(tmp_path, argv, fake_engine, capsys):
    store = _store(tmp_path)
    _live_claim(store.claim_path(2))
    capsys.readouterr()
    assert main(argv) == STILL_WITH_OTHERS == 75
    err = capsys.readouterr().err
    still = [line for line in err.splitlines() if "still with other workers" in line]
    assert len(still) == 1 and "1 of 6 chunks" in still[0] and "--wait" in still[0]
    assert fake_engine == [[0, 1, 3, 4, 5]] and store.done_chunks() == {0, 1, 3, 4, 5}
    assert not (store.root / "manifest.json").exists() and "sweep complete" not in err
    assert json.loads(store.claim_path(2).read_text())["token"] == "other"  # left to its worker


def test_a_report_being_written_by_another_worker_exits_75(tmp_path, argv, fake_engine, capsys):
    store = _store(tmp_path)
    _live_claim(store.claim_path(2))
    assert main(argv) == STILL_WITH_OTHERS
    store.claim_path(2).unlink()
    _live_claim(store.report_claim_path)  # the other worker finished its chunk and writes the report
    assert main(argv) == STILL_WITH_OTHERS
    assert "another worker is writing its report" in capsys.readouterr().err
    assert not (store.root / "manifest.json").exists()


def test_the_help_names_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"{STILL_WITH_OTHERS} when chunks or the report are still with other workers" in help_text


def _fast_polls(monkeypatch, lease_s=None):
    monkeypatch.setattr(sweep, "WAIT_POLL_S", 0.02)  # a waiting worker looks again at once
    if lease_s is not None:
        monkeypatch.setattr(chunk_store, "LEASE_S", lease_s)


def test_wait_finishes_once_the_other_worker_releases_its_chunk(tmp_path, argv, fake_engine, monkeypatch):
    store = _store(tmp_path)
    other = OtherWorker(store.claim_path(2), _share_done(store), then=store.claim_path(2).unlink)  # left unfinished
    _fast_polls(monkeypatch)
    other.start()
    assert main([*argv, "--wait"]) == 0
    # chunk 2 after this worker's share (in the same pass or the next: the other's timing decides)
    assert sum(fake_engine, []) == [0, 1, 3, 4, 5, 2] and store.rows() == ROWS[:6] and _reported(store)


def test_wait_writes_the_report_once_the_other_worker_finishes_its_chunk(tmp_path, argv, fake_engine, monkeypatch):
    store = _store(tmp_path)

    def finish_chunk():
        store.write_chunk(store.header(), 2, [ROWS[2]])
        store.claim_path(2).unlink()

    other = OtherWorker(store.claim_path(2), _share_done(store), then=finish_chunk)
    _fast_polls(monkeypatch)
    other.start()
    assert main([*argv, "--wait"]) == 0
    assert fake_engine == [[0, 1, 3, 4, 5]] and store.rows() == ROWS[:6] and _reported(store)


def test_wait_takes_over_a_chunk_whose_lease_runs_out(tmp_path, argv, fake_engine, monkeypatch):
    """The other worker died once this one had done its share: its claim is renewed no more, and once its
    lease has run out by the lease's own rule, the waiting worker takes the chunk over and writes the report."""
    store = _store(tmp_path)
    other = OtherWorker(store.claim_path(2), _share_done(store))
    _fast_polls(monkeypatch, lease_s=0.5)  # a lease of half a second, so the test waits one out
    other.start()
    assert main([*argv, "--wait"]) == 0
    # chunk 2 after this worker's share (in the same pass or the next: the other's timing decides)
    assert sum(fake_engine, []) == [0, 1, 3, 4, 5, 2] and store.rows() == ROWS[:6] and _reported(store)
    assert store.chunk_path(2).stat().st_mtime >= other.ended_at + 0.5 - 0.05  # a lease after it died (mtime's grain)


def test_wait_takes_over_the_report_of_a_worker_whose_lease_runs_out(tmp_path, argv, fake_engine, monkeypatch):
    store = _store(tmp_path)
    assert main(argv) == 0
    (store.root / "manifest.json").unlink()  # the report's writer dies mid-report, holding its claim
    t0 = time.time()
    other = OtherWorker(store.report_claim_path, lambda: time.time() > t0 + 0.3)
    _fast_polls(monkeypatch, lease_s=0.5)
    other.start()
    assert main([*argv, "--wait"]) == 0
    assert _reported(store) and not store.report_claim_path.exists()
    assert (store.root / "manifest.json").stat().st_mtime >= other.ended_at


# ---------------------------------------------------------------- workers of a launcher


@pytest.mark.parametrize("codes, reported, status", [
    ([STILL_WITH_OTHERS, 0, STILL_WITH_OTHERS], True, 0),  # the others finished their share first: normal
    ([STILL_WITH_OTHERS, STILL_WITH_OTHERS], False, STILL_WITH_OTHERS),  # a worker outside this run holds one
    ([STILL_WITH_OTHERS, 1], False, 1),  # a worker failed: its status, not the others'
    ([STILL_WITH_OTHERS, -9], False, -9),  # killed past its restarts
])
def test_the_local_supervisor_reads_a_workers_75_as_its_share_done(tmp_path, monkeypatch, capsys, codes, reported,
                                                                   status):
    from saps_mjx.cli.sweep import run_workers

    monkeypatch.setattr("saps_mjx.store.launch.supervise", lambda *args, **kwargs: codes)
    monkeypatch.setattr(sweep, "report_is_current", lambda store: reported)
    assert run_workers(["sweep", "c.toml", "--workers", "2"], len(codes), tmp_path / "store") == status
    err = capsys.readouterr().err
    assert ("no report yet" in err) == (status == STILL_WITH_OTHERS) and len(err.splitlines()) <= 1
