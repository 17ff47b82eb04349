"""Workers of a sweep started on the engines users have: processes on this machine, a SLURM job array,
tasks on a Ray cluster. Each worker is the same ``saps-mjx sweep`` command into the same ``--out``
store; the store's claims (:mod:`saps_mjx.store.chunk_store`) are the only coordination, so a launcher only
starts workers, and a worker that dies costs its chunk in flight, which another worker takes over.

- :func:`supervise`: ``--workers N`` on this machine; a worker killed by a signal (the OOM killer, a
  ``kill -9``) is started again while the store is unfinished.
- :func:`slurm_script`: ``--slurm`` writes an sbatch job-array script, one worker per array task, and
  the caller prints the ``sbatch`` line (the user adds their site's partition, account and time).
- :func:`run_on_ray`: ``--ray ADDRESS`` runs N worker tasks on an existing Ray cluster, each a worker
  in its Ray worker process, retried by Ray when that process dies.
"""

from __future__ import annotations

import os
import pathlib
import queue
import shlex
import sys
import threading
from typing import Callable
from saps_mjx.core.errors import UserError

# The launcher options of ``saps-mjx sweep`` and whether each takes a value: a worker's command has none.
LAUNCH_OPTIONS = {"--workers": True, "--slurm": False, "--ray": True}
# A choice: Ray retries a task whose worker process died this many times (its own default is 3); a
# retried worker resumes the store, so retries cost only the chunk in flight.
RAY_TASK_RETRIES = 3
# A choice: a head node that does not answer a TCP connect in 10 s is not there (a LAN answers in ms).
CONNECT_TIMEOUT_S = 10.0
SLURM_SCRIPT = "sweep.sbatch"  # the script, in SLURM_FOLDER of the store
SLURM_FOLDER = "slurm"  # beside the store's chunks: the script and its tasks' logs travel with the store


def worker_argv(argv: list[str]) -> list[str]:
    """``argv`` less its launcher options (``--workers N``, ``--slurm``, ``--ray ADDRESS``, also written
    ``--option=VALUE``): one worker's command line."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in LAUNCH_OPTIONS:
            skip = LAUNCH_OPTIONS[name] and "=" not in arg
            continue
        out.append(arg)
    return out


def worker_command(argv: list[str], *extra: str) -> list[str]:
    """The command that runs one worker of ``argv`` with this Python, quiet (no progress display)."""
    return [sys.executable, "-m", "saps_mjx.cli", *worker_argv(argv), "--quiet", *extra]


# ---------------------------------------------------------------- processes on this machine


def supervise(start: Callable[[], object], count: int, restarts: int, finished: Callable[[], bool],
              on_restart: Callable[[int, int], None] = lambda slot, code: None) -> list[int]:
    """Run ``count`` workers (``start()`` returns a started process with ``wait()``) to their end; one
    killed by a signal (a negative exit status) while ``finished()`` is False is started again, at most
    ``restarts`` times in all (so a worker the OOM killer stops each time does not loop). Returns the
    last exit status of each worker slot."""
    exits: queue.Queue = queue.Queue()

    def launch(slot: int) -> None:
        proc = start()
        threading.Thread(target=lambda: exits.put((slot, proc.wait())), daemon=True).start()

    for slot in range(count):
        launch(slot)
    codes, running = [0] * count, count
    while running:
        slot, code = exits.get()
        codes[slot] = code
        if code < 0 and restarts > 0 and not finished():
            restarts -= 1
            on_restart(slot, code)
            launch(slot)
        else:
            running -= 1
    return codes


# ---------------------------------------------------------------- SLURM


def slurm_script(command: list[str], workers: int, job_name: str, log_folder: pathlib.Path,
                 cwd: pathlib.Path) -> str:
    """An sbatch script of a job array of ``workers`` tasks, each running ``command`` (one worker) in
    ``cwd``; every task's output goes to ``log_folder``. Site options (partition, account, time, CPUs)
    are left to the sbatch command line, which overrides #SBATCH lines."""
    for field, text in (("--out", str(log_folder)), ("the current folder", str(cwd)), ("the command", " ".join(command))):
        check_one_line(field, text)
    name = "".join(c if c.isalnum() or c in "-_." else "-" for c in job_name)
    return "\n".join([
        "#!/bin/bash",
        f"#SBATCH --job-name=saps-{name}",
        f"#SBATCH --array=0-{workers - 1}",
        f"#SBATCH --output={shlex.quote(f'{log_folder}/worker_%A_%a.log')}",
        "#SBATCH --ntasks=1",
        # a requeued task is a new worker: it resumes the store like any other
        "#SBATCH --requeue",
        "# Each array task is one worker of the same store; the store's claims share the chunks out,",
        "# and the worker that completes the store writes its report. Nothing else coordinates them.",
        "set -euo pipefail",
        f"cd {shlex.quote(str(cwd))}",
        "exec " + shlex.join(command),
        "",
    ])


def check_one_line(field: str, text: str) -> None:
    """Refuse (one line) text with a control character: a newline in a script's line would start a line
    of its own, which quoting cannot prevent for sbatch's own #SBATCH lines."""
    bad = next((c for c in text if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise UserError(f"{field}: {text[:60]!r} holds the control character {bad!r}; a job script's paths and "
                        f"names must not")


def write_slurm_script(out: pathlib.Path, text: str) -> pathlib.Path:
    """``OUT/slurm/sweep.sbatch`` (atomically, executable), the folder for the tasks' logs beside it. A
    script there already is kept: the same one is not written again, another is refused (one line)."""
    from saps_mjx.io.files import atomic_write_text

    folder = out / SLURM_FOLDER
    path = folder / SLURM_SCRIPT
    if path.is_file():
        if path.read_text(encoding="utf-8", errors="replace") == text:
            return path
        raise UserError(f"--out: {path} holds another job script (of an earlier --slurm with other options or "
                        f"from another folder); remove it to write this one, or name another folder")
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, text)
    path.chmod(path.stat().st_mode | 0o111)
    return path


# ---------------------------------------------------------------- Ray


def ray_worker(argv: list[str], cwd: str) -> int:
    """One sweep worker in this (Ray worker) process: ``python -m saps_mjx.cli ARGV`` run from ``cwd``,
    in this process (run as a module, as ``-m`` does, since this lower layer does not import the CLI)."""
    import runpy

    os.chdir(cwd)
    sys.argv = ["saps-mjx", *argv]
    try:
        runpy.run_module("saps_mjx.cli", run_name="__main__")
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 1
    return 0


def check_reachable(address: str) -> None:
    """Refuse (one line) a HOST:PORT where nothing listens, before Ray spends minutes retrying it;
    ``auto`` and ``ray://`` addresses are left to Ray."""
    import socket

    host, _, port = address.rpartition(":")
    if address == "auto" or "://" in address or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UserError(f"--ray: cannot join the Ray cluster at {address!r}: {exc.strerror or exc}") from None


def require_ray():
    """The ``ray`` module, or a one-line ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray: Ray is not installed; pip install 'saps-mjx[ray]'") from None
    return ray


def run_on_ray(address: str, argv: list[str], workers: int, cwd: str) -> list[int]:
    """Run ``workers`` tasks of :func:`ray_worker` on the Ray cluster at ``address`` (``auto``: the one
    this machine belongs to) and wait for them; the exit status of each. Every node must see ``cwd``
    and the store at the same path (a shared filesystem) and have saps-mjx installed."""
    ray = require_ray()
    check_reachable(address)
    try:
        ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        reason = " ".join(str(exc).split())[:200]  # one line, however long Ray's message
        raise UserError(f"--ray: cannot join the Ray cluster at {address!r}: {reason}") from None
    try:
        task = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(ray_worker)
        return ray.get([task.remote(argv, cwd) for _ in range(workers)])
    finally:
        ray.shutdown()
