"""Fault injection through real rclpy and DDS: an attacker (or a broken driver) on the node's
domain publishes to its inputs, sets its parameters and calls its services; the node runs in its
own process (``python -m tgsformer_ros.mapper``) exactly as a user starts it.

Every case asserts three things: the process is alive, it still maps good frames afterwards,
and it counted (in ``/diagnostics``) what it rejected. One node process serves a group of
cases (issue 14 lists the cases; the closing note in the README says what the node does).

Life made easier than on a robot, on purpose: the node's inputs are ``sensor_qos:=reliable``
(best effort over a loaded 2-core machine could lose messages and make counts flaky, which is
not what these tests are about), and the driver waits for each good frame to be mapped before
the next case instead of streaming at camera rate (the 100 Hz burst case streams).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from _ros_fixtures import spun_node, wait_for

pytestmark = pytest.mark.ros

TOPICS = {"image": "/fi/image", "depth": "/fi/depth", "camera_info": "/fi/camera_info", "pose": "/fi/pose"}


# ---------------------------------------------------------------------------- fixtures and helpers
@pytest.fixture(scope="module")
def domain():
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 90 + 5))
    return os.environ["ROS_DOMAIN_ID"]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """Frames of a small synthetic room (RGB, depth in metres, K, T_world_cam), 120 x 160."""
    from bags.convert import convert_sequence
    from bags.run import iter_bag_frames
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("fi_room")
    generate_dataset(root / "data", 0, 1, frames_per_scene=6, image_hw=(120, 160), seed=11, workers=1, progress=False)
    pkl = min((root / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))
    convert_sequence(pkl, root / "bag", fps=2.0, progress=False)
    return list(iter_bag_frames(root / "bag"))


@pytest.fixture(scope="module")
def ros(domain):
    with spun_node("fault_injector") as (node, _):
        yield node


class Mapper:
    """The node process plus a driver on the test's rclpy node: publishers for its inputs, its
    diagnostics, ~/map, parameter and service clients."""

    def __init__(self, ros, name: str, tmp: Path, params: dict | None = None, env: dict | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from tgsformer_ros.mapper import LATCHED

        self.ros, self.name, self.tmp = ros, name, tmp
        self.log_path = tmp / f"{name}.log"
        p = {"sensor_qos": "reliable", "diagnostics_period_s": 0.2, "map_publish_period_s": 0.5, "queue_size": 4, "stale_after_s": 30.0, "pose_wait_s": 1.0}
        p.update(params or {})
        cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={name}"]
        for k, v in p.items():
            cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        for k, v in TOPICS.items():
            cmd += ["-r", f"{k}:={v}"]
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(cmd, env=dict(os.environ, OMP_NUM_THREADS="1", **(env or {})), stdout=self._log, stderr=subprocess.STDOUT)
        self.values: dict[str, str] = {}
        self.maps: list[int] = []
        self._subs = [
            ros.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10),
            ros.create_subscription(PointCloud2, f"/{name}/map", lambda m: self.maps.append(m.width * m.height), LATCHED),
        ]
        self.pubs = {
            "image": ros.create_publisher(Image, TOPICS["image"], 10),
            "depth": ros.create_publisher(Image, TOPICS["depth"], 10),
            "camera_info": ros.create_publisher(CameraInfo, TOPICS["camera_info"], 10),
            "pose": ros.create_publisher(PoseStamped, TOPICS["pose"], 10),
        }
        self.frame_i = 0
        ok = wait_for(
            lambda: ros.count_subscribers(TOPICS["image"]) >= 1 and ros.count_subscribers(TOPICS["pose"]) >= 1 and "frames_processed" in self.values,
            120,
            self.proc,
            "the mapper's subscriptions",
        )
        assert ok, self.log()

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name.startswith(f"/{self.name}:"):
                self.values = {kv.key: kv.value for kv in st.values}

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def get(self, key: str, default: float = 0) -> float:
        return float(self.values.get(key, default))

    def n(self, key: str) -> int:
        return int(self.get(key))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def wait(self, pred, timeout: float = 60.0, what: str = "") -> None:
        assert wait_for(pred, timeout, self.proc, what), f"timed out waiting for {what}: {self.values}\n{self.log()[-3000:]}"

    def wait_counted(self, **at_least: int) -> None:
        self.wait(lambda: all(self.n(k) >= v for k, v in at_least.items()), 60, f"counts {at_least}")

    def settle(self, s: float = 0.6) -> None:
        """Let the node drain its input and publish fresh diagnostics."""
        time.sleep(s)

    # -- publishing ----------------------------------------------------------------------------
    def publish(
        self,
        fr,
        stamp_ns: int | None = None,
        T: np.ndarray | None = None,
        depth_m: np.ndarray | None = None,
        encoding: str | None = None,
        info=True,
        pose=True,
        depth=True,
        image=True,
    ):
        from msg_conversions.camera_info import msg_from_intrinsics
        from msg_conversions.images import msg_from_depth_m, msg_from_rgb
        from msg_conversions.poses import msg_from_T

        stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
        if info:
            self.pubs["camera_info"].publish(msg_from_intrinsics(fr.K, fr.rgb.shape[:2], stamp_ns, "cam"))
        if pose:
            self.pubs["pose"].publish(msg_from_T(fr.T_world_cam if T is None else T, stamp_ns, "map"))
        if depth:
            d = np.nan_to_num(fr.depth_m, nan=0.0) if depth_m is None else depth_m
            self.pubs["depth"].publish(msg_from_depth_m(d.astype(np.float32), stamp_ns, "cam"))
        img = msg_from_rgb(fr.rgb, stamp_ns, "cam")
        if encoding:
            img.encoding = encoding
        if image:
            self.pubs["image"].publish(img)
        return stamp_ns

    def maps_good_frame(self, room, T_offset: np.ndarray | None = None) -> None:
        """A good frame (next one of the room, stamped now) is mapped: processed goes up by one."""
        before = self.n("frames_processed")
        fr = room[_back_and_forth(self.frame_i, len(room))]
        self.frame_i += 1
        T = fr.T_world_cam.copy()
        if T_offset is not None:
            T[:3, 3] += T_offset
        self.publish(fr, T=T)
        self.wait(lambda: self.n("frames_processed") >= before + 1, 60, "a good frame to be mapped")
        assert self.alive()

    # -- parameters and services ---------------------------------------------------------------------
    def set_params(self, **kv):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        cli = self.ros.create_client(SetParameters, f"/{self.name}/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in kv.items()])
        fut = cli.call_async(req)
        self.wait(fut.done, 20, "set_parameters")
        self.ros.destroy_client(cli)
        return fut.result().results

    def get_param(self, name: str):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        cli = self.ros.create_client(GetParameters, f"/{self.name}/get_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        fut = cli.call_async(GetParameters.Request(names=[name]))
        self.wait(fut.done, 20, "get_parameters")
        self.ros.destroy_client(cli)
        return parameter_value_to_python(fut.result().values[0])

    def call(self, service: str, timeout: float = 30.0):
        from std_srvs.srv import Trigger

        cli = self.ros.create_client(Trigger, f"/{self.name}/{service}")
        assert cli.wait_for_service(timeout_sec=20)
        fut = cli.call_async(Trigger.Request())
        self.wait(fut.done, timeout, service)
        self.ros.destroy_client(cli)
        return fut.result()

    def call_async(self, service: str):
        from std_srvs.srv import Trigger

        cli = self.ros.create_client(Trigger, f"/{self.name}/{service}")
        assert cli.wait_for_service(timeout_sec=20)
        return cli.call_async(Trigger.Request())

    def stop(self, sig=signal.SIGINT, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for s in self._subs:
            self.ros.destroy_subscription(s)
        for p in self.pubs.values():
            self.ros.destroy_publisher(p)
        self._log.close()
        return self.proc.returncode

    def rss_mb(self) -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
        return float("nan")


def _back_and_forth(i: int, n: int) -> int:
    """Frame index ``i`` of a walk 0, 1, .., n-1, n-2, .., 0, 1, ..: consecutive frames stay
    neighbours on the room's trajectory. Wrapping from the last frame to the first teleports the
    camera (1.9 m in the fault-injection room) and the node's pose gate rightly drops that frame
    as ``dropped_pose_jump`` when it comes sooner than (1.9 m - max_jump_m) / max_speed_m_s."""
    if n < 2:
        return 0
    k = i % (2 * n - 2)
    return k if k < n else 2 * n - 2 - k


@pytest.fixture()
def mapper_factory(ros, tmp_path):
    started: list[Mapper] = []

    def make(name: str, **kw) -> Mapper:
        m = Mapper(ros, name, tmp_path, **kw)
        started.append(m)
        return m

    yield make
    for m in started:
        m.stop(signal.SIGKILL if m.alive() else signal.SIGINT, timeout=10)


def _image_msg(width: int, height: int, encoding: str, step: int, data: bytes, stamp_ns: int):
    from sensor_msgs.msg import Image

    from msg_conversions.stamps import stamp_from_ns

    msg = Image(width=width, height=height, encoding=encoding, step=step, is_bigendian=0)
    msg.header.stamp = stamp_from_ns(stamp_ns)
    msg.header.frame_id = "cam"
    msg.data = data
    return msg


# ---------------------------------------------------------------------------- group 1: hostile inputs
def test_hostile_inputs(mapper_factory, room, tmp_path):
    """Encodings, truncated data, bad camera_info, bad quaternions, the 1e9 m poses + yuv422
    that used to exit the process, a far-future image, oversize and byte-bounded buffers, a
    100 Hz burst; then SIGTERM with save-on-shutdown."""
    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.poses import msg_from_T
    from tgsformer_core.mapping.memory import GaussianMemory

    m = mapper_factory("fi_inputs", params={"map_dir": str(tmp_path / "maps"), "map_path": "inputs.safetensors", "save_map_on_shutdown": True})
    m.maps_good_frame(room)
    m.maps_good_frame(room)
    assert m.n("memory_primitives") > 0

    # two poses 1e9 m away, then one yuv422 image (was: rc 1, "Logger severity cannot be changed")
    fr = room[0]
    for k in (1, 2):
        far = fr.T_world_cam.copy()
        far[:3, 3] = 1e9 * k
        m.pubs["pose"].publish(msg_from_T(far, time.time_ns(), "map"))
    m.publish(fr, encoding="yuv422", pose=False)
    m.wait_counted(bad_image_encoding=1)
    m.maps_good_frame(room)

    # unsupported encodings, truncated data, bad camera_info
    m.publish(fr, encoding="bayer_rggb8")
    s = time.time_ns()
    m.pubs["depth"].publish(_image_msg(160, 120, "rgb8", 480, bytes(480 * 120), s))
    m.pubs["image"].publish(_image_msg(160, 120, "rgb8", 480, bytes(480 * 60), s + 1))  # half the rows
    m.pubs["image"].publish(_image_msg(160, 120, "rgb8", 100, bytes(100 * 120), s + 2))  # step < width * 3
    m.pubs["image"].publish(_image_msg(0, 0, "rgb8", 0, b"", s + 3))
    for K in (np.full((3, 3), np.nan), np.zeros((3, 3)), np.array([[100.0, 0, 80], [0, -100.0, 60], [0, 0, 1]])):
        info = msg_from_intrinsics(fr.K, (120, 160), s, "cam")
        info.k = [float(x) for x in K.reshape(-1)]
        m.pubs["camera_info"].publish(info)
    info = msg_from_intrinsics(fr.K, (120, 160), s, "cam")
    info.width = info.height = 0
    m.pubs["camera_info"].publish(info)
    m.wait_counted(bad_image_encoding=2, bad_depth_encoding=1, bad_image_data=3, bad_camera_info=4)
    m.maps_good_frame(room)

    # NaN / zero / non-unit quaternions (slightly non-unit is normalised and used)
    base = m.n("bad_pose")
    for q in ((float("nan"), 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 3.0)):
        msg = msg_from_T(fr.T_world_cam, time.time_ns(), "map")
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q
        m.pubs["pose"].publish(msg)
    m.wait_counted(bad_pose=base + 3)
    m.maps_good_frame(room)

    # one frame stamped as far ahead as a ROS stamp goes (int32 seconds: January 2038; the
    # issue's "50 years ahead" of its clock), then normal frames (was: every later frame dropped_stale)
    m.publish(fr, stamp_ns=(2**31 - 1) * 10**9)
    m.wait_counted(dropped_future=1)
    for _ in range(3):
        m.maps_good_frame(room)
    assert m.n("dropped_stale") == 0

    # oversize images are rejected on arrival; buffers are bounded in bytes
    assert all(r.successful for r in m.set_params(max_image_bytes=2 * 2**20, max_buffer_bytes=3 * 2**20))
    big_w, big_h = 1500, 1000  # 4.5 MB rgb8, 6 MB 32FC1
    m.pubs["image"].publish(_image_msg(big_w, big_h, "rgb8", big_w * 3, bytes(big_w * big_h * 3), time.time_ns()))
    m.pubs["depth"].publish(_image_msg(big_w, big_h, "32FC1", big_w * 4, bytes(big_w * big_h * 4), time.time_ns()))
    m.wait_counted(dropped_oversize_image=1, dropped_oversize_depth=1)
    rss0, received = m.rss_mb(), m.n("received_depth")
    mid_w, mid_h = 800, 600  # 1.9 MB depth each, 32 of them: 61 MB if only the count bounded them
    payload = np.random.default_rng(0).random(mid_w * mid_h, dtype=np.float32).tobytes()
    for _ in range(32):
        m.pubs["depth"].publish(_image_msg(mid_w, mid_h, "32FC1", mid_w * 4, payload, time.time_ns()))
        time.sleep(0.05)  # history depth 10 on both ends: paced so that most arrive
    m.wait(lambda: m.n("received_depth") >= received + 24, 60, "the 1.9 MB depth images")
    m.settle()
    assert m.get("buffered_mb") <= 3.0, m.values
    assert m.rss_mb() - rss0 < 40, (rss0, m.rss_mb())
    assert all(r.successful for r in m.set_params(max_image_bytes=64 * 2**20, max_buffer_bytes=256 * 2**20))
    m.maps_good_frame(room)

    # a burst at 100 Hz: the queue bound holds, frames are skipped / dropped and counted
    before = m.n("frames_processed")
    t0 = time.time_ns()
    for i in range(100):
        m.publish(room[_back_and_forth(i, len(room))], stamp_ns=t0 + i * 10_000_000)
        time.sleep(0.01)
    m.wait(lambda: m.n("frames_processed") > before, 60, "frames of the burst")
    m.settle(2.0)
    assert m.n("max_queue_seen") <= 4
    assert m.n("skipped_superseded") + m.n("dropped_queue_full") > 0
    m.maps_good_frame(room)

    # SIGTERM with save_map_on_shutdown: the frame in flight finishes, the map is saved, rc 0
    n = m.n("memory_primitives")
    assert m.stop(signal.SIGTERM) == 0, m.log()[-3000:]
    saved = GaussianMemory.load(tmp_path / "maps" / "inputs.safetensors")
    assert len(saved) == n
    log = m.log_path.read_text()
    assert "context is invalid" not in log and "Traceback" not in log, log[-3000:]
    assert log.count("counted as 'bad_image_encoding'") <= 1 or "(x" in log  # rate-limited


# ---------------------------------------------------------------------------- group 2: outliers
def test_outlier_poses_and_frames_without_depth(mapper_factory, room, tmp_path):
    """A pose 10 km away, 10 teleports of 100 m, three all-NaN depth frames (gated, and with the
    gate off), then a consistent jump accepted as a relocalisation; SIGINT with save-on-shutdown."""
    from tgsformer_core.mapping.memory import GaussianMemory

    m = mapper_factory("fi_outliers", params={"map_path": str(tmp_path / "outliers.safetensors"), "save_map_on_shutdown": True})
    for _ in range(3):
        m.maps_good_frame(room)
    m.settle()
    prims = m.n("memory_primitives")
    assert prims > 0

    # one pose 10 km away (was: accepted; ~/map never published again)
    m.publish(room[0], T=room[0].T_world_cam + np.pad(np.array([[10_000.0], [0], [0]]), ((0, 1), (3, 0))))
    m.wait_counted(dropped_pose_jump=1)
    m.settle()
    assert m.n("memory_primitives") == prims
    maps_before = len(m.maps)
    m.maps_good_frame(room)
    m.wait(lambda: len(m.maps) > maps_before, 30, "~/map after the outlier")

    # 10 teleports of 100 m, each to a new place (was: the worker died)
    m.settle()
    prims = m.n("memory_primitives")
    jumps = m.n("dropped_pose_jump")
    t0 = time.time_ns()  # stamps 0.1 s apart: the teleports are 100 m apart in 0.1 s, whatever the test's pace
    for k in range(1, 11):
        m.publish(room[k % len(room)], stamp_ns=t0 + k * 10**8, T=room[k % len(room)].T_world_cam + np.pad(np.array([[100.0 * k], [0], [0]]), ((0, 1), (3, 0))))
        m.wait_counted(dropped_pose_jump=jumps + k)
    m.settle()
    assert m.n("memory_primitives") == prims and m.n("pose_relocalized") == 0 and m.n("frame_errors") == 0
    maps_before = len(m.maps)
    m.maps_good_frame(room)
    m.wait(lambda: len(m.maps) > maps_before, 30, "~/map after the teleports")

    # three all-NaN depth frames at real poses: not mapped (counted), nothing removed
    m.settle()
    prims = m.n("memory_primitives")
    nan = np.full(room[0].depth_m.shape, np.nan, np.float32)
    for i in range(3):
        m.publish(room[i], depth_m=nan)
        m.wait_counted(dropped_low_valid_depth=i + 1)
    m.settle()
    assert m.n("memory_primitives") == prims
    # the same with the gate off: the frames are mapped, and still erase nothing (was: -29 %)
    assert all(r.successful for r in m.set_params(min_valid_depth_fraction=0.0))
    before = m.n("frames_processed")
    for i in range(3):
        m.publish(room[i], depth_m=nan)
        m.wait(lambda i=i: m.n("frames_processed") >= before + i + 1, 60, "an all-NaN frame mapped")
    m.settle()
    assert m.n("memory_primitives") == prims
    assert all(r.successful for r in m.set_params(min_valid_depth_fraction=0.05))
    m.maps_good_frame(room)

    # a consistent jump of 50 m over 3 frames 0.1 s apart: a relocalisation, accepted and said
    shift = np.array([50.0, 0.0, 0.0])
    t0, jumps = time.time_ns(), m.n("dropped_pose_jump")
    for i in range(3):  # each waits for the gate's verdict (with frame_policy newest a busy worker would skip some)
        m.publish(room[0], stamp_ns=t0 + i * 10**8, T=room[0].T_world_cam + np.pad((shift + [0.05 * i, 0, 0])[:, None], ((0, 1), (3, 0))))
        m.wait(lambda i=i: m.n("dropped_pose_jump") + m.n("pose_relocalized") >= jumps + i + 1, 60, f"relocalisation frame {i}")
    assert m.n("pose_relocalized") == 1 and m.n("dropped_pose_jump") == jumps + 2
    m.maps_good_frame(room, T_offset=shift)
    assert "relocalisation" in m.log()

    # SIGINT with save_map_on_shutdown
    m.settle()
    n = m.n("memory_primitives")
    assert m.stop(signal.SIGINT) == 0, m.log()[-3000:]
    assert len(GaussianMemory.load(tmp_path / "outliers.safetensors")) == n
    assert "Traceback" not in m.log_path.read_text()


# ---------------------------------------------------------------------------- group 3: parameters and files
FLOAT_ATTACKS = [
    ("pose_tolerance_s", math.inf),
    ("stale_after_s", math.inf),
    ("sync_slop_s", 1e300),
    ("time_jump_back_s", 1e300),
    ("pose_tolerance_s", math.nan),
    ("stale_after_s", -1.0),
]


def test_hostile_parameters_and_map_paths(mapper_factory, room, tmp_path):
    """inf / 1e300 / NaN float parameters refused with a reason; map_path '../../x' and absolute
    paths refused; a symlink out of map_dir refused; an unwritable folder reported; a corrupt
    map file at start-up leaves an empty map and the file untouched."""
    from tgsformer_core.mapping.memory import GaussianMemory

    maps = tmp_path / "maps"
    maps.mkdir()
    corrupt = maps / "corrupt.safetensors"
    from test_memory import random_map

    random_map(20, 1).save(corrupt)
    corrupt.write_bytes(corrupt.read_bytes() + os.urandom(50))
    corrupt_bytes = corrupt.read_bytes()
    m = mapper_factory("fi_params", params={"map_dir": str(maps), "map_path": "corrupt.safetensors", "load_map_on_start": True})
    log = m.log()
    assert "could not load map" in log and "corrupted" in log, log[-2000:]
    assert m.n("memory_primitives") == 0 and corrupt.read_bytes() == corrupt_bytes
    m.maps_good_frame(room)

    for name, value in FLOAT_ATTACKS:
        res = m.set_params(**{name: value})
        assert len(res) == 1 and not res[0].successful and res[0].reason, (name, value, res)
    assert m.set_params(max_rate_hz=0)[0].successful  # an int for a float parameter is taken
    m.maps_good_frame(room)

    # map_path out of map_dir: refused at set time; the file outside is never touched
    victim = tmp_path / "victim.txt"
    victim.write_text("unrelated")
    for bad in ("../victim.txt", "../../x", str(victim), "/tmp/fi_absolute.safetensors"):
        res = m.set_params(map_path=bad)
        assert not res[0].successful and ("map_dir" in res[0].reason or "'..'" in res[0].reason), (bad, res[0].reason)
    assert m.get_param("map_path") == "corrupt.safetensors"
    assert all(r.successful for r in m.set_params(map_path="good.safetensors"))
    res = m.call("save_map")
    assert res.success, res.message
    assert len(GaussianMemory.load(maps / "good.safetensors")) == m.n("memory_primitives") > 0
    assert victim.read_text() == "unrelated" and not Path("/tmp/fi_absolute.safetensors").exists()
    # a symlink inside map_dir that leads out of it
    os.symlink(victim, maps / "link.safetensors")
    assert m.set_params(map_path="link.safetensors")[0].successful  # a plain name ...
    res = m.call("save_map")
    assert not res.success and "outside map_dir" in res.message  # ... that resolves outside: refused
    assert victim.read_text() == "unrelated"
    m.wait_counted(bad_map_path=1)

    # an unwritable folder (root ignores permissions, so a file stands where the folder should be)
    (maps / "ro").write_text("a file, not a folder")
    assert m.set_params(map_path="ro/map.safetensors")[0].successful
    res = m.call("save_map")
    assert not res.success and "could not save" in res.message, res.message
    m.maps_good_frame(room)
    assert m.alive() and m.n("frame_errors") == 0


def test_startup_with_a_bad_parameter_says_why(tmp_path, domain):
    """``-p pose_tolerance_s:=inf`` (was: a crash, then a second traceback from destroy_node)
    ``sync_slop_s:=1e300`` and a start-up map_path leaving map_dir stop the node with the reason, rc 2."""
    cases = (["-p", "pose_tolerance_s:=.inf"], ["-p", "sync_slop_s:=1e300"], ["-p", f"map_dir:={tmp_path}", "-p", "map_path:=../../x"])
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:=fi_startup{i}", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=dict(os.environ, OMP_NUM_THREADS="1"),
        )
        for i, args in enumerate(cases)
    ]
    for args, proc in zip(cases, procs):
        try:
            text, _ = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 2, text
        assert "cannot start" in text and args[-1].split(":=")[0] in text and "Traceback" not in text, text


# ---------------------------------------------------------------------------- group 4: kill -9 during a save
_STALL_HOOK = """
# Test-only fault injection (a disk that stalls half way through a write), loaded by Python's
# site machinery in the node process because this folder is first on PYTHONPATH.
import os, time
import tgsformer_core.mapping.memory as _m
_orig = _m._write_file
_calls = [0]
def _stalling(path, data):
    _calls[0] += 1
    if _calls[0] < int(os.environ.get("FI_STALL_ON_SAVE", "0")):
        return _orig(path, data)
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2]); f.flush()
    open(os.environ["FI_STALL_MARKER"], "w").close()
    time.sleep(600)
_m._write_file = _stalling
"""


def test_kill_9_during_save_then_save(mapper_factory, room, tmp_path):
    """SIGKILL while ~/save_map is writing: the previous map file is intact (and verifies),
    the orphan temp file is removed by the next save of a fresh node."""
    from tgsformer_core.mapping.memory import GaussianMemory

    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(textwrap.dedent(_STALL_HOOK))
    marker = tmp_path / "stalled"
    maps = tmp_path / "maps"
    env = {"PYTHONPATH": os.pathsep.join([str(hook), os.environ.get("PYTHONPATH", "")]), "FI_STALL_ON_SAVE": "2", "FI_STALL_MARKER": str(marker)}
    m = mapper_factory("fi_kill", params={"map_dir": str(maps), "map_path": "map.safetensors"}, env=env)
    m.maps_good_frame(room)
    res = m.call("save_map")
    assert res.success, res.message
    first = (maps / "map.safetensors").read_bytes()
    n_first = len(GaussianMemory.load(maps / "map.safetensors"))
    m.maps_good_frame(room)
    m.call_async("save_map")  # the second save stalls half way
    m.wait(marker.exists, 60, "the stalled save")
    m.proc.send_signal(signal.SIGKILL)
    m.proc.wait(timeout=30)
    orphans = [p.name for p in maps.iterdir() if p.name.endswith(".tmp")]
    assert len(orphans) == 1, sorted(os.listdir(maps))
    assert (maps / "map.safetensors").read_bytes() == first

    # a fresh node loads the intact map, maps on, and its save removes the orphan
    m2 = mapper_factory("fi_after_kill", params={"map_dir": str(maps), "map_path": "map.safetensors", "load_map_on_start": True})
    assert m2.n("memory_primitives") == n_first
    m2.maps_good_frame(room)
    res = m2.call("save_map")
    assert res.success, res.message
    assert sorted(os.listdir(maps)) == ["map.safetensors"]
    assert len(GaussianMemory.load(maps / "map.safetensors")) == m2.n("memory_primitives")
