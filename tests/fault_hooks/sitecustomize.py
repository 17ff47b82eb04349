"""Faults for the workers a test starts: Python imports this module at start-up in every process with
this folder on PYTHONPATH. When SAPS_MJX_TEST_KILL_MARKER names a file, the first worker to create that
file (exclusively, so exactly one) is SIGKILLed in the middle of writing a chunk: its claim is held, half
a chunk lies in a temporary file, and the chunk file is not there -- what a worker dying mid-chunk leaves.
The patch is made when a process imports the chunk store, so other processes (Ray's own) pay nothing."""

import importlib.abc
import importlib.util
import os
import signal
import sys

_MARKER = os.environ.get("SAPS_MJX_TEST_KILL_MARKER")


def _patch(chunk_store) -> None:
    write_chunk = chunk_store.Store.write_chunk

    def dying_write_chunk(self, header, index, rows):
        try:
            fd = os.open(_MARKER, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # another worker died already: this one writes as usual
            return write_chunk(self, header, index, rows)
        os.write(fd, f"{os.getpid()} {index}\n".encode())
        os.close(fd)
        path = self.chunk_path(index)
        path.with_name(f".{path.name}.killed.tmp").write_bytes(b"PAR1" + bytes(64))  # half a Parquet file
        os.kill(os.getpid(), signal.SIGKILL)

    chunk_store.Store.write_chunk = dying_write_chunk


class _PatchOnImport(importlib.abc.MetaPathFinder):
    """Finds ``saps_mjx.store.chunk_store`` as usual and patches it right after it runs."""

    def find_spec(self, name, path, target=None):
        if name != "saps_mjx.store.chunk_store":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        run_module = spec.loader.exec_module

        def exec_module(module):
            run_module(module)
            _patch(module)

        spec.loader.exec_module = exec_module
        return spec


if _MARKER:
    sys.meta_path.insert(0, _PatchOnImport())
