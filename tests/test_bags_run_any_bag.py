"""``tgsformer run`` on bags it did not write, and on compressed bags.

The "foreign" bag is written with rosbags directly (not with ``bags.convert``): its own topic
names, ``bgr8`` colour, ``32FC1`` depth with NaN holes, ``nav_msgs/Odometry`` poses, an extra
depth camera_info, and no ``/tgsformer/meta``. The same frames through the project's converter
must give the same map, voxel for voxel.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bags import topics as T
from bags.bagio import open_writer, read_bag_meta, typestore
from bags.errors import BagError
from bags.sources import open_sequence

FRAMES = 3
FOREIGN = {
    "image": "/rs/color/image_raw",
    "depth": "/rs/aligned_depth_to_color/image_raw",
    "camera_info": "/rs/color/camera_info",
    "pose": "/vio/odometry",
}


def _header(ts, stamp_ns: int, frame_id: str):
    sec, nanosec = divmod(stamp_ns, 10**9)
    return ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)


def write_foreign_bag(src: Path, dst: Path, start_ns: int = 1_650_000_000 * 10**9) -> None:
    """A RealSense + VIO style bag, written with rosbags' own classes."""
    ts = typestore()
    ty = ts.types
    seq = open_sequence(src)
    with open_writer(dst) as w:
        conns = {k: w.add_connection(t, m, typestore=ts) for k, t, m in [
            ("image", FOREIGN["image"], T.IMAGE_TYPE), ("depth", FOREIGN["depth"], T.IMAGE_TYPE),
            ("camera_info", FOREIGN["camera_info"], T.CAMERA_INFO_TYPE),
            ("depth_info", "/rs/aligned_depth_to_color/camera_info", T.CAMERA_INFO_TYPE),
            ("pose", FOREIGN["pose"], "nav_msgs/msg/Odometry")]}  # fmt: skip
        for i, fr in enumerate(seq.frames()):
            s = start_ns + i * 200_000_000
            h, w_ = fr.rgb.shape[:2]
            bgr = np.ascontiguousarray(fr.rgb[..., ::-1]).reshape(-1)
            img = ty[T.IMAGE_TYPE](header=_header(ts, s, "rs_color_optical_frame"), height=h, width=w_, encoding="bgr8",
                                   is_bigendian=0, step=3 * w_, data=bgr)  # fmt: skip
            depth_m = fr.depth_mm.astype(np.float32) / np.float32(1000.0)
            depth_m[fr.depth_mm == 0] = np.nan
            dh, dw = depth_m.shape
            dep = ty[T.IMAGE_TYPE](header=_header(ts, s, "rs_color_optical_frame"), height=dh, width=dw, encoding="32FC1",
                                   is_bigendian=0, step=4 * dw, data=depth_m.astype("<f4").view(np.uint8).reshape(-1))  # fmt: skip
            roi = ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
            P = np.zeros((3, 4))
            P[:, :3] = fr.K_color
            info = ty[T.CAMERA_INFO_TYPE](header=_header(ts, s, "rs_color_optical_frame"), height=h, width=w_,
                                          distortion_model="plumb_bob", d=np.zeros(5), k=fr.K_color.reshape(9),
                                          r=np.eye(3).reshape(9), p=P.reshape(12), binning_x=0, binning_y=0, roi=roi)  # fmt: skip
            U, _, Vt = np.linalg.svd(fr.T_world_cam[:3, :3])
            R = U @ Vt
            # quaternion (x, y, z, w) of R, w >= 0 (R is a proper rotation here)
            qw = 0.5 * np.sqrt(max(1.0 + np.trace(R), 1e-12))
            q = [(R[2, 1] - R[1, 2]) / (4 * qw), (R[0, 2] - R[2, 0]) / (4 * qw), (R[1, 0] - R[0, 1]) / (4 * qw), qw]
            p = fr.T_world_cam[:3, 3]
            pose = ty["geometry_msgs/msg/Pose"](position=ty["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                                orientation=ty["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))  # fmt: skip
            odom = ty["nav_msgs/msg/Odometry"](
                header=_header(ts, s, "map"), child_frame_id="rs_color_optical_frame",
                pose=ty["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=ty["geometry_msgs/msg/TwistWithCovariance"](
                    twist=ty["geometry_msgs/msg/Twist"](linear=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                        angular=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)))  # fmt: skip
            # a realistic order: pose, depth info, depth, colour info, colour (with a little jitter on the pose)
            for key, msg, t in [("pose", odom, s - 1000), ("depth_info", info, s), ("depth", dep, s),
                                ("camera_info", info, s), ("image", img, s + 5000)]:  # fmt: skip
                w.write(conns[key], t, ts.serialize_cdr(msg, msg.__msgtype__))


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("anybag")
    generate_dataset(root / "d", 0, 1, frames_per_scene=FRAMES, image_hw=(120, 160), seed=9, workers=1, progress=False)
    pkl = sorted((root / "d" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    out = {"pkl": pkl, "raw": root / "raw", "png": root / "png", "jpeg": root / "jpeg", "foreign": root / "foreign"}
    convert_sequence(pkl, out["raw"], fps=5.0, progress=False)
    convert_sequence(pkl, out["png"], fps=5.0, progress=False, compressed="png")
    convert_sequence(pkl, out["jpeg"], fps=5.0, progress=False, compressed="jpeg")
    write_foreign_bag(pkl, out["foreign"])
    return out


@pytest.fixture(scope="module")
def pipeline():
    from tgsformer_core.models.config import load_preset
    from tgsformer_core.models.tgsformer import TGSFormer
    from tgsformer_core.runtime.pipeline import MappingPipeline

    torch.manual_seed(0)
    return MappingPipeline(TGSFormer(load_preset("tiny")).eval())


@pytest.fixture(scope="module")
def ref(bags, pipeline):
    """The run of the bag written by the project's converter (raw topics, with ground truth)."""
    return _run(bags["raw"], pipeline)


def _voxels(report) -> dict[int, list]:
    """Per frame (in order), the sorted (voxel key, label) pairs of the local occupancy."""
    out = []
    for stamp in sorted(report.occupancy):
        occ = report.occupancy[stamp]
        keys = np.round(occ["centers"] / 0.08).astype(int).tolist()
        out.append(sorted(zip(map(tuple, keys), occ["labels"].tolist(), strict=True)))
    return out


def _run(bag: Path, pipeline, **kw):
    from bags.run import run_bag

    pipeline.reset()
    return run_bag(bag, pipeline=pipeline, progress=False, keep_occupancy=True, **kw)


def test_foreign_bag_runs_with_detected_topics_and_says_no_ground_truth(bags, pipeline, ref):
    assert read_bag_meta(bags["foreign"]) is None  # no meta topic: was a TypeError before
    rep = _run(bags["foreign"], pipeline)
    assert rep.frames == FRAMES and not rep.skipped, rep.skipped
    assert rep.topics == {**FOREIGN, "depth_camera_info": "/rs/aligned_depth_to_color/camera_info"}  # the depth topic's sibling
    assert rep.metrics is None
    s = rep.summary()
    assert s["ground_truth"] == "no ground truth in this bag" and "iou" not in s
    # the same frames through the project's converter give the same map, voxel for voxel
    assert ref.metrics is not None and ref.summary()["ground_truth"] == "embodiedocc_global"
    got, want = _voxels(rep), _voxels(ref)
    assert sum(map(len, want)) > 0 and got == want


def test_compressed_bags_run_png_exactly_jpeg_close(bags, pipeline, ref):
    from bags.bagio import open_reader

    with open_reader(bags["png"]) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
    assert topics[T.COLOR_IMAGE_COMPRESSED] == topics[T.DEPTH_IMAGE_COMPRESSED] == T.COMPRESSED_IMAGE_TYPE
    assert T.COLOR_IMAGE not in topics and T.DEPTH_IMAGE not in topics
    assert read_bag_meta(bags["png"])["image_transport"]["depth"].startswith("compressedDepth")
    png = _run(bags["png"], pipeline)
    assert png.topics["image"] == T.COLOR_IMAGE_COMPRESSED and png.topics["depth"] == T.DEPTH_IMAGE_COMPRESSED
    assert png.topics["camera_info"] == T.COLOR_INFO
    assert png.frames == FRAMES and _voxels(png) == _voxels(ref)  # PNG + 16UC1 compressedDepth are lossless
    jpeg = _run(bags["jpeg"], pipeline, max_frames=1)
    assert jpeg.frames == 1 and not jpeg.skipped and jpeg.topics["image"] == T.COLOR_IMAGE_COMPRESSED
    # JPEG changes the colours a little: most voxels of the first frame stay
    a, b = set(_voxels(jpeg)[0]), set(_voxels(ref)[0])
    assert len(a & b) >= 0.7 * len(b), (len(a & b), len(b))


def test_cli_on_a_foreign_bag_prints_no_ground_truth(bags, tmp_path, capsys):
    from bags.run import main

    out = tmp_path / "summary.json"
    assert main([str(bags["foreign"]), "--no-progress", "--max-frames", "2", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "no ground truth in this bag" in printed
    summary = json.loads(out.read_text())
    assert summary["ground_truth"] == "no ground truth in this bag" and summary["frames"] == 2
    assert summary["topics"]["pose"] == FOREIGN["pose"]


def test_topic_flags_and_ambiguity(bags, pipeline):
    from bags.run import detect_topics, iter_bag_frames

    conns = [("/a/color/image_raw", T.IMAGE_TYPE), ("/b/color/image_raw", T.IMAGE_TYPE),
             ("/a/color/camera_info", T.CAMERA_INFO_TYPE), ("/pose", "geometry_msgs/msg/PoseStamped")]  # fmt: skip
    with pytest.raises(BagError, match=r"several colour image topics.*--image-topic"):
        detect_topics(conns)
    got = detect_topics(conns, image_topic="/a/color/image_raw")
    assert got == {"image": "/a/color/image_raw", "depth": None, "camera_info": "/a/color/camera_info", "pose": "/pose", "depth_camera_info": None}
    with pytest.raises(BagError, match="no pose topic"):
        detect_topics(conns[:3], image_topic="/a/color/image_raw")
    # explicit flags on the foreign bag, and no depth at all
    used: dict = {}
    frames = list(iter_bag_frames(bags["foreign"], image_topic=FOREIGN["image"], depth_topic=None, topics_used=used))
    assert len(frames) == FRAMES and all(f.depth_m is None for f in frames) and used["depth"] is None
