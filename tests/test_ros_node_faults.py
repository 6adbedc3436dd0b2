"""Fault injection through real rclpy and DDS, the mapper in its own process: the worker survives
a frame that throws, parameters of inf are refused with the node alive, a far-future stamp is
rejected and counted without stopping later frames, run-time switches work, a startup with a bad
parameter prints the real reason, and SIGINT ends cleanly (no publish on a dead context).

The test publishes with reliable QoS and the node subscribes reliable (``sensor_qos:=reliable``):
this suite is about what the node does with what it receives, not about best-effort loss on a
loaded 2-core machine. The node runs on wall time (no ``use_sim_time``), stamps are ``time.time_ns()``.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _ros_fixtures import spun_node, wait_for

pytestmark = pytest.mark.ros

NODE = "fault_mapper"
TOPICS = {"image": "/faults/image", "depth": "/faults/depth", "camera_info": "/faults/camera_info", "pose": "/faults/pose"}
HW = (120, 160)
K = np.array([[110.0, 0.0, 80.0], [0.0, 110.0, 60.0], [0.0, 0.0, 1.0]])


def mapper_cmd(*params: str) -> list[str]:
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={NODE}"]
    for k, v in TOPICS.items():
        cmd += ["-r", f"{k}:={v}"]
    for p in params:
        cmd += ["-p", p]
    return cmd


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 5)
    return os.environ["ROS_DOMAIN_ID"]


def test_startup_with_a_bad_parameter_prints_the_real_reason(domain):
    for param, words in (("stale_after_s:=inf", ("stale_after_s", "finite")), ("queue_size:=0", ("queue_size", "[1, 1000]")), ("frame_policy:=oldest", ("frame_policy", "must be one of"))):
        out = subprocess.run(mapper_cmd(param), check=False, capture_output=True, text=True, timeout=120, env=dict(os.environ, ROS_DOMAIN_ID=domain))
        text = out.stdout + out.stderr
        assert out.returncode == 2, (param, out.returncode, text)
        assert "mapper: cannot start: parameter" in text and all(w in text for w in words), (param, text)
        assert "Traceback" not in text and "AttributeError" not in text, (param, text)


@pytest.fixture(scope="module")
def mapper(domain, tmp_path_factory):
    """The node with an int for a float parameter (``max_rate_hz:=0`` is an int on the command
    line: it crashed the node at start in 0.1)."""
    root = tmp_path_factory.mktemp("faults")
    log_path = root / "mapper.log"
    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = mapper_cmd("max_rate_hz:=0", "sensor_qos:=reliable", "diagnostics_period_s:=0.2", "map_publish_period_s:=1.0", "log_period_s:=0.0", "pose_wait_s:=1.0")
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        yield proc, log_path
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()


@pytest.fixture(scope="module")
def ros(domain):
    with spun_node("faults_tester") as (node, _):
        yield node


class Harness:
    """Publishers of the node's inputs, its diagnostics, its gaussians and parameter service."""

    def __init__(self, node, proc) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image
        from visualization_msgs.msg import MarkerArray

        self.node, self.proc = node, proc
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pubs = {
            "image": node.create_publisher(Image, TOPICS["image"], qos),
            "depth": node.create_publisher(Image, TOPICS["depth"], qos),
            "camera_info": node.create_publisher(CameraInfo, TOPICS["camera_info"], qos),
            "pose": node.create_publisher(PoseStamped, TOPICS["pose"], qos),
        }
        self.values: dict[str, str] = {}
        self.level = None
        self.gaussians = 0
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        node.create_subscription(MarkerArray, f"/{NODE}/gaussians", self._on_gaussians, 10)
        rng = np.random.default_rng(0)
        self.rgb = rng.integers(0, 255, (*HW, 3), dtype=np.uint8)
        self.depth_mm = np.full(HW, 2000, np.uint16)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if NODE in st.name:
                self.values = {kv.key: kv.value for kv in st.values}
                self.level = st.level
                self.hardware_id = st.hardware_id

    def _on_gaussians(self, msg) -> None:
        self.gaussians += 1

    def get(self, key: str) -> int:
        return int(float(self.values.get(key, 0)))

    def pose(self, stamp_ns: int, x: float = 0.0) -> None:
        from msg_conversions.poses import msg_from_T

        T = np.eye(4)
        T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical frame looking along +x
        T[0, 3] = x
        T[2, 3] = 1.5
        self.pubs["pose"].publish(msg_from_T(T, stamp_ns, "map"))

    def frame(self, stamp_ns: int, encoding: str = "rgb8", pose: bool = True) -> None:
        from msg_conversions.camera_info import msg_from_intrinsics
        from msg_conversions.images import msg_from_depth_mm, msg_from_rgb

        self.pubs["camera_info"].publish(msg_from_intrinsics(K, HW, stamp_ns, "cam_optical"))
        if pose:
            self.pose(stamp_ns)
        self.pubs["depth"].publish(msg_from_depth_mm(self.depth_mm, stamp_ns, "cam_optical"))
        img = msg_from_rgb(self.rgb, stamp_ns, "cam_optical")
        img.encoding = encoding
        self.pubs["image"].publish(img)

    def good_frames(self, n: int, gap_s: float = 0.6) -> None:
        for _ in range(n):
            self.frame(time.time_ns())
            time.sleep(gap_s)

    def set_param(self, name: str, value):
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        cli = self.node.create_client(SetParameters, f"/{NODE}/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        if isinstance(value, bool):
            pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        elif isinstance(value, int):
            pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=pv)]))
        assert wait_for(fut.done, 20, self.proc, f"set {name}")
        return fut.result().results[0]

    def get_param(self, name: str):
        from rcl_interfaces.srv import GetParameters

        cli = self.node.create_client(GetParameters, f"/{NODE}/get_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        fut = cli.call_async(GetParameters.Request(names=[name]))
        assert wait_for(fut.done, 20, self.proc, f"get {name}")
        return fut.result().values[0]


@pytest.fixture(scope="module")
def harness(mapper, ros):
    proc, log_path = mapper
    h = Harness(ros, proc)
    assert wait_for(lambda: ros.count_subscribers(TOPICS["image"]) >= 1 and ros.count_subscribers(TOPICS["pose"]) >= 1, 120, proc, "subscriptions"), log_path.read_text()
    assert wait_for(lambda: bool(h.values), 30, proc, "diagnostics")
    h.good_frames(1)
    assert wait_for(lambda: h.get("frames_processed") >= 1, 60, proc, "the first frame"), (h.values, log_path.read_text())
    return h


def test_worker_survives_a_bad_encoding_and_a_frame_that_throws(harness, mapper):
    proc, log_path = mapper
    h = harness
    before = h.get("frames_processed")
    h.frame(time.time_ns(), encoding="yuv422")  # refused in the callback, logged at WARN
    now = time.time_ns()
    h.pose(now - 50_000_000, x=0.0)  # two poses 1e9 m apart around the next image: its frame
    h.pose(now + 50_000_000, x=1e9)  # is interpolated to 5e8 m (the model or the map fails)
    h.frame(now, pose=False)
    assert wait_for(lambda: h.get("bad_image_encoding") >= 1, 30, proc, "bad_image_encoding"), h.values
    assert wait_for(lambda: h.get("frames_processed") + h.get("frame_errors") > before, 60, proc, "the far frame"), h.values
    # the far frame, or the next ~/map (a global grid over 5e8 m), throws: counted, not fatal
    assert wait_for(lambda: h.get("frame_errors") + h.get("publish_errors") >= 1, 30, proc, "the failure to be counted"), h.values
    mid = h.get("frames_processed")
    h.good_frames(3)
    assert wait_for(lambda: h.get("frames_processed") >= mid + 1, 60, proc, "good frames after the faults"), (h.values, log_path.read_text())
    assert proc.poll() is None and h.values.get("worker_alive") == "True"
    log = log_path.read_text()
    assert "Logger severity cannot be changed" not in log and "counted as 'bad_image_encoding'" in log


def test_parameter_of_inf_is_refused_and_the_node_stays_up(harness, mapper):
    proc, _ = mapper
    h = harness
    for name, value in (("stale_after_s", math.inf), ("sync_slop_s", 1e300), ("pose_tolerance_s", math.inf), ("time_jump_back_s", 1e300), ("max_rate_hz", -1.0)):
        res = h.set_param(name, value)
        assert not res.successful and res.reason, (name, res)
    assert h.get_param("stale_after_s").double_value == 2.0  # unchanged
    res = h.set_param("max_rate_hz", 50)  # an int for a float parameter
    assert res.successful, res.reason
    v = h.get_param("max_rate_hz")
    assert v.double_value == 50.0
    res = h.set_param("queue_size", 8)
    assert not res.successful and "read-only" in res.reason
    before = h.get("frames_processed")
    h.good_frames(2)
    assert wait_for(lambda: h.get("frames_processed") > before, 60, proc, "frames after the parameter attempts"), h.values
    assert proc.poll() is None
    assert h.set_param("max_rate_hz", 0.0).successful


def test_far_future_stamp_is_rejected_and_later_frames_are_processed(harness, mapper):
    proc, _ = mapper
    h = harness
    h.frame(time.time_ns() + 5 * 365 * 24 * 3600 * 10**9)  # 5 years ahead (int32 seconds end in 2038)
    assert wait_for(lambda: h.get("dropped_future") >= 1, 30, proc, "dropped_future"), h.values
    before = h.get("frames_processed")
    stale = h.get("dropped_stale")
    h.good_frames(2)
    assert wait_for(lambda: h.get("frames_processed") > before, 60, proc, "frames after the future stamp"), h.values
    assert h.get("dropped_stale") == stale  # the future stamp did not make later frames stale


def test_publish_gaussians_switched_on_at_run_time(harness, mapper):
    proc, _ = mapper
    h = harness
    assert h.gaussians == 0
    assert h.set_param("publish_gaussians", True).successful
    assert wait_for(lambda: h.node.count_publishers(f"/{NODE}/gaussians") >= 1, 10, proc, "the gaussians publisher")
    time.sleep(0.5)
    deadline = time.monotonic() + 60
    while h.gaussians == 0 and time.monotonic() < deadline:
        h.good_frames(1)
    assert h.gaussians > 0, h.values


def test_diagnostics_report_inputs_levels_and_the_camera_frame(harness, mapper):
    proc, _ = mapper
    h = harness
    for k in ("received_image", "received_depth", "received_camera_info", "received_pose"):
        assert h.get(k) > 0, k
    assert h.get("received_image") >= h.get("frames_processed") > 0
    assert "dropped_over_rate" in h.values and "skipped_rate" in h.values
    from diagnostic_msgs.msg import DiagnosticStatus

    assert h.hardware_id == "cam_optical"
    h.frame(time.time_ns(), encoding="yuv422")  # a problem in the window: WARN
    assert wait_for(lambda: h.level == DiagnosticStatus.WARN, 10, proc, "WARN"), (h.level, h.values)
    # no input for input_timeout_s (5 s): STALE, not a latched WARN
    assert wait_for(lambda: h.level == DiagnosticStatus.STALE, 15, proc, "STALE"), h.level


def test_sigint_ends_cleanly(harness, mapper):
    proc, log_path = mapper
    h = harness
    h.frame(time.time_ns())
    before = h.get("received_image")
    assert wait_for(lambda: h.get("received_image") > before, 10, proc, "the last frame")
    proc.send_signal(signal.SIGINT)  # most likely while that frame is in flight
    assert proc.wait(timeout=60) == 0
    log = Path(log_path).read_text()
    assert "context is invalid" not in log and "Traceback" not in log, log[-3000:]
