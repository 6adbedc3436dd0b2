"""Record live rclpy topics into a rosbag2 MCAP bag, storing the received CDR bytes unchanged.

``BagRecorder`` subscribes with ``raw=True`` (the callback gets the serialized bytes) and writes
them through rosbags' ``Writer`` (MCAP, zstd chunks) under the ROS type name reported by
``node.get_topic_names_and_types()``. Topics are discovered by a timer on the node (the node must
be spun), so topics that appear later are picked up too.

QoS per topic, from the publishers' offered QoS (like ``ros2 bag record``): all publishers
transient_local -> a reliable transient_local subscription (the latched messages sent before we
subscribed arrive too) and a latched offered QoS in the bag, so ``bags.play`` republishes it
latched; any best-effort publisher -> a best-effort subscription (a reliable one would match
nothing); else reliable. Log time = receive time on the node's clock (sim time under
``use_sim_time``), or the message's ``header.stamp`` with ``stamp="header"`` (read straight from
the CDR bytes; messages without a leading Header fall back to the receive time).
"""

from __future__ import annotations

import argparse
import functools
import struct
import sys
import threading
import time
from collections.abc import Sequence as Seq
from pathlib import Path
from typing import Any, Literal

from bags.bagio import (
    check_destination,
    latched_qos,
    open_writer,
    remove_bag,
    resolve_msg_class,
    split_ros_args,
    typestore,
)
from bags.errors import BagsError

DEFAULT_EXCLUDE = ("/rosout", "/parameter_events")
STAMP_CHOICES = ("receive", "header")


def _rosbags_qos(profile: Any) -> Any:
    """rclpy ``QoSProfile`` -> rosbags ``Qos`` (history, depth, reliability, durability, liveliness)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def by_name(enum: Any, value: Any) -> Any:
        name = getattr(value, "name", str(value)).upper()
        return enum[name] if name in enum.__members__ else enum.UNKNOWN

    zero = QosTime(0, 0)
    return Qos(by_name(QosHistory, profile.history), max(1, int(profile.depth)),
               by_name(QosReliability, profile.reliability), by_name(QosDurability, profile.durability),
               zero, zero, by_name(QosLiveliness, profile.liveliness), zero, False)  # fmt: skip


def header_stamp_ns(data: bytes) -> int | None:
    """``header.stamp`` in ns of CDR bytes of a message whose first field is a std_msgs/Header.

    The stamp is the first 8 bytes after the 4-byte encapsulation header (int32 sec, uint32
    nanosec, in the byte order the encapsulation names). None if ``data`` is too short.
    """
    if len(data) < 12:
        return None
    order = "<" if data[1] & 1 else ">"
    sec, nanosec = struct.unpack_from(f"{order}iI", data, 4)
    return sec * 1_000_000_000 + nanosec


class BagRecorder:
    """Record ``topics`` (a list, or ``'all'``) seen by ``node`` into a new bag at ``dst``.

    Args:
        node: an rclpy node; it must be spun (discovery runs in a timer, messages in callbacks).
        dst: bag folder to create (``BagError`` if it exists, unless ``overwrite`` and it is a bag).
        topics: topic names, or ``'all'`` (every topic but ``exclude``).
        stamp: ``"receive"`` (node clock at the callback) or ``"header"`` (message header.stamp).
        overwrite: replace an existing bag folder at ``dst``.
        discovery_period_s: how often to look for new topics.
        exclude: topics never recorded with ``'all'``.
        qos_depth: history depth of the subscriptions.
        compress: zstd-compress the MCAP chunks.
    """

    def __init__(
        self,
        node: Any,
        dst: Path | str,
        topics: Seq[str] | Literal["all"] = "all",
        *,
        stamp: str = "receive",
        overwrite: bool = False,
        discovery_period_s: float = 0.1,
        exclude: Seq[str] = DEFAULT_EXCLUDE,
        qos_depth: int = 100,
        compress: bool = True,
    ) -> None:
        if stamp not in STAMP_CHOICES:
            raise ValueError(f"stamp: expected one of {STAMP_CHOICES}, got {stamp!r}")
        if topics != "all":
            if isinstance(topics, str) or not all(isinstance(t, str) and t.startswith("/") for t in topics):
                raise ValueError(f"topics: expected 'all' or a list of absolute topic names, got {topics!r}")
        if not discovery_period_s > 0:
            raise ValueError(f"discovery_period_s: expected > 0, got {discovery_period_s!r}")
        self.node = node
        self.dst = Path(dst)
        self.topics = "all" if topics == "all" else list(topics)
        self.stamp = stamp
        self.exclude = set(exclude)
        self.qos_depth = int(qos_depth)
        check_destination(self.dst, overwrite)
        if self.dst.exists():
            remove_bag(self.dst)
        self._ts = typestore()
        self._writer = open_writer(self.dst, compress=compress)
        self._writer.open()
        self._lock = threading.Lock()
        self._closed = False
        self._subs: dict[str, Any] = {}
        self._conns: dict[str, Any] = {}
        self._has_header: dict[str, bool] = {}
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self._timer = node.create_timer(discovery_period_s, self.discover)
        self.discover()

    @property
    def subscribed_topics(self) -> list[str]:
        return sorted(self._subs)

    def discover(self) -> list[str]:
        """Subscribe to wanted topics that have a publisher now; returns the newly subscribed ones."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        new: list[str] = []
        with self._lock:
            if self._closed:
                return new
            for name, types in self.node.get_topic_names_and_types():
                if name in self._subs or name in self.skipped:
                    continue
                if self.topics == "all" and name in self.exclude:
                    continue
                if self.topics != "all" and name not in self.topics:
                    continue
                if len(types) != 1:
                    self._skip(name, f"several message types on one topic: {types}")
                    continue
                msgtype = types[0]
                if msgtype not in self._ts.types:
                    self._skip(name, f"type {msgtype} is unknown to the rosbags typestore (no definition to store)")
                    continue
                try:
                    cls = resolve_msg_class(msgtype)
                except LookupError as err:
                    self._skip(name, str(err))
                    continue
                infos = self.node.get_publishers_info_by_topic(name)
                if not infos:
                    continue  # only subscribers so far: wait for a publisher to learn its QoS
                latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
                best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
                qos = QoSProfile(
                    history=HistoryPolicy.KEEP_LAST, depth=self.qos_depth,
                    reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
                )  # fmt: skip
                offered = [latched_qos(max(1, len(infos)))] if latched else [_rosbags_qos(i.qos_profile) for i in infos[:1]]
                self._conns[name] = self._writer.add_connection(name, msgtype, typestore=self._ts, offered_qos_profiles=offered)
                fields = self._ts.fielddefs[msgtype][1]
                self._has_header[name] = bool(fields) and fields[0][0] == "header" and fields[0][1][1] == "std_msgs/msg/Header"
                self.counts[name] = 0
                self._subs[name] = self.node.create_subscription(
                    cls, name, functools.partial(self._on_message, name), qos, raw=True
                )
                new.append(name)
        return new

    def _skip(self, topic: str, why: str) -> None:
        self.skipped[topic] = why
        self.node.get_logger().warning(f"not recording {topic}: {why}")

    def _on_message(self, topic: str, data: bytes) -> None:
        t = None
        if self.stamp == "header" and self._has_header.get(topic):
            t = header_stamp_ns(data)
        if t is None:
            t = self.node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._conns[topic], t, data)
            self.counts[topic] += 1

    def wait_for(self, topics: Seq[str], timeout_s: float = 5.0) -> bool:
        """Wait (while another thread spins the node) until ``topics`` are all subscribed."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if set(topics) <= set(self._subs):
                return True
            time.sleep(0.01)
        return set(topics) <= set(self._subs)

    def close(self) -> dict[str, int]:
        """Unsubscribe and finish the bag (idempotent); returns the message counts."""
        with self._lock:
            if self._closed:
                return dict(self.counts)
            self._closed = True
        self.node.destroy_timer(self._timer)
        for sub in self._subs.values():
            self.node.destroy_subscription(sub)
        self._subs = {}
        with self._lock:
            self._writer.close()
        if self.topics != "all":
            missing = sorted(set(self.topics) - set(self._conns) - set(self.skipped))
            for name in missing:
                self.node.get_logger().warning(f"never saw a publisher on {name}: not in {self.dst}")
        return dict(self.counts)

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Seq[str] | None = None) -> int:
    """``python -m bags.record DST [--topics /a /b] [--duration S] [--stamp receive|header] [--ros-args ...]``."""
    argv, ros_args = split_ros_args(argv)
    ap = argparse.ArgumentParser(prog="python -m bags.record", description="Record topics into an MCAP rosbag2 bag.")
    ap.add_argument("dst", type=Path)
    ap.add_argument("--topics", nargs="*", default=None, help="topics to record (default: all)")
    ap.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    ap.add_argument("--stamp", choices=STAMP_CHOICES, default="receive")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init(args=["bags.record", *ros_args])
    node = rclpy.create_node("tgsformer_bag_recorder")
    recorder = None
    try:
        recorder = BagRecorder(node, args.dst, args.topics or "all", stamp=args.stamp, overwrite=args.overwrite)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        try:
            while rclpy.ok() and (deadline is None or time.monotonic() < deadline):
                executor.spin_once(timeout_sec=0.05)
        except KeyboardInterrupt:
            pass
        counts = recorder.close()
        print(f"{args.dst}: " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())) if counts else f"{args.dst}: nothing recorded")
        return 0
    except (BagsError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        if recorder is not None:
            recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())


