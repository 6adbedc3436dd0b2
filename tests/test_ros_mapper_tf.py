"""The mapper from ``/tf`` only, in its own process over real DDS: a converted ``--tf`` bag
(``map -> camera_link`` on /tf, ``camera_link -> camera_color_optical_frame`` latched on
/tf_static) is replayed by ``bags.play`` without its pose topic; the node (``pose_source:=tf``)
has no pose subscription, maps every frame, and its occupancy matches the offline run that reads
the bag's pose topic. Its ``~/projected_map`` is read as Nav2's static_layer reads a map.

Reliable QoS and sim time: this is about TF, not about best-effort loss (see
test_ros_best_effort_input.py) on a loaded 2-core machine. Needs tf2_msgs (``make venv``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from _ros_fixtures import spun_node, stop_mapper, subscribe_diagnostics, wait_for

pytestmark = pytest.mark.ros
pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by `make venv` (tgsformer_ros/interfaces/build_interfaces.py)")

FRAMES = 5
NODE = "tf_mapper"
BAG_TO_NODE = {"/camera/color/image_raw": "/tfm/image", "/camera/depth/image_raw": "/tfm/depth", "/camera/color/camera_info": "/tfm/camera_info"}


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 7)
    return os.environ["ROS_DOMAIN_ID"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("tfmap")
    generate_dataset(root / "data", 0, 1, frames_per_scene=FRAMES, image_hw=(120, 160), seed=5, workers=1, progress=False)
    pkl = sorted((root / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    convert_sequence(pkl, root / "bag", fps=2.0, with_tf=True, progress=False)
    return root


def test_mapping_from_tf_only(scene, domain):
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from bags.play import BagPlayer
    from bags.run import iter_bag_frames, run_bag
    from msg_conversions.occupancy_grid import grid_from_msg
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg

    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={NODE}", "-p", "pose_source:=tf", "-p", "use_sim_time:=true",
           "-p", "sensor_qos:=reliable", "-p", "frame_policy:=all", "-p", "queue_size:=16", "-p", "map_publish_period_s:=0.5", "-p", "diagnostics_period_s:=0.3"]  # fmt: skip
    for k in ("image", "depth", "camera_info"):
        cmd += ["-r", f"{k}:=/tfm/{k}"]
    log_path = scene / "mapper.log"
    clouds: dict[int, dict] = {}
    grids: list = []
    diag: dict[str, str] = {}
    with log_path.open("w") as log, spun_node("tf_tester") as (node, _):
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            node.create_subscription(PointCloud2, f"/{NODE}/occupancy", lambda m: clouds.__setitem__(stamp_ns_from_msg(m.header.stamp), occupancy_from_msg(m)), 10)
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            node.create_subscription(OccupancyGrid, f"/{NODE}/projected_map", grids.append, latched)
            subscribe_diagnostics(node, NODE, diag)
            assert wait_for(lambda: node.count_subscribers("/tfm/image") >= 1 and node.count_subscribers("/tf") >= 1, 120, proc, "the mapper's subscriptions"), log_path.read_text()
            assert node.count_subscribers("/tf_static") >= 1, log_path.read_text()
            assert node.count_subscribers("/camera/pose") == 0 and node.count_subscribers("/pose") == 0
            player = BagPlayer(scene / "bag", node=node, remap=BAG_TO_NODE, rate=1.0, publish_clock=True, services=False)
            assert "/tf" not in player.skipped_topics and "/tf_static" not in player.skipped_topics, player.skipped_topics
            player.wait_for_subscribers(timeout_s=30, topics=list(BAG_TO_NODE.values()) + ["/tf", "/tf_static"])
            time.sleep(0.5)
            report = player.play()
            assert report.published.get("/tf", 0) >= FRAMES and report.published.get("/tf_static", 0) >= 1, report.published  # tgsformer play publishes TF
            wait_for(lambda: len(clouds) >= FRAMES, 90, proc, "occupancy")
            # a ~/projected_map published after the last frame's free space was integrated (the
            # map publisher runs on its own period; an earlier one may predate the last frame)
            n_grids = len(grids)
            wait_for(lambda: len(grids) > n_grids, 20, proc, "~/projected_map after the last frame")
            text = log_path.read_text()
            assert len(clouds) == FRAMES, (len(clouds), diag, text)
            assert int(diag.get("dropped_tf_extrapolation", 0)) == 0 and int(diag.get("dropped_tf_unconnected", 0)) == 0, diag
            assert int(diag.get("received_tf", 0)) >= FRAMES, diag
        finally:
            stop_mapper(proc)

    # the same frames mapped offline from the bag's pose topic: TF composition gives the same poses
    import torch

    torch.set_num_threads(1)
    offline = run_bag(scene / "bag", progress=False, keep_occupancy=True)
    assert set(clouds) == set(offline.occupancy)
    inter = union = 0
    for stamp, off in offline.occupancy.items():
        a = set(map(tuple, np.round(clouds[stamp]["xyz"] / 0.08).astype(int).tolist()))
        b = set(map(tuple, np.round(off["centers"] / 0.08).astype(int).tolist()))
        inter, union = inter + len(a & b), union + len(a | b)
    assert union > 0 and inter / union >= 0.99, inter / max(union, 1)  # float64 TF composition vs the pose message: ~1e-16 apart

    # ~/projected_map as Nav2's static_layer reads it: row-major, values 0 / 100 / -1, origin + (i + 0.5) * resolution
    msg = grids[-1]
    data, origin, res = grid_from_msg(msg)
    assert msg.header.frame_id == "map" and res == pytest.approx(0.08)
    assert set(np.unique(data).tolist()) <= {-1, 0, 100} and (data == 0).any() and (data == 100).any()
    for fr in iter_bag_frames(scene / "bag"):  # every camera position was seen free (rays leave from it)
        ix, iy = np.floor((fr.T_world_cam[:2, 3] - np.asarray(origin)) / res).astype(int)
        near = data[max(0, iy - 1) : iy + 2, max(0, ix - 1) : ix + 2]
        assert (near == 0).any(), (fr.T_world_cam[:3, 3], near)


def test_odometry_of_base_link_in_odom_is_composed_with_tf(scene, domain):
    """A VIO-style pose topic: ``nav_msgs/Odometry`` of ``base_link`` in ``odom``, with
    ``map -> odom`` and ``base_link -> camera optical`` on /tf_static. The node must map the
    camera at ``T_map_odom @ T_odom_base @ T_base_cam`` (the first frame's occupancy equals the
    offline pipeline's at the true camera pose), and a pose in a frame TF does not know is dropped
    as ``dropped_pose_frame_mismatch`` instead of being used as map."""
    import torch
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from tf2_msgs.msg import TFMessage

    from bags.run import iter_bag_frames
    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.images import msg_from_depth_mm, msg_from_rgb
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.poses import msg_from_T
    from tgsformer_core.runtime.pipeline import MappingPipeline

    node_name = "odom_mapper"
    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={node_name}", "-p", "pose_type:=Odometry",
           "-p", "sensor_qos:=reliable", "-p", "frame_policy:=all", "-p", "diagnostics_period_s:=0.3", "-p", "pose_wait_s:=1.0"]  # fmt: skip
    for k in ("image", "depth", "camera_info", "pose"):
        cmd += ["-r", f"{k}:=/odm/{k}"]
    frames = list(iter_bag_frames(scene / "bag"))[:2]
    T_map_odom = np.eye(4)
    T_map_odom[:3, 3] = [0.7, -0.4, 0.0]
    T_base_cam = np.array([[0, 0, 1, 0.1], [-1, 0, 0, 0.02], [0, -1, 0, 0.3], [0, 0, 0, 1]], dtype=float)
    clouds: list = []
    diag: dict[str, str] = {}
    log_path = scene / "odom_mapper.log"
    with log_path.open("w") as log, spun_node("odom_tester") as (node, _):
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            rel = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
            pubs = {k: node.create_publisher(t, f"/odm/{k}", rel) for k, t in (("image", Image), ("depth", Image), ("camera_info", CameraInfo), ("pose", Odometry))}
            static = node.create_publisher(TFMessage, "/tf_static", QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
            node.create_subscription(PointCloud2, f"/{node_name}/occupancy", lambda m: clouds.append(occupancy_from_msg(m)), 10)
            subscribe_diagnostics(node, node_name, diag)
            assert wait_for(lambda: node.count_subscribers("/odm/pose") >= 1 and node.count_subscribers("/tf_static") >= 1, 120, proc, "subscriptions"), log_path.read_text()
            static.publish(TFMessage(transforms=[msg_from_T(T_map_odom, 0, "map", "TransformStamped", "odom"), msg_from_T(T_base_cam, 0, "base_link", "TransformStamped", "cam_optical")]))
            time.sleep(1.0)

            def send(fr, stamp, odom_frame="odom"):
                T_odom_base = np.linalg.inv(T_map_odom) @ fr.T_world_cam @ np.linalg.inv(T_base_cam)
                pubs["pose"].publish(msg_from_T(T_odom_base, stamp, odom_frame, "Odometry", "base_link"))
                pubs["camera_info"].publish(msg_from_intrinsics(fr.K, fr.rgb.shape[:2], stamp, "cam_optical"))
                pubs["depth"].publish(msg_from_depth_mm(np.round(np.nan_to_num(fr.depth_m) * 1000).astype(np.uint16), stamp, "cam_optical"))
                pubs["image"].publish(msg_from_rgb(fr.rgb, stamp, "cam_optical"))

            send(frames[0], time.time_ns())
            assert wait_for(lambda: len(clouds) >= 1, 60, proc, "the first occupancy"), (diag, log_path.read_text())
            send(frames[1], time.time_ns(), odom_frame="vio_world")  # TF cannot connect vio_world to map
            assert wait_for(lambda: int(diag.get("dropped_pose_frame_mismatch", 0)) >= 1, 30, proc, "the frame mismatch"), diag
            assert len(clouds) == 1 and int(diag.get("frames_processed", 0)) == 1, diag
        finally:
            stop_mapper(proc)

    torch.set_num_threads(1)
    pipeline = MappingPipeline.from_checkpoint(None)
    want = pipeline.process(pipeline.make_frame(frames[0].rgb, frames[0].K, frames[0].T_world_cam, frames[0].depth_m, frames[0].stamp_ns))
    a = set(map(tuple, np.round(clouds[0]["xyz"] / 0.08).astype(int).tolist()))
    b = set(map(tuple, np.round(want.centers / 0.08).astype(int).tolist()))
    assert b and len(a & b) / len(a | b) >= 0.99, (len(a), len(b), len(a & b))
