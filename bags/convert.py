"""Convert a ScanNet-style posed RGB-D sequence into a rosbag2 MCAP bag.

Topics (names in ``bags.topics``), one stamp per frame, equal to the message's log time:

=============================== ============================== ===============================
``/camera/color/image_raw``     sensor_msgs/Image ``rgb8``      colour, at the source size
``/camera/depth/image_raw``     sensor_msgs/Image ``16UC1``     millimetres, at its own size
``/camera/color/camera_info``   sensor_msgs/CameraInfo          ``K_color``, no distortion
``/camera/depth/camera_info``   sensor_msgs/CameraInfo          ``K_depth``
``/camera/pose``                geometry_msgs/PoseStamped       ``T_world_cam`` in ``map``
``/tf`` (``with_tf``)           tf2_msgs/TFMessage              ``map -> camera_link``
``/tf_static`` (see below)      tf2_msgs/TFMessage, latched     ``camera_link -> *_optical_frame``
``/tgsformer/meta``             std_msgs/String, latched        JSON, see below
=============================== ============================== ===============================

Frame ``i`` of the source (position in source order, frames skipped for a non-finite pose still
count, so the timeline keeps their gap) is stamped ``start_ns + round(i * 1e9 / fps)``.
Depth is written as the source gives it: at its own size with its own camera_info (``K_depth``).
When the source has the sensors' extrinsics (a SensReader export's ``extrinsic_*.txt``, a
``.sens`` header) the depth is in its own frame ``camera_depth_optical_frame`` and ``/tf_static``
holds ``camera_link -> camera_color_optical_frame`` and ``camera_link ->
camera_depth_optical_frame`` (``T_color_depth`` from the extrinsics), so ``tgsformer run`` and the
node register it with TF; otherwise it is in the colour frame. ``register_depth``
(``--register-depth``) writes depth already registered to the colour image instead (colour size,
``K_color``, the colour frame; :func:`tgsformer_core.geometry.depth_registration.register_depth`).
``/tf_static`` is written with ``with_tf`` or a depth frame of its own. Rotations are
re-orthonormalised (SVD) before the quaternion is taken.

The meta JSON (also stored in ``metadata.yaml`` ``custom_data['tgsformer.meta']``, with the
skipped frames added) holds ``format``, ``source``, ``layout``, ``scene``, ``gt`` (where the
ground truth is, or null), ``fps``, ``start_ns``, ``frame_ids`` (source order) and the frame
ids; ``read_bag_meta`` reads it back and ``frame_id_for_stamp`` maps a stamp to a source frame.

With ``compressed`` (``--compressed jpeg|png``) the colour image goes on
``/camera/color/image_raw/compressed`` (sensor_msgs/CompressedImage) and the depth on
``/camera/depth/image_raw/compressedDepth`` (image_transport's compressedDepth, lossless 16UC1)
instead of the raw topics. Messages are built by ``msg_conversions`` (rclpy message classes) and
serialised to CDR (``bags.bagio.cdr_from_msg``, zero padding: the same source gives the same bytes):
the converter needs the ROS message packages but no ROS graph (no ``rclpy.init``). The bag is written into a temporary folder beside ``dst`` and moved
into place when complete, so an interrupted run never leaves a half bag at ``dst`` and
``overwrite=True`` only replaces an old bag once the new one is whole.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Sequence as Seq
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from std_msgs.msg import String  # the meta JSON; every other message comes from msg_conversions

from bags import topics as T
from bags.bagio import (
    bag_size_bytes,
    cdr_from_msg,
    check_destination,
    frame_id_for_stamp,
    latched_qos,
    open_writer,
    read_bag_meta,
    remove_bag,
    tf_message_cdr,
    typestore,
)
from bags.errors import BagError, BagsError
from bags.sources import SourceFrame, open_sequence
from msg_conversions.camera_info import msg_from_intrinsics
from msg_conversions.compressed import COLOR_FORMATS, compressed_depth_msg_from_depth_mm, compressed_msg_from_rgb
from msg_conversions.images import msg_from_depth_mm, msg_from_rgb
from msg_conversions.poses import msg_from_T, orthonormalize_rotation

__all__ = ["ConvertReport", "convert_sequence", "frame_id_for_stamp", "main", "read_bag_meta"]

DEFAULT_START_NS = 1_700_000_000 * 1_000_000_000
"""Default stamp of the first frame (2023-11-14T22:13:20Z): fixed, so conversions are reproducible."""

# REP-103: rotation of an optical frame (z forward, x right, y down) in its body frame
# (x forward, y left, z up): optical x -> -y, optical y -> -z, optical z -> +x.
R_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass
class ConvertReport:
    """What ``convert_sequence`` wrote.

    Attributes:
        src, dst: source path and bag folder.
        layout, scene: detected source layout and scene id.
        frames_written: frames with a finite pose that went into the bag.
        skipped_nonfinite: source frame ids skipped for a non-finite pose (all of them).
        topic_counts: messages per topic.
        start_ns, end_ns: first and last frame stamp.
        bag_bytes: size of the bag folder.
        wall_s: conversion time.
        notes: assumptions made while reading the source.
    """

    src: Path
    dst: Path
    layout: str
    scene: str
    frames_written: int
    skipped_nonfinite: list[str]
    topic_counts: dict[str, int]
    start_ns: int
    end_ns: int
    bag_bytes: int
    wall_s: float
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        lines = [
            f"{self.dst}: {self.frames_written} frames of {self.layout} scene {self.scene} "
            f"({self.bag_bytes / 1e6:.1f} MB, {self.wall_s:.1f} s)",
        ]
        if self.skipped_nonfinite:
            first = ", ".join(self.skipped_nonfinite[:5])
            more = " ..." if len(self.skipped_nonfinite) > 5 else ""
            lines.append(f"skipped {len(self.skipped_nonfinite)} frames with a non-finite pose: {first}{more}")
        lines += [f"  {t}: {n}" for t, n in sorted(self.topic_counts.items())]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Messages: built by msg_conversions (rclpy classes), serialised to CDR
# ----------------------------------------------------------------------------------------------
def _orthonormal(T_parent_child: np.ndarray) -> np.ndarray:
    """A copy of a rigid ``[4, 4]`` with its rotation re-orthonormalised (ScanNet writes 6 decimals)."""
    Tn = np.array(T_parent_child, dtype=np.float64, copy=True)
    Tn[:3, :3] = orthonormalize_rotation(Tn[:3, :3])
    return Tn


def T_link_optical() -> np.ndarray:
    """``[4, 4]`` optical frame -> ``camera_link`` (REP-103 rotation, no offset)."""
    out = np.eye(4)
    out[:3, :3] = R_LINK_OPTICAL
    return out


# ----------------------------------------------------------------------------------------------
# Conversion
# ----------------------------------------------------------------------------------------------
def convert_sequence(
    src: Path | str,
    dst: Path | str,
    fps: float = 10.0,
    start_ns: int = DEFAULT_START_NS,
    with_tf: bool = False,
    image_frame_id: str = T.COLOR_FRAME,
    map_frame: str = T.MAP_FRAME,
    progress: bool = True,
    *,
    overwrite: bool = False,
    depth_frame_id: str | None = None,
    base_frame_id: str = T.CAMERA_LINK_FRAME,
    stride: int = 1,
    max_frames: int | None = None,
    occscannet_root: Path | str | None = None,
    compress: bool = True,
    compressed: str | None = None,
    jpeg_quality: int = 90,
    register_depth: bool = False,
) -> ConvertReport:
    """Write the sequence at ``src`` as an MCAP rosbag2 bag at ``dst`` (see the module docstring).

    Args:
        src: a source sequence (``bags.sources.open_sequence`` detects the layout).
        dst: the bag folder to create.
        fps: frames per second of the source timeline (> 0).
        start_ns: stamp of source frame 0, nanoseconds (>= 0).
        with_tf: also write ``/tf`` (``map -> camera_link`` per frame) and ``/tf_static``.
        image_frame_id: frame id of the colour images, camera_info and the pose's child.
        map_frame: frame id of the pose and of the /tf parent.
        progress: show a tqdm progress bar on stderr.
        overwrite: replace an existing bag folder at ``dst`` (other things are never replaced).
        depth_frame_id: frame id of the depth images; None = ``camera_depth_optical_frame`` when
            the source has extrinsics (and ``register_depth`` is off), else ``image_frame_id``.
        base_frame_id: body frame between ``map`` and the optical frames in TF.
        stride: keep every ``stride``-th source frame.
        max_frames: stop after this many written frames.
        occscannet_root: Occ-ScanNet root for an EmbodiedOcc scene whose images live elsewhere.
        compress: zstd-compress the MCAP chunks.
        compressed: None writes raw Images; ``"jpeg"`` or ``"png"`` writes the colour image as
            ``sensor_msgs/CompressedImage`` on ``<colour topic>/compressed`` in that format and
            the depth as ``compressedDepth`` (16UC1, lossless PNG) on
            ``<depth topic>/compressedDepth``, as image_transport names them.
        jpeg_quality: JPEG quality (1..95) with ``compressed="jpeg"``.
        register_depth: write depth registered to the colour image (its size, ``K_color``, its frame).

    Raises:
        SourceError: the source is missing, of no known layout, or has an unreadable file.
        BagError: ``dst`` exists (and ``overwrite`` is False or it is not a bag folder).
        ValueError: a bad argument (named).
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    src, dst = Path(src), Path(dst)
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a finite number > 0, got {fps!r}")
    if not (isinstance(start_ns, int) and 0 <= start_ns < 2**63):
        raise ValueError(f"start_ns: expected an int in [0, 2**63), got {start_ns!r}")
    for name, value in (("image_frame_id", image_frame_id), ("map_frame", map_frame), ("base_frame_id", base_frame_id)):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{name}: expected a non-empty frame id, got {value!r}")
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride: expected an int >= 1, got {stride!r}")
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
        raise ValueError(f"max_frames: expected None or an int >= 1, got {max_frames!r}")
    if compressed not in (None, *COLOR_FORMATS):
        raise ValueError(f"compressed: expected None or one of {list(COLOR_FORMATS)}, got {compressed!r}")
    if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) or not 1 <= jpeg_quality <= 95:
        raise ValueError(f"jpeg_quality: expected an int in 1..95, got {jpeg_quality!r}")
    seq = open_sequence(src, occscannet_root=occscannet_root)
    T_color_depth = getattr(seq, "T_color_depth", None)
    if depth_frame_id is not None:
        depth_frame = depth_frame_id
    else:
        depth_frame = T.DEPTH_FRAME if T_color_depth is not None and not register_depth else image_frame_id
    check_destination(dst, overwrite)

    def stamp_of(index: int) -> int:
        return start_ns + round(index * 1e9 / fps)

    meta: dict[str, Any] = {
        "format": T.META_FORMAT,
        "source": str(src.resolve()),
        "layout": seq.layout,
        "scene": seq.scene,
        "gt": seq.gt,
        "fps": float(fps),
        "start_ns": start_ns,
        "stamp_rule": "stamp_ns = start_ns + round(index * 1e9 / fps), index = position in frame_ids",
        "frame_ids": seq.frame_ids,
        "stride": stride,
        "has_depth": seq.has_depth,
        "frames": {"map": map_frame, "color": image_frame_id, "depth": depth_frame, "base": base_frame_id},
        "depth": "registered to colour (--register-depth)" if register_depth else "own size, camera_info and frame",
        "T_color_depth": None if T_color_depth is None else np.asarray(T_color_depth).tolist(),
        "created_by": "bags.convert",
    }
    if compressed is not None:
        meta["image_transport"] = {"color": f"compressed ({compressed})", "depth": "compressedDepth (png)"}

    tmp_parent = dst.parent / f".{dst.name}.partial-{os.getpid()}"
    if tmp_parent.exists():
        shutil.rmtree(tmp_parent)
    tmp_parent.mkdir()
    tmp = tmp_parent / dst.name
    counts: dict[str, int] = {}
    written_ids: list[str] = []
    stamps: list[int] = []
    try:
        writer = open_writer(tmp, compress=compress)
        ts = typestore()
        with writer:
            conns: dict[str, Any] = {}

            def conn(topic: str, msgtype: str, latched: bool = False) -> Any:
                if topic not in conns:
                    qos = [latched_qos()] if latched else []
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=qos)
                return conns[topic]

            def put(topic: str, msgtype: str, cdr: bytes, stamp_ns: int, latched: bool = False) -> None:
                writer.write(conn(topic, msgtype, latched), stamp_ns, cdr)
                counts[topic] = counts.get(topic, 0) + 1

            def transform(T_parent_child: np.ndarray, stamp_ns: int, parent: str, child: str) -> Any:
                return msg_from_T(_orthonormal(T_parent_child), stamp_ns, parent, "TransformStamped", child)

            put(T.META, T.STRING_TYPE, cdr_from_msg(String(data=json.dumps(meta)), ts), start_ns, latched=True)
            if with_tf or depth_frame != image_frame_id:
                statics = [transform(T_link_optical(), start_ns, base_frame_id, image_frame_id)]
                if depth_frame != image_frame_id:
                    T_cd = np.eye(4) if T_color_depth is None else np.asarray(T_color_depth)
                    statics.append(transform(T_link_optical() @ T_cd, start_ns, base_frame_id, depth_frame))
                put(T.TF_STATIC, T.TF_TYPE, tf_message_cdr(statics, ts), start_ns, latched=True)
            T_opt_link = np.linalg.inv(T_link_optical())

            bar = tqdm(total=len(range(0, len(seq), stride)), unit="frame", desc=seq.scene, disable=not progress,
                       file=sys.stderr, leave=False)  # fmt: skip
            frame: SourceFrame
            for frame in seq.frames(stride=stride, max_frames=max_frames):
                s = stamp_of(frame.index)
                rgb_hw = frame.rgb.shape[:2]
                if compressed is None:
                    put(T.COLOR_IMAGE, T.IMAGE_TYPE, cdr_from_msg(msg_from_rgb(frame.rgb, s, image_frame_id), ts), s)
                else:
                    msg = compressed_msg_from_rgb(frame.rgb, s, image_frame_id, fmt=compressed, quality=jpeg_quality)
                    put(T.COLOR_IMAGE_COMPRESSED, T.COMPRESSED_IMAGE_TYPE, cdr_from_msg(msg, ts), s)
                info = msg_from_intrinsics(frame.K_color, rgb_hw, s, image_frame_id)
                put(T.COLOR_INFO, T.CAMERA_INFO_TYPE, cdr_from_msg(info, ts), s)
                if frame.depth_mm is not None and frame.K_depth is not None:
                    depth_mm, K_depth = frame.depth_mm, frame.K_depth
                    if register_depth:
                        depth_mm, K_depth = _registered_depth_mm(frame), frame.K_color
                    if compressed is None:
                        put(T.DEPTH_IMAGE, T.IMAGE_TYPE, cdr_from_msg(msg_from_depth_mm(depth_mm, s, depth_frame), ts), s)
                    else:
                        msg = compressed_depth_msg_from_depth_mm(depth_mm, s, depth_frame)
                        put(T.DEPTH_IMAGE_COMPRESSED, T.COMPRESSED_IMAGE_TYPE, cdr_from_msg(msg, ts), s)
                    info = msg_from_intrinsics(K_depth, depth_mm.shape, s, depth_frame)
                    put(T.DEPTH_INFO, T.CAMERA_INFO_TYPE, cdr_from_msg(info, ts), s)
                pose = msg_from_T(_orthonormal(frame.T_world_cam), s, map_frame, "PoseStamped")
                put(T.POSE, T.POSE_STAMPED_TYPE, cdr_from_msg(pose, ts), s)
                if with_tf:
                    T_world_link = frame.T_world_cam @ T_opt_link
                    put(T.TF, T.TF_TYPE, tf_message_cdr([transform(T_world_link, s, map_frame, base_frame_id)], ts), s)
                written_ids.append(frame.frame_id)
                stamps.append(s)
                bar.update(len(written_ids) + len(seq.skipped_frame_ids) - bar.n)
            bar.update(len(written_ids) + len(seq.skipped_frame_ids) - bar.n)
            bar.close()
            meta_done = dict(meta, frames_written=len(written_ids), skipped_nonfinite=list(seq.skipped_frame_ids))
            writer.set_custom_data(T.META_CUSTOM_DATA_KEY, json.dumps(meta_done))
        if not written_ids:
            raise BagError(
                f"{src}: no frame to write: {len(seq)} source frames, "
                f"{len(seq.skipped_frame_ids)} skipped for a non-finite pose"
            )
        if dst.exists():
            remove_bag(dst)
        os.replace(tmp, dst)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return ConvertReport(
        src=src, dst=dst, layout=seq.layout, scene=seq.scene, frames_written=len(written_ids),
        skipped_nonfinite=list(seq.skipped_frame_ids), topic_counts=counts, start_ns=stamps[0],
        end_ns=stamps[-1], bag_bytes=bag_size_bytes(dst), wall_s=time.perf_counter() - t0, notes=list(seq.notes),
    )  # fmt: skip


def _registered_depth_mm(frame: SourceFrame) -> np.ndarray:
    """``[H, W] uint16`` mm: the frame's depth registered to its colour image (colour size)."""
    from tgsformer_core.geometry.depth_registration import register_depth_to_image

    T_cd = np.eye(4) if frame.T_color_depth is None else frame.T_color_depth
    depth_m = frame.depth_mm.astype(np.float32) / 1000.0
    out = register_depth_to_image(depth_m, frame.K_depth, T_cd, frame.K_color, frame.rgb.shape[:2])
    return np.clip(np.round(out * 1000.0), 0, 65535).astype(np.uint16)


def main(argv: Seq[str] | None = None) -> int:
    """``python -m bags.convert SRC DST [--fps F] [--tf] [--overwrite] ...``; exit 0, or 2 on bad input."""
    ap = argparse.ArgumentParser(prog="python -m bags.convert", description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path, help="scene folder (posed_images / SensReader / Occ-ScanNet), a ScanNet <scene>.sens file or EmbodiedOcc global_occ_package/<scene>.pkl")
    ap.add_argument("dst", type=Path, help="bag folder to create")
    ap.add_argument("--fps", type=float, default=10.0, help="frame rate of the written timeline (default 10)")
    ap.add_argument("--start-ns", type=int, default=DEFAULT_START_NS, help="stamp of source frame 0 in ns")
    ap.add_argument("--tf", action="store_true", help="also write /tf and /tf_static")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing bag folder at DST")
    ap.add_argument("--stride", type=int, default=1, help="keep every N-th source frame")
    ap.add_argument("--max-frames", type=int, default=None, help="stop after N written frames")
    ap.add_argument("--image-frame-id", default=T.COLOR_FRAME)
    ap.add_argument("--map-frame", default=T.MAP_FRAME)
    ap.add_argument("--occscannet-root", type=Path, default=None, help="Occ-ScanNet root of an EmbodiedOcc scene")
    ap.add_argument("--compressed", choices=COLOR_FORMATS, default=None,
                    help="write colour as CompressedImage (jpeg / png) on <topic>/compressed and depth as compressedDepth")
    ap.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality 1..95 with --compressed jpeg")
    ap.add_argument("--register-depth", action="store_true",
                    help="write depth registered to the colour image (colour size and camera_info) instead of at its own size, camera_info and frame")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    try:
        report = convert_sequence(
            args.src, args.dst, fps=args.fps, start_ns=args.start_ns, with_tf=args.tf,
            image_frame_id=args.image_frame_id, map_frame=args.map_frame, progress=not args.no_progress,
            overwrite=args.overwrite, stride=args.stride, max_frames=args.max_frames,
            occscannet_root=args.occscannet_root, compressed=args.compressed, jpeg_quality=args.jpeg_quality,
            register_depth=args.register_depth,
        )  # fmt: skip
    except (BagsError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(report.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
