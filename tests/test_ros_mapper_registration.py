"""The node registers depth that is not aligned to colour, over real DDS (the mapper in its own
process, ``tgsformer play`` publishing converted bags), with default ``depth_registration: auto``:

0. the aligned stream without its depth camera_info: mapped as before, warned about once;
1. a robot stream: depth 640x480 in its own optical frame with its own camera_info, colour
   1280x720, a static TF between the two (``/tf_static``): first played without ``/tf_static``
   (every frame ``dropped_depth_no_transform``), then with it (every frame mapped);
2. the aligned stream of the same scene (depth 640x360 in the colour frame, the colour K scaled);
3. a ScanNet SensReader export at native sizes (1296x968 / 640x480, ``-inf`` poses).

The node's per-frame ``~/occupancy`` equals ``tgsformer run`` on the same bag (which registers
the same way), and offline the own-frame stream scores within 0.05 IoU of the aligned one
against the room (the ScanNet export's own comparison with exact 4:3 is in test_bags_scannet)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from _ros_fixtures import call, spun_node, stop_mapper, subscribe_diagnostics, wait_for
from _scannet_fixtures import K4, ground_truth, mm, render_native, room_scene, scale_K, score, write_export

pytestmark = pytest.mark.ros
pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by `make venv` (tgsformer_ros/interfaces/build_tf2_msgs.py)")

NODE = "reg_mapper"
N = 5
S = 1_700_000_000 * 10**9
COLOR_HW, DEPTH_HW, ALIGNED_HW = (720, 1280), (480, 640), (360, 640)
K_C = np.array([[910.0, 0, 640.0], [0, 910.0, 360.0], [0, 0, 1]])
K_D = np.array([[385.0, 0, 320.0], [0, 385.0, 240.0], [0, 0, 1]])
T_CD = np.array([[1.0, 0, 0, -0.015], [0, 1, 0, 0.001], [0, 0, 1, 0.0005], [0, 0, 0, 1]])  # depth optical -> colour optical
REMAP = {"/camera/color/image_raw": "/reg/image", "/camera/depth/image_raw": "/reg/depth", "/camera/color/camera_info": "/reg/camera_info",
         "/camera/depth/camera_info": "/reg/depth/camera_info", "/camera/pose": "/reg/pose"}  # fmt: skip


def write_robot(folder, room, poses, rng, aligned: bool):
    from PIL import Image

    from tgsformer_core.data._render import render_frame

    for d in ("color", "depth", "pose", "intrinsic"):
        (folder / d).mkdir(parents=True, exist_ok=True)
    for i, T in enumerate(poses):
        Image.fromarray(render_frame(room, T, K_C, COLOR_HW, rng).rgb).save(folder / "color" / f"{i}.jpg", quality=92)
        if aligned:
            depth = render_frame(room, T, scale_K(K_C, COLOR_HW, ALIGNED_HW), ALIGNED_HW, rng).depth_clean_m
        else:
            depth = render_frame(room, T @ T_CD, K_D, DEPTH_HW, rng).depth_clean_m
        Image.fromarray(mm(depth)).save(folder / "depth" / f"{i}.png")
        np.savetxt(folder / "pose" / f"{i}.txt", T)
    np.savetxt(folder / "intrinsic" / "intrinsic_color.txt", K4(K_C))
    np.savetxt(folder / "intrinsic" / "intrinsic_depth.txt", K4(scale_K(K_C, COLOR_HW, ALIGNED_HW) if aligned else K_D))
    if not aligned:
        np.savetxt(folder / "intrinsic" / "extrinsic_color.txt", np.eye(4))
        np.savetxt(folder / "intrinsic" / "extrinsic_depth.txt", T_CD)
    return folder


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    from bags.convert import convert_sequence

    root = tmp_path_factory.mktemp("reg")
    rng, room, poses = room_scene(root, N)
    own = write_robot(root / "own" / "robot", room, poses, rng, aligned=False)
    aligned = write_robot(root / "aligned" / "robot", room, poses, rng, aligned=True)
    scannet = write_export(root / "sn" / "scene0000_00", render_native(room, poses, rng), lost=(1,))
    out = {"root": root}
    for i, (name, src) in enumerate((("no_info", aligned), ("no_tf", own), ("own", own), ("aligned", aligned), ("scannet", scannet))):
        out[name] = convert_sequence(src, root / f"bag_{name}", fps=1.0, start_ns=S + i * 100 * 10**9, progress=False)
    return out


def node_iou(clouds: dict, occupancy: dict) -> float:
    inter = union = 0
    for stamp, off in occupancy.items():
        a = set(map(tuple, np.round(clouds[stamp]["xyz"] / 0.08).astype(int).tolist()))
        b = set(map(tuple, np.round(off["centers"] / 0.08).astype(int).tolist()))
        inter, union = inter + len(a & b), union + len(a | b)
    return inter / max(union, 1)


def test_node_registers_own_frame_depth_drops_without_tf_and_maps_scannet_native(bags):
    import torch
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger

    from bags.play import BagPlayer
    from bags.run import run_bag
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg
    from tgsformer_core.runtime.pipeline import MappingPipeline

    root = bags["root"]
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 3)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    # default parameters but for sim time and a reliable subscription (the transport of large images, not registration)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:={NODE}", "-p", "use_sim_time:=true", "-p", "sensor_qos:=reliable"]
    for k in ("image", "depth", "camera_info", "depth/camera_info", "pose"):
        cmd += ["-r", f"{k}:=/reg/{k}"]
    log_path = root / "mapper.log"
    clouds: dict[int, dict] = {}
    diag: dict[str, str] = {}
    with log_path.open("w") as log, spun_node("reg_tester") as (node, _):
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            node.create_subscription(PointCloud2, f"/{NODE}/occupancy", lambda m: clouds.__setitem__(stamp_ns_from_msg(m.header.stamp), occupancy_from_msg(m)), 10)
            subscribe_diagnostics(node, NODE, diag)
            assert wait_for(lambda: node.count_subscribers("/reg/depth/camera_info") >= 1 and node.count_subscribers("/tf_static") >= 1, 120, proc, "subscriptions"), log_path.read_text()

            def play(name, expect_frames, topics=None):
                n0 = len(clouds)
                player = BagPlayer(root / f"bag_{name}", node=node, remap=REMAP, rate=0.5, publish_clock=True, services=False, topics=topics)
                # the player's new /clock publisher too: each bag jumps the sim clock forward, and an image that overtakes it waits
                assert player.wait_for_subscribers(timeout_s=30, topics=[REMAP[t] for t in (topics or REMAP) if t in REMAP] + ["/clock"])
                time.sleep(0.5)
                player.play()
                wait_for(lambda: len(clouds) >= n0 + max(expect_frames, 1), 60 if expect_frames else 8, proc, f"occupancy of {name}")
                time.sleep(3.0)  # diagnostics of the last frames
                assert len(clouds) == n0 + expect_frames, (name, sorted((s - S) / 1e9 for s in clouds), diag, log_path.read_text()[-4000:])

            play("no_info", N, topics=[t for t in REMAP if t != "/camera/depth/camera_info"])  # aligned depth, no camera_info
            assert len(clouds) == N and int(diag.get("depth_without_camera_info", 0)) == N, diag
            assert log_path.read_text().count("depth arrives without its camera_info") == 1  # warned once
            assert call(node, Trigger, f"/{NODE}/reset").success
            play("no_tf", 0, topics=[t for t in REMAP] + ["/tgsformer/meta"])  # no /tf_static: nothing to register with
            assert len(clouds) == N and int(diag.get("dropped_depth_no_transform", 0)) == N, (diag, log_path.read_text()[-3000:])
            play("own", N)
            assert int(diag.get("registered_depth", 0)) == N, diag
            # the floor estimate (default estimate_floor: true) is on the diagnostics; this room's floor is z = 0
            assert diag.get("floor_source") in ("estimated", "configured"), diag
            assert abs(float(diag["floor_z_m"])) <= 0.02, diag
            assert call(node, Trigger, f"/{NODE}/reset").success
            play("aligned", N)
            assert int(diag.get("registered_depth", 0)) == N, diag  # the aligned stream took the old path
            assert call(node, Trigger, f"/{NODE}/reset").success
            play("scannet", N - 1)
            assert int(diag.get("registered_depth", 0)) == 2 * N - 1, diag
            assert int(diag.get("dropped_depth_aspect", 0)) == 0 and int(diag.get("dropped_depth_unregistered", 0)) == 0, diag
        finally:
            stop_mapper(proc)

    torch.set_num_threads(1)
    pipeline = MappingPipeline.from_checkpoint(None)
    gt = ground_truth(root)
    scores = {}
    for name, frames in (("own", range(N)), ("aligned", range(N)), ("scannet", [i for i in range(N) if i != 1])):
        pipeline.reset()
        offline = run_bag(root / f"bag_{name}", pipeline=pipeline, progress=False, keep_occupancy=True)
        assert offline.frames == len(frames) and set(offline.occupancy) <= set(clouds), (name, offline.skipped)
        iou = node_iou(clouds, offline.occupancy)
        assert iou >= 0.98, (name, iou)  # the node maps what tgsformer run maps
        scores[name] = score(pipeline.memory.all(), gt, list(frames))
    print({k: round(v["iou"], 4) for k, v in scores.items()})
    assert abs(scores["own"]["iou"] - scores["aligned"]["iou"]) <= 0.05, scores
