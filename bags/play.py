"""Replay a rosbag2 bag through real rclpy, publishing the stored CDR bytes as they are.

``BagPlayer`` needs no rosbag2: it reads the bag with rosbags' ``AnyReader`` and publishes each
message's serialized bytes with ``Publisher.publish(bytes)``, on publishers created with the
message class resolved from the connection's type name (``rosidl_runtime_py`` when installed,
else ``importlib`` of ``<pkg>.msg``). Topics whose type is not importable here (``/tf`` needs
``tf2_msgs``) are skipped and listed in the report (``strict_types=True`` makes that an error).

Timing: message ``t`` is published at ``wall_start + (t - t_first) / rate``; the player sleeps
until then (``time.monotonic``), so it never outruns the schedule and does not drift; the report
gives the worst and mean lateness. With ``publish_clock`` it publishes ``/clock``
(rosgraph_msgs/Clock) with the bag time before each new timestamp and at ``clock_hz`` while it
waits, so nodes with ``use_sim_time`` follow the bag. A loop restarts the bag time (time jumps
back: TF buffers of listeners reset).

QoS: a topic whose recorded offered QoS is transient_local (``/tf_static``, ``/tgsformer/meta``)
is republished latched (reliable, transient_local, depth = its message count up to 1000, so a
late subscriber gets every latched message). Other topics use ``sensor_qos``: ``"reliable"``
(default: reliable, volatile, keep_last 10: matches reliable and best-effort subscribers, e.g.
a recorder and the TGSFormer node's sensor-data subscriptions) or ``"best_effort"``
(``qos_profile_sensor_data``: best effort, keep_last 5; a reliable subscriber gets nothing).

A *frame* is the set of messages sharing one log time (``bags.convert`` writes one per source
frame); ``max_frames``, ``step`` and pausing count and stop at frame boundaries. With its own
node the player offers ``~/pause``, ``~/resume`` and ``~/play_next`` (std_srvs/Trigger)
services (they need the node to be spun, as the CLI does).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Mapping
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bags import topics as T
from bags.bagio import bag_folder, is_latched, open_reader, resolve_msg_class, split_ros_args
from bags.errors import BagError, BagsError

__all__ = ["BagPlayer", "PlayReport", "bag_folder", "main", "open_reader", "parse_remap", "resolve_msg_class"]

MAX_LATCHED_DEPTH = 1000
SENSOR_QOS_CHOICES = ("reliable", "best_effort")


# ----------------------------------------------------------------------------------------------
# QoS of the published topics
# ----------------------------------------------------------------------------------------------
def sensor_qos_profile(sensor_qos: Any) -> Any:
    """rclpy ``QoSProfile`` of ``"reliable"`` / ``"best_effort"`` (or a QoSProfile passed through)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    if isinstance(sensor_qos, QoSProfile):
        return sensor_qos
    if sensor_qos == "reliable":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)  # fmt: skip
    if sensor_qos == "best_effort":
        return qos_profile_sensor_data
    raise ValueError(f"sensor_qos: expected one of {SENSOR_QOS_CHOICES} or an rclpy QoSProfile, got {sensor_qos!r}")


def latched_qos_profile(depth: int) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, min(depth, MAX_LATCHED_DEPTH)),
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# Player
# ----------------------------------------------------------------------------------------------
@dataclass
class PlayReport:
    """What one ``BagPlayer.play`` did.

    Attributes:
        bag: the bag folder.
        published: messages published per output topic (after remapping; ``/clock`` included).
        skipped_topics: bag topic -> why it was not published.
        frames: frames (distinct log times) published, over all loops.
        loops: completed passes over the bag.
        wall_s: time spent in ``play``.
        bag_span_s: last minus first log time of the selected messages.
        max_late_s, mean_late_s: lateness of publishes against the schedule (pauses excluded).
        stopped: playback ended early (``stop()``, ``max_frames``).
    """

    bag: Path
    published: dict[str, int] = field(default_factory=dict)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    frames: int = 0
    loops: int = 0
    wall_s: float = 0.0
    bag_span_s: float = 0.0
    max_late_s: float = 0.0
    mean_late_s: float = 0.0
    stopped: bool = False

    def summary(self) -> str:
        lines = [
            f"{self.bag}: {self.frames} frames, {self.loops} loop(s), {self.wall_s:.2f} s wall for "
            f"{self.bag_span_s:.2f} s of bag; lateness max {self.max_late_s * 1e3:.1f} ms, mean {self.mean_late_s * 1e3:.2f} ms",
        ]
        lines += [f"  {t}: {n}" for t, n in sorted(self.published.items())]
        lines += [f"  skipped {t}: {why}" for t, why in sorted(self.skipped_topics.items())]
        return "\n".join(lines)


@dataclass
class _Out:
    """One output topic: its publisher and the bag connections feeding it."""

    topic: str
    msgtype: str
    publisher: Any
    latched: bool
    conn_ids: set[int]


class BagPlayer:
    """Publish a bag's messages through rclpy on the bag's schedule (see the module docstring).

    Args:
        bag: the rosbag2 folder (``BagError`` if missing, empty or not a bag).
        node: the rclpy node to publish from; None creates ``node_name`` in ``context``.
        rate: speed factor (> 0): 2.0 plays twice as fast.
        loop: replay from the start when the end is reached (until ``stop()`` / ``max_frames``).
        remap: bag topic -> published topic, e.g. ``{'/camera/pose': '/robot/pose'}``.
        topics: bag topics to publish (None: all).
        publish_clock: publish ``/clock`` with the bag time.
        clock_hz: ``/clock`` rate while waiting between messages.
        start_paused: wait for ``resume()`` / ``step()`` before the first frame.
        max_frames: stop after this many frames (over all loops).
        sensor_qos: ``"reliable"``, ``"best_effort"`` or an rclpy ``QoSProfile`` for non-latched topics.
        strict_types: raise ``BagError`` instead of skipping a topic whose type is not importable.
        services: create ``~/pause``, ``~/resume``, ``~/play_next`` on the node.
    """

    def __init__(
        self,
        bag: Path | str,
        node: Any | None = None,
        *,
        context: Any | None = None,
        node_name: str = "tgsformer_bag_player",
        rate: float = 1.0,
        loop: bool = False,
        remap: Mapping[str, str] | None = None,
        topics: Seq[str] | None = None,
        publish_clock: bool = True,
        clock_hz: float = 100.0,
        start_paused: bool = False,
        max_frames: int | None = None,
        sensor_qos: Any = "reliable",
        strict_types: bool = False,
        services: bool = True,
    ) -> None:
        import rclpy

        if not (isinstance(rate, (int, float)) and rate > 0 and rate < float("inf")):
            raise ValueError(f"rate: expected a finite number > 0, got {rate!r}")
        if not (isinstance(clock_hz, (int, float)) and clock_hz > 0):
            raise ValueError(f"clock_hz: expected a number > 0, got {clock_hz!r}")
        if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
            raise ValueError(f"max_frames: expected None or an int >= 1, got {max_frames!r}")
        self.bag = bag_folder(bag)
        self.rate = float(rate)
        self.loop = loop
        self.remap = dict(remap or {})
        self.publish_clock = publish_clock
        self.clock_period_s = 1.0 / clock_hz
        self.max_frames = max_frames
        self.strict_types = strict_types
        self._sensor_qos = sensor_qos_profile(sensor_qos)

        with open_reader(self.bag) as reader:
            bag_topics = sorted({c.topic for c in reader.connections})
            conns = [(c.id, c.topic, c.msgtype, c.msgcount, list(getattr(c.ext, "offered_qos_profiles", [])))
                     for c in reader.connections]  # fmt: skip
        for name, given in (("remap", list(self.remap)), ("topics", list(topics or []))):
            unknown = sorted(set(given) - set(bag_topics))
            if unknown:
                raise ValueError(f"{name}: topics {unknown} are not in the bag {self.bag}; its topics are {bag_topics}")
        for src_topic, dst_topic in self.remap.items():
            if not isinstance(dst_topic, str) or not dst_topic.startswith("/"):
                raise ValueError(f"remap[{src_topic!r}]: expected an absolute topic name, got {dst_topic!r}")
        selected = set(topics) if topics is not None else set(bag_topics)

        self._own_node = node is None
        self.node = node if node is not None else rclpy.create_node(node_name, context=context)
        self._skipped: dict[str, str] = {}
        self._outs: dict[str, _Out] = {}
        self._conn_out: dict[int, _Out] = {}
        by_topic: dict[str, list[tuple[int, str, int, list[Any]]]] = {}
        for cid, topic, msgtype, count, qos in conns:
            if topic in selected:
                by_topic.setdefault(topic, []).append((cid, msgtype, count, qos))
        try:
            for topic, cs in sorted(by_topic.items()):
                types = sorted({c[1] for c in cs})
                if len(types) != 1:
                    self._skip(topic, f"several message types on one topic: {types}")
                    continue
                try:
                    cls = resolve_msg_class(types[0])
                except LookupError as err:
                    self._skip(topic, str(err))
                    continue
                latched = any(is_latched(c[3]) for c in cs)
                qos = latched_qos_profile(sum(c[2] for c in cs)) if latched else self._sensor_qos
                out_topic = self.remap.get(topic, topic)
                if out_topic in self._outs:
                    raise ValueError(f"remap: two bag topics would publish on {out_topic!r}")
                out = _Out(out_topic, types[0], self.node.create_publisher(cls, out_topic, qos), latched, {c[0] for c in cs})
                self._outs[out_topic] = out
                for c in cs:
                    self._conn_out[c[0]] = out
            self._clock_pub = None
            if publish_clock:
                from rclpy.qos import QoSProfile, ReliabilityPolicy
                from rosgraph_msgs.msg import Clock

                self._Clock = Clock
                self._clock_pub = self.node.create_publisher(
                    Clock, T.CLOCK, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
                )
            self._services: list[Any] = []
            if services:
                self._make_services()
        except BaseException:
            self.close()
            raise

        self._cv = threading.Condition()
        self._paused = bool(start_paused)
        self._step_budget = 0
        self._stop = False
        self._thread: threading.Thread | None = None
        self._result: PlayReport | None = None
        self._error: BaseException | None = None

    # -- control (thread-safe) --------------------------------------------------------------------
    def pause(self) -> None:
        with self._cv:
            self._paused = True
            self._cv.notify_all()

    def resume(self) -> None:
        with self._cv:
            self._paused = False
            self._cv.notify_all()

    def step(self, frames: int = 1) -> None:
        """While paused, let ``frames`` more frames through (published at once)."""
        with self._cv:
            self._step_budget += int(frames)
            self._cv.notify_all()

    def stop(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def output_topics(self) -> list[str]:
        return sorted(self._outs)

    @property
    def skipped_topics(self) -> dict[str, str]:
        return dict(self._skipped)

    def wait_for_subscribers(self, timeout_s: float = 5.0, topics: Seq[str] | None = None, count: int = 1) -> bool:
        """Wait until each output topic (or ``topics``) has ``count`` matched subscriptions.

        ``topics`` may name ``/clock`` (with ``publish_clock``): a node on sim time that plays a
        second bag must match the new ``/clock`` publisher too, or the first frames precede
        its clock."""
        pubs = {t: o.publisher for t, o in self._outs.items()}
        if self._clock_pub is not None:
            pubs[T.CLOCK] = self._clock_pub
        want = [pubs[t] for t in (topics if topics is not None else self._outs)]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(p.get_subscription_count() >= count for p in want):
                return True
            time.sleep(0.01)
        return all(p.get_subscription_count() >= count for p in want)

    # -- playback -----------------------------------------------------------------------------------
    def start(self) -> threading.Thread:
        """Run ``play()`` in a background thread; ``join()`` returns its report."""
        if self._thread is not None:
            raise RuntimeError("BagPlayer.start: already started")

        def run() -> None:
            try:
                self._result = self.play()
            except BaseException as err:  # noqa: BLE001 -- handed to the caller: join() re-raises it
                self._error = err

        self._thread = threading.Thread(target=run, name="bag-player", daemon=True)
        self._thread.start()
        return self._thread

    def join(self, timeout_s: float | None = None) -> PlayReport:
        """Wait for the ``start()``-ed playback and return its report (re-raising its error)."""
        if self._thread is None:
            raise RuntimeError("BagPlayer.join: not started")
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise TimeoutError(f"BagPlayer.join: still playing after {timeout_s} s")
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result

    def play(self) -> PlayReport:
        """Publish the bag (blocking) and return what was published."""
        report = PlayReport(self.bag, skipped_topics=dict(self._skipped))
        self._report = report
        t_wall0 = time.monotonic()
        late_sum, late_n = 0.0, 0
        conn_ids = set(self._conn_out)
        while not self._stop:
            t_first = t_last = None
            schedule_wall0 = 0.0
            last_stamp = None
            ended_early = False
            with open_reader(self.bag) as reader:
                conns = [c for c in reader.connections if c.id in conn_ids]
                for conn, t, raw in reader.messages(connections=conns):
                    if t_first is None:
                        t_first, schedule_wall0 = t, time.monotonic()
                    if t != last_stamp:  # a new frame begins
                        if self.max_frames is not None and report.frames >= self.max_frames:
                            ended_early = True
                            break
                        gated = self._gate_frame()
                        if gated is None:
                            ended_early = True
                            break
                        if gated:  # paused then resumed / stepped: continue the schedule from now
                            schedule_wall0 = time.monotonic() - (t - t_first) / 1e9 / self.rate
                        target = schedule_wall0 + (t - t_first) / 1e9 / self.rate
                        if not self._sleep_until(target, t_first, schedule_wall0, last_stamp):
                            ended_early = True
                            break
                        self._publish_clock(t)
                        report.frames += 1
                        last_stamp = t
                    out = self._conn_out[conn.id]
                    out.publisher.publish(raw if isinstance(raw, bytes) else bytes(raw))
                    report.published[out.topic] = report.published.get(out.topic, 0) + 1
                    late = time.monotonic() - (schedule_wall0 + (t - t_first) / 1e9 / self.rate)
                    report.max_late_s = max(report.max_late_s, late)
                    late_sum, late_n = late_sum + late, late_n + 1
                    t_last = t
            if t_first is not None and t_last is not None:
                report.bag_span_s = max(report.bag_span_s, (t_last - t_first) / 1e9)
            if ended_early:
                report.stopped = True
                break
            report.loops += 1
            if not self.loop or t_first is None:
                break
        report.wall_s = time.monotonic() - t_wall0
        report.mean_late_s = late_sum / late_n if late_n else 0.0
        report.stopped = report.stopped or self._stop
        return report

    def _gate_frame(self) -> bool | None:
        """Block while paused. None: stopped; True: the schedule must restart now; False: go on."""
        waited = False
        with self._cv:
            while True:
                if self._stop:
                    return None
                if not self._paused:
                    return waited
                if self._step_budget > 0:
                    self._step_budget -= 1
                    return True
                waited = True
                self._cv.wait(timeout=0.1)

    def _sleep_until(self, target: float, t_first: int, schedule_wall0: float, last_stamp: int | None) -> bool:
        """Sleep until ``target`` (monotonic), publishing interpolated /clock; False when stopped."""
        while True:
            with self._cv:
                if self._stop:
                    return False
                remaining = target - time.monotonic()
                if remaining <= 0:
                    return True
                self._cv.wait(timeout=min(remaining, self.clock_period_s))
            if self._clock_pub is not None and last_stamp is not None:
                now_bag = t_first + int((time.monotonic() - schedule_wall0) * self.rate * 1e9)
                target_bag = t_first + int((target - schedule_wall0) * self.rate * 1e9)
                self._publish_clock(min(now_bag, target_bag - 1))

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = self._Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)
        self._report.published[T.CLOCK] = self._report.published.get(T.CLOCK, 0) + 1

    # -- services, teardown --------------------------------------------------------------------------
    def _make_services(self) -> None:
        from std_srvs.srv import Trigger

        def handler(action: Any, what: str) -> Any:
            def cb(_req: Any, resp: Any) -> Any:
                action()
                resp.success, resp.message = True, what
                return resp

            return cb

        for name, action, what in (("~/pause", self.pause, "paused"), ("~/resume", self.resume, "resumed"),
                                   ("~/play_next", self.step, "stepped one frame")):  # fmt: skip
            self._services.append(self.node.create_service(Trigger, name, handler(action, what)))

    def _skip(self, topic: str, why: str) -> None:
        if self.strict_types:
            raise BagError(f"{self.bag}: cannot publish {topic}: {why}")
        self._skipped[topic] = why
        self.node.get_logger().warning(f"not publishing {topic}: {why}")

    def close(self) -> None:
        """Stop playback and destroy the publishers and services (and the node if it is ours)."""
        if hasattr(self, "_cv"):
            self.stop()
            if self._thread is not None:
                self._thread.join(5.0)
        node = getattr(self, "node", None)
        if node is None:
            return
        for out in getattr(self, "_outs", {}).values():
            node.destroy_publisher(out.publisher)
        self._outs = {}
        if getattr(self, "_clock_pub", None) is not None:
            node.destroy_publisher(self._clock_pub)
            self._clock_pub = None
        for srv in getattr(self, "_services", []):
            node.destroy_service(srv)
        self._services = []
        if self._own_node:
            node.destroy_node()
        self.node = None

    def __enter__(self) -> BagPlayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------
def parse_remap(items: Seq[str]) -> dict[str, str]:
    """``['/a:=/b', ...]`` -> ``{'/a': '/b'}``; ValueError naming a malformed item."""
    out = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src or not dst:
            raise ValueError(f"--remap: expected FROM:=TO, got {item!r}")
        out[src] = dst
    return out


def main(argv: Seq[str] | None = None) -> int:
    """``python -m bags.play BAG [--rate R] [--loop] [--remap a:=b] [--clock/--no-clock] ... [--ros-args ...]``."""
    argv, ros_args = split_ros_args(argv)
    ap = argparse.ArgumentParser(prog="python -m bags.play", description="Replay a rosbag2 bag through rclpy.")
    ap.add_argument("bag", type=Path)
    ap.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1.0)")
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--remap", nargs="*", default=[], metavar="FROM:=TO")
    ap.add_argument("--clock", action=argparse.BooleanOptionalAction, default=True, help="publish /clock (default on)")
    ap.add_argument("--topics", nargs="*", default=None, help="bag topics to publish (default all)")
    ap.add_argument("--start-paused", action="store_true", help="wait for ~/resume or ~/play_next")
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--qos", choices=SENSOR_QOS_CHOICES, default="reliable", help="QoS of non-latched topics")
    ap.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                    help="wait up to S seconds for a subscriber on every topic before playing")  # fmt: skip
    args = ap.parse_args(argv)

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    try:
        remap = parse_remap(args.remap)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    rclpy.init(args=["bags.play", *ros_args])
    player = None
    executor = SingleThreadedExecutor()
    spin = threading.Thread(target=executor.spin, daemon=True)
    try:
        player = BagPlayer(args.bag, rate=args.rate, loop=args.loop, remap=remap, topics=args.topics,
                           publish_clock=args.clock, start_paused=args.start_paused,
                           max_frames=args.max_frames, sensor_qos=args.qos)  # fmt: skip
        executor.add_node(player.node)
        spin.start()
        if args.wait_for_subscribers > 0:
            player.wait_for_subscribers(args.wait_for_subscribers)
        report = player.play()
        print(report.summary())
        return 0
    except (BagsError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        executor.shutdown()
        if spin.is_alive():
            spin.join(5.0)
        if player is not None:
            player.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
