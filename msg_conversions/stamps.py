"""``builtin_interfaces/Time`` and ``std_msgs/Header`` <-> integer nanoseconds.

Stamps are carried as ``int`` nanoseconds everywhere outside messages (``stamp_ns``). Functions
that build messages take ``stamp`` as either an ``int`` number of nanoseconds or a
``builtin_interfaces/Time``-like object (anything with ``sec`` and ``nanosec``: rclpy's or
rosbags' message classes).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from msg_conversions._fields import int_field
from msg_conversions.errors import ConversionError, ConversionTypeError

NS_PER_S: int = 1_000_000_000
_INT32_MAX: int = 2**31 - 1

StampLike = Any
"""``int`` nanoseconds or a Time-like object with ``sec`` / ``nanosec``."""


def stamp_ns_from_msg(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (rclpy or rosbags class; a Header is accepted too) -> ns.

    Raises ConversionTypeError when ``sec`` / ``nanosec`` are missing or not integers, and
    ConversionError when ``nanosec`` is outside ``[0, 1e9)``.
    """
    if not hasattr(stamp, "sec") and hasattr(stamp, "stamp"):
        stamp = stamp.stamp
    sec = int_field(stamp, "sec", "a builtin_interfaces/Time")
    nanosec = int_field(stamp, "nanosec", "a builtin_interfaces/Time")
    if not 0 <= nanosec < NS_PER_S:
        raise ConversionError("stamp.nanosec", f"0 <= nanosec < {NS_PER_S}", nanosec)
    return sec * NS_PER_S + nanosec


def stamp_from_ns(ns: int) -> Time:
    """Integer nanoseconds (>= 0, seconds fitting int32) -> ``builtin_interfaces.msg.Time``."""
    if isinstance(ns, bool) or not isinstance(ns, (int, np.integer)):
        raise ConversionTypeError("stamp_ns", "an integer number of nanoseconds", type(ns).__name__)
    ns = int(ns)
    if ns < 0:
        raise ConversionError("stamp_ns", ">= 0", ns)
    sec, nanosec = divmod(ns, NS_PER_S)
    if sec > _INT32_MAX:
        raise ConversionError("stamp_ns", f"seconds <= {_INT32_MAX} (int32 sec)", ns)
    return Time(sec=sec, nanosec=nanosec)


def time_msg(stamp: StampLike) -> Time:
    """``int`` ns or any Time-like object -> a fresh rclpy ``Time``."""
    if isinstance(stamp, (int, np.integer)) and not isinstance(stamp, bool):
        return stamp_from_ns(stamp)
    if hasattr(stamp, "sec"):
        return stamp_from_ns(stamp_ns_from_msg(stamp))
    raise ConversionTypeError("stamp", "int nanoseconds or a builtin_interfaces/Time", type(stamp).__name__)


def header(stamp: StampLike, frame_id: str) -> Header:
    """A ``std_msgs/Header``; ``frame_id`` must be a non-empty string (RViz / TF need it)."""
    if not isinstance(frame_id, str):
        raise ConversionTypeError("frame_id", "a non-empty string", type(frame_id).__name__)
    if not frame_id:
        raise ConversionError("frame_id", "a non-empty string", repr(frame_id))
    return Header(stamp=time_msg(stamp), frame_id=frame_id)
