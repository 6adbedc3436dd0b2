"""The TGSFormer mapper node: posed RGB(-D) frames in, semantic occupancy out.

Inputs (relative names, remap them): ``image`` (sensor_msgs/Image), ``depth`` (sensor_msgs/Image;
needed by the ``tiny`` preset), ``depth/camera_info`` (of ``depth``: with ``depth_registration:
auto`` depth in its own optical frame or with its own intrinsics is registered to ``image`` using
TF between the two optical frames), ``camera_info`` (of ``image``; its ``P``)
and the camera pose: ``pose_source: topic`` reads ``pose`` (``pose_type``: PoseStamped |
PoseWithCovarianceStamped | Odometry | TransformStamped), composed with TF when its header frame
is not ``map_frame`` or its child frame is not the camera; ``pose_source: tf`` looks up
``map_frame <- camera_frame`` in ``/tf`` + ``/tf_static`` (:mod:`tgsformer_ros.tf_buffer`).

Outputs (all in ``map_frame``, stamped with the input stamp): ``~/occupancy`` (PointCloud2, the
frame's local grid, occupied voxels), ``~/map``, ``~/map_updates`` and ``~/map_markers``
(latched: reliable + transient_local, every ``map_publish_period_s``, built and published by
:class:`~tgsformer_ros.map_publisher.MapPublisher` on its own thread), ``~/projected_map``
(nav_msgs/OccupancyGrid for Nav2, latched, published by the same thread) and
``~/projected_map_updates``, ``~/gaussians`` (optional), diagnostics.

``main`` points Fast DDS at ``config/fastdds_large_data.xml`` before ``rclpy.init`` (large
best-effort images are otherwise lost in shared memory; :mod:`tgsformer_ros.dds`) and spins a
multi-threaded executor: sensor callbacks are in a reentrant group and drain while a service or
timer callback waits for the model.
Services: ``~/reset`` and ``~/save_map`` (std_srvs/Trigger), ``~/find_objects``
(tgsformer_interfaces/FindObjects: objects of a class, nearest to a point first).

Objects (``publish_objects``): ``~/objects`` (vision_msgs/Detection3DArray, latched, on change)
and ``~/object_markers`` (MarkerArray, latched), from the object layer the map publisher keeps
(:mod:`tgsformer_core.mapping.objects`; ``docs/objects.md``).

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
import os
import signal
import sys
import threading
import time
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

try:  # rclpy >= Iron; Humble's name below
    from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
except ImportError:  # pragma: no cover
    from rclpy.qos_event import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from msg_conversions.camera_info import camera_matrix_from_msg, depth_camera_from_msg, scale_intrinsics
from msg_conversions.compressed import raw_depth_from_compressed_depth_msg, rgb_from_compressed_msg
from msg_conversions.errors import ConversionError
from msg_conversions.images import bytes_per_pixel, depth_m_from_msg, msg_from_depth_m, msg_from_depth_mm, msg_from_rgb, rgb_from_msg
from msg_conversions.markers import marker_array_from_gaussians
from msg_conversions.occupancy_grid import msg_from_grid
from msg_conversions.pointcloud import msg_from_occupancy
from msg_conversions.poses import T_world_cam_from_msg, interpolate_pose
from msg_conversions.stamps import stamp_from_ns, stamp_ns_from_msg
from tgsformer_core.runtime.frame_sync import FrameSync, Kind, Reason, SyncedFrame
from tgsformer_core.runtime.pose_gate import PoseGate, PoseVerdict
from tgsformer_core.runtime.projection import FreeSpace2D, changed_window, class_ids, project_map
from tgsformer_core.runtime.tf_tree import TF_UNCONNECTED, TfError, camera_pose_from_tf, camera_pose_from_topic

from . import dds
from .diagnostics import Health, ProblemLog, diagnostic_array
from .map_paths import MapPathError, check_map_name, resolve_map_file, startup_map_location
from .map_publisher import MapPublisher
from .map_store import MapStore
from .params import MapperConfig, check_value, coerce, descriptor_for, is_float_field, parse_extrinsic
from .sensors import depth_registration_problem
from .tf_buffer import TfListener, TfUnavailableError, tf2_msgs_available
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
        self._check_transport()
        self._worker.start()
        self.get_logger().info(
            f"mapper ready: preset image {self.pipeline.image_hw[1]}x{self.pipeline.image_hw[0]}, depth {'required' if self.pipeline.needs_depth else 'optional'}, "
            f"pose_source {self.cfg.pose_source}{'' if self.cfg.pose_source == 'tf' else ' (' + self.cfg.pose_type + ')'}, "
            f"TF {self.tf.backend if self.tf else 'unavailable (no tf2_msgs)'}, map_frame '{self.cfg.map_frame}', "
            f"frame_policy {self.cfg.frame_policy}, inputs {self.resolve_topic_name('image')}, "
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
            if p.name == "map_path" and not err and not self.cfg.allow_any_map_path:
                err = check_map_name(p.value)  # a DDS peer may only name a file inside map_dir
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
        self._configure_pose_gate()
        if "publish_gaussians" in updates:
            self._set_publish_gaussians(self.cfg.publish_gaussians)

    # ------------------------------------------------------------------ 2. the mapper

    def _init_mapper(self, pipeline) -> None:
        if pipeline is None:
            from tgsformer_core.runtime.pipeline import MappingPipeline
            from tgsformer_core.runtime.threads import configure_threads

            configure_threads(self.cfg.threads)
            try:
                pipeline = MappingPipeline.from_checkpoint(
                    self.cfg.checkpoint or None,
                    device=self.cfg.device,
                    preset=self.cfg.preset,
                    min_confidence=self.cfg.min_confidence,
                    keep_gaussians=self.cfg.publish_gaussians,
                )
            except (FileNotFoundError, ValueError, RuntimeError) as e:
                raise StartupError(f"cannot load the model (checkpoint={self.cfg.checkpoint!r}, preset={self.cfg.preset!r}): {type(e).__name__}: {e}") from e
        pipeline.floor_z_m = self.cfg.floor_z_m
        pipeline.configure_floor_estimation(self.cfg.estimate_floor)
        if self.cfg.spill_config().bounded:
            pipeline.configure_spill(self.cfg.spill_config())
        self.pipeline = pipeline
        self._model_lock = threading.Lock()
        self.health = Health(self.cfg.diagnostics_window_s, self.cfg.input_timeout_s)
        self.problems = ProblemLog(self.get_logger(), self.cfg.log_period_s)
        self._init_tf()
        self.sync = FrameSync(
            self.cfg.sync_config(pipeline.needs_depth),
            interpolate=interpolate_pose,
            camera_pose=self._camera_pose,
            tf_only=self.cfg.pose_source == "tf",
            depth_transform=self._tf_lookup,
        )
        self.free_space = FreeSpace2D(self.cfg.projection_resolution_m, self.cfg.projection_min_z_m, self.cfg.projection_max_z_m)
        self._projected_prev = None
        self.store = MapStore(pipeline, self._model_lock, self.get_logger())
        self.pose_gate = PoseGate(self.cfg.max_speed_m_s, self.cfg.max_jump_m, self.cfg.relocalize_frames)
        self._last_map_wall = 0.0
        self._registration_ms = 0.0  # the last frame's depth registration (diagnostics)
        self._init_map_dir()
        if self.cfg.load_map_on_start and self.cfg.map_path:
            try:
                self.store.load_at_start(str(self._map_file()))
            except MapPathError as e:
                self.get_logger().error(f"load_map_on_start: {e}; starting with an empty map")
        if self.cfg.rerun:
            self.viz = self._make_visualizer(self.cfg.rerun)
        self._worker = Worker(self._step, self._on_worker_error)

    def _init_tf(self) -> None:
        """TF (when tf2_msgs imports): the camera pose with ``pose_source: tf``, the frames of a
        pose topic otherwise, and the depth registration check."""
        self.tf = None
        self._pose_frames: tuple[str, str | None] = ("", None)
        self._T_body_cam = parse_extrinsic(self.cfg.camera_extrinsic)
        self._sensor_group = ReentrantCallbackGroup()  # sensor callbacks drain beside services / timers
        if not tf2_msgs_available():
            if self.cfg.pose_source == "tf":
                raise StartupError(
                    str(
                        TfUnavailableError(
                            "pose_source 'tf' needs tf2_msgs, which has no PyPI wheel: `make venv` builds it (tgsformer_ros/interfaces/build_interfaces.py), or source a ROS 2 install"
                        )
                    )
                )
            return
        self.tf = TfListener(self, self.cfg.tf_cache_s, self.cfg.time_jump_back_s, on_problem=self._warn, callback_group=self._sensor_group)

    def _tf_lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        if self.tf is None:
            raise TfError(TF_UNCONNECTED, f"no TF here (tf2_msgs is not importable) to connect '{source}' to '{target}'")
        return self.tf.lookup(target, source, stamp_ns)

    def _camera_pose(self, stamp_ns: int, T_buffered, image: Image) -> np.ndarray:
        """``T_map_cam`` for one image: from TF, or the pose topic composed with TF (FrameSync calls it)."""
        cam = self.cfg.camera_frame or image.header.frame_id
        if self.cfg.pose_source == "tf":
            return camera_pose_from_tf(self._tf_lookup, self.cfg.map_frame, cam, stamp_ns)
        frame_id, child = self._pose_frames
        return camera_pose_from_topic(self._tf_lookup, self.cfg.map_frame, cam, T_buffered, frame_id, child, stamp_ns, self._T_body_cam)

    def _check_transport(self) -> None:
        """Say at start what will lose large best-effort images (ROS logger, once)."""
        if dds.APPLIED_NOTE:
            self.get_logger().info(dds.APPLIED_NOTE)
        if self.cfg.sensor_qos == "sensor_data":
            for problem in dds.transport_problems():
                self.get_logger().warning(problem)

    def _log_once(self, key: str, message: str) -> None:
        if key not in self._logged_once:
            self._logged_once.add(key)
            self.get_logger().warning(message)

    def _init_map_dir(self) -> None:
        """The one folder map files are written to / read from (see :mod:`.map_paths`); a 0.2
        start-up ``map_path`` with a folder is split into ``map_dir`` + file name."""
        try:
            folder, name = startup_map_location(self.cfg.map_dir, self.cfg.map_path, self.cfg.allow_any_map_path)
        except MapPathError as e:
            raise StartupError(str(e)) from e
        self.map_dir = folder
        if name != self.cfg.map_path:
            self.cfg = dataclasses.replace(self.cfg, map_path=name)
            self.set_parameters([Parameter("map_path", Parameter.Type.STRING, name)])  # callbacks not registered yet
        scope = "any path (allow_any_map_path)" if self.cfg.allow_any_map_path else f"only inside {folder}"
        self.get_logger().info(f"map files: {scope}; map_path {name!r}")

    def _map_file(self):
        """The file ``map_path`` names now (``MapPathError`` when it would leave ``map_dir``)."""
        return resolve_map_file(self.map_dir, self.cfg.map_path, self.cfg.allow_any_map_path)

    def _configure_pose_gate(self) -> None:
        g, c = self.pose_gate, self.cfg
        g.max_speed_m_s, g.max_jump_m, g.relocalize_frames = c.max_speed_m_s, c.max_jump_m, c.relocalize_frames

    # ------------------------------------------------------------------ 3. subscriptions: validate + queue

    def _oversize(self, kind: str, msg: Image) -> bool:
        """Drop (count + log) a message over ``max_image_bytes`` before it is converted or queued
        (rclpy has deserialised it already: a bound on what the node keeps, not on what it receives)."""
        n = max(len(msg.data), msg.step * msg.height)
        if n <= self.cfg.max_image_bytes:
            return False
        self._warn(
            f"dropped_oversize_{kind}", f"{kind} dropped: {msg.width}x{msg.height} {msg.encoding} is {n} bytes, over max_image_bytes={self.cfg.max_image_bytes}"
        )
        return True

    def _create_subscriptions(self) -> None:
        qos = qos_profile_sensor_data if self.cfg.sensor_qos == "sensor_data" else RELIABLE_10
        self._logged_once: set[str] = set()
        if self.cfg.image_transport == "compressed":
            self._sub("image/compressed", CompressedImage, self._on_compressed_image, qos, count_as="image")
        else:
            self._sub("image", Image, self._on_image, qos)
        if self.cfg.depth_transport == "compressedDepth":
            self._sub("depth/compressedDepth", CompressedImage, self._on_compressed_depth, qos, count_as="depth")
        else:
            self._sub("depth", Image, self._on_depth, qos)
        self._sub("camera_info", CameraInfo, self._on_camera_info, qos)
        self._sub("depth/camera_info", CameraInfo, self._on_depth_camera_info, qos, count_as="depth_camera_info")
        if self.cfg.pose_source == "topic":
            self._sub("pose", POSE_MSG_TYPES[self.cfg.pose_type], self._on_pose, qos)

    def _sub(self, name: str, msg_type, callback, qos, count_as: str | None = None) -> None:
        """A sensor subscription in the reentrant group, counting samples DDS reports lost
        (``lost_<count_as or name>``)."""
        events = SubscriptionEventCallbacks(
            message_lost=lambda info, n=(count_as or name): self._warn(
                f"lost_{n}",
                f"DDS lost {info.total_count_change} {n} message(s) before the node got them (best effort; see the Fast DDS profile and net.core.rmem_max in docs/robot_guide.md)",
            )
        )
        try:
            self.create_subscription(msg_type, name, callback, qos, callback_group=self._sensor_group, event_callbacks=events)
        except UnsupportedEventTypeError:
            self.create_subscription(msg_type, name, callback, qos, callback_group=self._sensor_group)

    def _on_image(self, msg: Image) -> None:
        self.health.received("image", msg.header.frame_id)
        if self._oversize("image", msg):
            return
        try:
            bpp = bytes_per_pixel(msg.encoding)
        except ConversionError as e:
            self._warn("bad_image_encoding", f"image dropped: {e}")
            return
        if msg.height == 0 or msg.width == 0 or msg.step < msg.width * bpp or len(msg.data) < msg.step * msg.height:
            self._warn(
                "bad_image_data",
                f"image dropped: {msg.width}x{msg.height} {msg.encoding} with step {msg.step} needs {msg.step * msg.height} bytes, got {len(msg.data)}",
            )
            return
        stamp_ns = stamp_ns_from_msg(msg.header.stamp)
        for d in self.sync.add_image(stamp_ns, msg, (msg.height, msg.width), time.monotonic_ns(), nbytes=len(msg.data), frame_id=msg.header.frame_id):
            self._warn(d.reason.value, d.detail)
        self._worker.wake()

    def _on_compressed_image(self, msg: CompressedImage) -> None:
        """``image_transport:=compressed``: JPEG / PNG decoded on arrival (FrameSync checks the
        image size, which a CompressedImage does not carry), then the raw image path."""
        if len(msg.data) > self.cfg.max_image_bytes:
            self.health.received("image", msg.header.frame_id)
            self._warn("dropped_oversize_image", f"compressed image dropped: {len(msg.data)} bytes, over max_image_bytes={self.cfg.max_image_bytes}")
            return
        try:
            rgb = rgb_from_compressed_msg(msg, max_pixels=self.cfg.max_image_bytes // 3)
        except ConversionError as e:
            self.health.received("image", msg.header.frame_id)
            self._warn("bad_image_data", f"compressed image dropped: {e}")
            return
        self._on_image(msg_from_rgb(rgb, msg.header.stamp, msg.header.frame_id))

    def _on_compressed_depth(self, msg: CompressedImage) -> None:
        """``depth_transport:=compressedDepth``: image_transport's PNG depth (16UC1 millimetres
        or 32FC1 quantised inverse depth, with its 12-byte header) decoded on arrival."""
        if len(msg.data) > self.cfg.max_image_bytes:
            self.health.received("depth")
            self._warn("dropped_oversize_depth", f"compressed depth dropped: {len(msg.data)} bytes, over max_image_bytes={self.cfg.max_image_bytes}")
            return
        try:
            depth, encoding = raw_depth_from_compressed_depth_msg(msg, max_pixels=self.cfg.max_image_bytes // 4)
        except ConversionError as e:
            self.health.received("depth")
            self._warn("bad_depth_data", f"compressed depth dropped: {e}")
            return
        build = msg_from_depth_mm if encoding == "16UC1" else msg_from_depth_m
        self._on_depth(build(depth, msg.header.stamp, msg.header.frame_id))

    def _on_depth(self, msg: Image) -> None:
        self.health.received("depth")
        if msg.encoding not in DEPTH_ENCODINGS:
            self._warn("bad_depth_encoding", f"depth dropped: encoding {msg.encoding!r}, expected 16UC1 (mm) or 32FC1 (m)")
            return
        if self._oversize("depth", msg):
            return
        self.sync.add_depth(stamp_ns_from_msg(msg.header.stamp), msg, (msg.height, msg.width), nbytes=len(msg.data), frame_id=msg.header.frame_id)
        self._worker.wake()

    def _on_depth_camera_info(self, msg: CameraInfo) -> None:
        """The depth image's own camera_info (its ``K`` and plumb_bob ``D``: registration input)."""

        def parse(m):
            K, hw, dist, note = depth_camera_from_msg(m)
            return (K, hw, dist), note

        self._take_camera_info(msg, "depth_camera_info", parse, self.sync.add_depth_camera_info)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        def parse(m):
            K, hw, note = camera_matrix_from_msg(m, self.cfg.intrinsics_source)
            return (K, hw), note

        self._take_camera_info(msg, "camera_info", parse, self.sync.add_camera_info)

    def _take_camera_info(self, msg: CameraInfo, kind: str, parse, add) -> None:
        """Count, convert (``parse(msg) -> (args, note)``; a bad one is ``bad_<kind>``), log a
        distortion note once, and hand ``(stamp, *args)`` to the sync (``add``)."""
        self.health.received(kind)
        try:
            args, note = parse(msg)
        except ConversionError as e:
            self._warn(f"bad_{kind}", f"{kind.replace('depth_', 'depth ')} dropped: {e}")
            return
        if note:
            self._log_once(f"{kind}_distortion", note + " (logged once)")
        add(stamp_ns_from_msg(msg.header.stamp), *args)
        self._worker.wake()

    def _on_pose(self, msg) -> None:
        self.health.received("pose")
        try:
            T, stamp, frame_id, child = T_world_cam_from_msg(msg)
        except ConversionError as e:
            self._warn("bad_pose", f"pose dropped: {e}")
            return
        self._pose_frames = (frame_id, child)  # composed with TF per image (FrameSync -> _camera_pose)
        self.sync.add_pose(stamp, T)
        self._worker.wake()

    # ------------------------------------------------------------------ 4. publishers

    def _create_publishers(self) -> None:
        self.pub_occupancy = self.create_publisher(PointCloud2, "~/occupancy", RELIABLE_10)
        self.pub_map = self.create_publisher(PointCloud2, "~/map", LATCHED)
        self.pub_map_markers = self.create_publisher(MarkerArray, "~/map_markers", LATCHED)
        self.pub_map_updates = self.create_publisher(PointCloud2, "~/map_updates", LATCHED)
        map_pubs = {"map": self.pub_map, "map_updates": self.pub_map_updates, "map_markers": self.pub_map_markers}
        if self._objects_available():
            from vision_msgs.msg import Detection3DArray

            map_pubs["objects"] = self.create_publisher(Detection3DArray, "~/objects", LATCHED)
            map_pubs["object_markers"] = self.create_publisher(MarkerArray, "~/object_markers", LATCHED)
        self.map_publisher = MapPublisher(
            self.pipeline, self._model_lock, self._publish, map_pubs,
            lambda: self.cfg, lambda: self.get_clock().now().to_msg(), self.health.count, self.problems, self.viz,
            on_published=self._publish_projected_map,
        )  # fmt: skip
        self.pub_gaussians = None
        self._set_publish_gaussians(self.cfg.publish_gaussians)
        self.pub_diag = self.create_publisher(DiagnosticArray, self.cfg.diagnostics_topic, RELIABLE_10)
        self.pub_projected = self.create_publisher(OccupancyGrid, "~/projected_map", LATCHED)
        self.pub_projected_updates = self.create_publisher(OccupancyGrid, "~/projected_map_updates", RELIABLE_10)

    def _objects_available(self) -> bool:
        """vision_msgs and tgsformer_interfaces import (``make venv`` builds both); else the
        object outputs are left out with one warning."""
        try:
            import tgsformer_interfaces.srv  # noqa: F401 - the import is the check
            import vision_msgs.msg  # noqa: F401
        except ImportError as e:
            self.get_logger().warning(f"~/objects, ~/object_markers and ~/find_objects are off: {e} (make venv builds vision_msgs and tgsformer_interfaces)")
            return False
        return True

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
        if "objects" in self.map_publisher.pubs:
            from tgsformer_interfaces.srv import FindObjects

            self.create_service(FindObjects, "~/find_objects", self._on_find_objects)

    def _on_find_objects(self, request, response):
        """Objects of ``class_name`` nearest ``query_point`` first (reads the object layer only)."""
        from msg_conversions.detections import detection_from_object
        from tgsformer_core.errors import InputError

        point = None
        if request.use_query_point:
            q = request.query_point
            point = (q.x, q.y, q.z)
        try:
            found = self.map_publisher.find_objects(request.class_name.strip(), point, float(request.radius_m), int(request.max_results))
        except InputError as e:
            response.success, response.message = False, str(e)
            return response
        stamp = self.get_clock().now().to_msg()
        response.objects = [detection_from_object(o, stamp, self.cfg.map_frame) for o, _ in found]
        response.distances_m = [float(d) for _, d in found]
        response.success = True
        response.message = f"{len(found)} object(s)" + (f" of class {request.class_name}" if request.class_name else "")
        return response

    def _on_reset(self, request, response):
        with self._model_lock:
            self.pipeline.reset()
            self.sync.forget_mapped()
            self.free_space.reset()
            self.pose_gate.reset()
        self.health.count("resets")
        self.health.reset_window()
        self._publish_map()
        response.success, response.message = True, "map cleared"
        self.get_logger().info("map reset by service call")
        return response

    def _on_save_map(self, request, response):
        try:
            path = self._map_file()
        except MapPathError as e:
            self._warn("bad_map_path", f"~/save_map refused: {e}")
            response.success, response.message = False, f"refused: {e}"
            return response
        response.success, response.message = self.store.save(str(path))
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
            "buffered_mb": round(self.sync.buffered_bytes / 2**20, 3),
            "frame_policy": self.cfg.frame_policy,
            "pose_source": self.cfg.pose_source,
            "received_tf": self.tf.received if self.tf is not None else 0,
            "depth_registration": self.cfg.depth_registration,
            "depth_registration_ms": round(self._registration_ms, 2),
            "free_cells": len(self.free_space),
            "floor_z_m": round(self.pipeline.floor_z_m, 3),
            "floor_source": self.pipeline.floor_source,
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
        if fr.depth is not None and fr.depth_K is None and self.cfg.depth_registration != "off" and not self.sync.has_depth_camera_info:
            self.health.count("depth_without_camera_info")
            self._log_once(
                "depth_without_camera_info",
                f"depth arrives without its camera_info on {self.resolve_topic_name('depth/camera_info')}: it is taken as registered to the colour image "
                "(publish or remap depth/camera_info so depth in its own frame or with its own intrinsics can be registered; logged once)",
            )
        if fr.depth is not None and not fr.needs_registration and self.cfg.require_registered_depth:
            problem = depth_registration_problem(fr.depth.header.frame_id, fr.image.header.frame_id, self._tf_lookup if self.tf else None, fr.stamp_ns)
            if problem:
                self._warn(Reason.DEPTH_UNREGISTERED.value, f"frame dropped: {problem}")
                return
        try:
            rgb = rgb_from_msg(fr.image)
            depth = depth_m_from_msg(fr.depth) if fr.depth is not None else None
        except ConversionError as e:
            self._warn("bad_image_data", f"image dropped: {e}")
            return
        if depth is not None and fr.needs_registration:
            t_reg = time.monotonic()
            depth = fr.register_depth(depth, self.pipeline.image_hw)
            self.health.count("registered_depth")
            self._registration_ms = (time.monotonic() - t_reg) * 1e3
        if fr.reset_map:
            with self._model_lock:
                self.pipeline.reset()
                self.pose_gate.reset()
                self.sync.forget_mapped()  # a frame the gates reject below must not reset again
            self._warn(
                Reason.TIME_JUMP.value,
                f"time went backwards (a looped bag?): stamp {fr.stamp_ns} is more than time_jump_back_s={self.cfg.time_jump_back_s} before the last mapped frame: the map was reset",
            )
        if not self._plausible(fr, depth):
            return
        t0 = time.monotonic()
        with self._model_lock:
            frame = self.pipeline.make_frame(rgb, fr.K, fr.T_world_cam, depth, fr.stamp_ns)
            result = self.pipeline.process(frame)
        self.sync.mapped(fr)
        if depth is not None:
            self.health.count("processed_depth")
            if self.cfg.publish_projected_map:
                self.free_space.integrate(depth, scale_intrinsics(fr.K, fr.image_hw, depth.shape[:2]), fr.T_world_cam)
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

    def _publish_projected_map(self, centers, labels, stamp) -> None:
        """``~/projected_map`` (the whole grid, latched) and ``~/projected_map_updates`` (the
        window that changed, an OccupancyGrid: map_msgs has no wheel; see msg_conversions.occupancy_grid).
        Called on the map publisher's thread with the map it just published (``centers: [M, 3]``
        map frame, ``labels: [M]``)."""
        if not self.cfg.publish_projected_map:
            return
        grid = project_map(
            centers,
            labels,
            self.free_space.cells(),
            self.cfg.projection_resolution_m,
            self.cfg.projection_min_z_m,
            self.cfg.projection_max_z_m,
            class_ids(self.cfg.projection_exclude_classes),
        )
        self._publish(self.pub_projected, msg_from_grid(grid.data, grid.origin_xy, grid.resolution_m, stamp, self.cfg.map_frame))
        win = changed_window(self._projected_prev, grid)
        if win is not None:
            x0, y0, w, h = win
            origin = (grid.origin_xy[0] + x0 * grid.resolution_m, grid.origin_xy[1] + y0 * grid.resolution_m)
            self._publish(self.pub_projected_updates, msg_from_grid(grid.data[y0 : y0 + h, x0 : x0 + w], origin, grid.resolution_m, stamp, self.cfg.map_frame))
        self._projected_prev = grid

    def _plausible(self, fr: SyncedFrame, depth) -> bool:
        """Outliers never reach the memory: too little valid depth, or a pose jump the pose gate
        rejects (counted, logged); a confirmed relocalisation is accepted and said."""
        if depth is not None:
            frac = self.pipeline.valid_depth_fraction(depth)
            if frac < self.cfg.min_valid_depth_fraction:
                self._warn(
                    "dropped_low_valid_depth",
                    f"frame not mapped: {100 * frac:.1f} % of its depth pixels have a return (min_valid_depth_fraction={self.cfg.min_valid_depth_fraction})",
                )
                return False
        with self._model_lock:
            d = self.pose_gate.check(fr.stamp_ns, fr.T_world_cam)
        if d.verdict is PoseVerdict.OUT_OF_RANGE:
            self._warn(
                "dropped_pose_out_of_range",
                f"frame not mapped: camera at {fr.T_world_cam[:3, 3].tolist()} is not finite or further than {self.pose_gate.max_abs_position_m:g} m from the map origin",
            )
        elif d.verdict is PoseVerdict.REJECT:
            self._warn(
                "dropped_pose_jump",
                f"frame not mapped: the camera jumped {d.jump_m:.3g} m since the last mapped frame, more than max_jump_m + max_speed_m_s * dt = "
                f"{d.allowed_m:.3g} m (accepted once {self.cfg.relocalize_frames} consecutive frames agree)",
            )
        elif d.verdict is PoseVerdict.RELOCALIZED:
            self.health.count("pose_relocalized")
            self.problems.warning(
                "pose_relocalized",
                f"relocalisation: the camera jumped {d.jump_m:.3g} m and {self.cfg.relocalize_frames} consecutive frames agree: mapping at the new place",
            )
        return d.accepted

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
            self.viz.log_scalars(
                latency_ms=latency_ms,
                worker_ms=worker_ms,
                primitives=result.n_fused,
                memory_primitives=result.memory_primitives,
                memory_mb=result.memory_bytes / 2**20,
            )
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
        if cfg is not None and cfg.save_map_on_shutdown and cfg.map_path and hasattr(self, "store") and hasattr(self, "map_dir"):
            try:
                self.store.save_on_shutdown(str(self._map_file()))
            except MapPathError as e:
                self.get_logger().error(f"on shutdown: map not saved: {e}")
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
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from tgsformer_core.runtime.threads import prepare_openmp

    prepare_openmp()  # before torch is imported: idle OpenMP threads sleep instead of spinning
    # The GIL switch interval (default 5 ms) is how long a Python-busy thread may keep the GIL
    # after another thread asks for it. The worker runs ~2,000 torch ops per frame and each one
    # releases the GIL and must get it back, while the executor's threads spin in Python
    # (rclpy's wait-set handling): at 5 ms a frame took 1-5 s instead of ~0.1 s and `make demo`
    # mapped 3-14 of 30 frames (4 runs of 4); at 0.2 ms it mapped 30 / 30 (4 of 4, p95 latency
    # 194-379 ms). TGSFORMER_GIL_SWITCH_S overrides it.
    sys.setswitchinterval(float(os.environ.get("TGSFORMER_GIL_SWITCH_S", "0.0002")))
    dds.APPLIED_NOTE = dds.apply_profile()  # before rclpy.init: the participant reads it
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    rc = 0
    try:
        node = MapperNode()
        executor = MultiThreadedExecutor(num_threads=3)  # sensor callbacks (reentrant) drain while a service waits for the model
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
