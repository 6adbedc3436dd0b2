"""The mapper's ROS parameters, declared once from one dataclass.

Every field of :class:`MapperConfig` becomes a parameter with its default, its help text as the
descriptor's description, and its validator; ``read_only`` fields need a restart. The
set-parameters callback rejects invalid values with a reason instead of crashing the node.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

POSE_TYPES = ("PoseStamped", "PoseWithCovarianceStamped", "Odometry", "TransformStamped")
QOS_CHOICES = ("sensor_data", "reliable")
OUTPUT_MODES = ("splat", "primitives")


def _p(default: Any, help: str, check: Callable[[Any], str | None] | None = None, read_only: bool = False):
    return field(default=default, metadata={"help": help, "check": check, "read_only": read_only})


def _positive(v) -> str | None:
    return None if float(v) > 0 else "must be > 0"


def _non_negative(v) -> str | None:
    return None if float(v) >= 0 else "must be >= 0"


def _choice(options: tuple[str, ...]) -> Callable[[Any], str | None]:
    return lambda v: None if v in options else f"must be one of {', '.join(options)}"


def _int_at_least(n: int) -> Callable[[Any], str | None]:
    return lambda v: None if int(v) >= n else f"must be an integer >= {n}"


def _unit(v) -> str | None:
    return None if 0.0 <= float(v) <= 1.0 else "must be in [0, 1]"


@dataclass
class MapperConfig:
    """Parameters of the ``mapper`` node (units in names; times in seconds)."""

    preset: str = _p("tiny", "model preset used when no checkpoint is given (tiny | paper)", _choice(("tiny", "paper")), True)
    checkpoint: str = _p("", "model checkpoint folder or .safetensors; empty = the tiny model shipped in the package", None, True)
    device: str = _p("cpu", "torch device for the model (cpu, cuda, cuda:1)", None, True)
    threads: int = _p(0, "torch / OpenMP CPU threads of the worker; 0 = OMP_NUM_THREADS, else 1 (fastest beside a busy process, README Benchmarks)", _int_at_least(0), True)
    map_frame: str = _p("map", "frame of every output and of the input poses", None, True)
    pose_type: str = _p("PoseStamped", "message type on the pose topic", _choice(POSE_TYPES), True)
    sensor_qos: str = _p("sensor_data", "QoS of the input subscriptions: sensor_data (best effort, depth 5) or reliable", _choice(QOS_CHOICES), True)
    queue_size: int = _p(4, "bounded input queue of images waiting for the worker (oldest dropped)", _int_at_least(1), True)
    max_rate_hz: float = _p(0.0, "process at most this many frames per second (0 = as fast as the worker goes); extra frames are dropped", _non_negative)
    stale_after_s: float = _p(2.0, "drop an image when it is older than the newest image by more than this", _positive)
    pose_tolerance_s: float = _p(0.1, "max distance to a pose (or half the gap between bracketing poses) for a lookup", _positive)
    pose_wait_s: float = _p(0.5, "how long an image waits for its pose / depth / camera_info before it is dropped", _positive)
    pose_buffer_s: float = _p(10.0, "how much pose history is kept", _positive)
    sync_slop_s: float = _p(0.02, "max stamp difference between image, depth and camera_info of one frame", _non_negative)
    time_jump_back_s: float = _p(1.0, "an image stamp this much older than the last processed one resets the map (a looped bag)", _positive)
    min_confidence: float = _p(0.0, "occupied voxels whose class probability is below this are not published", _unit)
    output_mode: str = _p("splat", "global map voxels: splat (memory splatted on a 0.08 m grid) or primitives (one voxel per stored Gaussian)", _choice(OUTPUT_MODES))
    map_publish_period_s: float = _p(2.0, "period of ~/map and ~/map_markers (latched); 0 disables", _non_negative)
    publish_markers: bool = _p(True, "publish ~/map_markers (MarkerArray of per-class CUBE_LISTs)")
    publish_gaussians: bool = _p(False, "publish ~/gaussians (MarkerArray of ellipsoids of the current frame)")
    diagnostics_topic: str = _p("/diagnostics", "topic of the DiagnosticArray", None, True)
    diagnostics_period_s: float = _p(1.0, "period of the diagnostics", _positive, True)
    map_path: str = _p("", "file the ~/save_map service writes (and load_map_on_start reads)")
    load_map_on_start: bool = _p(False, "load map_path at start when it exists", None, True)
    save_map_on_shutdown: bool = _p(False, "write map_path when the node shuts down")
    rerun: str = _p("", "Rerun sink: '' (off), 'save:<file.rrd>', 'spawn' or 'serve' (127.0.0.1)", None, True)

    @classmethod
    def fields_meta(cls) -> list[dataclasses.Field]:
        return list(dataclasses.fields(cls))

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            err = check_value(f.name, getattr(self, f.name))
            if err:
                raise ValueError(f"parameter {f.name}: {err}")


def check_value(name: str, value: Any) -> str | None:
    """Reason why ``value`` is not valid for parameter ``name`` (None when valid)."""
    f = {f.name: f for f in dataclasses.fields(MapperConfig)}.get(name)
    if f is None:
        return f"unknown parameter {name!r}"
    want = type(f.default)
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, want) or (want is int and isinstance(value, bool)):
        return f"expected {want.__name__}, got {type(value).__name__}"
    check = f.metadata.get("check")
    try:
        return check(value) if check else None
    except (TypeError, ValueError) as e:
        return str(e)
