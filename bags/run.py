"""``tgsformer run``: the mapper pipeline straight from a bag, without DDS.

Works on any rosbag2 bag with a colour image, its camera_info and a pose: topic names come from
the flags or are detected by message type (``detect_topics``); colour is ``sensor_msgs/Image``
(rgb8 / bgr8 / rgba8 / bgra8 / mono8) or ``CompressedImage`` (JPEG / PNG), depth ``Image``
(16UC1 / 32FC1) or ``compressedDepth``; poses PoseStamped, PoseWithCovarianceStamped, Odometry
or TransformStamped. Reads the bag in log-time order and pairs each colour image with its depth,
camera_info and pose (SE(3) interpolation) through the node's own
:class:`~tgsformer_core.runtime.frame_sync.FrameSync` (the bag's log time as its clock, every
frame in order: ``policy="all"``), then feeds every frame to the same
:class:`~tgsformer_core.runtime.pipeline.MappingPipeline` the node runs: the result is
deterministic and is what the node publishes when it keeps up, and what cannot be paired is
counted under the node's names (``dropped_no_pose``, ...). Depth with its own camera_info
(``depth_camera_info``, the depth topic's sibling) or in its own frame is registered to the colour
image as the node does (``depth_registration: auto``), with ``T_color_depth`` from the bag's
``/tf_static`` and ``/tf``; ``registered_depth`` counts those frames. When the bag was
converted from a dataset with ground truth (``/tgsformer/meta``), the final map is scored with
the embodied protocol (global grid, voxels observed at least once); otherwise the summary says
``"ground_truth": "no ground truth in this bag"`` and nothing is scored.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bags import topics as T
from bags.bagio import frame_id_for_stamp, open_reader, read_bag_meta
from bags.errors import BagError

AUTO = "auto"
"""Topic argument value meaning "detect it by message type" (``detect_topics``)."""

NO_GROUND_TRUTH = "no ground truth in this bag"

LEGACY_SKIP_NAMES = {
    "dropped_no_camera_info": "no_camera_info",
    "dropped_no_depth": "no_depth",
    "dropped_no_pose": "no_pose",
    "bad_image_data": "bad_image",
    "dropped_size_mismatch": "size_mismatch",
}
"""The node's outcome names (what ``skipped`` counts since FrameSync decides) -> the names
``tgsformer run`` printed before, still published under ``skipped_legacy``."""

_IMAGE_TYPES = (T.IMAGE_TYPE, T.COMPRESSED_IMAGE_TYPE)
if TYPE_CHECKING:
    from tgsformer_core.runtime.frame_sync import FrameSyncConfig


@dataclass
class RunReport:
    """What ``run_bag`` did."""

    frames: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    step_ms: list[float] = field(default_factory=list)
    primitives_per_frame: list[int] = field(default_factory=list)
    memory_primitives: list[int] = field(default_factory=list)
    memory_bytes: list[int] = field(default_factory=list)
    metrics: dict[str, Any] | None = None
    ground_truth: str = NO_GROUND_TRUTH
    """What the map was scored against (the meta's ``gt`` kind), or why it was not."""
    topics: dict[str, str | None] = field(default_factory=dict)
    """The topics read: image, depth (None: not used), camera_info, pose."""
    registered_depth: int = 0
    """Frames whose depth was registered to the colour image (own camera_info or frame)."""
    time_jump_resets: int = 0
    """Map resets because the stamps jumped back (a looped bag), as the node does."""
    occupancy: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    """stamp_ns -> ``{centers, labels, confidences}`` of each frame's local occupancy."""

    def summary(self) -> dict[str, Any]:
        ms = np.array(self.step_ms) if self.step_ms else np.zeros(1)
        out = {
            "frames": self.frames,
            "skipped": self.skipped,
            # the 0.1 names of the same counts, for scripts written against them (docs/robot_guide.md: deprecated)
            "skipped_legacy": {old: self.skipped[new] for new, old in LEGACY_SKIP_NAMES.items() if new in self.skipped},
            "step_ms_p50": round(float(np.percentile(ms, 50)), 1),
            "step_ms_p95": round(float(np.percentile(ms, 95)), 1),
            "final_memory_primitives": self.memory_primitives[-1] if self.memory_primitives else 0,
            "final_memory_mb": round((self.memory_bytes[-1] if self.memory_bytes else 0) / 2**20, 3),
            "primitives_per_frame": round(float(np.mean(self.primitives_per_frame)), 1) if self.primitives_per_frame else 0.0,
            "topics": dict(self.topics),
            "ground_truth": self.ground_truth,
        }
        if self.time_jump_resets:
            out["time_jump_resets"] = self.time_jump_resets
        out["registered_depth"] = self.registered_depth
        if self.metrics is not None:
            out["iou"] = round(100 * self.metrics["iou"], 2)
            out["miou"] = round(100 * self.metrics["miou"], 2)
        return out


@dataclass
class BagFrame:
    """One synchronised frame read from a bag."""

    stamp_ns: int
    rgb: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    depth_m: np.ndarray | None
    reset_map: bool = False
    """The stamp jumped back by more than ``time_jump_back_s`` (a looped bag): reset the map first."""


def offline_sync_config(needs_depth: bool, slop_ns: int = 20_000_000, pose_tolerance_ns: int = 100_000_000) -> FrameSyncConfig:
    """The node's default sync policy as ``tgsformer run`` applies it: every frame in order
    (``policy="all"``, a queue no bag fills), the bag's log time as both clocks."""
    from tgsformer_core.runtime.frame_sync import FrameSyncConfig

    return FrameSyncConfig(policy="all", queue_size=100_000, sync_slop_s=slop_ns / 1e9, pose_tolerance_s=pose_tolerance_ns / 1e9, pose_buffer_s=3_600.0, needs_depth=needs_depth)


def _is_depth_topic(topic: str) -> bool:
    return "depth" in topic.lower()


def _pick(kind: str, flag: str, candidates: list[tuple[str, str]], preferred: tuple[str, ...]) -> str:
    """One topic of ``candidates`` ((topic, msgtype)): a preferred name, else the only one (raw Image first)."""
    names = [t for t, _ in candidates]
    for name in preferred:
        if name in names:
            return name
    if len(names) == 1:
        return names[0]
    raw = [t for t, ty in candidates if ty == T.IMAGE_TYPE]
    if len(raw) == 1:
        return raw[0]
    if not names:
        raise BagError(f"no {kind} topic in the bag; name one with {flag}")
    raise BagError(f"several {kind} topics in the bag: {sorted(names)}; choose one with {flag}")


def detect_topics(
    connections: list[tuple[str, str]],  # (topic, msgtype) of every connection in the bag
    image_topic: str = AUTO,
    depth_topic: str | None = AUTO,
    info_topic: str = AUTO,
    pose_topic: str = AUTO,
) -> dict[str, str | None]:
    """The ``image``, ``depth``, ``camera_info`` and ``pose`` topics to read (``AUTO`` = by type).

    - image: ``sensor_msgs/Image`` or ``CompressedImage`` without "depth" in its name;
      ``/camera/color/image_raw`` (then its ``/compressed``) first, else the only one, else the
      only raw Image.
    - depth: the same, with "depth" in its name (``compressedDepth`` included); None (no depth)
      when the bag has none. ``depth_topic=None`` reads no depth.
    - camera_info: the image's sibling ``camera_info`` (``/a/b/image_raw[/compressed]`` ->
      ``/a/b/camera_info``), else the only CameraInfo without "depth" in its name.
    - depth_camera_info: the depth topic's sibling ``camera_info``, else the only CameraInfo with
      "depth" in its name, else None (depth taken as registered).
    - pose: a PoseStamped / PoseWithCovarianceStamped / Odometry / TransformStamped topic,
      ``/camera/pose`` first, else the only one.

    ``BagError`` names the candidates and the flag when the choice is ambiguous or missing.
    """
    types = dict(connections)
    images = [(t, ty) for t, ty in connections if ty in _IMAGE_TYPES]
    out: dict[str, str | None] = {}
    if image_topic == AUTO:
        image_topic = _pick("colour image", "--image-topic", [c for c in images if not _is_depth_topic(c[0])],
                            (T.COLOR_IMAGE, T.COLOR_IMAGE_COMPRESSED))  # fmt: skip
    out["image"] = image_topic
    if depth_topic == AUTO:
        depth = [c for c in images if _is_depth_topic(c[0])]
        depth_topic = _pick("depth image", "--depth-topic", depth, (T.DEPTH_IMAGE, T.DEPTH_IMAGE_COMPRESSED)) if depth else None
    out["depth"] = depth_topic
    if info_topic == AUTO:
        base = image_topic.removesuffix("/compressed")
        sibling = base.rsplit("/", 1)[0] + "/camera_info"
        infos = [(t, ty) for t, ty in connections if ty == T.CAMERA_INFO_TYPE and not _is_depth_topic(t)]
        info_topic = sibling if types.get(sibling) == T.CAMERA_INFO_TYPE else _pick("camera_info", "--info-topic", infos, (T.COLOR_INFO,))
    out["camera_info"] = info_topic
    depth_infos = [t for t, ty in connections if ty == T.CAMERA_INFO_TYPE and _is_depth_topic(t)]
    depth_info = None
    if depth_topic:
        sibling = depth_topic.removesuffix("/compressedDepth").rsplit("/", 1)[0] + "/camera_info"
        depth_info = sibling if types.get(sibling) == T.CAMERA_INFO_TYPE else (depth_infos[0] if len(depth_infos) == 1 else None)
    out["depth_camera_info"] = depth_info
    if pose_topic == AUTO:
        poses = [(t, ty) for t, ty in connections if ty in T.POSE_TYPES]
        pose_topic = _pick("pose", "--pose-topic", poses, (T.POSE,))
    out["pose"] = pose_topic
    return out


def iter_bag_frames(
    bag: Path,
    image_topic: str = AUTO,
    depth_topic: str | None = AUTO,
    info_topic: str = AUTO,
    pose_topic: str = AUTO,
    slop_ns: int = 20_000_000,
    pose_tolerance_ns: int = 100_000_000,
    skipped: dict[str, int] | None = None,
    topics_used: dict[str, str | None] | None = None,
    sync_config: FrameSyncConfig | None = None,
    register_hw: tuple[int, int] | None = None,
) -> Iterator[BagFrame]:
    """Synchronised frames of ``bag`` in stamp order, decided by the node's
    :class:`~tgsformer_core.runtime.frame_sync.FrameSync` (``sync_config``, default
    :func:`offline_sync_config`) with the bag's log time as its clock; what it drops or skips is
    counted in ``skipped`` under the node's names (``dropped_no_pose``, ...).

    Topics as in ``detect_topics``; the ones chosen are written into ``topics_used``.
    Compressed colour / depth is decoded on arrival (FrameSync checks sizes, which a
    CompressedImage does not carry), raw images when their frame is ready. Depth that needs
    registering is registered into the colour view at ``register_hw`` (default: the colour size;
    ``run_bag``: the model's input size) and counted in ``skipped["registered_depth"]``.
    """
    from msg_conversions.camera_info import depth_camera_from_msg, intrinsics_from_msg
    from msg_conversions.compressed import depth_m_from_compressed_depth_msg, rgb_from_compressed_msg
    from msg_conversions.errors import ConversionError
    from msg_conversions.images import depth_m_from_msg, rgb_from_msg
    from msg_conversions.poses import T_world_cam_from_msg, interpolate_pose
    from msg_conversions.stamps import stamp_ns_from_msg
    from tgsformer_core.runtime.frame_sync import FrameSync, Kind
    from tgsformer_core.runtime.tf_tree import TransformTree

    skipped = {} if skipped is None else skipped
    tf_tree = TransformTree(3_600 * 10**9, interpolate=interpolate_pose)  # the bag's TF, for T_color_depth
    sync = FrameSync(
        sync_config or offline_sync_config(bool(depth_topic), slop_ns, pose_tolerance_ns), interpolate=interpolate_pose, depth_transform=tf_tree.lookup
    )
    compressed_rgb = compressed_depth = False

    def skip(kind: str) -> None:
        skipped[kind] = skipped.get(kind, 0) + 1

    def payload_and_hw(msg: Any, decode: Callable[[Any], np.ndarray] | None, bad: str) -> tuple[Any, tuple[int, int]] | None:
        """``(payload, (H, W))`` for FrameSync: a raw Image as it is, a compressed one decoded now
        (its size is only known after decoding); None (counted as ``bad``) when it does not decode."""
        if decode is None:
            return msg, (getattr(msg, "height", 0), getattr(msg, "width", 0))
        try:
            arr = decode(msg)
        except ConversionError:
            skip(bad)
            return None
        return arr, arr.shape[:2]

    def ready(now_ns: int, final: bool) -> Iterator[BagFrame]:
        while True:  # until the head waits (or, when final, the queue is empty)
            decisions = sync.poll(now_ns, now_ns, final=final)
            for d in decisions:
                if d.kind in (Kind.DROP, Kind.SKIP):
                    skip(d.reason.value)
            if not decisions or decisions[-1].kind is not Kind.READY:
                return
            fr = decisions[-1].frame
            try:
                rgb = fr.image if compressed_rgb else rgb_from_msg(fr.image)
                if fr.depth is None:
                    dm = None
                else:
                    dm = fr.depth if compressed_depth else depth_m_from_msg(fr.depth)
            except ConversionError:
                skip("bad_image_data")
                continue
            if dm is not None and fr.needs_registration:
                dm = fr.register_depth(dm, register_hw or fr.image_hw)
                skip("registered_depth")
            sync.mapped(fr)
            yield BagFrame(fr.stamp_ns, rgb, fr.K, fr.T_world_cam, dm, reset_map=fr.reset_map)

    with open_reader(bag) as reader:
        try:
            chosen = detect_topics([(c.topic, c.msgtype) for c in reader.connections], image_topic, depth_topic or None,
                                   info_topic, pose_topic)  # fmt: skip
        except BagError as err:
            raise BagError(f"{bag}: {err}") from err
        image_topic, depth_topic, info_topic, pose_topic = (chosen[k] for k in ("image", "depth", "camera_info", "pose"))
        depth_info_topic = chosen["depth_camera_info"]
        if topics_used is not None:
            topics_used.update(chosen)
        wanted = {image_topic, info_topic, pose_topic} | ({depth_topic} if depth_topic else set())
        tf_topics = {c.topic for c in reader.connections if c.msgtype == T.TF_TYPE and c.topic in (T.TF, T.TF_STATIC)} if depth_topic else set()
        extra = ({depth_info_topic} if depth_info_topic else set()) | tf_topics
        conns = [c for c in reader.connections if c.topic in wanted | extra]
        present = {c.topic for c in conns}
        missing = sorted(t for t in wanted if t not in present)
        if missing:
            raise BagError(f"{bag}: topics {missing} are missing (bag has {sorted(c.topic for c in reader.connections)})")
        for c in conns:
            if c.topic == image_topic and c.msgtype == T.COMPRESSED_IMAGE_TYPE:
                compressed_rgb = True
            elif c.topic == depth_topic and c.msgtype == T.COMPRESSED_IMAGE_TYPE:
                compressed_depth = True
        t_ns = 0
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == image_topic:
                got = payload_and_hw(msg, rgb_from_compressed_msg if compressed_rgb else None, "bad_image_data")
                if got is None:
                    continue
                for d in sync.add_image(stamp_ns_from_msg(msg.header.stamp), *got, t_ns, frame_id=msg.header.frame_id):
                    skip(d.reason.value)
            elif conn.topic == depth_topic:
                got = payload_and_hw(msg, depth_m_from_compressed_depth_msg if compressed_depth else None, "bad_depth_data")
                if got is None:
                    continue
                sync.add_depth(stamp_ns_from_msg(msg.header.stamp), *got, frame_id=msg.header.frame_id)
            elif conn.topic == depth_info_topic:
                try:
                    K, hw, dist, _ = depth_camera_from_msg(msg)
                    sync.add_depth_camera_info(stamp_ns_from_msg(msg.header.stamp), K, hw, dist)
                except ConversionError:
                    skip("bad_depth_camera_info")
            elif conn.topic in tf_topics:
                for tr in msg.transforms:
                    try:
                        Tpc, stamp, parent, child = T_world_cam_from_msg(tr)
                        tf_tree.set_transform(parent, child, Tpc, stamp, static=conn.topic == T.TF_STATIC)
                    except (ConversionError, ValueError):
                        skip("bad_tf")
            elif conn.topic == info_topic:
                try:
                    K, hw = intrinsics_from_msg(msg)
                    sync.add_camera_info(stamp_ns_from_msg(msg.header.stamp), K, hw)
                except ConversionError:
                    skip("bad_camera_info")
            elif conn.topic == pose_topic:
                try:
                    Tw, stamp, _, _ = T_world_cam_from_msg(msg)
                    sync.add_pose(stamp, Tw)
                except ConversionError:
                    skip("bad_pose")
            yield from ready(t_ns, False)
        yield from ready(t_ns, True)


def load_ground_truth(meta: dict[str, Any] | None):
    """``(global_labels [X,Y,Z], VoxelGrid, masks_by_frame_id)`` of an EmbodiedOcc-format source, or None."""
    if not meta or not meta.get("gt") or meta["gt"].get("kind") != "embodiedocc_global":
        return None
    from tgsformer_core.data.embodied import load_global_package

    return load_global_package(Path(meta["gt"]["global_pkl"]), frames_dir=meta["gt"].get("frames_dir"))


def run_bag(
    bag: str | Path,
    pipeline=None,
    checkpoint: str | None = None,
    device: str = "cpu",
    max_frames: int | None = None,
    visualizer=None,
    progress: bool = True,
    on_frame: Callable[[Any], None] | None = None,
    keep_occupancy: bool = False,
    **topic_kw: Any,
) -> RunReport:
    """Run the pipeline over every frame of ``bag``; score the final map when ground truth exists."""
    from tgsformer_core.runtime.pipeline import MappingPipeline

    bag = Path(bag)
    if pipeline is None:
        pipeline = MappingPipeline.from_checkpoint(checkpoint, device=device)
    if not pipeline.needs_depth and "depth_topic" not in topic_kw:
        topic_kw["depth_topic"] = None
    meta = read_bag_meta(bag)
    report = RunReport()
    observed = None
    gt = load_ground_truth(meta)
    if gt is not None:
        report.ground_truth = str(meta["gt"]["kind"])
    bar = None
    if progress:
        from tqdm import tqdm

        total = len(meta["frame_ids"]) if meta and "frame_ids" in meta else None
        bar = tqdm(total=total if max_frames is None else max_frames, desc=f"run {bag.name}", unit="frame", dynamic_ncols=True)
    topic_kw.setdefault("register_hw", tuple(pipeline.image_hw))
    for fr in iter_bag_frames(bag, skipped=report.skipped, topics_used=report.topics, **topic_kw):
        if max_frames is not None and report.frames >= max_frames:
            break
        if fr.reset_map:
            pipeline.reset()
            report.time_jump_resets += 1
        t0 = time.perf_counter()
        frame = pipeline.make_frame(fr.rgb, fr.K, fr.T_world_cam, fr.depth_m, fr.stamp_ns)
        res = pipeline.process(frame)
        report.step_ms.append((time.perf_counter() - t0) * 1e3)
        report.frames += 1
        report.primitives_per_frame.append(res.n_fused)
        report.memory_primitives.append(res.memory_primitives)
        report.memory_bytes.append(res.memory_bytes)
        if keep_occupancy:
            report.occupancy[fr.stamp_ns] = {"centers": res.centers, "labels": res.labels, "confidences": res.confidences}
        if gt is not None:
            fid = frame_id_for_stamp(meta, fr.stamp_ns)
            m = gt[2].get(fid) if fid is not None else None
            if m is not None:
                observed = m.clone() if observed is None else observed | m
        if visualizer is not None:
            visualizer.log_frame(res.frame_index, fr.stamp_ns, fr.rgb, fr.depth_m, fr.K, fr.T_world_cam)
            visualizer.log_local_occupancy(res.centers, res.labels)
            visualizer.log_scalars(step_ms=report.step_ms[-1], primitives=res.n_fused, memory_primitives=res.memory_primitives, memory_mb=res.memory_bytes / 2**20)
        if on_frame is not None:
            on_frame(res)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(mem=res.memory_primitives, ms=f"{report.step_ms[-1]:.0f}")
    if bar is not None:
        bar.close()
    report.registered_depth = report.skipped.pop("registered_depth", 0)
    if gt is not None and observed is not None:
        from tgsformer_core.evaluation.evaluate import score_global
        from tgsformer_core.evaluation.metrics import SSCMetrics

        metrics = SSCMetrics()
        labels, grid, _ = gt
        score_global(metrics, pipeline.memory.all(), grid, labels, observed)
        report.metrics = metrics.compute()
    elif gt is not None:
        report.ground_truth = f"{report.ground_truth}: no frame of the run matched it, not scored"
    if visualizer is not None:
        c, lab, _, _ = pipeline.global_map()
        visualizer.log_global_map(c, lab)
    return report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tgsformer run", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", help="rosbag2 bag folder (MCAP), e.g. from 'tgsformer convert'")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the shipped tiny model)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--image-topic", default=AUTO, help="colour Image / CompressedImage topic (default: detected by type)")
    p.add_argument("--depth-topic", default=AUTO, help="depth Image / compressedDepth topic; '' for none (default: detected)")
    p.add_argument("--info-topic", default=AUTO, help="camera_info of the image (default: its sibling camera_info)")
    p.add_argument("--pose-topic", default=AUTO, help="PoseStamped / PoseWithCovarianceStamped / Odometry / TransformStamped topic")
    p.add_argument("--rerun", default=None, metavar="FILE.rrd", help="record a Rerun file of the run")
    p.add_argument("--save-map", default=None, metavar="FILE.safetensors", help="write the final Gaussian memory")
    p.add_argument("--json", default=None, help="write the summary as JSON here")
    p.add_argument("--objects", default=None, metavar="FILE.json", help="write the objects of the final map here (as 'tgsformer objects --json'; also logged to --rerun)")
    p.add_argument("--threads", type=int, default=0, help="torch / OpenMP threads (0 = OMP_NUM_THREADS, else 1: fastest beside a busy process; see docs/benchmarks.md)")
    p.add_argument(
        "--floor-z", type=float, default=0.0, metavar="M",
        help="z of the floor in the bag's world frame (the node's floor_z_m; heights for a model with geometric input); with the floor estimate, only until it exists",
    )  # fmt: skip
    p.add_argument("--no-estimate-floor", dest="estimate_floor", action="store_false", help="use --floor-z throughout instead of the floor estimated from the depth frames (the node's estimate_floor)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p


def main(argv: list[str] | None = None) -> int:
    from tgsformer_core.runtime.threads import configure_threads, prepare_openmp, thread_settings

    prepare_openmp()  # before torch is imported: idle OpenMP threads sleep instead of spinning
    from tgsformer_core.evaluation.metrics import format_table

    args = build_parser().parse_args(argv)
    try:
        configure_threads(args.threads)
    except ValueError as e:
        print(f"tgsformer run: {e}", file=sys.stderr)
        return 2
    viz = None
    if args.rerun:
        from tgsformer_core.viz import RerunVisualizer

        viz = RerunVisualizer(app_id="tgsformer_run", sink="save", path=args.rerun)
    try:
        from tgsformer_core.runtime.pipeline import MappingPipeline

        pipeline = MappingPipeline.from_checkpoint(args.checkpoint, device=args.device)
        pipeline.floor_z_m = args.floor_z
        pipeline.configure_floor_estimation(args.estimate_floor)
        report = run_bag(
            args.bag, pipeline=pipeline, max_frames=args.max_frames, visualizer=viz, progress=args.progress,
            image_topic=args.image_topic, depth_topic=args.depth_topic or None, info_topic=args.info_topic, pose_topic=args.pose_topic,
        )  # fmt: skip
        objs = None
        if args.objects:
            from tgsformer_core.mapping.objects import objects_json

            objs = pipeline.map_objects()
            Path(args.objects).write_text(objects_json(objs))
            if viz is not None:
                viz.log_objects(objs)
    except (BagError, FileNotFoundError, ValueError) as e:
        print(f"tgsformer run: {e}", file=sys.stderr)
        return 2
    finally:
        if viz is not None:
            viz.close()
    if args.save_map:
        pipeline.save_map(args.save_map)
    summary = report.summary()
    if objs is not None:
        summary["objects"] = len(objs)
    summary["floor_z_m"], summary["floor_source"] = round(pipeline.floor_z_m, 3), pipeline.floor_source
    summary.update(thread_settings())
    if report.metrics is not None:
        print(format_table(report.metrics, "embodied protocol (final map)"))
    else:
        print(f"tgsformer run: {report.ground_truth}; the map is not scored")
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
