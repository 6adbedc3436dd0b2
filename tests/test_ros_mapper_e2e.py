"""End to end through real rclpy and DDS: a synthetic scene -> MCAP bag -> the mapper node in its
own process -> published occupancy equal to the offline ``tgsformer run`` result; services; bad
input that must leave the node up, counted, and the map intact.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _ros_fixtures import call, spun_node, wait_for

from bags.golden import stop_mapper

pytestmark = pytest.mark.ros

FRAMES = 5
REMAP = {"image": "/e2e/image", "depth": "/e2e/depth", "camera_info": "/e2e/camera_info", "pose": "/e2e/pose"}
BAG_TO_NODE = {
    "/camera/color/image_raw": "/e2e/image",
    "/camera/depth/image_raw": "/e2e/depth",
    "/camera/color/camera_info": "/e2e/camera_info",
    "/camera/pose": "/e2e/pose",
}


@pytest.fixture(scope="module")
def domain():
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 5)
    return os.environ["ROS_DOMAIN_ID"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A small synthetic room (val split) as an MCAP bag, and a random-weight tiny checkpoint."""
    import torch

    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset
    from tgsformer_core.models.checkpoint import save_checkpoint
    from tgsformer_core.models.config import load_preset
    from tgsformer_core.models.tgsformer import TGSFormer

    root = tmp_path_factory.mktemp("e2e")
    generate_dataset(root / "data", 0, 1, frames_per_scene=FRAMES, image_hw=(120, 160), seed=7, workers=1, progress=False)
    pkl = sorted((root / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    bag = root / "bag"
    convert_sequence(pkl, bag, fps=2.0, progress=False)
    torch.manual_seed(0)
    cfg = load_preset("tiny")
    ckpt = save_checkpoint(TGSFormer(cfg).eval(), cfg, root / "ckpt")
    return {"root": root, "bag": bag, "ckpt": Path(ckpt).parent if Path(ckpt).suffix else Path(ckpt)}


@pytest.fixture(scope="module")
def mapper(scene, domain):
    """The node in its own process (1 torch thread so its float results match the offline run;
    ``frame_policy:=all`` so a slow worker maps every frame, as the offline run does)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", ROS_DOMAIN_ID=domain)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", "__node:=e2e_mapper",
           "-p", f"checkpoint:={scene['ckpt']}", "-p", "use_sim_time:=true", "-p", "queue_size:=16", "-p", "stale_after_s:=100.0", "-p", "sensor_qos:=reliable", "-p", "frame_policy:=all",
           "-p", f"map_path:={scene['root'] / 'saved_map.safetensors'}", "-p", "map_publish_period_s:=0.5", "-p", "diagnostics_period_s:=0.3"]  # fmt: skip
    for k, v in REMAP.items():
        cmd += ["-r", f"{k}:={v}"]
    log = (scene["root"] / "mapper.log").open("w")
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    yield proc
    stop_mapper(proc, 20.0)
    log.close()


@pytest.fixture(scope="module")
def ros(domain):
    with spun_node("e2e_tester") as (node, ctx):
        yield node, ctx


class Diag:
    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray

        self.values: dict[str, str] = {}
        node.create_subscription(DiagnosticArray, "/diagnostics", self._cb, 10)

    def _cb(self, msg):
        for st in msg.status:
            if "e2e_mapper" in st.name:
                self.values = {kv.key: kv.value for kv in st.values}

    def get(self, key, default=0):
        return int(float(self.values.get(key, default)))


@pytest.fixture(scope="module")
def played(scene, mapper, ros):
    """Play the bag through the node; collect ~/occupancy by stamp."""
    from sensor_msgs.msg import PointCloud2

    from bags.play import BagPlayer
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg

    node, ctx = ros
    clouds: dict[int, dict] = {}
    frames: list[str] = []
    node.create_subscription(
        PointCloud2,
        "/e2e_mapper/occupancy",
        lambda m: (clouds.__setitem__(stamp_ns_from_msg(m.header.stamp), occupancy_from_msg(m)), frames.append(m.header.frame_id)),
        10,
    )
    diag = Diag(node)
    assert wait_for(lambda: node.count_subscribers("/e2e/image") >= 1 and node.count_subscribers("/e2e/pose") >= 1, 90, mapper, "the mapper's subscriptions"), (
        scene["root"] / "mapper.log"
    ).read_text()
    player = BagPlayer(scene["bag"], node=node, remap=BAG_TO_NODE, rate=1.0, publish_clock=True, services=False)
    assert player.wait_for_subscribers(timeout_s=30, topics=list(REMAP.values()))
    time.sleep(0.5)
    report = player.play()
    assert wait_for(lambda: len(clouds) >= FRAMES, 90, mapper, "occupancy"), (len(clouds), (scene["root"] / "mapper.log").read_text())
    assert wait_for(lambda: diag.get("frames_processed") >= FRAMES, 10, mapper, "diagnostics")
    return {"clouds": clouds, "frames": frames, "diag": diag, "report": report}


def test_node_output_equals_offline_run(scene, played):
    import torch

    from bags.run import run_bag
    from tgsformer_core.runtime.pipeline import MappingPipeline

    torch.set_num_threads(1)
    pipeline = MappingPipeline.from_checkpoint(scene["ckpt"])
    report = run_bag(scene["bag"], pipeline=pipeline, progress=False, keep_occupancy=True)
    assert report.frames == FRAMES
    assert set(played["clouds"]) == set(report.occupancy)
    assert played["diag"].get("frames_dropped") == 0
    total = 0
    for stamp, off in report.occupancy.items():
        on = played["clouds"][stamp]
        total += len(off["labels"])
        key_on = sorted(zip(map(tuple, np.round(on["xyz"] / 0.08).astype(int).tolist()), on["label"].tolist()))
        key_off = sorted(zip(map(tuple, np.round(off["centers"] / 0.08).astype(int).tolist()), off["labels"].tolist()))
        assert key_on == key_off, f"stamp {stamp}: node {len(key_on)} voxels vs offline {len(key_off)}"
    assert total > 0, "the model published no occupied voxel at all: the comparison would be vacuous"
    assert set(played["frames"]) == {"map"}


def test_services_save_and_reset(scene, played, ros):
    from std_srvs.srv import Trigger

    from tgsformer_core.mapping.memory import GaussianMemory

    node, _ = ros
    diag = played["diag"]
    res = call(node, Trigger, "/e2e_mapper/save_map")
    assert res.success, res.message
    saved = GaussianMemory.load(scene["root"] / "saved_map.safetensors")
    assert len(saved) > 0 and str(len(saved)) in res.message
    res = call(node, Trigger, "/e2e_mapper/reset")
    assert res.success
    assert wait_for(lambda: diag.get("memory_primitives", -1) == 0, 10), diag.values
    # the saved file is untouched by the reset
    assert len(GaussianMemory.load(scene["root"] / "saved_map.safetensors")) == len(saved)


def publish_frame(pubs, stamp_ns, rgb, depth_mm, K, T, encoding="rgb8", info_hw=None, skip_info=False):
    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.images import msg_from_depth_mm, msg_from_rgb
    from msg_conversions.poses import msg_from_T

    if not skip_info:
        pubs["camera_info"].publish(msg_from_intrinsics(K, info_hw or rgb.shape[:2], stamp_ns, "cam"))
    pubs["pose"].publish(msg_from_T(T, stamp_ns, "map"))
    pubs["depth"].publish(msg_from_depth_mm(depth_mm, stamp_ns, "cam"))
    img = msg_from_rgb(rgb, stamp_ns, "cam")
    if encoding != "rgb8":
        img.encoding = encoding
    pubs["image"].publish(img)
    return img


def test_bad_input_keeps_node_up_and_map_intact(scene, played, mapper, ros):
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image

    from bags.run import iter_bag_frames
    from msg_conversions.stamps import stamp_from_ns

    node, _ = ros
    # the node runs on sim time and judges staleness against it: move /clock with the stamps
    clock_pub = node.create_publisher(Clock, "/clock", 10)

    def set_clock(ns: int) -> None:
        clock_pub.publish(Clock(clock=stamp_from_ns(ns)))
        time.sleep(0.3)

    diag = played["diag"]
    pubs = {
        "image": node.create_publisher(Image, "/e2e/image", 10),
        "depth": node.create_publisher(Image, "/e2e/depth", 10),
        "camera_info": node.create_publisher(CameraInfo, "/e2e/camera_info", 10),
        "pose": node.create_publisher(PoseStamped, "/e2e/pose", 10),
    }
    assert wait_for(lambda: node.count_subscribers("/e2e/image") >= 1, 10)
    fr = next(iter_bag_frames(scene["bag"]))
    depth_mm = np.round(np.nan_to_num(fr.depth_m) * 1000).astype(np.uint16)
    base = 2_000_000_000_000_000_000  # far after the bag: no time jump
    set_clock(base)
    # a good frame first, so the map holds something to protect
    publish_frame(pubs, base, fr.rgb, depth_mm, fr.K, fr.T_world_cam)
    assert wait_for(lambda: diag.get("memory_primitives") > 0, 30, mapper), diag.values
    time.sleep(0.5)
    before = diag.get("memory_primitives")
    processed = diag.get("frames_processed")
    # 1. wrong encoding
    publish_frame(pubs, base + 10**8, fr.rgb, depth_mm, fr.K, fr.T_world_cam, encoding="yuv422")
    # 2. image size not matching camera_info
    publish_frame(pubs, base + 2 * 10**8, fr.rgb, depth_mm, fr.K, fr.T_world_cam, info_hw=(fr.rgb.shape[0] * 2, fr.rgb.shape[1] * 2))
    # 3. NaN pose
    bad_T = fr.T_world_cam.copy()
    bad_T[0, 3] = np.nan
    from msg_conversions.poses import msg_from_T

    msg = msg_from_T(fr.T_world_cam, base + 3 * 10**8, "map")
    msg.pose.position.x = float("nan")
    pubs["pose"].publish(msg)
    # 4. truncated image data
    img = publish_frame(pubs, base + 4 * 10**8, fr.rgb, depth_mm, fr.K, fr.T_world_cam, skip_info=True)
    img.data = bytes(img.data)[: len(img.data) // 2]
    img.header.stamp.nanosec = (img.header.stamp.nanosec + 1) % 10**9
    pubs["image"].publish(img)
    kinds = ("bad_image_encoding", "dropped_size_mismatch", "bad_pose", "bad_image_data")
    assert wait_for(lambda: all(diag.get(k) >= 1 for k in kinds), 30, mapper), diag.values
    assert mapper.poll() is None
    # the size-mismatch frame must not have been integrated; nothing else was processed
    assert diag.get("frames_processed") == processed
    assert diag.get("memory_primitives") == before
    # 5. time going backwards (the clock too, as in a looped bag) resets the map and says so
    set_clock(base - 50 * 10**9)
    publish_frame(pubs, base - 50 * 10**9, fr.rgb, depth_mm, fr.K, fr.T_world_cam)
    assert wait_for(lambda: diag.get("time_jump_resets") >= 1, 30, mapper), diag.values
    assert wait_for(lambda: diag.get("frames_processed") == processed + 1, 30, mapper)
    # the node is still alive and logged each problem once
    assert mapper.poll() is None
    log = (scene["root"] / "mapper.log").read_text()
    assert log.count("counted as 'bad_image_encoding'") == 1 and "yuv422" in log


def test_node_runs_with_module_entry_point_help():
    out = subprocess.run([sys.executable, "-m", "tgsformer_ros.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "demo" in out.stdout and "convert" in out.stdout
