"""Chaos soak of the chunk store (a benchmark, not a test): a sweep of many tiny chunks run by several
workers while a random one is SIGKILLed every few seconds and started again, to the end, several times.

Each round runs the sweep into a fresh store and checks that no chunk is lost (every chunk is in the
store and verifies), none is duplicated (each episode once in episodes.csv) and that episodes.csv is
byte for byte the one a clean single-process run writes. Prints the chunks, kills, restarts and wall
time of each round.

    python scripts/chaos_soak.py                       # 120 chunks, 3 workers, a kill every 8 s, 3 rounds
    python scripts/chaos_soak.py --episodes 100 --kill-every 3 --rounds 1 --out /shared/tmp/soak
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import random
import signal
import subprocess
import sys
import tempfile
import time

from saps_mjx.store.chunk_store import Store
from saps_mjx.cli.sweep import STILL_WITH_OTHERS

# A choice: the pick scene's nominal box with the policy alone and takeover, the cheapest real sweep;
# with one episode a chunk (--batch-size 1) it has 2 x EPISODES chunks.
CONFIG = ('name = "chaos"\nscene = "pick"\nvariants = ["nominal"]\nepisodes = {episodes}\nseed = 3\n'
          '[[methods]]\nname = "policy"\n[[methods]]\nname = "takeover"\n')
WORKER_OPTIONS = ["--backend", "mujoco", "--batch-size", "1", "--quiet"]  # the C engine, one episode a chunk
POLL_S = 0.2  # a choice: how often the soak looks at its workers; far below the time between kills
# A choice: a worker's start (imports, set-up) takes about 10 s on a loaded 2-core machine; a kill every 8 s
# among 3 workers leaves each about 24 s of life, so kills are frequent yet the sweep still moves.
KILL_EVERY_S = 8.0


def worker(config: pathlib.Path, out: pathlib.Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "saps_mjx.cli", "sweep", str(config), "--out", str(out),
                             *WORKER_OPTIONS], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def chunks_all_there(out: pathlib.Path) -> bool:
    """Whether every chunk file is in the store: from then on the soak kills no more (the store is what
    it tests; a worker writing the report needs longer than the time between kills on a loaded machine)."""
    store = Store(out)
    header = store.header() if store.header_path.is_file() else None
    return header is not None and len(store.done_chunks()) >= header["chunks_total"]


def episode_keys(path: pathlib.Path) -> list[tuple]:
    with open(path, newline="") as f:
        return [(r["method"], r["variant"], r["episode"]) for r in csv.DictReader(f)]


def soak_round(config: pathlib.Path, out: pathlib.Path, workers: int, kill_every: float,
               rng: random.Random) -> dict:
    """One sweep into ``out`` by ``workers`` workers, one killed every ``kill_every`` s (while chunks are
    missing) and started again, until the store's report is written and every worker has ended."""
    t0 = time.perf_counter()
    procs = [worker(config, out) for _ in range(workers)]
    kills = restarts = rejoins = 0
    failed: list[int] = []
    next_kill = t0 + kill_every
    while True:
        all_there, reported = chunks_all_there(out), (out / "manifest.json").is_file()
        running = [p for p in procs if p.poll() is None]
        if reported and not running:
            break
        for i, proc in enumerate(procs):
            # while chunks are missing, a worker that left (it found every chunk claimed, by workers that may
            # die next) comes back; after that, one comes back only if none is left to write the report
            if proc.poll() is not None and (not all_there or (not reported and not running and i == 0)):
                failed += [proc.returncode] if proc.returncode not in (0, STILL_WITH_OTHERS, -signal.SIGKILL) else []
                procs[i] = worker(config, out)
                rejoins += 1
        if not all_there and time.perf_counter() >= next_kill:
            victim = rng.randrange(workers)
            procs[victim].send_signal(signal.SIGKILL)
            procs[victim].wait()
            kills += 1
            procs[victim] = worker(config, out)
            restarts += 1
            next_kill = time.perf_counter() + kill_every
        time.sleep(POLL_S)
    failed += [p.returncode for p in procs if p.returncode not in (0, STILL_WITH_OTHERS, -signal.SIGKILL)]
    return {"wall_s": time.perf_counter() - t0, "kills": kills, "restarts": restarts, "rejoins": rejoins,
            "failed_exits": failed}


def check_round(out: pathlib.Path, clean: pathlib.Path) -> dict:
    """What the soak asserts of a finished store: every chunk there and whole, each episode once, and
    episodes.csv equal, byte for byte, to the clean run's."""
    store = Store(out)
    header = store.header()
    found = store.check(header)
    keys = episode_keys(out / "episodes.csv")
    return {"chunks": header["chunks_total"], "chunks_valid": len(found.valid), "damaged": len(found.damaged),
            "episodes": len(keys), "duplicated": len(keys) - len(set(keys)),
            "claims_left": len(list(store.chunk_dir.glob("*.claim"))),
            "same_bytes": (out / "episodes.csv").read_bytes() == (clean / "episodes.csv").read_bytes()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=60, help="episodes per method: chunks = 2 x this (default 60)")
    p.add_argument("--workers", type=int, default=3)
    p.add_argument("--kill-every", type=float, default=KILL_EVERY_S, help=f"seconds between kills (default {KILL_EVERY_S:g})")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0, help="seed of the choice of whom to kill")
    p.add_argument("--out", help="folder for the stores (default: a temporary one)")
    args = p.parse_args(argv)
    root = pathlib.Path(args.out or tempfile.mkdtemp(prefix="chaos-soak-"))
    root.mkdir(parents=True, exist_ok=True)
    config = root / "chaos.toml"
    config.write_text(CONFIG.format(episodes=args.episodes))
    rng = random.Random(args.seed)
    t0 = time.perf_counter()
    clean = root / f"clean-{args.episodes}"  # one clean store per sweep size
    subprocess.run([sys.executable, "-m", "saps_mjx.cli", "sweep", str(config), "--out", str(clean),
                    *WORKER_OPTIONS], check=True)  # a finished clean store is reused (a rerun only reports)
    print(f"clean single-process run: {time.perf_counter() - t0:.1f} s")
    ok = True
    for r in range(args.rounds):
        out = root / f"round{r + 1}"
        ran = soak_round(config, out, args.workers, args.kill_every, rng)
        checked = check_round(out, clean)
        good = (checked["chunks_valid"] == checked["chunks"] and not checked["damaged"]
                and not checked["duplicated"] and checked["same_bytes"] and not checked["claims_left"]
                and not ran["failed_exits"])
        ok &= good
        print(f"round {r + 1}: {checked['chunks']} chunks ({checked['chunks_valid']} valid, {checked['damaged']} "
              f"damaged), {checked['episodes']} episodes ({checked['duplicated']} duplicated), "
              f"{ran['kills']} kills, {ran['restarts']} restarts (+{ran['rejoins']} rejoins of workers that had "
              f"found nothing to claim), {ran['wall_s']:.1f} s, episodes.csv "
              f"{'equal to' if checked['same_bytes'] else 'DIFFERENT from'} the clean run's"
              + ("" if good else f" -- FAILED {ran['failed_exits'] or ''}"))
    print(f"{'all rounds passed' if ok else 'FAILED'}; stores in {root}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
