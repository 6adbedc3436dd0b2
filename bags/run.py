"""``tgsformer run``: the mapper pipeline straight from a bag, without DDS.

Reads the bag in log-time order, pairs each colour image with its depth (same stamp within
``slop``), camera_info and pose (SE(3) interpolation, as the node does), and feeds every frame
to the same :class:`~tgsformer_core.runtime.pipeline.MappingPipeline` the node runs, with no drops: the
result is deterministic and is what the node publishes when it keeps up. When the bag was
converted from a dataset with ground truth (``/tgsformer/meta``), the final map is scored with
the embodied protocol (global grid, voxels observed at least once).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from bags import topics as T
from bags.errors import BagError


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
    occupancy: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    """stamp_ns -> ``{centers, labels, confidences}`` of each frame's local occupancy."""

    def summary(self) -> dict[str, Any]:
        ms = np.array(self.step_ms) if self.step_ms else np.zeros(1)
        out = {
            "frames": self.frames,
            "skipped": self.skipped,
            "step_ms_p50": round(float(np.percentile(ms, 50)), 1),
            "step_ms_p95": round(float(np.percentile(ms, 95)), 1),
            "final_memory_primitives": self.memory_primitives[-1] if self.memory_primitives else 0,
            "final_memory_mb": round((self.memory_bytes[-1] if self.memory_bytes else 0) / 2**20, 3),
            "primitives_per_frame": round(float(np.mean(self.primitives_per_frame)), 1) if self.primitives_per_frame else 0.0,
        }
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


def iter_bag_frames(
    bag: Path,
    image_topic: str = T.COLOR_IMAGE,
    depth_topic: str | None = T.DEPTH_IMAGE,
    info_topic: str = T.COLOR_INFO,
    pose_topic: str = T.POSE,
    slop_ns: int = 20_000_000,
    pose_tolerance_ns: int = 100_000_000,
    skipped: dict[str, int] | None = None,
) -> Iterator[BagFrame]:
    """Synchronised frames of ``bag`` in stamp order (every image that can be paired)."""
    from msg_conversions.camera_info import intrinsics_from_msg
    from msg_conversions.errors import ConversionError
    from msg_conversions.images import depth_m_from_msg, rgb_from_msg
    from msg_conversions.poses import T_world_cam_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg
    from tgsformer_ros.pose_buffer import Lookup, PoseBuffer, nearest_within

    from bags.play import open_reader

    skipped = {} if skipped is None else skipped
    poses = PoseBuffer(max_age_ns=3_600 * 10**9, tolerance_ns=pose_tolerance_ns)
    depths: dict[int, Any] = {}
    infos: list[tuple[int, np.ndarray, tuple[int, int]]] = []
    pending: list[tuple[int, Any]] = []

    def skip(kind: str) -> None:
        skipped[kind] = skipped.get(kind, 0) + 1

    def ready(final: bool, now_ns: int) -> Iterator[BagFrame]:
        while pending and (final or pending[0][0] <= now_ns - pose_tolerance_ns):
            stamp, msg = pending.pop(0)
            if not infos:
                skip("no_camera_info")
                continue
            _, K, hw = min(infos, key=lambda it: abs(it[0] - stamp))
            depth = None
            if depth_topic:
                near = [s for s in depths if abs(s - stamp) <= slop_ns]
                if not near:
                    skip("no_depth")
                    continue
                depth = depths.pop(min(near, key=lambda s: abs(s - stamp)))
            res = poses.lookup(stamp)
            Tw = res.T_world_cam if res.status is Lookup.OK else (nearest_within(poses, stamp) if res.status is Lookup.RETRY else None)
            if Tw is None:
                skip("no_pose")
                continue
            try:
                rgb = rgb_from_msg(msg)
                dm = depth_m_from_msg(depth) if depth is not None else None
            except ConversionError:
                skip("bad_image")
                continue
            if rgb.shape[:2] != tuple(hw):
                skip("size_mismatch")
                continue
            for s in [s for s in depths if s < stamp - 10 * slop_ns]:
                del depths[s]
            yield BagFrame(stamp, rgb, K, Tw, dm)

    with open_reader(bag) as reader:
        wanted = {image_topic, info_topic, pose_topic} | ({depth_topic} if depth_topic else set())
        conns = [c for c in reader.connections if c.topic in wanted]
        present = {c.topic for c in conns}
        missing = sorted(t for t in wanted if t not in present)
        if missing:
            raise BagError(f"{bag}: topics {missing} are missing (bag has {sorted(c.topic for c in reader.connections)})")
        t_ns = 0
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == image_topic:
                pending.append((stamp_ns_from_msg(msg.header.stamp), msg))
                pending.sort(key=lambda p: p[0])
            elif conn.topic == depth_topic:
                depths[stamp_ns_from_msg(msg.header.stamp)] = msg
            elif conn.topic == info_topic:
                try:
                    K, hw = intrinsics_from_msg(msg)
                    infos.append((stamp_ns_from_msg(msg.header.stamp), K, hw))
                    del infos[:-32]
                except ConversionError:
                    skip("bad_camera_info")
            elif conn.topic == pose_topic:
                try:
                    Tw, stamp, _, _ = T_world_cam_from_msg(msg)
                    poses.add(stamp, Tw)
                except ConversionError:
                    skip("bad_pose")
            yield from ready(False, t_ns)
        yield from ready(True, t_ns)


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
    from bags.convert import frame_id_for_stamp, read_bag_meta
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
    bar = None
    if progress:
        from tqdm import tqdm

        total = len(meta["frame_ids"]) if meta and "frame_ids" in meta else None
        bar = tqdm(total=total if max_frames is None else max_frames, desc=f"run {bag.name}", unit="frame", dynamic_ncols=True)
    for fr in iter_bag_frames(bag, skipped=report.skipped, **topic_kw):
        if max_frames is not None and report.frames >= max_frames:
            break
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
    if gt is not None and observed is not None:
        from tgsformer_core.evaluation.evaluate import score_global
        from tgsformer_core.evaluation.metrics import SSCMetrics

        metrics = SSCMetrics()
        labels, grid, _ = gt
        score_global(metrics, pipeline.memory.all(), grid, labels, observed)
        report.metrics = metrics.compute()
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
    p.add_argument("--image-topic", default=T.COLOR_IMAGE)
    p.add_argument("--depth-topic", default=T.DEPTH_IMAGE)
    p.add_argument("--info-topic", default=T.COLOR_INFO)
    p.add_argument("--pose-topic", default=T.POSE)
    p.add_argument("--rerun", default=None, metavar="FILE.rrd", help="record a Rerun file of the run")
    p.add_argument("--save-map", default=None, metavar="FILE.safetensors", help="write the final Gaussian memory")
    p.add_argument("--json", default=None, help="write the summary as JSON here")
    p.add_argument("--threads", type=int, default=0, help="torch / OpenMP threads (0 = OMP_NUM_THREADS, else 1: fastest beside a busy process; see README)")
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
        report = run_bag(
            args.bag, pipeline=pipeline, max_frames=args.max_frames, visualizer=viz, progress=args.progress,
            image_topic=args.image_topic, depth_topic=args.depth_topic or None, info_topic=args.info_topic, pose_topic=args.pose_topic,
        )  # fmt: skip
    except (BagError, FileNotFoundError, ValueError) as e:
        print(f"tgsformer run: {e}", file=sys.stderr)
        return 2
    finally:
        if viz is not None:
            viz.close()
    if args.save_map:
        pipeline.save_map(args.save_map)
    summary = report.summary()
    summary.update(thread_settings())
    if report.metrics is not None:
        print(format_table(report.metrics, "embodied protocol (final map)"))
    print(json.dumps(summary, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
