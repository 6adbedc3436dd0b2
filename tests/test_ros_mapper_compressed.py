"""The mapper on compressed input, in its own process over real DDS: a bag converted with
``--compressed png`` (colour as image_transport's ``compressed`` PNG, depth as ``compressedDepth``
16UC1 PNG, both lossless) is replayed by ``bags.play``; the node with ``image_transport:=compressed``
and ``depth_transport:=compressedDepth`` subscribes ``image/compressed`` and
``depth/compressedDepth`` only, maps every frame, and its occupancy equals the offline run of the
same bag voxel for voxel (``tgsformer run`` decodes it the same way).

Reliable QoS, sim time and ``frame_policy:=all``: this is about decoding, not about best-effort
loss or keeping up on a loaded 2-core machine (test_ros_best_effort_input.py covers those).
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

FRAMES = 4
NODE = "cmp_mapper"
BAG_TO_NODE = {
    "/camera/color/image_raw/compressed": "/cmp/image/compressed",
    "/camera/depth/image_raw/compressedDepth": "/cmp/depth/compressedDepth",
    "/camera/color/camera_info": "/cmp/camera_info",
    "/camera/pose": "/cmp/pose",
}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("cmpmap")
    generate_dataset(root / "data", 0, 1, frames_per_scene=FRAMES, image_hw=(120, 160), seed=11, workers=1, progress=False)
    pkl = sorted((root / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    convert_sequence(pkl, root / "bag", fps=2.0, compressed="png", progress=False)
    return root


def test_mapping_from_compressed_colour_and_compressed_depth(scene):
    from sensor_msgs.msg import PointCloud2

    from bags.play import BagPlayer
    from bags.run import run_bag
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg

    domain = str(os.getpid() % 90 + 3)
    os.environ["ROS_DOMAIN_ID"] = domain
    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={NODE}", "-p", "use_sim_time:=true",
           "-p", "image_transport:=compressed", "-p", "depth_transport:=compressedDepth",
           "-p", "sensor_qos:=reliable", "-p", "frame_policy:=all", "-p", "queue_size:=16", "-p", "diagnostics_period_s:=0.3",
           "-r", "image/compressed:=/cmp/image/compressed", "-r", "depth/compressedDepth:=/cmp/depth/compressedDepth",
           "-r", "camera_info:=/cmp/camera_info", "-r", "pose:=/cmp/pose"]  # fmt: skip
    log_path = scene / "mapper.log"
    clouds: dict[int, dict] = {}
    diag: dict[str, str] = {}
    with log_path.open("w") as log, spun_node("cmp_tester") as (node, _):
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            node.create_subscription(PointCloud2, f"/{NODE}/occupancy", lambda m: clouds.__setitem__(stamp_ns_from_msg(m.header.stamp), occupancy_from_msg(m)), 10)
            subscribe_diagnostics(node, NODE, diag)
            ok = wait_for(lambda: node.count_subscribers("/cmp/image/compressed") >= 1 and node.count_subscribers("/cmp/depth/compressedDepth") >= 1, 120, proc, "subscriptions")
            assert ok, log_path.read_text()
            assert node.count_subscribers("/cmp/image") == 0 and node.count_subscribers("/cmp/depth") == 0  # no raw subscription beside
            player = BagPlayer(scene / "bag", node=node, remap=BAG_TO_NODE, rate=1.0, publish_clock=True, services=False)
            player.wait_for_subscribers(timeout_s=30, topics=list(BAG_TO_NODE.values()))
            time.sleep(0.5)
            player.play()
            wait_for(lambda: len(clouds) >= FRAMES, 90, proc, "occupancy")
            assert len(clouds) == FRAMES, (len(clouds), diag, log_path.read_text())
            assert int(diag.get("bad_image_data", 0)) == 0 and int(diag.get("bad_depth_data", 0)) == 0, diag
        finally:
            stop_mapper(proc)

    import torch

    torch.set_num_threads(1)
    offline = run_bag(scene / "bag", progress=False, keep_occupancy=True)
    assert set(clouds) == set(offline.occupancy) and len(clouds) == FRAMES
    for stamp, off in offline.occupancy.items():  # lossless PNG both ways: the same inputs, the same voxels
        a = set(map(tuple, np.round(clouds[stamp]["xyz"] / 0.08).astype(int).tolist()))
        b = set(map(tuple, np.round(off["centers"] / 0.08).astype(int).tolist()))
        assert a == b and len(a) > 0, (stamp, len(a ^ b))
