"""The object layer through the real node (its own process, real DDS).

A map with two sofas and a chair (Gaussians written straight into the memory and saved) is
loaded by ``load_map_on_start``; a plain subscriber decodes ``~/objects`` as
``vision_msgs/Detection3DArray`` (type hash checked: Jazzy's), ``~/find_objects`` answers "sofa
near (x, y, z)" with the nearer sofa, and while the node maps frames of another room 60 m away
(the objects' region stays static) the objects keep their ids.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from _objects_fixtures import which_box, write_object_map
from _ros_fixtures import spun_node, subscribe_diagnostics, wait_for
from test_ros_interfaces import DETECTION3DARRAY_HASH
from test_ros_map_scale import REMAP, start_node, stop_node

pytestmark = pytest.mark.ros

NAME = "obj_mapper"
FAR_M = 60.0


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str((os.getpid() + 29) % 90 + 5)
    return os.environ["ROS_DOMAIN_ID"]


@pytest.fixture(scope="module")
def saved_map(tmp_path_factory):
    root = tmp_path_factory.mktemp("objects")
    write_object_map(root / "map.safetensors")
    return root


@pytest.fixture(scope="module")
def far_frames():
    """Three rendered frames of a generated room, moved 60 m along x (away from the objects)."""
    from tgsformer_core.data._camera import default_intrinsics
    from tgsformer_core.data._render import render_frame
    from tgsformer_core.data._scene import build_room
    from tgsformer_core.data._trajectory import camera_trajectory

    rng = np.random.default_rng(5)
    hw = (120, 160)
    K = default_intrinsics(hw)
    room = build_room(rng)
    out = []
    for T in camera_trajectory(room, 3, rng):
        rend = render_frame(room, T, K, hw, rng)
        T = T.copy()
        T[0, 3] += FAR_M
        out.append((rend.rgb, np.round(rend.depth_m * 1000).astype(np.uint16), K, T))
    return out


def _centroid(det) -> np.ndarray:
    p = det.results[0].pose.pose.position
    return np.array([p.x, p.y, p.z])


def _by_box(arr) -> dict[str, tuple[str, str]]:
    """Which crafted object each detection is (by centroid): ``{"sofa_a": (id, class), ...}``."""
    out = {}
    for d in arr.detections:
        name = which_box(_centroid(d))
        if name is not None:
            out[name] = (d.id, d.results[0].hypothesis.class_id)
    return out


def test_objects_topic_service_and_stable_ids(saved_map, far_frames, domain):
    from geometry_msgs.msg import Point, PoseStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image
    from tgsformer_interfaces.srv import FindObjects
    from vision_msgs.msg import Detection3DArray
    from visualization_msgs.msg import Marker, MarkerArray

    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.images import msg_from_depth_mm, msg_from_rgb
    from msg_conversions.poses import msg_from_T

    proc, log = start_node(saved_map, domain, NAME, "load_map_on_start:=true", "map_publish_period_s:=0.3", "max_jump_m:=1000.0")
    try:
        with spun_node("objects_tester") as (node, _):
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            arrays: list = []
            markers: list = []
            diag: dict = {}

            node.create_subscription(Detection3DArray, f"/{NAME}/objects", arrays.append, latched)
            node.create_subscription(MarkerArray, f"/{NAME}/object_markers", markers.append, latched)
            subscribe_diagnostics(node, NAME, diag)
            logtext = lambda: (saved_map / f"{NAME}.log").read_text()  # noqa: E731
            assert wait_for(lambda: arrays and len(_by_box(arrays[-1])) == 3, 120, proc, "~/objects with the three objects"), (logtext(), arrays[-1:] if arrays else None)
            first = _by_box(arrays[-1])
            assert {k: v[1] for k, v in first.items()} == {"sofa_a": "sofa", "sofa_b": "sofa", "chair": "chair"}
            det = next(d for d in arrays[-1].detections if d.id == first["sofa_b"][0])
            assert arrays[-1].header.frame_id == "map" and 0.5 < det.results[0].hypothesis.score <= 1.0
            assert det.bbox.size.x == pytest.approx(1.68, abs=0.17) and det.bbox.size.z == pytest.approx(0.8, abs=0.17)
            infos = node.get_publishers_info_by_topic(f"/{NAME}/objects")
            assert [i.topic_type for i in infos] == ["vision_msgs/msg/Detection3DArray"]
            assert str(infos[0].topic_type_hash) == DETECTION3DARRAY_HASH
            assert wait_for(lambda: markers, 10, proc, "~/object_markers")
            boxes = [m for m in markers[-1].markers if m.ns == "objects" and m.action == Marker.ADD]
            texts = [m for m in markers[-1].markers if m.ns == "object_labels" and m.action == Marker.ADD]
            assert sorted(str(m.id) for m in boxes) == sorted(v[0] for v in first.values()) and len(texts) == 3
            assert any(t.text.startswith("chair #") for t in texts)

            # ~/find_objects: "sofa near (4.5, 3.3, 0.4)" -> sofa B first, then sofa A
            cli = node.create_client(FindObjects, f"/{NAME}/find_objects")
            assert cli.wait_for_service(timeout_sec=20)

            def ask(**kw):
                req = FindObjects.Request(**kw)
                fut = cli.call_async(req)
                assert wait_for(fut.done, 20, proc, "find_objects")
                return fut.result()

            res = ask(class_name="sofa", use_query_point=True, query_point=Point(x=4.5, y=3.3, z=0.4))
            assert res.success, res.message
            assert [d.id for d in res.objects] == [first["sofa_b"][0], first["sofa_a"][0]]
            assert res.distances_m[0] < 0.4 < res.distances_m[1]
            near = ask(class_name="sofa", use_query_point=True, query_point=Point(x=4.5, y=3.3, z=0.4), radius_m=1.0, max_results=5)
            assert [d.id for d in near.objects] == [first["sofa_b"][0]]
            assert [d.results[0].hypothesis.class_id for d in ask(class_name="chair").objects] == ["chair"]
            bad = ask(class_name="wall")
            assert not bad.success and "class_name" in bad.message

            # frames of another room 60 m away: the node maps them, the objects here keep their ids
            qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            pubs = {k: node.create_publisher(t, REMAP[k], qos) for k, t in (("image", Image), ("depth", Image), ("camera_info", CameraInfo), ("pose", PoseStamped))}
            assert wait_for(lambda: node.count_subscribers(REMAP["image"]) >= 1 and node.count_subscribers(REMAP["pose"]) >= 1, 60, proc, "subscriptions")
            n_arrays = len(arrays)
            for i, (rgb, depth_mm, K, T) in enumerate(far_frames):
                stamp = time.time_ns()
                pubs["camera_info"].publish(msg_from_intrinsics(K, rgb.shape[:2], stamp, "cam"))
                pubs["pose"].publish(msg_from_T(T, stamp, "map"))
                pubs["depth"].publish(msg_from_depth_mm(depth_mm, stamp, "cam"))
                pubs["image"].publish(msg_from_rgb(rgb, stamp, "cam"))
                assert wait_for(lambda i=i: float(diag.get("frames_processed", 0)) >= i + 1, 120, proc, f"frame {i}"), (logtext(), diag)
                n_pub = float(diag.get("map_publishes", 0))
                assert wait_for(lambda n=n_pub: float(diag.get("map_publishes", 0)) >= n + 2, 30, proc, "map publishes")
                assert _by_box(arrays[-1]) == first
            assert len(arrays) > n_arrays, "the far room's objects changed ~/objects at least once"
            assert float(diag.get("publish_errors", 0)) == 0 and float(diag.get("frame_errors", 0)) == 0, diag
    finally:
        stop_node(proc, log)
