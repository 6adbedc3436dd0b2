"""A busy neighbour for the benchmarks: a second process keeping one core busy while a block runs."""

from __future__ import annotations

import subprocess
import sys
import time


class BusyNeighbour:
    """``with BusyNeighbour(): ...`` runs a fixed Python busy loop (``while True: pass``, one
    core) in a child process from just before the block until its end."""

    def __enter__(self) -> BusyNeighbour:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True:\n    pass\n"])
        time.sleep(0.5)  # let it reach its loop
        return self

    def __exit__(self, *exc) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
