"""The mapper's health: counters, a sliding window, the diagnostics level, rate-limited logs.

:class:`Health` is plain Python with **one lock** for every counter, so callbacks, the worker and
the diagnostics timer never disagree. The level is judged over the last ``window_s`` seconds,
not latched:

- ``ERROR``: the worker thread is not alive (the watchdog restarts it), it was restarted in the
  window, or frames failed in the window and none was mapped;
- ``STALE``: no image for ``input_timeout_s`` (or none yet);
- ``WARN``: a drop (``dropped_*``), a bad input (``bad_*``) or a frame error in the window;
- ``OK`` otherwise. Skips by policy (``skipped_*``), retries and resets never raise the level.

``~/reset`` clears the window (the cumulative counters stay). :class:`ProblemLog` logs each kind
of problem at its first occurrence and then at most once per ``period_s`` with the count of
repeats, one severity per call site (rclpy refuses two severities from one line).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tgsformer_core.runtime.frame_sync import LEGACY_NAMES, Reason

OK, WARN, ERROR, STALE = 0, 1, 2, 3
"""``diagnostic_msgs/DiagnosticStatus`` levels (byte values)."""
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}

INPUTS = ("image", "depth", "camera_info", "pose")
ERROR_KINDS = ("frame_errors", "worker_errors", "publish_errors")
"""Counted failures of the mapping itself (WARN in the window; ERROR when nothing was mapped)."""


def is_problem(kind: str) -> bool:
    """Kinds that make the window WARN: drops, bad inputs and errors."""
    return kind.startswith(("dropped_", "bad_")) or kind in ERROR_KINDS


@dataclass
class HealthReport:
    level: int
    message: str
    values: dict[str, Any] = field(default_factory=dict)


class Health:
    """Counters and the windowed level (see the module docstring).

    Args:
        window_s: length of the sliding window of the level.
        input_timeout_s: STALE when no image arrived for this long.
        clock: monotonic seconds (injectable for tests).
    """

    def __init__(self, window_s: float = 10.0, input_timeout_s: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self.window_s = float(window_s)
        self.input_timeout_s = float(input_timeout_s)
        self._counts: collections.Counter[str] = collections.Counter()
        self._events: collections.deque[tuple[float, str]] = collections.deque()
        """(time, kind) of problems and of mapped frames within the window."""
        self._last_input: dict[str, float] = {}
        self._latency_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._worker_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._worker_alive = True
        self._last_restart: float | None = None
        self.hardware_id = "tgsformer"
        """The camera frame (the first image's ``frame_id``) once an image arrived."""

    # ------------------------------------------------------------------ recording

    def count(self, kind: str, n: int = 1) -> None:
        with self._lock:
            self._counts[kind] += n
            if is_problem(kind):
                self._events.append((self._clock(), kind))

    def received(self, input_name: str, frame_id: str = "") -> None:
        with self._lock:
            self._counts[f"received_{input_name}"] += 1
            self._last_input[input_name] = self._clock()
            if input_name == "image" and frame_id and self.hardware_id == "tgsformer":
                self.hardware_id = frame_id

    def processed(self, latency_ms: float, worker_ms: float) -> None:
        with self._lock:
            self._counts["processed"] += 1
            self._latency_ms.append(latency_ms)
            self._worker_ms.append(worker_ms)
            self._events.append((self._clock(), "processed"))

    def worker_state(self, alive: bool, restarted: bool = False) -> None:
        """The watchdog's verdict: not alive = ERROR; a restart stays ERROR for one window."""
        with self._lock:
            self._worker_alive = alive
            if restarted:
                self._counts["worker_restarts"] += 1
                self._last_restart = self._clock()

    def reset_window(self) -> None:
        """Forget the window (``~/reset``): the level is judged afresh; counters stay."""
        with self._lock:
            self._events.clear()
            self._last_restart = None

    def get(self, kind: str) -> int:
        with self._lock:
            return self._counts.get(kind, 0)

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    # ------------------------------------------------------------------ reading

    def report(self, extra: dict[str, Any] | None = None) -> HealthReport:
        """The level, a one-line message and every value the diagnostics publish."""
        with self._lock:
            now = self._clock()
            while self._events and self._events[0][0] < now - self.window_s:
                self._events.popleft()
            win = collections.Counter(k for _, k in self._events)
            counts = dict(self._counts)
            lat = np.array(self._latency_ms) if self._latency_ms else np.zeros(1)
            work = np.array(self._worker_ms) if self._worker_ms else np.zeros(1)
            last_image = self._last_input.get("image")
            alive = self._worker_alive
            restarted_recently = self._last_restart is not None and self._last_restart >= now - self.window_s
            hardware_id = self.hardware_id
        win_processed = win.pop("processed", 0)
        win_errors = sum(win.get(k, 0) for k in ERROR_KINDS)
        win_problems = sum(win.values())
        dropped = sum(v for k, v in counts.items() if k.startswith("dropped_"))
        skipped = sum(v for k, v in counts.items() if k.startswith("skipped_"))
        processed = counts.get("processed", 0)
        if not alive:
            level, why = ERROR, "the worker thread is not alive (being restarted)"
        elif restarted_recently:
            level, why = ERROR, "the worker thread died and was restarted"
        elif win_errors and not win_processed:
            level, why = ERROR, f"{win_errors} frames failed and none was mapped in the last {self.window_s:g} s"
        elif last_image is None:
            level, why = STALE, "no image received yet"
        elif now - last_image > self.input_timeout_s:
            level, why = STALE, f"no image for {now - last_image:.1f} s"
        elif win_problems:
            top = ", ".join(f"{k} {v}" for k, v in win.most_common(3))
            level, why = WARN, f"in the last {self.window_s:g} s: {top}"
        else:
            level, why = OK, "mapping"
        message = f"{LEVEL_NAMES[level]}: {why}; {processed} frames processed, {dropped} dropped, {skipped} skipped"
        values: dict[str, Any] = {
            "frames_processed": processed,
            "frames_received": counts.get("received_image", 0),
            "frames_dropped": dropped,
            "frames_skipped": skipped,
            "latency_p50_ms": round(float(np.percentile(lat, 50)), 1),
            "latency_p95_ms": round(float(np.percentile(lat, 95)), 1),
            "worker_p50_ms": round(float(np.percentile(work, 50)), 1),
            "worker_p95_ms": round(float(np.percentile(work, 95)), 1),
            "worker_alive": alive,
            "worker_restarts": counts.get("worker_restarts", 0),
            "window_s": self.window_s,
            "window_processed": win_processed,
            "window_problems": win_problems,
            **{f"received_{name}": counts.get(f"received_{name}", 0) for name in INPUTS},
            **(extra or {}),
        }
        for r in Reason:  # every sync outcome, zeros included, so a user sees what exists
            values[r.value] = counts.get(r.value, 0)
        for k, v in counts.items():
            if k != "processed" and k not in values:
                values[k] = v
        for new, old in LEGACY_NAMES.items():
            values[old] = counts.get(new.value, 0)
        values["hardware_id"] = hardware_id
        return HealthReport(level, message, values)


def diagnostic_array(report: HealthReport, name: str, stamp):
    """A ``diagnostic_msgs/DiagnosticArray`` of one status (``hardware_id`` = the camera frame)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    values = dict(report.values)
    st = DiagnosticStatus(name=name, hardware_id=str(values.pop("hardware_id", "tgsformer")), level=bytes([report.level]), message=report.message)
    st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [st]
    return arr


class ProblemLog:
    """Rate-limited problem logging: first occurrence of a kind, then at most once per
    ``period_s`` with how many repeats were not logged. ``warning`` and ``error`` are separate
    call sites, each with one severity."""

    def __init__(self, logger, period_s: float = 10.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger
        self.period_s = float(period_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._state: dict[str, tuple[float, int]] = {}

    def _due(self, kind: str, message: str) -> str | None:
        now = self._clock()
        with self._lock:
            last, suppressed = self._state.get(kind, (None, 0))
            if last is not None and now - last < self.period_s:
                self._state[kind] = (last, suppressed + 1)
                return None
            self._state[kind] = (now, 0)
        if last is None:
            return f"{message} (counted as '{kind}'; repeats are logged at most every {self.period_s:g} s)"
        return f"{message} (counted as '{kind}'; {suppressed} more since the last report)"

    def warning(self, kind: str, message: str) -> None:
        text = self._due(kind, message)
        if text is not None:
            self._logger.warning(text)

    def error(self, kind: str, message: str) -> None:
        text = self._due(kind, message)
        if text is not None:
            self._logger.error(text)
