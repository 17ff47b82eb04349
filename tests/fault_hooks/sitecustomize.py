"""Faults for the workers a test starts: Python imports this module at start-up in every process with
this folder on PYTHONPATH. When SAPS_MJX_TEST_KILL_MARKER names a file, the first worker to create that
file (exclusively, so exactly one) is SIGKILLed in the middle of writing a chunk: its claim is held, half
a chunk lies in a temporary file, and the chunk file is not there -- what a worker dying mid-chunk leaves."""

import os

_MARKER = os.environ.get("SAPS_MJX_TEST_KILL_MARKER")

if _MARKER:
    import signal

    from saps_mjx import chunk_store

    _write_chunk = chunk_store.Store.write_chunk

    def _dying_write_chunk(self, header, index, rows):
        try:
            fd = os.open(_MARKER, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # another worker died already: this one writes as usual
            return _write_chunk(self, header, index, rows)
        os.write(fd, f"{os.getpid()} {index}\n".encode())
        os.close(fd)
        path = self.chunk_path(index)
        path.with_name(f".{path.name}.killed.tmp").write_bytes(b"PAR1" + bytes(64))  # half a Parquet file
        os.kill(os.getpid(), signal.SIGKILL)

    chunk_store.Store.write_chunk = _dying_write_chunk
