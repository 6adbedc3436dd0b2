"""bags.play + bags.record through real rclpy: play a converted bag, record it, compare bytes.

Everything runs in one process on a private ROS domain (pid-derived ROS_DOMAIN_ID, discovery
limited to localhost) so parallel test runs of other modules do not cross-talk.
"""

from __future__ import annotations

import importlib.util
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bags import topics as T
from bags.errors import BagError
from bags.play import BagPlayer, open_reader, parse_remap
from bags.record import BagRecorder, header_stamp_ns

pytestmark = pytest.mark.ros

_spec = importlib.util.spec_from_file_location("_bags_fixtures", Path(__file__).with_name("test_bags_convert.py"))
fx = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(fx)

HAVE_TF2 = importlib.util.find_spec("tf2_msgs") is not None


@pytest.fixture(scope="module")
def ros():
    """An rclpy context on a private domain; one executor thread spins the nodes added to it."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    # 1..100: ROS 2 domain ids above 101 can collide with Linux ephemeral ports
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 100 + 1)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        yield ctx, executor
    finally:
        executor.shutdown()
        spin.join(5.0)
        rclpy.shutdown(context=ctx)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    base = tmp_path_factory.mktemp("play")
    src = fx.write_occscannet_root(base / "occ")
    out = base / "bag"
    fx.convert_sequence(src, out, fps=10.0, with_tf=True, progress=False)
    return out


def bag_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open_reader(path) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def recorded_qos(path: Path) -> dict[str, list]:
    with open_reader(path) as r:
        return {c.topic: list(c.ext.offered_qos_profiles) for c in r.connections}


def wait_until(cond, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def test_play_and_record_bytes_equal(ros, bag, tmp_path):
    import rclpy

    ctx, executor = ros
    node = rclpy.create_node("test_recorder", context=ctx)
    executor.add_node(node)
    rec_all = BagRecorder(node, tmp_path / "rec", "all")
    rec_hdr = BagRecorder(node, tmp_path / "rec_hdr", [T.COLOR_IMAGE, T.TF_STATIC], stamp="header")
    player = BagPlayer(bag, context=ctx, rate=2.0, remap={T.POSE: "/robot/pose"})
    try:
        src = bag_messages(bag)
        expected_out = {T.COLOR_IMAGE, T.COLOR_INFO, T.DEPTH_IMAGE, T.DEPTH_INFO, "/robot/pose", T.META}
        if HAVE_TF2:
            expected_out |= {T.TF, T.TF_STATIC}
        else:  # this environment has no tf2_msgs python package: /tf cannot be published by rclpy
            assert set(player.skipped_topics) == {T.TF, T.TF_STATIC}
            assert "tf2_msgs" in player.skipped_topics[T.TF]
        assert set(player.output_topics) == expected_out
        assert rec_all.wait_for(sorted(expected_out | {T.CLOCK}))
        assert player.wait_for_subscribers(5.0)
        assert player.wait_for_subscribers(5.0, topics=[T.CLOCK, "/robot/pose"], count=1)  # /clock can be waited for
        assert not player.wait_for_subscribers(0.05, topics=[T.CLOCK], count=2)  # one recorder, not two
        report = player.play()
        n_clock = report.published[T.CLOCK]
        assert wait_until(lambda: rec_all.counts.get(T.COLOR_IMAGE) == 4 and rec_all.counts.get(T.CLOCK, 0) == n_clock)
        assert wait_until(lambda: rec_hdr.counts.get(T.COLOR_IMAGE) == 4)
    finally:
        player.close()
        rec_all.close()
        rec_hdr.close()
        executor.remove_node(node)
        node.destroy_node()

    assert report.frames == 4 and report.loops == 1 and not report.stopped
    # 4 frames at 10 fps = 0.3 s of bag at rate 2 -> 0.15 s of wall time
    assert 0.14 <= report.wall_s < 1.0, report.summary()
    assert report.max_late_s < 0.25, report.summary()
    got = bag_messages(tmp_path / "rec")
    for topic in (T.COLOR_IMAGE, T.COLOR_INFO, T.DEPTH_IMAGE, T.DEPTH_INFO, T.META):
        assert [b for _, b in got[topic]] == [b for _, b in src[topic]], topic
    assert [b for _, b in got["/robot/pose"]] == [b for _, b in src[T.POSE]]
    assert T.POSE not in got
    # /clock carried the bag time: monotonic, within the bag, and every frame stamp was sent
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    clock_ns = [
        (lambda c: c.clock.sec * 1_000_000_000 + c.clock.nanosec)(ts.deserialize_cdr(b, T.CLOCK_TYPE))
        for _, b in got[T.CLOCK]
    ]
    frame_stamps = [t for t, _ in src[T.COLOR_IMAGE]]
    assert clock_ns == sorted(clock_ns) and clock_ns[0] == frame_stamps[0] and clock_ns[-1] == frame_stamps[-1]
    assert set(frame_stamps) <= set(clock_ns)
    # latched topics were republished latched and recorded as latched
    assert fx.T.META in recorded_qos(tmp_path / "rec")
    assert recorded_qos(tmp_path / "rec")[T.META][0].durability.name == "TRANSIENT_LOCAL"
    assert recorded_qos(tmp_path / "rec")[T.COLOR_IMAGE][0].durability.name == "VOLATILE"
    # header-stamp recording: log times are the message stamps, i.e. the source bag's log times
    hdr = bag_messages(tmp_path / "rec_hdr")
    assert [t for t, _ in hdr[T.COLOR_IMAGE]] == frame_stamps
    assert [header_stamp_ns(b) for _, b in hdr[T.COLOR_IMAGE]] == frame_stamps


def test_latched_reaches_late_subscriber_and_max_frames(ros, bag):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    ctx, executor = ros
    player = BagPlayer(bag, context=ctx, rate=10.0, max_frames=2, topics=[T.META, T.COLOR_IMAGE], publish_clock=False)
    node = rclpy.create_node("test_late", context=ctx)
    try:
        report = player.play()
        assert report.frames == 2 and report.stopped and report.published[T.COLOR_IMAGE] == 2
        assert T.CLOCK not in report.published
        got: list[bytes] = []
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, T.META, got.append, qos, raw=True)
        executor.add_node(node)
        assert wait_until(lambda: len(got) == 1)
        assert got[0] == bag_messages(bag)[T.META][0][1]
    finally:
        executor.remove_node(node)
        node.destroy_node()
        player.close()


def test_start_paused_step_resume(ros, bag):
    import rclpy
    from geometry_msgs.msg import PoseStamped

    ctx, executor = ros
    node = rclpy.create_node("test_pause", context=ctx)
    got: list[bytes] = []
    node.create_subscription(PoseStamped, T.POSE, got.append, 10, raw=True)
    executor.add_node(node)
    player = BagPlayer(bag, context=ctx, rate=20.0, start_paused=True, topics=[T.POSE], publish_clock=False)
    try:
        assert player.wait_for_subscribers(5.0)
        player.start()
        time.sleep(0.2)
        assert got == []  # held before the first frame
        player.step()
        assert wait_until(lambda: len(got) == 1)
        time.sleep(0.2)
        assert len(got) == 1  # exactly one frame through, paused again
        player.resume()
        report = player.join(5.0)
        assert report.frames == 4 and report.published[T.POSE] == 4
        assert wait_until(lambda: len(got) == 4)
        assert got == [b for _, b in bag_messages(bag)[T.POSE]]
    finally:
        player.close()
        executor.remove_node(node)
        node.destroy_node()


def test_loop_best_effort_recorded_adaptively(ros, bag, tmp_path):
    """Best-effort publishers: the recorder subscribes best effort (a reliable one would get nothing)."""
    import rclpy

    ctx, executor = ros
    node = rclpy.create_node("test_loop_rec", context=ctx)
    executor.add_node(node)
    rec = BagRecorder(node, tmp_path / "rec", [T.COLOR_IMAGE])
    player = BagPlayer(bag, context=ctx, rate=20.0, loop=True, max_frames=6, topics=[T.COLOR_IMAGE],
                       sensor_qos="best_effort", publish_clock=False)  # fmt: skip
    try:
        assert rec.wait_for([T.COLOR_IMAGE]) and player.wait_for_subscribers(5.0)
        report = player.play()
        assert (report.loops, report.frames, report.published[T.COLOR_IMAGE]) == (1, 6, 6)
        assert wait_until(lambda: rec.counts[T.COLOR_IMAGE] == 6)
    finally:
        player.close()
        rec.close()
        executor.remove_node(node)
        node.destroy_node()
    src = [b for _, b in bag_messages(bag)[T.COLOR_IMAGE]]
    assert [b for _, b in bag_messages(tmp_path / "rec")[T.COLOR_IMAGE]] == src + src[:2]
    assert recorded_qos(tmp_path / "rec")[T.COLOR_IMAGE][0].reliability.name == "BEST_EFFORT"


def test_player_errors(ros, bag, tmp_path):
    ctx, _ = ros
    zero = tmp_path / "empty.mcap"
    zero.write_bytes(b"")
    with pytest.raises(BagError, match=r"empty\.mcap: is an empty \(0-byte\) file"):
        BagPlayer(zero, context=ctx)
    with pytest.raises(BagError, match="does not exist"):
        BagPlayer(tmp_path / "nothing", context=ctx)
    with pytest.raises(ValueError, match=r"remap: topics \['/nope'\] are not in the bag"):
        BagPlayer(bag, context=ctx, remap={"/nope": "/x"})
    with pytest.raises(ValueError, match="rate"):
        BagPlayer(bag, context=ctx, rate=0.0)
    assert parse_remap(["/camera/pose:=/robot/pose"]) == {"/camera/pose": "/robot/pose"}
    with pytest.raises(ValueError, match="FROM:=TO"):
        parse_remap(["/camera/pose=/robot/pose"])
    if not HAVE_TF2:
        with pytest.raises(BagError, match="cannot publish /tf"):
            BagPlayer(bag, context=ctx, strict_types=True)
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "notes.txt").write_text("keep")
    import rclpy

    node = rclpy.create_node("test_rec_err", context=ctx)
    try:
        with pytest.raises(BagError, match="not a rosbag2 bag"):
            BagRecorder(node, rec, overwrite=True)
    finally:
        node.destroy_node()
    assert (rec / "notes.txt").read_text() == "keep"


def test_play_compressed_bag_subscriber_decodes_the_source_frames(ros, tmp_path):
    """A ``--compressed png`` bag played through rclpy: a CompressedImage subscriber gets the source pixels."""
    import rclpy
    from sensor_msgs.msg import CompressedImage

    from msg_conversions.compressed import depth_m_from_compressed_depth_msg, rgb_from_compressed_msg

    src = fx.write_occscannet_root(tmp_path / "occ")
    out = tmp_path / "cbag"
    fx.convert_sequence(src, out, fps=10.0, progress=False, compressed="png")
    ctx, executor = ros
    node = rclpy.create_node("test_compressed_sub", context=ctx)
    got: dict[str, list] = {T.COLOR_IMAGE_COMPRESSED: [], T.DEPTH_IMAGE_COMPRESSED: []}
    for topic, msgs in got.items():
        node.create_subscription(CompressedImage, topic, msgs.append, 10)
    executor.add_node(node)
    player = BagPlayer(out, context=ctx, rate=5.0, topics=list(got), publish_clock=False)
    try:
        assert set(player.output_topics) == set(got)
        assert player.wait_for_subscribers(5.0)
        player.play()
        assert wait_until(lambda: all(len(m) == 4 for m in got.values()))
    finally:
        player.close()
        executor.remove_node(node)
        node.destroy_node()
    frames = list(open_sequence_frames(src))
    for k, (c, d) in enumerate(zip(got[T.COLOR_IMAGE_COMPRESSED], got[T.DEPTH_IMAGE_COMPRESSED], strict=True)):
        assert c.format == "rgb8; png compressed bgr8" and d.format == "16UC1; compressedDepth png"
        np.testing.assert_array_equal(rgb_from_compressed_msg(c), frames[k].rgb)
        np.testing.assert_array_equal(depth_m_from_compressed_depth_msg(d), frames[k].depth_mm.astype(np.float32) / np.float32(1000))


def open_sequence_frames(src):
    from bags.sources import open_sequence

    return open_sequence(src).frames()
