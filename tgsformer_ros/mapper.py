"""The TGSFormer mapper node: posed RGB(-D) frames in, semantic occupancy out.

Inputs (relative names, remap them): ``image`` (sensor_msgs/Image), ``depth`` (sensor_msgs/Image,
registered to ``image``; needed by the ``tiny`` preset), ``camera_info`` (of ``image``) and
``pose`` (``pose_type``: PoseStamped | PoseWithCovarianceStamped | Odometry | TransformStamped,
camera optical frame -> ``map_frame``).

Outputs (all in ``map_frame``, stamped with the input stamp): ``~/occupancy`` (PointCloud2, the
frame's local grid, occupied voxels), ``~/map``, ``~/map_updates`` and ``~/map_markers``
(latched: reliable + transient_local, every ``map_publish_period_s``, built and published by
:class:`~tgsformer_ros.map_publisher.MapPublisher` on its own thread), ``~/gaussians``
(optional), diagnostics.
Services: ``~/reset`` and ``~/save_map`` (std_srvs/Trigger).

Structure (as isaac_ros_nvblox's node): subscription callbacks only validate cheaply and queue
into one :class:`~tgsformer_core.runtime.frame_sync.FrameSync` (the same policy ``tgsformer run``
uses); one :class:`~tgsformer_ros.worker.Worker` thread polls it and maps what is ready; a
watchdog timer restarts the worker should it die; :class:`~tgsformer_ros.diagnostics.Health`
holds every counter under one lock; :class:`~tgsformer_ros.map_store.MapStore` saves and loads.
Parameters are validated in the on-set callback and applied in the post-set callback.

Run: ``ros2 run tgsformer_ros mapper --ros-args -r image:=/camera/color/image_raw ...`` or
``python -m tgsformer_ros.mapper --ros-args ...``.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import threading
import time
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_conversions.camera_info import intrinsics_from_msg
from msg_conversions.errors import ConversionError
from msg_conversions.images import bytes_per_pixel, depth_m_from_msg, rgb_from_msg
from msg_conversions.markers import marker_array_from_gaussians
from msg_conversions.pointcloud import msg_from_occupancy
from msg_conversions.poses import T_world_cam_from_msg, interpolate_pose
from msg_conversions.stamps import stamp_from_ns, stamp_ns_from_msg
from tgsformer_core.runtime.frame_sync import FrameSync, Kind, Reason, SyncedFrame

from .diagnostics import Health, ProblemLog, diagnostic_array
from .map_publisher import MapPublisher
from .map_store import MapStore
from .params import MapperConfig, check_value, coerce, descriptor_for, is_float_field
from .worker import Worker

POSE_MSG_TYPES = {
    "PoseStamped": PoseStamped,
    "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
    "Odometry": Odometry,
    "TransformStamped": TransformStamped,
}
DEPTH_ENCODINGS = ("16UC1", "32FC1", "mono16")

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
WATCHDOG_PERIOD_S = 1.0


class StartupError(RuntimeError):
    """The node cannot start (a bad parameter, a missing checkpoint): ``main`` prints the reason."""


class MapperNode(Node):
    """See the module docstring. ``pipeline`` may be injected (tests); otherwise it is loaded
    from the ``checkpoint`` / ``preset`` parameters. Raises :class:`StartupError` with the reason
    when it cannot start; ``destroy_node`` is safe on a half-built node."""

    def __init__(self, node_name: str = "mapper", pipeline=None, **kwargs: Any) -> None:
        self._worker: Worker | None = None  # destroy_node() may run on a half-built node
        self._shut_down = False
        self.viz = None
        super().__init__(node_name, **kwargs)
        self.cfg = self._declare_parameters()
        self._init_mapper(pipeline)
        self._create_subscriptions()
        self._create_publishers()
        self._create_services()
        self._create_timers()
        self._register_parameter_callbacks()
        self._worker.start()
        self.get_logger().info(
            f"mapper ready: preset image {self.pipeline.image_hw[1]}x{self.pipeline.image_hw[0]}, depth {'required' if self.pipeline.needs_depth else 'optional'}, "
            f"pose_type {self.cfg.pose_type}, map_frame '{self.cfg.map_frame}', frame_policy {self.cfg.frame_policy}, inputs {self.resolve_topic_name('image')}, "
            f"{self.resolve_topic_name('depth')}, {self.resolve_topic_name('camera_info')}, {self.resolve_topic_name('pose')}"
        )

    # ------------------------------------------------------------------ 1. parameters

    def _declare_parameters(self) -> MapperConfig:
        """Declare every :class:`MapperConfig` field with its range; an int given for a float
        parameter (``-p max_rate_hz:=5``) is taken as that float."""
        overrides = getattr(self, "_parameter_overrides", {})  # rclpy's --ros-args -p values
        values = {}
        for f in MapperConfig.fields_meta():
            given = overrides.get(f.name)
            if given is not None:
                if is_float_field(f.name) and given.type_ is Parameter.Type.INTEGER:
                    overrides[f.name] = Parameter(f.name, Parameter.Type.DOUBLE, float(given.value))
                err = check_value(f.name, given.value)
                if err:
                    raise StartupError(f"parameter {f.name}: {err}")
            try:
                values[f.name] = self.declare_parameter(f.name, f.default, descriptor_for(f)).value
            except (InvalidParameterTypeException, InvalidParameterValueException) as e:
                raise StartupError(f"parameter {f.name}: {e}") from e
        cfg = MapperConfig(**{k: coerce(k, v) for k, v in values.items()})
        try:
            cfg.validate()
        except ValueError as e:
            raise StartupError(str(e)) from e
        return cfg

    def _register_parameter_callbacks(self) -> None:
        if hasattr(self, "add_pre_set_parameters_callback"):  # rclpy >= Iron (Jazzy 7.1.6 has it)
            self.add_pre_set_parameters_callback(self._coerce_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    @staticmethod
    def _coerce_parameters(params: list[Parameter]) -> list[Parameter]:
        """Pre-set: an int for a float parameter becomes that float (``ros2 param set ... 5``)."""
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value)) if is_float_field(p.name) and p.type_ is Parameter.Type.INTEGER else p for p in params]

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """On-set: yes or no with a reason; changes nothing."""
        for p in params:
            field = MapperConfig.__dataclass_fields__.get(p.name)
            if field is None:
                continue  # use_sim_time and other rclpy parameters
            if field.metadata.get("read_only"):
                return SetParametersResult(successful=False, reason=f"{p.name} is read-only: restart the node to change it")
            err = check_value(p.name, p.value)
            if err:
                return SetParametersResult(successful=False, reason=f"{p.name}: {err}")
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        """Post-set: apply accepted values (all of one call together)."""
        updates = {p.name: coerce(p.name, p.value) for p in params if p.name in MapperConfig.__dataclass_fields__}
        if not updates:
            return
        self.cfg = dataclasses.replace(self.cfg, **updates)
        self.pipeline.min_confidence = self.cfg.min_confidence
        self.sync.reconfigure(self.cfg.sync_config(self.pipeline.needs_depth))
        self.health.window_s = self.cfg.diagnostics_window_s
        self.health.input_timeout_s = self.cfg.input_timeout_s
        self.problems.period_s = self.cfg.log_period_s
        if "publish_gaussians" in updates:
            self._set_publish_gaussians(self.cfg.publish_gaussians)

    # ------------------------------------------------------------------ 2. the mapper

    def _init_mapper(self, pipeline) -> None:
        if pipeline is None:
            from tgsformer_core.runtime.pipeline import MappingPipeline

            try:
                pipeline = MappingPipeline.from_checkpoint(self.cfg.checkpoint or None, device=self.cfg.device, preset=self.cfg.preset, min_confidence=self.cfg.min_confidence, keep_gaussians=self.cfg.publish_gaussians)
            except (FileNotFoundError, ValueError, RuntimeError) as e:
                raise StartupError(f"cannot load the model (checkpoint={self.cfg.checkpoint!r}, preset={self.cfg.preset!r}): {type(e).__name__}: {e}") from e
        if self.cfg.spill_config().bounded:
            pipeline.configure_spill(self.cfg.spill_config())
        self.pipeline = pipeline
        self._model_lock = threading.Lock()
        self.health = Health(self.cfg.diagnostics_window_s, self.cfg.input_timeout_s)
        self.problems = ProblemLog(self.get_logger(), self.cfg.log_period_s)
        self.sync = FrameSync(self.cfg.sync_config(pipeline.needs_depth), interpolate=interpolate_pose)
        self.store = MapStore(pipeline, self._model_lock, self.get_logger())
        self._last_map_wall = 0.0
        if self.cfg.load_map_on_start and self.cfg.map_path:
            self.store.load_at_start(self.cfg.map_path)
        if self.cfg.rerun:
            self.viz = self._make_visualizer(self.cfg.rerun)
        self._worker = Worker(self._step, self._on_worker_error)

    # ------------------------------------------------------------------ 3. subscriptions: validate + queue

    def _create_subscriptions(self) -> None:
        qos = qos_profile_sensor_data if self.cfg.sensor_qos == "sensor_data" else RELIABLE_10
        self.create_subscription(Image, "image", self._on_image, qos)
        self.create_subscription(Image, "depth", self._on_depth, qos)
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, qos)
        self.create_subscription(POSE_MSG_TYPES[self.cfg.pose_type], "pose", self._on_pose, qos)

    def _on_image(self, msg: Image) -> None:
        self.health.received("image", msg.header.frame_id)
        try:
            bpp = bytes_per_pixel(msg.encoding)
        except ConversionError as e:
            self._warn("bad_image_encoding", f"image dropped: {e}")
            return
        if msg.height == 0 or msg.width == 0 or msg.step < msg.width * bpp or len(msg.data) < msg.step * msg.height:
            self._warn("bad_image_data", f"image dropped: {msg.width}x{msg.height} {msg.encoding} with step {msg.step} needs {msg.step * msg.height} bytes, got {len(msg.data)}")
            return
        for d in self.sync.add_image(stamp_ns_from_msg(msg.header.stamp), msg, (msg.height, msg.width), time.monotonic_ns()):
            self._warn(d.reason.value, d.detail)
        self._worker.wake()

    def _on_depth(self, msg: Image) -> None:
        self.health.received("depth")
        if msg.encoding not in DEPTH_ENCODINGS:
            self._warn("bad_depth_encoding", f"depth dropped: encoding {msg.encoding!r}, expected 16UC1 (mm) or 32FC1 (m)")
            return
        self.sync.add_depth(stamp_ns_from_msg(msg.header.stamp), msg, (msg.height, msg.width))
        self._worker.wake()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.health.received("camera_info")
        try:
            K, hw = intrinsics_from_msg(msg)
        except ConversionError as e:
            self._warn("bad_camera_info", f"camera_info dropped: {e}")
            return
        self.sync.add_camera_info(stamp_ns_from_msg(msg.header.stamp), K, hw)
        self._worker.wake()

    def _on_pose(self, msg) -> None:
        self.health.received("pose")
        try:
            T, stamp, frame_id, _ = T_world_cam_from_msg(msg)
        except ConversionError as e:
            self._warn("bad_pose", f"pose dropped: {e}")
            return
        if frame_id and frame_id.lstrip("/") != self.cfg.map_frame.lstrip("/"):
            self._warn("pose_frame_mismatch", f"pose in frame '{frame_id}' but map_frame is '{self.cfg.map_frame}': using it as '{self.cfg.map_frame}' (no tf available)")
        self.sync.add_pose(stamp, T)
        self._worker.wake()

    # ------------------------------------------------------------------ 4. publishers

    def _create_publishers(self) -> None:
        self.pub_occupancy = self.create_publisher(PointCloud2, "~/occupancy", RELIABLE_10)
        self.pub_map = self.create_publisher(PointCloud2, "~/map", LATCHED)
        self.pub_map_markers = self.create_publisher(MarkerArray, "~/map_markers", LATCHED)
        self.pub_map_updates = self.create_publisher(PointCloud2, "~/map_updates", LATCHED)
        self.map_publisher = MapPublisher(
            self.pipeline, self._model_lock, self._publish, {"map": self.pub_map, "map_updates": self.pub_map_updates, "map_markers": self.pub_map_markers},
            lambda: self.cfg, lambda: self.get_clock().now().to_msg(), self.health.count, self.problems, self.viz,
        )  # fmt: skip
        self.pub_gaussians = None
        self._set_publish_gaussians(self.cfg.publish_gaussians)
        self.pub_diag = self.create_publisher(DiagnosticArray, self.cfg.diagnostics_topic, RELIABLE_10)

    def _set_publish_gaussians(self, on: bool) -> None:
        """``publish_gaussians`` at start or at run time: the publisher exists from the first
        time it is switched on; the pipeline keeps each frame's Gaussians only while on."""
        if on and self.pub_gaussians is None:
            self.pub_gaussians = self.create_publisher(MarkerArray, "~/gaussians", RELIABLE_10)
        self.pipeline.keep_gaussians = bool(on)

    def _publish(self, publisher, msg) -> None:
        """Publish unless the node is shutting down (then the frame's output is let go quietly)."""
        if self._shut_down or not self.context.ok():
            return
        publisher.publish(msg)

    # ------------------------------------------------------------------ 5. services

    def _create_services(self) -> None:
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/save_map", self._on_save_map)

    def _on_reset(self, request, response):
        with self._model_lock:
            self.pipeline.reset()
            self.sync.forget_mapped()
        self.health.count("resets")
        self.health.reset_window()
        self._publish_map()
        response.success, response.message = True, "map cleared"
        self.get_logger().info("map reset by service call")
        return response

    def _on_save_map(self, request, response):
        response.success, response.message = self.store.save(self.cfg.map_path)
        return response

    # ------------------------------------------------------------------ 6. timers

    def _create_timers(self) -> None:
        # wall-clock timers: with use_sim_time a ROS-time timer would stop with the bag's /clock
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.cfg.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self.create_timer(WATCHDOG_PERIOD_S, self._watchdog, clock=steady)
        self.map_publisher.start()  # its own thread and period; publishes a loaded map at once
        self.map_publisher.request()

    def _watchdog(self) -> None:
        if self._worker is None or self._worker.stopping:
            return
        alive = self._worker.alive
        restarted = self._worker.check()
        if restarted:
            self.problems.error("worker_restarts", "the worker thread died: restarted it")
        self.health.worker_state(alive or restarted, restarted=restarted)

    def stats(self) -> dict[str, Any]:
        """What the diagnostics publish (values by key)."""
        return self.health.report(self._extra_values()).values

    def _extra_values(self) -> dict[str, Any]:
        return {
            "memory_primitives": self.pipeline.num_primitives,
            "memory_mb": round(self.pipeline.memory_bytes / 2**20, 3),
            "queue": self.sync.queue_len,
            "max_queue_seen": self.sync.max_queue_seen,
            "frame_policy": self.cfg.frame_policy,
            **self._map_values(),
        }

    def _map_values(self) -> dict[str, Any]:
        spill = self.pipeline.spill
        extra = {"memory_spilled_primitives": spill.n_spilled, **{f"spill_{k}": v for k, v in spill.stats.items()}} if spill is not None else {}
        return {**self.map_publisher.snapshot_stats(), **extra} if getattr(self, "map_publisher", None) is not None else extra

    def _publish_diagnostics(self) -> None:
        report = self.health.report(self._extra_values())
        self._publish(self.pub_diag, diagnostic_array(report, f"{self.get_fully_qualified_name()}: mapping", self.get_clock().now().to_msg()))

    # ------------------------------------------------------------------ the worker

    def _warn(self, kind: str, message: str) -> None:
        """Count a problem and log it (rate-limited, WARN severity)."""
        self.health.count(kind)
        self.problems.warning(kind, message)

    def _on_worker_error(self, e: BaseException) -> None:
        """The failure policy: one frame's exception is counted, logged (ERROR, rate-limited)."""
        self.health.count("frame_errors")
        self.problems.error("frame_errors", f"frame failed: {type(e).__name__}: {e}")

    def _now_ns(self) -> int | None:
        """The node's clock (sim or wall); None before sim time has started."""
        ns = self.get_clock().now().nanoseconds
        return ns if ns > 0 else None

    def _step(self) -> bool:
        """One worker iteration: count what the sync decided, map the ready frame if any."""
        decisions = self.sync.poll(self._now_ns(), time.monotonic_ns())
        for d in decisions:
            if d.kind is Kind.READY:
                continue
            if d.reason is Reason.RETRIED:
                self.health.count(d.reason.value)
            elif d.kind is Kind.SKIP:
                self.health.count(d.reason.value)  # policy: counted, not logged
            else:
                self._warn(d.reason.value, d.detail)
        if not decisions or decisions[-1].kind is not Kind.READY:
            return False
        self._map_frame(decisions[-1].frame)
        return True

    def _map_frame(self, fr: SyncedFrame) -> None:
        try:
            rgb = rgb_from_msg(fr.image)
            depth = depth_m_from_msg(fr.depth) if fr.depth is not None else None
        except ConversionError as e:
            self._warn("bad_image_data", f"image dropped: {e}")
            return
        if fr.reset_map:
            with self._model_lock:
                self.pipeline.reset()
            self._warn(Reason.TIME_JUMP.value, f"time went backwards (a looped bag?): stamp {fr.stamp_ns} is more than time_jump_back_s={self.cfg.time_jump_back_s} before the last mapped frame: the map was reset")
        t0 = time.monotonic()
        with self._model_lock:
            frame = self.pipeline.make_frame(rgb, fr.K, fr.T_world_cam, depth, fr.stamp_ns)
            result = self.pipeline.process(frame)
        self.sync.mapped(fr)
        stamp = stamp_from_ns(fr.stamp_ns)
        self._publish(self.pub_occupancy, msg_from_occupancy(result.centers, result.labels, result.confidences, stamp, self.cfg.map_frame))
        if self.pub_gaussians is not None and self.cfg.publish_gaussians and result.gaussians is not None:
            means, scales, rotations, labels = self.pipeline.gaussian_arrays(result.gaussians)
            self._publish(self.pub_gaussians, marker_array_from_gaussians(means, scales, rotations, labels, stamp, self.cfg.map_frame))
        done = time.monotonic()
        worker_ms, latency_ms = (done - t0) * 1e3, (time.monotonic_ns() - fr.received_steady_ns) / 1e6
        self.health.processed(latency_ms, worker_ms)
        if self.viz is not None:
            self._log_rerun(result, rgb, depth, fr.K, fr.T_world_cam, latency_ms, worker_ms)
        if fr.reset_map:
            self._publish_map()

    def _publish_map(self) -> None:
        """Ask the map publisher thread (:mod:`tgsformer_ros.map_publisher`) to publish the
        latched map outputs now; the worker never builds them."""
        self.map_publisher.request()

    def _make_visualizer(self, spec: str):
        from tgsformer_core.viz import RerunVisualizer

        if spec.startswith("save:"):
            return RerunVisualizer(app_id="tgsformer_mapper", sink="save", path=spec[5:], log_gaussians=self.cfg.publish_gaussians)
        if spec in ("spawn", "serve"):
            return RerunVisualizer(app_id="tgsformer_mapper", sink=spec, host="127.0.0.1")
        raise StartupError(f"parameter rerun: expected '', 'save:<file.rrd>', 'spawn' or 'serve', got {spec!r}")

    def _log_rerun(self, result, rgb, depth, K, T, latency_ms: float, worker_ms: float) -> None:
        try:
            self.viz.log_frame(result.frame_index, result.stamp_ns, rgb, depth, K, T)
            self.viz.log_local_occupancy(result.centers, result.labels)
            self.viz.log_scalars(latency_ms=latency_ms, worker_ms=worker_ms, primitives=result.n_fused, memory_primitives=result.memory_primitives, memory_mb=result.memory_bytes / 2**20)
        except Exception as e:  # noqa: BLE001 -- visualisation never stops the mapping
            self._warn("rerun_errors", f"rerun logging failed: {e}")

    # ------------------------------------------------------------------ shutdown

    def shutdown(self) -> None:
        """Stop the worker after the frame in flight (published while the context is valid),
        save on shutdown if asked, close Rerun. Idempotent; safe on a half-built node."""
        if self._shut_down:
            return
        if self._worker is not None and not self._worker.stop(timeout_s=30):
            self.get_logger().error("the worker did not finish its frame within 30 s")
        if getattr(self, "map_publisher", None) is not None:
            self.map_publisher.stop()
        self._shut_down = True
        cfg = getattr(self, "cfg", None)
        if cfg is not None and cfg.save_map_on_shutdown and cfg.map_path and hasattr(self, "store"):
            self.store.save_on_shutdown(cfg.map_path)
        if self.viz is not None:
            self.viz.close()
            self.viz = None

    def destroy_node(self) -> None:
        self.shutdown()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run tgsformer_ros mapper`` and ``python -m tgsformer_ros.mapper``.

    SIGINT / SIGTERM end the spin loop; the node then finishes the frame in flight, saves if
    asked, and only then is ROS shut down (so nothing publishes on a dead context)."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    rc = 0
    try:
        node = MapperNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except StartupError as e:
        print(f"mapper: cannot start: {e}", file=sys.stderr, flush=True)
        rc = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
