"""The mapper's worker thread and its watchdog: one failure policy for every frame.

:class:`Worker` calls ``step()`` in a loop; ``step`` returns True when it did work, False when
there was nothing to do (the worker then waits for :meth:`Worker.wake` or 10 ms). Any exception
from ``step`` is handed to ``on_error`` (count + rate-limited log) and the loop goes on: one bad
frame never stops the mapping. Should the thread still die (a ``BaseException``, a bug in
``on_error``), :meth:`Worker.check` (the node's watchdog timer) notices and starts a new one.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class Worker:
    def __init__(self, step: Callable[[], bool], on_error: Callable[[BaseException], None], name: str = "tgsformer-worker", idle_wait_s: float = 0.01) -> None:
        self._step = step
        self._on_error = on_error
        self.name = name
        self.idle_wait_s = idle_wait_s
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.restarts = 0

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=self.name, daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def wake(self) -> None:
        self._wake.set()

    def check(self) -> bool:
        """Watchdog: restart the thread when it died (not when it was stopped). True = restarted."""
        if self._stop.is_set() or self.alive:
            return False
        self.restarts += 1
        self.start()
        return True

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Ask the loop to end after the frame in flight and wait for it; True when it ended."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
        return not self.alive

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                did = self._step()
            except Exception as e:  # noqa: BLE001 -- the failure policy: count, log, go on
                self._on_error(e)
                did = True
            if not did:
                self._wake.wait(self.idle_wait_s)
                self._wake.clear()
