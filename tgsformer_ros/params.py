"""The mapper's ROS parameters, declared once from one dataclass.

Every field of :class:`MapperConfig` becomes a parameter with its default, its help text as the
descriptor's description, its finite range (``floating_point_range`` / ``integer_range``, so
``ros2 param describe`` shows it) and its validator; ``read_only`` fields need a restart.
:func:`check_value` is the one check, used at start and by the node's on-set callback: it accepts
an int for a float parameter, refuses NaN / inf and anything outside the range with a reason,
and never raises.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from tgsformer_core.runtime.frame_sync import DEPTH_REGISTRATION_MODES, POLICIES, FrameSyncConfig

POSE_TYPES = ("PoseStamped", "PoseWithCovarianceStamped", "Odometry", "TransformStamped")
POSE_SOURCES = ("topic", "tf")
INTRINSICS_SOURCES = ("P", "K")
QOS_CHOICES = ("sensor_data", "reliable")
OUTPUT_MODES = ("splat", "primitives")


def _p(default: Any, help: str, check: Callable[[Any], str | None] | None = None, read_only: bool = False, range: tuple[float, float] | None = None):
    """One parameter: default, help, optional extra check, read-only flag, inclusive range."""
    if isinstance(default, (int, float)) and not isinstance(default, bool) and range is None:
        raise TypeError(f"numeric parameter with default {default!r} needs a finite range")
    return field(default=default, metadata={"help": help, "check": check, "read_only": read_only, "range": range})


def _choice(options: tuple[str, ...]) -> Callable[[Any], str | None]:
    def check(v: Any) -> str | None:
        return None if v in options else f"must be one of {', '.join(options)}"

    check.options = options  # read by docs/gen_node_reference.py (the reference lists the choices)
    return check


DAY_S = 86_400.0


def _extrinsic_check(v: str) -> str | None:
    try:
        parse_extrinsic(v)
    except ValueError as e:
        return str(e)
    return None


def parse_extrinsic(v: str):
    """``'x y z qx qy qz qw'`` -> ``T [4, 4]`` (None for ''); ValueError with the reason."""
    if not v.strip():
        return None
    try:
        vals = [float(x) for x in v.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"expected 7 numbers 'x y z qx qy qz qw', got {v!r}") from None
    if len(vals) != 7:
        raise ValueError(f"expected 7 numbers 'x y z qx qy qz qw', got {len(vals)}")
    from msg_conversions.poses import matrix_from_position_quat

    return matrix_from_position_quat(vals[:3], vals[3:])


def _classes_check(v: str) -> str | None:
    from tgsformer_core.runtime.projection import class_ids

    try:
        class_ids(v)
    except ValueError as e:
        return str(e)
    return None


@dataclass
class MapperConfig:
    """Parameters of the ``mapper`` node (units in names; times in seconds)."""

    preset: str = _p("tiny", "model preset used when no checkpoint is given (tiny | paper)", _choice(("tiny", "paper")), True)
    checkpoint: str = _p("", "model checkpoint folder or .safetensors; empty = the tiny model shipped in the package", None, True)
    device: str = _p("cpu", "torch device for the model (cpu, cuda, cuda:1)", None, True)
    threads: int = _p(0, "torch / OpenMP CPU threads of the worker; 0 = OMP_NUM_THREADS, else 1 (fastest beside a busy process, docs/benchmarks.md)", None, True, (0, 256))
    map_frame: str = _p("map", "frame of every output and of the input poses", None, True)
    pose_type: str = _p("PoseStamped", "message type on the pose topic", _choice(POSE_TYPES), True)
    sensor_qos: str = _p("sensor_data", "QoS of the input subscriptions: sensor_data (best effort, depth 5) or reliable", _choice(QOS_CHOICES), True)
    image_transport: str = _p("raw", "colour input: raw (sensor_msgs/Image on image) or compressed (sensor_msgs/CompressedImage JPEG / PNG on image/compressed, as image_transport publishes it)", _choice(("raw", "compressed")), True)
    depth_transport: str = _p("raw", "depth input: raw (sensor_msgs/Image on depth) or compressedDepth (image_transport's PNG format with its header, on depth/compressedDepth)", _choice(("raw", "compressedDepth")), True)
    queue_size: int = _p(4, "bounded input queue of images waiting for the worker (oldest dropped)", None, True, (1, 1000))
    frame_policy: str = _p("newest", "which waiting frame the worker maps: newest (the newest ready one; older ones are skipped_superseded, latency never grows with the queue) or all (every frame in arrival order, as tgsformer run)", _choice(POLICIES))
    max_rate_hz: float = _p(0.0, "map at most this many frames per second (0 = as fast as the worker goes); frames in between are skipped_rate", None, False, (0.0, 1000.0))
    keyframe_min_translation_m: float = _p(0.0, "map a frame only when the camera moved at least this far since the last mapped frame, or turned keyframe_min_rotation_deg (both 0 = every frame); others are skipped_keyframe", None, False, (0.0, 100.0))
    keyframe_min_rotation_deg: float = _p(0.0, "see keyframe_min_translation_m (0 = rotation is no criterion)", None, False, (0.0, 180.0))
    stale_after_s: float = _p(2.0, "drop an image whose stamp is older than the node's clock (sim or wall time) by more than this", None, False, (0.001, DAY_S))
    max_future_s: float = _p(1.0, "drop an image whose stamp is ahead of the node's clock by more than this, after waiting pose_wait_s for the clock (dropped_future)", None, False, (0.0, DAY_S))
    pose_tolerance_s: float = _p(0.1, "max distance to a pose (or half the gap between bracketing poses) for a lookup", None, False, (0.0001, 60.0))
    pose_wait_s: float = _p(0.5, "how long an image waits for its pose / depth / camera_info (or, ahead of it, the clock) before it is dropped", None, False, (0.001, 60.0))
    pose_buffer_s: float = _p(10.0, "how much pose history is kept", None, False, (0.1, 3_600.0))
    sync_slop_s: float = _p(0.02, "max stamp difference between image, depth and camera_info of one frame", None, False, (0.0, 10.0))
    time_jump_back_s: float = _p(1.0, "an image stamp this much older than the last processed one resets the map (a looped bag)", None, False, (0.001, DAY_S))
    min_confidence: float = _p(0.0, "occupied voxels whose class probability is below this are not published", None, False, (0.0, 1.0))
    floor_z_m: float = _p(0.0, "z of the floor in the world frame (metres): a model with geometric input reads heights above it; with estimate_floor, only until the floor is estimated (diagnostics floor_z_m / floor_source)", None, True, (-1000.0, 1000.0))
    estimate_floor: bool = _p(True, "estimate the floor's z from the depth frames (the lowest large up-facing surface with nothing below it) and use it instead of floor_z_m once found; false: floor_z_m always", None, True)
    output_mode: str = _p("splat", "global map voxels: splat (memory splatted on a 0.08 m grid) or primitives (one voxel per stored Gaussian)", _choice(OUTPUT_MODES))
    map_publish_period_s: float = _p(2.0, "period of ~/map, ~/map_updates and ~/map_markers (latched, built on their own thread); 0 disables (a load / reset still publishes)", None, False, (0.0, 3_600.0))
    publish_markers: bool = _p(True, "publish ~/map_markers (one CUBE_LIST per (block, class), stable ids, changed ones only)")
    max_marker_voxels: int = _p(500_000, "cube budget of ~/map_markers: past it every k-th voxel of each block is drawn (logged, diagnostics map_marker_decimation); 0 = no cap", None, False, (0, 100_000_000))
    map_markers_full_period_s: float = _p(30.0, "resend every marker this often so late-joining viewers converge (0 = only after load / reset / decimation change)", None, False, (0.0, DAY_S))
    max_primitives: int = _p(0, "most Gaussians kept in RAM; past it far regions are spilled to disk (or forgotten, spill_mode); 0 = no bound", None, True, (0, 1_000_000_000))
    max_memory_mb: float = _p(0.0, "most MiB of Gaussians kept in RAM (like max_primitives); 0 = no bound", None, True, (0.0, 1_000_000.0))
    spill_mode: str = _p("spill", "past max_primitives / max_memory_mb: spill (far regions to safetensors shards, paged back on return) or forget them", _choice(("spill", "forget")), True)
    spill_dir: str = _p("", "folder of the spilled shards; empty = a temporary folder (a save writes them next to map_path)", None, True)
    map_clearing_radius_m: float = _p(0.0, "> 0: forget the map farther than this from the camera (nvblox's map_clearing_radius_m)", None, True, (0.0, 100_000.0))
    publish_gaussians: bool = _p(False, "publish ~/gaussians (MarkerArray of ellipsoids of the current frame); may be switched at run time")
    diagnostics_topic: str = _p("/diagnostics", "topic of the DiagnosticArray", None, True)
    diagnostics_period_s: float = _p(1.0, "period of the diagnostics", None, True, (0.01, 3_600.0))
    diagnostics_window_s: float = _p(10.0, "the diagnostics level (OK / WARN / ERROR) is judged over drops and errors of this last window", None, False, (0.1, DAY_S))
    input_timeout_s: float = _p(5.0, "diagnostics report STALE when no image arrived for this long", None, False, (0.1, DAY_S))
    log_period_s: float = _p(10.0, "each kind of problem is logged at its first occurrence, then at most once per this period (with the count)", None, False, (0.0, DAY_S))
    max_speed_m_s: float = _p(5.0, "pose gate: a frame whose camera moved faster than this since the last mapped frame (plus max_jump_m) is not mapped (dropped_pose_jump) unless relocalize_frames consecutive frames agree", None, False, (0.01, 1_000.0))
    max_jump_m: float = _p(1.0, "pose gate: distance always allowed between consecutive mapped frames, whatever the time between them", None, False, (0.001, 10_000.0))
    relocalize_frames: int = _p(3, "pose gate: this many consecutive jumped frames that agree with each other are accepted as a relocalisation (pose_relocalized, logged)", None, False, (2, 1_000))
    min_valid_depth_fraction: float = _p(0.05, "frames whose share of depth pixels with a return (finite, in the model's depth range) is below this are not mapped (dropped_low_valid_depth); pixels without a return never erase the map", None, False, (0.0, 1.0))
    max_image_bytes: int = _p(64 * 2**20, "an image or depth message larger than this (bytes) is dropped on arrival (dropped_oversize_image / dropped_oversize_depth)", None, False, (1, 2**34))
    max_buffer_bytes: int = _p(256 * 2**20, "byte bound of the pending images and, separately, of the buffered depth images (oldest dropped, as with queue_size)", None, False, (1, 2**36))
    map_dir: str = _p("", "the only folder ~/save_map writes to and load_map_on_start reads from; '' = the folder of a start-up map_path, else $ROS_HOME/tgsformer_maps", None, True)
    allow_any_map_path: bool = _p(False, "let map_path be any path (absolute, '..'), as before 0.3: only for a trusted DDS domain", None, True)
    map_path: str = _p("", "map file name inside map_dir that ~/save_map writes (and load_map_on_start reads); absolute paths and '..' are refused unless allow_any_map_path")
    load_map_on_start: bool = _p(False, "load map_path at start when it exists", None, True)
    save_map_on_shutdown: bool = _p(False, "write map_path when the node shuts down")
    rerun: str = _p("", "Rerun sink: '' (off), 'save:<file.rrd>', 'spawn' or 'serve' (127.0.0.1)", None, True)
    # ---- the object layer (tgsformer_core.mapping.objects): ~/objects, ~/object_markers, ~/find_objects
    publish_objects: bool = _p(True, "keep the object layer (connected components of the object classes in the global map) and publish ~/objects (vision_msgs/Detection3DArray, latched) and ~/object_markers on change; ~/find_objects answers from it")
    objects_min_voxel_confidence: float = _p(0.3, "a map voxel takes part in an object only when its class probability is at least this", None, False, (0.0, 1.0))
    objects_min_voxels: int = _p(60, "an object is reported when it has at least this many 0.08 m voxels", None, False, (1, 10_000_000))
    objects_min_mean_confidence: float = _p(0.4, "an object is reported when the mean class probability of its voxels is at least this (its score)", None, False, (0.0, 1.0))
    objects_min_part_voxels: int = _p(400, "a class-consistent part of a cluster of object voxels (any object class, 26-connected) is an object of its own only with at least this many voxels; smaller parts join the cluster's largest such part (1 = every class-consistent component is an object)", None, False, (1, 10_000_000))
    objects_reid_updates: int = _p(10, "an object that vanishes (e.g. its voxels dip below objects_min_voxel_confidence) keeps its id this many map updates: a new object overlapping its last voxels takes the id back (0 = every vanished id retires)", None, False, (0, 10_000))
    # ---- robot integration: TF, sensors, the 2D map for Nav2
    pose_source: str = _p("topic", "where the camera pose comes from: topic (the pose topic, composed with TF when its frames are not map_frame / the camera) or tf (map_frame <- camera_frame from /tf + /tf_static at the image stamp; no pose topic)", _choice(POSE_SOURCES), True)
    camera_frame: str = _p("", "the camera's optical frame for TF lookups; empty = the image's header.frame_id", None, True)
    camera_extrinsic: str = _p("", "'x y z qx qy qz qw': the camera optical frame in the pose topic's child frame (e.g. base_link), used when TF does not have that link; empty = TF only", _extrinsic_check, True)
    tf_cache_s: float = _p(10.0, "history kept per dynamic TF link", None, True, (0.1, 3_600.0))
    depth_registration: str = _p("auto", "auto: depth whose depth/camera_info or frame differs from the colour image's is registered to it (reprojected with TF between the two optical frames, nearest surface per pixel; a missing transform is dropped_depth_no_transform); off: depth is taken as registered (same aspect required, the behaviour before registration); require_aligned: such depth is dropped (dropped_depth_unregistered)", _choice(DEPTH_REGISTRATION_MODES))
    require_registered_depth: bool = _p(True, "depth without its own depth/camera_info (nothing to register it with) whose frame_id differs from the colour image's is dropped unless TF shows the frames coincide (dropped_depth_unregistered)")
    intrinsics_source: str = _p("P", "camera matrix from camera_info: P (of the rectified image; K when P is all zeros) or K", _choice(INTRINSICS_SOURCES))
    publish_projected_map: bool = _p(True, "publish ~/projected_map (nav_msgs/OccupancyGrid, latched) and ~/projected_map_updates every map_publish_period_s")
    projection_min_z_m: float = _p(0.1, "lowest voxel centre (map frame z) that makes a ~/projected_map cell occupied; also the bottom of the band where depth rays mark cells free", None, False, (-100.0, 100.0))
    projection_max_z_m: float = _p(2.0, "highest voxel centre that makes a ~/projected_map cell occupied (top of the band)", None, False, (-100.0, 100.0))
    projection_exclude_classes: str = _p("floor,ceiling", "comma-separated classes that never make a ~/projected_map cell occupied", _classes_check)
    projection_resolution_m: float = _p(0.08, "cell size of ~/projected_map", None, True, (0.01, 10.0))

    @classmethod
    def fields_meta(cls) -> list[dataclasses.Field]:
        return list(dataclasses.fields(cls))

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            err = check_value(f.name, getattr(self, f.name))
            if err:
                raise ValueError(f"parameter {f.name}: {err}")

    def spill_config(self):
        """The memory's bounded-RAM policy (:class:`~tgsformer_core.mapping.spill.SpillConfig`)."""
        from tgsformer_core.mapping.spill import SpillConfig

        return SpillConfig(max_primitives=self.max_primitives, max_memory_mb=self.max_memory_mb, mode=self.spill_mode, spill_dir=self.spill_dir, clearing_radius_m=self.map_clearing_radius_m)

    def object_config(self):
        """The object layer's thresholds (:class:`~tgsformer_core.mapping.objects.ObjectConfig`)."""
        from tgsformer_core.mapping.objects import ObjectConfig

        return ObjectConfig(
            min_voxel_confidence=self.objects_min_voxel_confidence, min_voxels=self.objects_min_voxels, min_mean_confidence=self.objects_min_mean_confidence,
            min_part_voxels=self.objects_min_part_voxels, reid_updates=self.objects_reid_updates,
        )

    def sync_config(self, needs_depth: bool) -> FrameSyncConfig:
        """The :class:`FrameSyncConfig` these parameters describe."""
        return FrameSyncConfig(
            policy=self.frame_policy, queue_size=self.queue_size, max_rate_hz=self.max_rate_hz, stale_after_s=self.stale_after_s,
            max_future_s=self.max_future_s, pose_tolerance_s=self.pose_tolerance_s, pose_wait_s=self.pose_wait_s,
            pose_buffer_s=self.pose_buffer_s, sync_slop_s=self.sync_slop_s, time_jump_back_s=self.time_jump_back_s,
            keyframe_min_translation_m=self.keyframe_min_translation_m, keyframe_min_rotation_deg=self.keyframe_min_rotation_deg,
            needs_depth=needs_depth, max_buffer_bytes=self.max_buffer_bytes, depth_registration=self.depth_registration,
        )  # fmt: skip


_FIELDS = {f.name: f for f in dataclasses.fields(MapperConfig)}


def is_float_field(name: str) -> bool:
    f = _FIELDS.get(name)
    return f is not None and type(f.default) is float


def coerce(name: str, value: Any) -> Any:
    """``value`` as the field's type where that is lossless (an int for a float field)."""
    if is_float_field(name) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _fmt(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def check_value(name: str, value: Any) -> str | None:
    """Reason why ``value`` is not valid for parameter ``name`` (None when valid)."""
    f = _FIELDS.get(name)
    if f is None:
        return f"unknown parameter {name!r}"
    want = type(f.default)
    value = coerce(name, value)
    if not isinstance(value, want) or (want is int and isinstance(value, bool)):
        return f"expected {want.__name__}, got {type(value).__name__}"
    rng = f.metadata.get("range")
    if rng is not None:
        lo, hi = rng
        if want is float and not math.isfinite(value):
            return f"must be a finite number in [{_fmt(lo)}, {_fmt(hi)}], got {value}"
        if not lo <= value <= hi:
            kind = "an integer" if want is int else "a number"
            return f"must be {kind} in [{_fmt(lo)}, {_fmt(hi)}], got {_fmt(value)}"
    check = f.metadata.get("check")
    try:
        return check(value) if check else None
    except (TypeError, ValueError) as e:
        return str(e)


def descriptor_for(f: dataclasses.Field):
    """The ``rcl_interfaces/ParameterDescriptor`` of one field: help text, read-only flag and
    its range, so tools show them and rclpy enforces the range before our callback runs."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=f.metadata["help"], read_only=bool(f.metadata.get("read_only")))
    rng = f.metadata.get("range")
    if rng is not None:
        if type(f.default) is float:
            desc.floating_point_range = [FloatingPointRange(from_value=float(rng[0]), to_value=float(rng[1]), step=0.0)]
        else:
            desc.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
    return desc


def defaults_yaml() -> str:
    """``config/mapper.yaml``: every parameter with its default, help, range and read-only flag
    (``python -m tgsformer_ros.params > config/mapper.yaml`` regenerates it; a test compares)."""
    import yaml

    lines = [
        "# Parameters of the tgsformer mapper node (every field of tgsformer_ros.params.MapperConfig).",
        "# Generated from the dataclass defaults (python -m tgsformer_ros.params); edit values, keep the keys.",
        "mapper:",
        "  ros__parameters:",
    ]
    for f in dataclasses.fields(MapperConfig):
        notes = []
        rng = f.metadata.get("range")
        if rng is not None:
            notes.append(f"range [{_fmt(rng[0])}, {_fmt(rng[1])}]")
        if f.metadata.get("read_only"):
            notes.append("read-only: restart to change")
        lines.append(f"    # {f.metadata['help']}" + (f"  ({'; '.join(notes)})" if notes else ""))
        value = yaml.safe_dump({f.name: f.default}, default_flow_style=True, width=10_000).strip()[1:-1]
        lines.append(f"    {value}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(defaults_yaml(), end="")
