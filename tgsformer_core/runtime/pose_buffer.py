"""A stamp-keyed pose buffer with SE(3) interpolation between bracketing poses.

voxblox interpolates between the two poses around an image stamp (better than nvblox's
nearest-within-100 ms); an image whose stamp is newer than every pose is not a failure yet: its
pose may still be in flight, so the lookup says "retry later" instead of "drop".

ROS-free: the SE(3) interpolation is passed in (``msg_conversions.poses.interpolate_pose`` in the
node and in ``tgsformer run``; ``tgsformer_ros.pose_buffer.PoseBuffer`` binds it), so this module
and :mod:`tgsformer_core.runtime.frame_sync` import neither ROS nor a second copy of the maths.
"""

from __future__ import annotations

import bisect
import enum
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Interpolate = Callable[[np.ndarray, int, np.ndarray, int, int], np.ndarray]
"""``(T0 [4, 4], t0_ns, T1 [4, 4], t1_ns, t_ns) -> T [4, 4]`` with ``t0_ns <= t_ns <= t1_ns``."""


class Lookup(enum.Enum):
    OK = "ok"
    RETRY = "retry"
    """The stamp is newer than the newest pose: wait for more poses."""
    TOO_OLD = "too_old"
    """The stamp is older than the oldest buffered pose."""
    GAP = "gap"
    """The bracketing poses are further apart than the tolerance allows."""


@dataclass
class PoseResult:
    status: Lookup
    T_world_cam: np.ndarray | None = None
    """``[4, 4]`` when status is OK."""


class PoseBuffer:
    """Poses ``T_world_cam`` by stamp (ns), bounded by age; thread-safe.

    Args:
        max_age_ns: poses older than the newest by more than this are forgotten.
        tolerance_ns: an exact-or-interpolated pose is returned only if the bracketing poses
            are at most ``2 * tolerance_ns`` apart, or the nearest single pose is within
            ``tolerance_ns`` of the stamp.
        interpolate: SE(3) interpolation between two bracketing poses (see :data:`Interpolate`).
    """

    def __init__(self, max_age_ns: int = 10_000_000_000, tolerance_ns: int = 100_000_000, *, interpolate: Interpolate) -> None:
        self.interpolate = interpolate
        self.max_age_ns = int(max_age_ns)
        self.tolerance_ns = int(tolerance_ns)
        self._stamps: list[int] = []
        self._poses: list[np.ndarray] = []
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._stamps)

    def clear(self) -> None:
        with self._lock:
            self._stamps.clear()
            self._poses.clear()

    @property
    def newest_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    def add(self, stamp_ns: int, T_world_cam: np.ndarray) -> None:
        """Insert a pose (out-of-order stamps are sorted in; a duplicate stamp replaces)."""
        with self._lock:
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                self._poses[i] = T_world_cam
            else:
                self._stamps.insert(i, stamp_ns)
                self._poses.insert(i, T_world_cam)
            cutoff = self._stamps[-1] - self.max_age_ns
            k = bisect.bisect_left(self._stamps, cutoff)
            if k:
                del self._stamps[:k]
                del self._poses[:k]

    def lookup(self, stamp_ns: int) -> PoseResult:
        with self._lock:
            if not self._stamps:
                return PoseResult(Lookup.RETRY)
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                return PoseResult(Lookup.OK, self._poses[i].copy())
            if i == len(self._stamps):  # newer than every pose: the bracketing one may be in flight
                return PoseResult(Lookup.RETRY)
            if i == 0:
                if self._stamps[0] - stamp_ns <= self.tolerance_ns:
                    return PoseResult(Lookup.OK, self._poses[0].copy())
                return PoseResult(Lookup.TOO_OLD)
            t0, t1 = self._stamps[i - 1], self._stamps[i]
            if t1 - t0 <= 2 * self.tolerance_ns:
                return PoseResult(Lookup.OK, self.interpolate(self._poses[i - 1], t0, self._poses[i], t1, stamp_ns))
            if stamp_ns - t0 <= self.tolerance_ns:
                return PoseResult(Lookup.OK, self._poses[i - 1].copy())
            if t1 - stamp_ns <= self.tolerance_ns:
                return PoseResult(Lookup.OK, self._poses[i].copy())
            return PoseResult(Lookup.GAP)

    def newest_pose(self) -> tuple[int, np.ndarray] | None:
        with self._lock:
            return (self._stamps[-1], self._poses[-1].copy()) if self._stamps else None


def nearest_within(buffer: PoseBuffer, stamp_ns: int) -> np.ndarray | None:
    """The newest pose if it is within the buffer's tolerance of ``stamp_ns`` (used once an
    image has waited its full timeout for a bracketing pose)."""
    newest = buffer.newest_pose()
    if newest is None:
        return None
    t, T = newest
    return T if abs(stamp_ns - t) <= buffer.tolerance_ns else None
