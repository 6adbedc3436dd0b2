"""The node's TF listener: ``/tf`` and ``/tf_static`` into a time-indexed transform tree.

With a full ROS install (``tf2_ros`` importable) it is a ``tf2_ros.Buffer`` fed by a
``tf2_ros.TransformListener``; otherwise our own :class:`TransformTree` fed by two subscriptions
with tf2's QoS (``/tf``: reliable, volatile, depth 100; ``/tf_static``: reliable,
transient_local, depth 100, so a late joiner still gets every static transform). ``tf2_msgs``
itself has no PyPI wheel: ``make venv`` builds it into the venv (``tgsformer_ros/interfaces``).

Either way :meth:`TfListener.lookup` answers ``T_target_source [4, 4]`` at a stamp or raises
:class:`TfError` with reason ``tf_extrapolation`` (``newer`` = retry later) or ``tf_unconnected``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_conversions.errors import ConversionError
from msg_conversions.poses import T_world_cam_from_msg, interpolate_pose
from tgsformer_core.runtime.tf_tree import TF_EXTRAPOLATION, TF_UNCONNECTED, TfError, TransformTree

TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)


class TfUnavailableError(RuntimeError):
    """tf2_msgs cannot be imported: no TF in this environment."""


def tf2_msgs_available() -> bool:
    try:
        from tf2_msgs.msg import TFMessage  # noqa: F401
    except ImportError:
        return False
    return True


class TfListener:
    """Subscribe ``/tf`` + ``/tf_static`` on ``node`` and answer lookups.

    Args:
        node: the rclpy node that owns the subscriptions.
        cache_time_s: history kept per dynamic edge.
        jump_back_s: a dynamic transform this much older than the newest one seen clears the
            dynamic history (a looped bag; tf2_ros does the same on a clock jump).
        on_problem: ``(kind, message)`` called for a transform that cannot be used (counted by
            the node, logged once).
        use_tf2_ros: None = when importable; False forces our tree (tests).
        callback_group: for the subscriptions (the node drains them beside the worker).

    Raises:
        TfUnavailableError: tf2_msgs is not importable.
    """

    def __init__(
        self,
        node: Node,
        cache_time_s: float = 10.0,
        jump_back_s: float = 1.0,
        on_problem: Callable[[str, str], None] | None = None,
        use_tf2_ros: bool | None = None,
        callback_group=None,
    ) -> None:
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError as e:
            raise TfUnavailableError(
                "pose_source 'tf' needs tf2_msgs, which has no PyPI wheel: `make venv` builds it into .venv "
                "(python tgsformer_ros/interfaces/build_interfaces.py), or source a ROS 2 install"
            ) from e
        self._node = node
        self._on_problem = on_problem or (lambda kind, msg: None)
        self._jump_back_ns = int(jump_back_s * 1e9)
        self._newest_ns: int | None = None
        self.received = 0
        self._tf2 = None
        if use_tf2_ros is not False:
            try:
                import tf2_ros
                from rclpy.duration import Duration

                self._tf2 = tf2_ros.Buffer(cache_time=Duration(seconds=cache_time_s), node=node)
                self._tf2_listener = tf2_ros.TransformListener(self._tf2, node, spin_thread=False)
                self._tf2_mod = tf2_ros
            except ImportError:
                if use_tf2_ros:
                    raise
        self.tree = TransformTree(int(cache_time_s * 1e9), interpolate=interpolate_pose) if self._tf2 is None else None
        if self._tf2 is None:
            node.create_subscription(TFMessage, "/tf", lambda m: self._on_tf(m, False), TF_QOS, callback_group=callback_group)
            node.create_subscription(TFMessage, "/tf_static", lambda m: self._on_tf(m, True), TF_STATIC_QOS, callback_group=callback_group)

    @property
    def backend(self) -> str:
        return "tf2_ros.Buffer" if self._tf2 is not None else "tgsformer TransformTree"

    def _on_tf(self, msg: Any, static: bool) -> None:
        for t in msg.transforms:
            try:
                T, stamp_ns, parent, child = T_world_cam_from_msg(t)
                if not static:
                    if self._newest_ns is not None and stamp_ns < self._newest_ns - self._jump_back_ns:
                        self.tree.clear(dynamic_only=True)
                        self._newest_ns = None
                    self._newest_ns = stamp_ns if self._newest_ns is None else max(self._newest_ns, stamp_ns)
                self.tree.set_transform(parent, child, T, stamp_ns, static=static)
                self.received += 1
            except (ConversionError, ValueError) as e:
                self._on_problem("bad_tf", f"transform {t.header.frame_id!r} -> {t.child_frame_id!r} ignored: {e}")

    def lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        """``T_target_source [4, 4] float64`` at ``stamp_ns``; raises :class:`TfError`."""
        if self._tf2 is None:
            return self.tree.lookup(target, source, stamp_ns)
        from rclpy.time import Time

        tf2 = self._tf2_mod
        try:
            t = self._tf2.lookup_transform(target.lstrip("/"), source.lstrip("/"), Time(nanoseconds=int(stamp_ns)))
        except tf2.ExtrapolationException as e:
            raise TfError(TF_EXTRAPOLATION, str(e), newer="future" in str(e)) from e
        except (tf2.LookupException, tf2.ConnectivityException) as e:
            raise TfError(TF_UNCONNECTED, str(e)) from e
        T, _, _, _ = T_world_cam_from_msg(t)
        return T
