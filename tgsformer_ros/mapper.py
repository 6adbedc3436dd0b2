"""The TGSFormer mapper node: posed RGB(-D) frames in, semantic occupancy out.

Inputs (relative names, remap them): ``image`` (sensor_msgs/Image), ``depth`` (sensor_msgs/Image,
registered to ``image``; needed by the ``tiny`` preset), ``camera_info`` (of ``image``) and
``pose`` (``pose_type``: PoseStamped | PoseWithCovarianceStamped | Odometry | TransformStamped,
camera optical frame -> ``map_frame``).

Outputs (all in ``map_frame``, stamped with the input stamp): ``~/occupancy`` (PointCloud2, the
frame's local grid, occupied voxels), ``~/map`` and ``~/map_markers`` (latched: reliable +
transient_local, every ``map_publish_period_s``), ``~/gaussians`` (optional), diagnostics.
Services: ``~/reset`` and ``~/save_map`` (std_srvs/Trigger).

Threading: subscription callbacks only validate and queue (bounded, oldest dropped); one worker
thread runs the model. An image whose pose / depth / camera_info has not arrived yet waits
("retry later") up to ``pose_wait_s``; stale, over-rate or unmatched images are dropped; every
outcome is counted and each kind of problem is logged once.

Run: ``ros2 run tgsformer_ros mapper --ros-args -r image:=/camera/color/image_raw ...`` or
``python -m tgsformer_ros.mapper --ros-args ...``.
"""

from __future__ import annotations

import collections
import dataclasses
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_conversions.camera_info import intrinsics_from_msg
from msg_conversions.errors import ConversionError
from msg_conversions.images import bytes_per_pixel, depth_m_from_msg, rgb_from_msg
from msg_conversions.markers import marker_array_from_gaussians, marker_array_from_occupancy
from msg_conversions.pointcloud import msg_from_occupancy
from msg_conversions.poses import T_world_cam_from_msg
from msg_conversions.stamps import stamp_ns_from_msg, stamp_from_ns

from .params import MapperConfig, check_value
from .pose_buffer import Lookup, PoseBuffer, nearest_within

POSE_MSG_TYPES = {
    "PoseStamped": PoseStamped,
    "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
    "Odometry": Odometry,
    "TransformStamped": TransformStamped,
}

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


@dataclass
class _Pending:
    stamp_ns: int
    msg: Image
    received_wall: float
    first_try_wall: float | None = None
    retried: bool = False


class MapperNode(Node):
    """See the module docstring. ``pipeline`` may be injected (tests); otherwise it is loaded
    from the ``checkpoint`` / ``preset`` parameters."""

    def __init__(self, node_name: str = "mapper", pipeline=None, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.cfg = self._declare_parameters()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        if pipeline is None:
            from tgsformer_core.runtime.pipeline import MappingPipeline
            from tgsformer_core.runtime.threads import configure_threads

            configure_threads(self.cfg.threads)

            pipeline = MappingPipeline.from_checkpoint(self.cfg.checkpoint or None, device=self.cfg.device, preset=self.cfg.preset, min_confidence=self.cfg.min_confidence, keep_gaussians=self.cfg.publish_gaussians)
        self.pipeline = pipeline
        self._model_lock = threading.Lock()
        if self.cfg.load_map_on_start and self.cfg.map_path:
            self._load_map_at_start()

        # ---- state shared between callbacks and the worker (guarded by _cond)
        self._cond = threading.Condition()
        self._images: collections.deque[_Pending] = collections.deque()
        self._depths: collections.deque[tuple[int, Image]] = collections.deque(maxlen=32)
        self._infos: collections.deque[tuple[int, np.ndarray, tuple[int, int]]] = collections.deque(maxlen=32)
        self._poses = PoseBuffer(int(self.cfg.pose_buffer_s * 1e9), int(self.cfg.pose_tolerance_s * 1e9))
        self._newest_image_ns: int | None = None
        self._last_processed_ns: int | None = None
        self._stop = False
        self._reset_requested = False

        # ---- statistics
        self._stats_lock = threading.Lock()
        self.counts: collections.Counter[str] = collections.Counter()
        self._logged_kinds: set[str] = set()
        self._latency_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._worker_ms: collections.deque[float] = collections.deque(maxlen=500)
        self._last_map_wall = 0.0
        self.max_queue_seen = 0

        # ---- I/O
        sensor_qos = qos_profile_sensor_data if self.cfg.sensor_qos == "sensor_data" else RELIABLE_10
        self.create_subscription(Image, "image", self._on_image, sensor_qos)
        self.create_subscription(Image, "depth", self._on_depth, sensor_qos)
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, sensor_qos)
        self.create_subscription(POSE_MSG_TYPES[self.cfg.pose_type], "pose", self._on_pose, sensor_qos)
        self.pub_occupancy = self.create_publisher(PointCloud2, "~/occupancy", RELIABLE_10)
        self.pub_map = self.create_publisher(PointCloud2, "~/map", LATCHED)
        self.pub_map_markers = self.create_publisher(MarkerArray, "~/map_markers", LATCHED)
        self.pub_gaussians = self.create_publisher(MarkerArray, "~/gaussians", RELIABLE_10) if self.cfg.publish_gaussians else None
        self.pub_diag = self.create_publisher(DiagnosticArray, self.cfg.diagnostics_topic, RELIABLE_10)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/save_map", self._on_save_map)
        # wall-clock timer: with use_sim_time a ROS-time timer would stop with the bag's /clock
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))

        self.viz = None
        if self.cfg.rerun:
            self.viz = self._make_visualizer(self.cfg.rerun)

        self._worker = threading.Thread(target=self._worker_loop, name="tgsformer-worker", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"mapper ready: preset image {self.pipeline.image_hw[1]}x{self.pipeline.image_hw[0]}, depth {'required' if self.pipeline.needs_depth else 'optional'}, "
            f"pose_type {self.cfg.pose_type}, map_frame '{self.cfg.map_frame}', inputs {self.resolve_topic_name('image')}, {self.resolve_topic_name('depth')}, "
            f"{self.resolve_topic_name('camera_info')}, {self.resolve_topic_name('pose')}"
        )

    # ------------------------------------------------------------------ parameters

    def _declare_parameters(self) -> MapperConfig:
        values = {}
        for f in MapperConfig.fields_meta():
            desc = ParameterDescriptor(description=f.metadata["help"], read_only=bool(f.metadata.get("read_only")))
            values[f.name] = self.declare_parameter(f.name, f.default, desc).value
        cfg = MapperConfig(**{k: (float(v) if isinstance(MapperConfig.__dataclass_fields__[k].default, float) and isinstance(v, int) else v) for k, v in values.items()})
        try:
            cfg.validate()
        except ValueError as e:
            raise SystemExit(f"mapper: invalid {e}") from e
        return cfg

    def _on_set_parameters(self, params) -> SetParametersResult:
        updates = {}
        for p in params:
            if p.name in ("use_sim_time",):
                continue
            field = MapperConfig.__dataclass_fields__.get(p.name)
            if field is None:
                continue
            if field.metadata.get("read_only"):
                return SetParametersResult(successful=False, reason=f"{p.name} is read-only: restart the node to change it")
            err = check_value(p.name, p.value)
            if err:
                return SetParametersResult(successful=False, reason=f"{p.name}: {err}")
            updates[p.name] = float(p.value) if isinstance(field.default, float) else p.value
        if updates:
            self.cfg = dataclasses.replace(self.cfg, **updates)
            if "min_confidence" in updates:
                self.pipeline.min_confidence = self.cfg.min_confidence
            if "pose_tolerance_s" in updates:
                self._poses.tolerance_ns = int(self.cfg.pose_tolerance_s * 1e9)
            if "pose_buffer_s" in updates:
                self._poses.max_age_ns = int(self.cfg.pose_buffer_s * 1e9)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ bookkeeping

    def _count(self, kind: str, message: str | None = None, error: bool = False) -> None:
        """Count an outcome; log the first occurrence of each problem kind."""
        with self._stats_lock:
            self.counts[kind] += 1
            first = kind not in self._logged_kinds
            if first and message:
                self._logged_kinds.add(kind)
        if first and message:
            (self.get_logger().error if error else self.get_logger().warning)(f"{message} (counted as '{kind}'; logged once)")

    # ------------------------------------------------------------------ callbacks: validate + queue

    def _on_image(self, msg: Image) -> None:
        try:
            bpp = bytes_per_pixel(msg.encoding)
        except ConversionError as e:
            self._count("bad_image_encoding", f"image dropped: {e}")
            return
        if msg.height == 0 or msg.width == 0 or msg.step < msg.width * bpp or len(msg.data) < msg.step * msg.height:
            self._count("bad_image_data", f"image dropped: {msg.width}x{msg.height} {msg.encoding} with step {msg.step} needs {msg.step * msg.height} bytes, got {len(msg.data)}")
            return
        stamp = stamp_ns_from_msg(msg.header.stamp)
        with self._cond:
            self._images.append(_Pending(stamp, msg, time.monotonic()))
            self.counts["received"] += 1
            if self._newest_image_ns is None or stamp > self._newest_image_ns:
                self._newest_image_ns = stamp
            while len(self._images) > self.cfg.queue_size:
                self._images.popleft()
                self._count("dropped_queue_full", f"input queue full ({self.cfg.queue_size}): the worker is slower than the image rate; oldest images are dropped")
            self.max_queue_seen = max(self.max_queue_seen, len(self._images))
            self._cond.notify()

    def _on_depth(self, msg: Image) -> None:
        if msg.encoding not in ("16UC1", "32FC1", "mono16"):
            self._count("bad_depth_encoding", f"depth dropped: encoding {msg.encoding!r}, expected 16UC1 (mm) or 32FC1 (m)")
            return
        with self._cond:
            self._depths.append((stamp_ns_from_msg(msg.header.stamp), msg))
            self._cond.notify()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            K, hw = intrinsics_from_msg(msg)
        except ConversionError as e:
            self._count("bad_camera_info", f"camera_info dropped: {e}")
            return
        with self._cond:
            self._infos.append((stamp_ns_from_msg(msg.header.stamp), K, hw))
            self._cond.notify()

    def _on_pose(self, msg) -> None:
        try:
            T, stamp, frame_id, _ = T_world_cam_from_msg(msg)
        except ConversionError as e:
            self._count("bad_pose", f"pose dropped: {e}")
            return
        if frame_id and frame_id.lstrip("/") != self.cfg.map_frame.lstrip("/"):
            self._count("pose_frame_mismatch", f"pose in frame '{frame_id}' but map_frame is '{self.cfg.map_frame}': using it as '{self.cfg.map_frame}' (no tf available)")
        newest = self._poses.newest_ns
        if newest is not None and stamp < newest - int(self.cfg.time_jump_back_s * 1e9):
            self._poses.clear()
        self._poses.add(stamp, T)
        with self._cond:
            self._cond.notify()

    # ------------------------------------------------------------------ services

    def _on_reset(self, request, response):
        with self._model_lock:
            self.pipeline.reset()
            self._last_processed_ns = None
        self._count("resets")
        self._publish_map(force_empty=True)
        response.success = True
        response.message = "map cleared"
        self.get_logger().info("map reset by service call")
        return response

    def _on_save_map(self, request, response):
        path = self.cfg.map_path
        if not path:
            response.success, response.message = False, "parameter map_path is empty: set it (ros2 param set <node> map_path /path/map.safetensors)"
            return response
        try:
            with self._model_lock:
                self.pipeline.save_map(path)
                n = len(self.pipeline.memory)
            response.success, response.message = True, f"saved {n} primitives to {path}"
        except Exception as e:  # the node must survive a bad path / full disk
            response.success, response.message = False, f"could not save map to {path}: {e}"
        return response

    def _load_map_at_start(self) -> None:
        from pathlib import Path

        p = Path(self.cfg.map_path)
        if not p.exists():
            self.get_logger().warning(f"load_map_on_start: {p} does not exist; starting with an empty map")
            return
        try:
            self.pipeline.load_map(p)
            self.get_logger().info(f"loaded map {p} ({len(self.pipeline.memory)} primitives)")
        except Exception as e:
            self.get_logger().error(f"could not load map {p}: {e}; starting with an empty map (the file is left untouched)")

    # ------------------------------------------------------------------ worker

    def _match(self, buf, stamp_ns: int):
        best, best_dt = None, None
        for item in buf:
            dt = abs(item[0] - stamp_ns)
            if best_dt is None or dt < best_dt:
                best, best_dt = item, dt
        if best is None or best_dt > int(self.cfg.sync_slop_s * 1e9):
            return None
        return best

    def _next_ready(self) -> tuple[_Pending, np.ndarray, tuple, Image | None] | None:
        """Pop the head image if it can be processed now; drop it if it never can. ``None`` =
        nothing ready (caller waits)."""
        while self._images:
            item = self._images[0]
            now = time.monotonic()
            if item.first_try_wall is None:
                item.first_try_wall = now
            waited = now - item.first_try_wall
            timed_out = waited >= self.cfg.pose_wait_s
            if self._newest_image_ns is not None and self._newest_image_ns - item.stamp_ns > int(self.cfg.stale_after_s * 1e9):
                self._images.popleft()
                self._count("dropped_stale", f"image {item.stamp_ns} ns is more than stale_after_s={self.cfg.stale_after_s} older than the newest image")
                continue
            if self.cfg.max_rate_hz > 0 and self._last_processed_ns is not None and 0 <= item.stamp_ns - self._last_processed_ns < int(1e9 / self.cfg.max_rate_hz):
                self._images.popleft()
                self._count("dropped_over_rate")
                continue
            info = self._match(self._infos, item.stamp_ns) or (self._infos[-1] if self._infos else None)
            depth = None
            missing = None
            if info is None:
                missing = ("no_camera_info", "no camera_info received yet: images wait, then are dropped")
            elif self.pipeline.needs_depth:
                d = self._match(self._depths, item.stamp_ns)
                if d is None:
                    missing = ("no_depth", f"no depth image within sync_slop_s={self.cfg.sync_slop_s} of the colour image (the model's depth prior is 'sensor')")
                else:
                    depth = d[1]
            pose = None
            if missing is None:
                res = self._poses.lookup(item.stamp_ns)
                if res.status is Lookup.OK:
                    pose = res.T_world_cam
                elif res.status is Lookup.RETRY and timed_out:
                    pose = nearest_within(self._poses, item.stamp_ns)
                    if pose is None:
                        missing = ("no_pose", f"no pose within pose_tolerance_s={self.cfg.pose_tolerance_s} of image stamps after waiting pose_wait_s={self.cfg.pose_wait_s}: check the pose topic and stamps")
                elif res.status is Lookup.RETRY:
                    missing = ("retry", None)
                elif timed_out:
                    missing = ("no_pose", f"no pose for image stamp ({res.status.value}): poses must bracket image stamps within pose_tolerance_s={self.cfg.pose_tolerance_s}")
                else:  # too old / gap: the right pose may still be in flight (e.g. just after a time jump)
                    missing = ("retry", None)
            if missing is None:
                self._images.popleft()
                return item, pose, info, depth
            if not timed_out:
                if not item.retried:
                    item.retried = True
                    self.counts["retried"] += 1
                return None
            self._images.popleft()
            kind, message = missing
            self._count("dropped_" + (kind if kind != "retry" else "no_pose"), message)
        return None

    def _worker_loop(self) -> None:
        while True:
            with self._cond:
                if self._stop:
                    return
                ready = self._next_ready()
                if ready is None:
                    self._cond.wait(timeout=0.01)
                    continue
            try:
                self._process(*ready)
            except Exception as e:  # one bad frame never kills the node
                self._count("frame_errors", f"frame failed: {type(e).__name__}: {e}", error=True)

    def _process(self, item: _Pending, T_world_cam: np.ndarray, info, depth_msg: Image | None) -> None:
        _, K, info_hw = info
        try:
            rgb = rgb_from_msg(item.msg)
            depth = depth_m_from_msg(depth_msg) if depth_msg is not None else None
        except ConversionError as e:
            self._count("bad_image_data", f"image dropped: {e}")
            return
        if rgb.shape[:2] != tuple(info_hw):
            self._count("dropped_size_mismatch", f"image is {rgb.shape[1]}x{rgb.shape[0]} but camera_info says {info_hw[1]}x{info_hw[0]}")
            return
        if depth is not None and depth.shape[0] * rgb.shape[1] != depth.shape[1] * rgb.shape[0]:
            self._count("dropped_depth_aspect", f"depth {depth.shape[1]}x{depth.shape[0]} is not registered to the {rgb.shape[1]}x{rgb.shape[0]} colour image (different aspect)")
            return
        if self._last_processed_ns is not None and item.stamp_ns < self._last_processed_ns - int(self.cfg.time_jump_back_s * 1e9):
            with self._model_lock:
                self.pipeline.reset()
            self._count("time_jump_resets", "time went backwards (a looped bag?): the map was reset", error=False)
            self.get_logger().warning(f"stamp {item.stamp_ns} is before the last processed {self._last_processed_ns}: map reset")
        t0 = time.monotonic()
        with self._model_lock:
            frame = self.pipeline.make_frame(rgb, K, T_world_cam, depth, item.stamp_ns)
            result = self.pipeline.process(frame)
        self._last_processed_ns = item.stamp_ns
        stamp = stamp_from_ns(item.stamp_ns)
        self.pub_occupancy.publish(msg_from_occupancy(result.centers, result.labels, result.confidences, stamp, self.cfg.map_frame))
        if self.pub_gaussians is not None and result.gaussians is not None:
            g = result.gaussians
            labels = (g.sem_logits.argmax(-1) + 1).numpy()
            self.pub_gaussians.publish(marker_array_from_gaussians(g.means.numpy(), g.scales.numpy(), g.rotations.numpy(), labels, stamp, self.cfg.map_frame))
        done = time.monotonic()
        with self._stats_lock:
            self.counts["processed"] += 1
            self._worker_ms.append((done - t0) * 1e3)
            self._latency_ms.append((done - item.received_wall) * 1e3)
        if self.viz is not None:
            self._log_rerun(result, rgb, depth, K, T_world_cam)
        if self.cfg.map_publish_period_s > 0 and done - self._last_map_wall >= self.cfg.map_publish_period_s:
            self._publish_map(stamp=stamp)

    def _publish_map(self, stamp=None, force_empty: bool = False) -> None:
        stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        if force_empty:
            centers, labels, conf, voxel = np.zeros((0, 3), np.float32), np.zeros(0, np.uint16), np.zeros(0, np.float32), 0.08
        else:
            with self._model_lock:
                centers, labels, conf, voxel = self.map_voxels()
        self.pub_map.publish(msg_from_occupancy(centers, labels, conf, stamp, self.cfg.map_frame))
        if self.cfg.publish_markers:
            self.pub_map_markers.publish(marker_array_from_occupancy(centers, labels, voxel, stamp, self.cfg.map_frame, ns="map"))
        self._last_map_wall = time.monotonic()
        if self.viz is not None and len(centers):
            self.viz.log_global_map(centers, labels)

    def map_voxels(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Occupied voxels of the global map in the configured ``output_mode`` (caller holds the lock)."""
        if self.cfg.output_mode == "primitives":
            gs = self.pipeline.memory.all()
            if len(gs) == 0:
                return np.zeros((0, 3), np.float32), np.zeros(0, np.uint16), np.zeros(0, np.float32), self.pipeline.memory.voxel_size_m
            probs = gs.sem_logits.softmax(-1)
            conf, lab = probs.max(-1)
            keep = gs.opacities >= 0.5
            return gs.means[keep].numpy().astype(np.float32), (lab[keep] + 1).numpy().astype(np.uint16), conf[keep].numpy().astype(np.float32), self.pipeline.memory.voxel_size_m
        c, lab, conf, _ = self.pipeline.global_map()
        return c, lab, conf, 0.08

    def _make_visualizer(self, spec: str):
        from tgsformer_core.viz import RerunVisualizer

        if spec.startswith("save:"):
            return RerunVisualizer(app_id="tgsformer_mapper", sink="save", path=spec[5:], log_gaussians=self.cfg.publish_gaussians)
        if spec in ("spawn", "serve"):
            return RerunVisualizer(app_id="tgsformer_mapper", sink=spec, host="127.0.0.1")
        raise SystemExit(f"mapper: parameter rerun: expected '', 'save:<file.rrd>', 'spawn' or 'serve', got {spec!r}")

    def _log_rerun(self, result, rgb, depth, K, T) -> None:
        try:
            self.viz.log_frame(result.frame_index, result.stamp_ns, rgb, depth, K, T)
            self.viz.log_local_occupancy(result.centers, result.labels)
            self.viz.log_scalars(latency_ms=self._latency_ms[-1], worker_ms=self._worker_ms[-1], primitives=result.n_fused, memory_primitives=result.memory_primitives, memory_mb=result.memory_bytes / 2**20)
        except Exception as e:
            self._count("rerun_errors", f"rerun logging failed: {e}")

    # ------------------------------------------------------------------ diagnostics

    def stats(self) -> dict[str, Any]:
        with self._stats_lock:
            lat = np.array(self._latency_ms) if self._latency_ms else np.zeros(1)
            work = np.array(self._worker_ms) if self._worker_ms else np.zeros(1)
            counts = dict(self.counts)
        return {
            "counts": counts,
            "latency_p50_ms": float(np.percentile(lat, 50)),
            "latency_p95_ms": float(np.percentile(lat, 95)),
            "worker_p50_ms": float(np.percentile(work, 50)),
            "worker_p95_ms": float(np.percentile(work, 95)),
            "memory_primitives": len(self.pipeline.memory),
            "memory_bytes": int(self.pipeline.memory.nbytes()),
            "queue": len(self._images),
            "max_queue_seen": self.max_queue_seen,
        }

    def _publish_diagnostics(self) -> None:
        s = self.stats()
        dropped = sum(v for k, v in s["counts"].items() if k.startswith("dropped_"))
        st = DiagnosticStatus(name=f"{self.get_fully_qualified_name()}: mapping", hardware_id="tgsformer")
        st.level = DiagnosticStatus.OK if dropped == 0 and not s["counts"].get("frame_errors") else DiagnosticStatus.WARN
        st.message = f"{s['counts'].get('processed', 0)} frames processed, {dropped} dropped"
        vals = {
            "frames_processed": s["counts"].get("processed", 0),
            "frames_received": s["counts"].get("received", 0),
            "frames_dropped": dropped,
            "latency_p50_ms": round(s["latency_p50_ms"], 1),
            "latency_p95_ms": round(s["latency_p95_ms"], 1),
            "worker_p50_ms": round(s["worker_p50_ms"], 1),
            "memory_primitives": s["memory_primitives"],
            "memory_mb": round(s["memory_bytes"] / 2**20, 3),
            "queue": s["queue"],
            "max_queue_seen": s["max_queue_seen"],
            **{k: v for k, v in s["counts"].items() if k not in ("processed", "received")},
        }
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.pub_diag.publish(arr)

    # ------------------------------------------------------------------ shutdown

    def destroy_node(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._worker.is_alive():
            self._worker.join(timeout=10)
        if self.cfg.save_map_on_shutdown and self.cfg.map_path:
            try:
                with self._model_lock:
                    self.pipeline.save_map(self.cfg.map_path)
                self.get_logger().info(f"saved map to {self.cfg.map_path} on shutdown")
            except Exception as e:
                self.get_logger().error(f"could not save map on shutdown: {e}")
        if self.viz is not None:
            self.viz.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run tgsformer_ros mapper`` and ``python -m tgsformer_ros.mapper``."""
    from rclpy.executors import ExternalShutdownException

    from tgsformer_core.runtime.threads import prepare_openmp

    prepare_openmp()  # before torch is imported: idle OpenMP threads sleep instead of spinning
    rclpy.init(args=sys.argv if args is None else args)
    node = None
    try:
        node = MapperNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
