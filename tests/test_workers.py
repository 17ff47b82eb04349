"""Several workers, one store: chunks are claimed exclusively with leases that expire, so workers join
and leave at any time, a dead one's chunk is taken over, and the report is written once."""

import json
import os
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from saps_mjx.store import chunk_store

from saps_mjx.analyses import sweep
from saps_mjx.cli import main
from saps_mjx.core.run_settings import RunSettings
from sweep_helpers import synthetic_sweep, tiny_sweep_toml

TINY = tiny_sweep_toml(3)
SETTINGS = RunSettings(backend="mujoco", batch_per_device=1)  # chunks of one episode: 6 chunks
ROWS = synthetic_sweep(episodes=1)


def _config(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(textwrap.dedent(TINY))
    return path


def _claim_file(path, host="elsewhere", pid=1, token="other", age_s=0.0):
    """A claim as another worker writes it, renewed ``age_s`` ago."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"host": host, "pid": pid, "token": token, "time": time.time() - age_s}))


def _token(path):
    return json.loads(path.read_text())["token"]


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


# ---------------------------------------------------------------- claims


def test_a_claim_is_exclusive_and_names_its_worker(tmp_path):
    path = tmp_path / "chunk_000000.claim"
    first, second = chunk_store.Claims(), chunk_store.Claims()
    assert first.take(path) and not second.take(path)
    record = json.loads(path.read_text())
    assert record["token"] == first.worker["token"] != second.worker["token"]
    assert record["pid"] == os.getpid() and abs(record["time"] - time.time()) < 60
    second.release(path)  # not its claim: left alone
    assert path.exists()
    first.release(path)
    assert not path.exists() and second.take(path)


def test_an_expired_claim_is_taken_over_and_a_live_one_is_not(tmp_path):
    path = tmp_path / "chunk_000003.claim"
    _claim_file(path, age_s=chunk_store.LEASE_S * 0.9)
    assert not chunk_store.Claims().take(path) and _token(path) == "other"
    _claim_file(path, age_s=chunk_store.LEASE_S + 1)
    taker = chunk_store.Claims()
    assert taker.take(path) and _token(path) == taker.worker["token"]
    assert not [p for p in tmp_path.iterdir() if p != path]  # no takeover lock left behind


def test_a_takeover_lock_left_by_a_dead_taker_is_cleared(tmp_path):
    path, lock = tmp_path / "chunk_000003.claim", tmp_path / ".chunk_000003.claim.takeover"
    _claim_file(path, age_s=chunk_store.LEASE_S + 1)
    lock.touch()
    assert not chunk_store.Claims().take(path) and lock.exists()  # a taker at work: wait for it
    os.utime(lock, (time.time() - chunk_store.LEASE_S - 1,) * 2)
    assert not chunk_store.Claims().take(path) and not lock.exists()  # its taker died: cleared
    taker = chunk_store.Claims()
    assert taker.take(path) and _token(path) == taker.worker["token"]


def test_a_claim_of_a_dead_process_on_this_host_expires_at_once(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    path = tmp_path / "chunk_000000.claim"
    _claim_file(path, host=chunk_store.new_worker()["host"], pid=int(dead.stdout))
    assert chunk_store.Claims().take(path)
    _claim_file(path, host=chunk_store.new_worker()["host"], pid=os.getpid())  # a live process here
    assert not chunk_store.Claims().take(path)


def test_a_claim_renewed_or_replaced_meanwhile_is_not_taken_over(tmp_path):
    """Two workers found the same claim expired; the first took it over. The second's takeover of the
    claim it saw must fail and leave the winner's claim in place."""
    path = tmp_path / "chunk_000000.claim"
    _claim_file(path, age_s=chunk_store.LEASE_S + 1)
    seen_by_loser = chunk_store.seen_claim(path)
    winner, loser = chunk_store.Claims(), chunk_store.Claims()
    assert winner.take(path)
    assert not loser._take_over(path, seen_by_loser)
    assert _token(path) == winner.worker["token"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_workers_racing_for_an_expired_claim_have_one_winner(tmp_path):
    path = tmp_path / "chunk_000000.claim"
    for _ in range(20):  # a race: many tries, so a lost exclusivity would show
        _claim_file(path, age_s=chunk_store.LEASE_S + 1)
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
        assert len(won) == 1 and _token(path) == won[0]


def test_a_held_claim_is_renewed_and_one_taken_over_is_let_go(tmp_path, monkeypatch):
    now = [1000.0]
    claims = chunk_store.Claims(clock=lambda: now[0])
    mine, lost = tmp_path / "chunk_000000.claim", tmp_path / "chunk_000001.claim"
    assert claims.take(mine) and claims.take(lost)
    _claim_file(lost, token="taker")  # another worker took it over
    now[0] = 1050.0
    claims.renew()
    assert json.loads(mine.read_text())["time"] == 1050.0
    assert _token(lost) == "taker" and claims.held == {mine}


def test_claims_are_renewed_in_the_background_and_released_at_the_end(tmp_path, monkeypatch):
    monkeypatch.setattr(chunk_store, "RENEW_S", 0.02)
    ticks = iter(range(10**6))
    path = tmp_path / "chunk_000000.claim"
    with chunk_store.Claims(clock=lambda: float(next(ticks))).renewing() as claims:
        assert claims.take(path)
        first = json.loads(path.read_text())["time"]
        deadline = time.time() + 10
        while json.loads(path.read_text())["time"] == first and time.time() < deadline:
            time.sleep(0.01)
        assert json.loads(path.read_text())["time"] > first
    assert not path.exists()


# ---------------------------------------------------------------- workers in a store


def test_a_stale_claim_of_a_killed_worker_does_not_stop_the_sweep(tmp_path, fake_engine):
    """A worker died mid-chunk: its claim is stale and its chunk file is missing."""
    _, study = sweep.load(_config(tmp_path))
    store = chunk_store.Store(tmp_path / "store")
    _claim_file(store.claim_path(2), age_s=chunk_store.LEASE_S + 5)
    status = sweep.run(study, store.root, settings=SETTINGS)
    assert status["complete"] and fake_engine == [[0, 1, 2, 3, 4, 5]]
    assert store.rows() == ROWS[:6] and not list(store.chunk_dir.glob("*.claim"))


def test_a_live_claim_is_left_to_its_worker(tmp_path, fake_engine, capsys):
    cfg, store = _config(tmp_path), chunk_store.Store(tmp_path / "store")
    _claim_file(store.claim_path(2))
    argv = ["sweep", str(cfg), "--out", str(store.root), "--backend", "mujoco", "--batch-size", "1", "--quiet"]
    assert main(argv) == 75  # no report: not a success
    assert fake_engine == [[0, 1, 3, 4, 5]] and store.done_chunks() == {0, 1, 3, 4, 5}
    assert "1 of 6 chunks are still with other workers" in capsys.readouterr().err
    assert not (store.root / "manifest.json").exists() and store.claim_path(2).exists()
    store.claim_path(2).unlink()  # that worker left without finishing: the next run does its chunk
    assert main(argv) == 0
    assert fake_engine[-1] == [2] and (store.root / "manifest.json").exists()


def test_a_chunk_finished_by_another_worker_after_the_store_was_opened_is_not_run(tmp_path):
    store = chunk_store.Store(tmp_path / "store")
    header = store.new_header({"study": {}, "backend": "mujoco", "batch_size": 1, "chunk_size": 1,
                               "versions": {}}, 3)
    store.write_chunk(header, 1, [ROWS[1]])  # written after this worker verified the store
    claims, repaired = chunk_store.Claims(), {}
    assert list(sweep.claimed_chunks(store, header, set(), claims, repaired)) == [0, 2]
    assert claims.held == {store.claim_path(0), store.claim_path(2)} and not store.claim_path(1).exists()
    for path in list(claims.held):
        claims.release(path)
    store.chunk_path(2).write_bytes(b"damaged")
    assert list(sweep.claimed_chunks(store, header, {0}, chunk_store.Claims(), repaired)) == [2]
    assert list(repaired) == [2] and (store.chunk_dir / "chunk_000002.parquet.bad").exists()


def test_the_report_is_written_once_when_two_workers_finish_together(tmp_path, fake_engine, monkeypatch):
    _, study = sweep.load(_config(tmp_path))
    out = tmp_path / "store"
    assert sweep.run(study, out, settings=SETTINGS)["complete"]
    written, start = [], threading.Barrier(2)

    def slow_reports(root, rows, manifest, budget):
        written.append(len(rows))
        time.sleep(0.2)  # long enough for the other worker to try meanwhile
        return {"recommendation": None}

    monkeypatch.setattr(sweep, "write_reports", slow_reports)
    monkeypatch.setattr("saps_mjx.reports.dataframes.write_episodes", lambda folder, rows: None)

    def finish():
        start.wait()
        sweep.finish(out, {"sweep": "tiny"}, 0.3)

    threads = [threading.Thread(target=finish) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert written == [6] and (out / "manifest.json").exists()
    assert sweep.finish(out, {}, 0.3) is None  # a late finisher: the report is of these chunks already
    assert sweep.finish(out, {}, 0.3, rewrite=True) is not None and written == [6, 6]  # a rerun, as asked
    chunk_store.Store(out).chunk_path(0).touch()  # a chunk newer than the report (a repair)
    os.utime(out / "manifest.json", ns=(0, 0))
    assert sweep.finish(out, {}, 0.3) is not None and len(written) == 3
    assert not chunk_store.Store(out).report_claim_path.exists()


def test_the_old_multi_process_options_are_gone(tmp_path, capsys):
    for option in (["--coordinator", "h:1"], ["--num-processes", "2"], ["--process-id", "0"]):
        assert main(["sweep", str(_config(tmp_path)), *option]) == 2
        assert "unrecognized arguments" in capsys.readouterr().err


def test_workers_option_is_checked(tmp_path, capsys):
    assert main(["sweep", str(_config(tmp_path)), "--workers", "0"]) == 2
    assert "--workers: must be an integer >= 1" in capsys.readouterr().err


def test_without_workers_gives_one_workers_command_line():
    from saps_mjx.cli.sweep import without_workers

    assert without_workers(["sweep", "c.toml", "--workers", "3", "--quiet"]) == ["sweep", "c.toml", "--quiet"]
    assert without_workers(["sweep", "c.toml", "--workers=3"]) == ["sweep", "c.toml"]


@pytest.mark.slow  # three processes simulating 6 episodes each: about 30 s on two cores
def test_two_workers_write_the_same_episodes_as_one(tmp_path):
    cfg = _config(tmp_path)
    common = ["sweep", str(cfg), "--backend", "mujoco", "--batch-size", "1", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    assert main([*common, "--out", str(tmp_path / "two"), "--workers", "2"]) == 0
    one, two = chunk_store.Store(tmp_path / "one"), chunk_store.Store(tmp_path / "two")
    assert (two.root / "episodes.csv").read_bytes() == (one.root / "episodes.csv").read_bytes()
    for index in range(6):  # chunk i always holds the same episodes, byte for byte
        assert two.chunk_path(index).read_bytes() == one.chunk_path(index).read_bytes()
    assert (two.root / "manifest.json").exists() and not list(two.chunk_dir.glob("*.claim"))


# ---------------------------------------------------------------- launchers and faults

HOOKS = os.path.join(os.path.dirname(__file__), "fault_hooks")


def test_a_later_pass_takes_the_chunk_of_a_worker_that_died_meanwhile(tmp_path, fake_engine, monkeypatch):
    """Another worker on this host held chunk 1 while this one passed it, then died: this worker comes back
    for it (its claim names a dead process here) instead of leaving the store unfinished."""
    _, study = sweep.load(_config(tmp_path))
    store = chunk_store.Store(tmp_path / "store")
    here = chunk_store.new_worker()["host"]
    _claim_file(store.claim_path(1), host=here, pid=os.getpid())  # live while the first pass goes by
    roll = sweep.roll_chunks

    def die_after_first(study, ident, total, chunks, on_chunk):
        def chunks_then_death():
            for index in chunks:
                if index == 2:  # the first pass went past chunk 1: its holder dies now
                    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                                          capture_output=True, text=True)
                    _claim_file(store.claim_path(1), host=here, pid=int(dead.stdout))
                yield index
        return roll(study, ident, total, chunks_then_death(), on_chunk)

    monkeypatch.setattr(sweep, "roll_chunks", die_after_first)
    status = sweep.run(study, store.root, settings=SETTINGS)
    assert status["complete"] and fake_engine == [[0, 2, 3, 4, 5, 1]]
    assert store.rows() == ROWS[:6]


def test_a_waiting_worker_finishes_the_chunk_of_a_worker_whose_lease_ran_out(tmp_path, fake_engine, monkeypatch):
    """With --wait, a worker that finds chunk 2 held by a live worker elsewhere stays; once that claim's
    lease has run out (its worker died), it takes the chunk over and the store is complete."""
    _, study = sweep.load(_config(tmp_path))
    store = chunk_store.Store(tmp_path / "store")
    _claim_file(store.claim_path(2))
    slept = []

    def lease_runs_out(seconds):  # the other host's worker died: its claim is not renewed any more
        slept.append(seconds)
        _claim_file(store.claim_path(2), age_s=chunk_store.LEASE_S + 1)

    monkeypatch.setattr(sweep.time, "sleep", lease_runs_out)
    status = sweep.run(study, store.root, settings=SETTINGS, wait=True)
    assert status["complete"] and fake_engine == [[0, 1, 3, 4, 5], [2]] and slept == [sweep.WAIT_POLL_S]
    assert status["chunks_run"] == 6 and store.rows() == ROWS[:6]


def test_a_full_disk_leaves_a_valid_store_and_says_so_in_one_line(tmp_path, fake_engine, monkeypatch, capsys):
    """ENOSPC while chunk 2's bytes are synced: half its bytes are in the temporary file. The command
    stops with one line and status 1; the store holds chunks 0 and 1, whole, and nothing that passes for
    chunk 2; the same command run again with space finishes it as a clean run does."""
    import errno

    cfg = _config(tmp_path)
    argv = ["sweep", str(cfg), "--backend", "mujoco", "--batch-size", "1", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "clean")]) == 0
    real_fsync, failed = os.fsync, []

    def full_disk_fsync(fd):
        if ".chunk_000002.parquet." in os.readlink(f"/proc/self/fd/{fd}"):
            assert os.fstat(fd).st_size > 0  # part of the chunk had reached the temporary file
            failed.append(fd)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full_disk_fsync)
    out = tmp_path / "full"
    capsys.readouterr()
    assert main([*argv, "--out", str(out)]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert failed and len(err) == 1 and "filesystem is full" in err[0] and "No space left on device" in err[0]
    assert "2 finished chunks" in err[0]
    store = chunk_store.Store(out)
    assert sorted(p.name for p in store.chunk_dir.iterdir()) == ["chunk_000000.parquet", "chunk_000001.parquet"]
    assert store.check(store.header()).valid == {0, 1} and not (out / "manifest.json").exists()
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert main([*argv, "--out", str(out)]) == 0
    assert (out / "episodes.csv").read_bytes() == (tmp_path / "clean" / "episodes.csv").read_bytes()


class _Exits:
    """A started worker process whose exit status is given."""

    def __init__(self, code):
        self.code = code

    def wait(self):
        return self.code


def test_the_supervisor_restarts_a_killed_worker_only_while_the_store_is_unfinished():
    from saps_mjx.store.launch import supervise

    codes = iter([-9, 0, 0, 0])  # the first worker is killed; its restart and the others end well
    started, restarted = [], []
    assert supervise(lambda: started.append(1) or _Exits(next(codes)), 3, 3, lambda: False,
                     lambda slot, code: restarted.append(code)) == [0, 0, 0]
    assert len(started) == 4 and restarted == [-9]
    # killed again and again (the OOM killer): restarts stop at the budget, the status says so
    assert supervise(lambda: _Exits(-9), 2, 3, lambda: False) == [-9, -9]
    # killed once the report is written: nothing left to do, so no restart
    started.clear()
    assert supervise(lambda: started.append(1) or _Exits(-15), 2, 3, lambda: True) == [-15, -15]
    assert len(started) == 2
    # an error (a bad config, a full disk) is not a kill: never restarted
    started.clear()
    assert supervise(lambda: started.append(1) or _Exits(2), 2, 3, lambda: False) == [2, 2] and len(started) == 2


def test_a_workers_command_has_no_launcher_options():
    from saps_mjx.store.launch import worker_argv

    assert worker_argv(["sweep", "c.toml", "--workers", "3", "--slurm", "--out", "o"]) == ["sweep", "c.toml",
                                                                                           "--out", "o"]
    assert worker_argv(["sweep", "c.toml", "--ray", "auto", "--workers=2", "--ray=h:6379"]) == ["sweep", "c.toml"]


@pytest.mark.slow  # four worker processes of 6 one-episode chunks: about 30 s on two cores
def test_three_workers_one_killed_mid_chunk_write_the_same_episodes_as_one(tmp_path):
    cfg = _config(tmp_path)
    common = ["sweep", str(cfg), "--backend", "mujoco", "--batch-size", "1", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    marker, out = tmp_path / "killed", tmp_path / "three"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [HOOKS, os.environ.get("PYTHONPATH")])),
           "SAPS_MJX_TEST_KILL_MARKER": str(marker)}
    proc = subprocess.run([sys.executable, "-m", "saps_mjx.cli", *common, "--out", str(out), "--workers", "3"],
                          env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    pid, chunk = map(int, marker.read_text().split())  # exactly one worker died, in chunk ``chunk``
    assert "was killed (signal 9); starting it again" in proc.stderr
    one, three = chunk_store.Store(tmp_path / "one"), chunk_store.Store(out)
    assert (three.root / "episodes.csv").read_bytes() == (one.root / "episodes.csv").read_bytes()
    assert three.check(three.header()).valid == set(range(6)) and three.done_chunks() == set(range(6))
    for index in range(6):  # none lost, none different; the dead worker's half chunk was never read as one
        assert three.chunk_path(index).read_bytes() == one.chunk_path(index).read_bytes()
    assert (three.chunk_dir / f".chunk_{chunk:06d}.parquet.killed.tmp").exists()
    assert (three.root / "manifest.json").exists() and not list(three.chunk_dir.glob("*.claim"))
