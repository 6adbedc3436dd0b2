"""Moved to :mod:`tgsformer_core.runtime.pose_buffer` (ROS-free); this name keeps working.

``PoseBuffer`` here binds the one SE(3) interpolation of :mod:`msg_conversions.poses`, so
``PoseBuffer(max_age_ns, tolerance_ns)`` behaves exactly as before.
"""

from __future__ import annotations

from msg_conversions.poses import interpolate_pose
from tgsformer_core.runtime.pose_buffer import Lookup, PoseResult, nearest_within
from tgsformer_core.runtime.pose_buffer import PoseBuffer as _CorePoseBuffer

__all__ = ["Lookup", "PoseBuffer", "PoseResult", "nearest_within"]


class PoseBuffer(_CorePoseBuffer):
    """:class:`tgsformer_core.runtime.pose_buffer.PoseBuffer` with ``interpolate_pose`` bound."""

    def __init__(self, max_age_ns: int = 10_000_000_000, tolerance_ns: int = 100_000_000, *, interpolate=interpolate_pose) -> None:
        super().__init__(max_age_ns, tolerance_ns, interpolate=interpolate)
