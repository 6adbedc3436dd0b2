"""Building scale through the real node (its own process, real DDS): two rooms 80 m apart map
and publish ``~/map`` (no dense bounding grid; the far room spilled to disk past
``max_primitives``), ``~/map_updates`` and per-(block, class) markers; ``~/reset`` publishes the
empty map at once; a saved map (with its spilled shards) loaded by ``load_map_on_start`` is
published at once, without any new frame and with the periodic publishing off.

The publisher side uses reliable QoS and waits for the node's subscriptions: a robot's camera
would be best effort, but the test must not lose its handful of frames.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from _ros_fixtures import call, spun_node, subscribe_diagnostics, wait_for

from bags.golden import stop_mapper

pytestmark = pytest.mark.ros

NS = "/scale_mapper"
REMAP = {"image": "/scale/image", "depth": "/scale/depth", "camera_info": "/scale/camera_info", "pose": "/scale/pose"}
FRAMES_PER_ROOM = 3
GAP_M = 80.0


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str((os.getpid() + 17) % 90 + 5)
    return os.environ["ROS_DOMAIN_ID"]


@pytest.fixture(scope="module")
def frames():
    """Two generated rooms, a few rendered frames each; room B's poses moved 80 m along x."""
    from tgsformer_core.data._camera import default_intrinsics
    from tgsformer_core.data._render import render_frame
    from tgsformer_core.data._scene import build_room
    from tgsformer_core.data._trajectory import camera_trajectory

    rng = np.random.default_rng(3)
    hw = (120, 160)
    K = default_intrinsics(hw)
    out = []
    for r in range(2):
        room = build_room(rng)
        for T in camera_trajectory(room, FRAMES_PER_ROOM, rng):
            rend = render_frame(room, T, K, hw, rng)
            T = T.copy()
            T[0, 3] += r * GAP_M
            out.append((rend.rgb, np.round(rend.depth_m * 1000).astype(np.uint16), K, T))
    return out


def start_node(tmp_path, domain, name, *params):
    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={name}", "-p", "sensor_qos:=reliable", "-p", "frame_policy:=all",
           "-p", "queue_size:=16", "-p", "stale_after_s:=1000.0", "-p", "diagnostics_period_s:=0.3", "-p", f"map_path:={tmp_path / 'map.safetensors'}"]  # fmt: skip
    for p in params:
        cmd += ["-p", p]
    for k, v in REMAP.items():
        cmd += ["-r", f"{k}:={v}"]
    log = (tmp_path / f"{name}.log").open("w")
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT), log


def stop_node(proc, log):
    stop_mapper(proc, 30.0)
    log.close()


class Listener:
    """Latched map topics + diagnostics of one node name."""

    def __init__(self, node, name: str) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from visualization_msgs.msg import MarkerArray

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.maps, self.updates, self.markers = [], [], []
        self.diag: dict[str, str] = {}
        node.create_subscription(PointCloud2, f"/{name}/map", self.maps.append, latched)
        node.create_subscription(PointCloud2, f"/{name}/map_updates", self.updates.append, latched)
        node.create_subscription(MarkerArray, f"/{name}/map_markers", self.markers.append, latched)
        subscribe_diagnostics(node, name, self.diag)

    def get(self, key, default=0.0) -> float:
        return float(self.diag.get(key, default))


@pytest.fixture(scope="module")
def ros(domain):
    with spun_node("scale_tester") as (node, _):
        yield node


def _xyz(msg):
    from msg_conversions.pointcloud import occupancy_from_msg

    return occupancy_from_msg(msg)


def test_two_rooms_80m_apart_then_load_publishes_at_once(tmp_path, domain, frames, ros):
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image
    from std_srvs.srv import Trigger

    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.images import msg_from_depth_mm, msg_from_rgb
    from msg_conversions.poses import msg_from_T

    node = ros
    # max_primitives: room A (80 m behind) must go to disk while room B is mapped
    # the camera teleports 80 m between the rooms to keep the test short (a robot would drive):
    # the pose gate (max_jump_m) must let that jump through
    proc, log = start_node(tmp_path, domain, "scale_mapper", "map_publish_period_s:=0.5", "max_marker_voxels:=2000", "max_primitives:=2500", f"spill_dir:={tmp_path / 'spill'}", "max_jump_m:=1000.0")
    heard = Listener(node, "scale_mapper")
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {k: node.create_publisher(t, REMAP[k], qos) for k, t in (("image", Image), ("depth", Image), ("camera_info", CameraInfo), ("pose", PoseStamped))}
        assert wait_for(lambda: node.count_subscribers(REMAP["image"]) >= 1 and node.count_subscribers(REMAP["pose"]) >= 1, 120, proc, "subscriptions"), (tmp_path / "scale_mapper.log").read_text()
        # the latched map is published at start even before any frame (empty)
        assert wait_for(lambda: heard.maps, 30, proc, "the first ~/map")
        time.sleep(0.5)
        for i, (rgb, depth_mm, K, T) in enumerate(frames):
            stamp = time.time_ns()
            pubs["camera_info"].publish(msg_from_intrinsics(K, rgb.shape[:2], stamp, "cam"))
            pubs["pose"].publish(msg_from_T(T, stamp, "map"))
            pubs["depth"].publish(msg_from_depth_mm(depth_mm, stamp, "cam"))
            pubs["image"].publish(msg_from_rgb(rgb, stamp, "cam"))
            assert wait_for(lambda i=i: heard.get("frames_processed") >= i + 1, 120, proc, f"frame {i}"), ((tmp_path / "scale_mapper.log").read_text(), heard.diag)

        def both_rooms(msgs):
            if not msgs:
                return False
            x = _xyz(msgs[-1])["xyz"][:, 0]
            return len(x) > 0 and x.min() < GAP_M / 2 < x.max()

        # two publishes after the last frame: the map holds every frame's changes
        n0 = heard.get("map_publishes")
        assert wait_for(lambda: heard.get("map_publishes") >= n0 + 2, 60, proc, "map publishes")
        assert both_rooms(heard.maps), ((tmp_path / "scale_mapper.log").read_text(), heard.diag)
        assert heard.get("frame_errors") == 0 and heard.get("publish_errors") == 0, heard.diag
        # room A went to disk, and its voxels are still in the map
        assert heard.get("memory_spilled_primitives") > 0, heard.diag
        full = _xyz(heard.maps[-1])
        # ~/map_updates: clear points (label 0, confidence = block edge) then occupied voxels
        upd = _xyz(heard.updates[-1])
        assert (upd["label"] == 0).any() and np.allclose(upd["confidence"][upd["label"] == 0], 16 * 0.08)
        # markers: one CUBE_LIST per (block, class), one colour, capped by max_marker_voxels=2000
        from visualization_msgs.msg import Marker

        adds = [m for arr in heard.markers for m in arr.markers if m.action == Marker.ADD]
        assert adds and all(m.type == Marker.CUBE_LIST and len(m.colors) == 0 for m in adds)
        if len(full["label"]) > 2000:
            assert wait_for(lambda: heard.get("map_marker_decimation", 1) > 1, 10), heard.diag
            assert "max_marker_voxels" in (tmp_path / "scale_mapper.log").read_text()
        res = call(node, Trigger, f"{NS}/save_map", 30.0)
        assert res.success, res.message
        assert (tmp_path / "map.safetensors").is_file() and (tmp_path / "map.safetensors.spill" / "manifest.json").is_file()
        # ~/reset: the empty map is published at once
        n_maps = len(heard.maps)
        assert call(node, Trigger, f"{NS}/reset", 30.0).success
        assert wait_for(lambda: len(heard.maps) > n_maps and len(_xyz(heard.maps[-1])["label"]) == 0, 10, proc, "the empty map after reset")
    finally:
        stop_node(proc, log)

    # a new node loads the saved map (RAM part + shards) and publishes it at once: no frame is
    # sent and map_publish_period_s:=0 turns the periodic publishing off
    proc, log = start_node(tmp_path, domain, "scale_loader", "load_map_on_start:=true", "map_publish_period_s:=0.0", "max_primitives:=2500")
    loaded = Listener(node, "scale_loader")
    try:
        assert wait_for(lambda: both_rooms(loaded.maps), 120, proc, "the loaded ~/map"), ((tmp_path / "scale_loader.log").read_text(), loaded.diag)
        got = _xyz(loaded.maps[-1])
        key = lambda d: set(map(tuple, np.floor(d["xyz"].astype(np.float64) / 0.08).astype(int).tolist()))  # noqa: E731
        # the same primitives splatted again: equal up to float near-ties (summation order)
        assert len(key(got) ^ key(full)) <= max(2, len(key(full)) // 1000), (len(key(got)), len(key(full)))
        assert wait_for(lambda: loaded.diag, 10, proc)
        assert loaded.get("frames_processed") == 0
    finally:
        stop_node(proc, log)
