"""One frame-sync policy for the node and ``tgsformer run``: image / depth / camera_info / pose in,
"ready" / "retry later" / "drop (reason)" / "skip (reason)" out.

Pure Python (no ROS, no torch): the node feeds it from its subscription callbacks and polls it
from its worker; ``bags/run.py`` feeds it the bag in log-time order and polls after every message.
Both therefore make the same decisions and count them under the same names (:class:`Reason`).

Two clocks, both passed in by the caller:

- ``now_ns``: the node's clock (ROS time: sim time from ``/clock`` or wall time; the bag's log
  time offline). Staleness and far-future stamps are judged against it, never against the
  largest stamp seen (one far-future stamp must not make every later frame stale). ``None`` or
  ``<= 0`` means "no clock yet" (sim time before the first ``/clock``): those checks are skipped.
- ``steady_ns``: a monotonic clock for "how long has this image waited" (``pose_wait_s``);
  the bag's log time offline.

Outcomes, in the order they are checked for each pending image:

1. ``dropped_future``: stamped more than ``max_future_s`` after ``now``, still so after waiting
   ``pose_wait_s`` (with sim time an image can overtake its ``/clock``: separate topics, and the
   first frame of a bag played after another jumps the clock forward).
2. ``dropped_stale``: older than ``now`` by more than ``stale_after_s``.
3. ``skipped_rate``: within ``1 / max_rate_hz`` of the last mapped frame (policy, not a loss).
4. camera_info (nearest within ``sync_slop_s``, else the newest) missing -> wait, then
   ``dropped_no_camera_info``; its size differs from the image -> ``dropped_size_mismatch``.
   When the camera publishes one camera_info per image (most of the last images got one within
   ``sync_slop_s``), an image whose own camera_info has not arrived yet waits for it (up to
   ``pose_wait_s``) instead of taking the newest: image and camera_info are separate DDS topics,
   their order of arrival is not guaranteed, and the newest may describe another size.
   The same holds for the depth image's own camera_info (of another camera, after a bag of
   another robot: the newest can have the same size and other intrinsics).
5. depth (when needed) within ``sync_slop_s`` missing -> wait, then ``dropped_no_depth``. Then
   its geometry (``depth_registration``, see :class:`FrameSyncConfig`): depth in the colour
   image's frame whose camera_info (``add_depth_camera_info``) is the colour K scaled to its size,
   or that has no camera_info at all, is *aligned* (used as it is; not the colour image's aspect
   ratio -> ``dropped_depth_aspect``, after waiting ``pose_wait_s`` for a depth camera_info that
   could register it). Other depth is registered with ``auto``: the frame carries ``T_color_depth``
   (identity in the same frame, else the ``depth_transform`` lookup: a TF error waits, then
   ``dropped_depth_no_transform``); with ``require_aligned`` it is ``dropped_depth_unregistered``.
   A depth camera_info whose size is not the depth image's -> ``dropped_size_mismatch``.
6. pose (interpolated, :class:`~tgsformer_core.runtime.pose_buffer.PoseBuffer`) not there yet
   -> wait up to ``pose_wait_s`` (counted once as ``retried``), then the nearest pose within
   tolerance or ``dropped_no_pose``.
7. ``skipped_keyframe``: the camera moved less than ``keyframe_min_translation_m`` and turned less
   than ``keyframe_min_rotation_deg`` since the last mapped frame (both 0 = off, the default).
8. ready. With ``policy="newest"`` the newest ready image is taken and every older pending one is
   ``skipped_superseded`` (the worker is slower than the camera: keep the map fresh, latency does
   not grow with the queue); with ``policy="all"`` images are taken in arrival order, the head
   waiting for its inputs blocks the others (every frame mapped, as ``tgsformer run`` does).

A ready frame whose stamp is more than ``time_jump_back_s`` before the last mapped one carries
``reset_map=True`` (a looped bag); a pose that far back clears the pose buffer. The caller maps
the frame and then calls :meth:`FrameSync.mapped` (rate limit, keyframes and jumps refer to it).
Images beyond ``queue_size`` or ``max_buffer_bytes`` leave oldest first: ``dropped_queue_full``
with ``policy="all"``; with ``policy="newest"`` one that had everything it needs is
``skipped_superseded`` (a newer frame replaces it), one still waiting for its inputs
``dropped_queue_full``. Buffered depth images are bounded by ``side_buffer`` and
``max_buffer_bytes`` too.
"""

from __future__ import annotations

import collections
import enum
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.depth_registration import depth_is_aligned, register_depth_to_image
from tgsformer_core.runtime.bounded_queue import BoundedQueue
from tgsformer_core.runtime.pose_buffer import Interpolate, Lookup, PoseBuffer, nearest_within
from tgsformer_core.runtime.tf_tree import POSE_FRAME_MISMATCH, TF_EXTRAPOLATION, TF_UNCONNECTED, TfError

DepthTransform = Callable[[str, str, int], np.ndarray]
"""``(target_frame, source_frame, stamp_ns) -> T_target_source [4, 4]``; raises
:class:`~tgsformer_core.runtime.tf_tree.TfError` (the node's TF lookup; ``tgsformer run``: the bag's
``/tf_static``). Gives ``T_color_depth`` for depth in its own optical frame."""
CameraPose = Callable[[int, "np.ndarray | None", Any], np.ndarray]
"""``(stamp_ns, T_buffered [4, 4] or None, image payload) -> T_map_cam [4, 4]``; raises
:class:`~tgsformer_core.runtime.tf_tree.TfError`. The node's TF path (see :class:`FrameSync`)."""
_TF_REASONS = {TF_EXTRAPOLATION: "TF_EXTRAPOLATION", TF_UNCONNECTED: "TF_UNCONNECTED", POSE_FRAME_MISMATCH: "POSE_FRAME"}


class Reason(str, enum.Enum):
    """Every name a frame-sync decision is counted under (the diagnostics keys)."""

    # drops: the frame could not be mapped
    FUTURE = "dropped_future"
    STALE = "dropped_stale"
    QUEUE_FULL = "dropped_queue_full"
    NO_CAMERA_INFO = "dropped_no_camera_info"
    NO_DEPTH = "dropped_no_depth"
    NO_POSE = "dropped_no_pose"
    SIZE_MISMATCH = "dropped_size_mismatch"
    DEPTH_ASPECT = "dropped_depth_aspect"
    DEPTH_UNREGISTERED = "dropped_depth_unregistered"
    DEPTH_NO_TRANSFORM = "dropped_depth_no_transform"
    # the camera pose from TF (or a pose topic composed with TF) could not be had
    TF_EXTRAPOLATION = "dropped_tf_extrapolation"
    TF_UNCONNECTED = "dropped_tf_unconnected"
    POSE_FRAME = "dropped_pose_frame_mismatch"
    # skips: left out on purpose, by policy
    RATE = "skipped_rate"
    SUPERSEDED = "skipped_superseded"
    KEYFRAME = "skipped_keyframe"
    # neither: an image that had to wait (counted once per image), a map reset on a jump back
    RETRIED = "retried"
    TIME_JUMP = "time_jump_resets"

    @property
    def is_drop(self) -> bool:
        return self.value.startswith("dropped_")

    @property
    def is_skip(self) -> bool:
        return self.value.startswith("skipped_")


LEGACY_NAMES = {Reason.RATE: "dropped_over_rate"}
"""Counter names of 0.1 kept readable in the diagnostics (same value; not counted as a drop)."""

POLICIES = ("newest", "all")
DEPTH_REGISTRATION_MODES = ("auto", "off", "require_aligned")


class Kind(enum.Enum):
    READY = "ready"
    RETRY = "retry"
    DROP = "drop"
    SKIP = "skip"


@dataclass
class FrameSyncConfig:
    """The sync policy's knobs (the node's parameters of the same names; times in seconds)."""

    policy: str = "newest"
    """``newest``: map the newest ready image, skip older ones; ``all``: every image in order."""
    queue_size: int = 4
    """Pending images kept (oldest dropped beyond it)."""
    max_rate_hz: float = 0.0
    """Map at most this many frames per second (0 = no limit)."""
    stale_after_s: float = 2.0
    """Drop an image older than the clock by more than this."""
    max_future_s: float = 1.0
    """Drop an image stamped more than this after the clock."""
    pose_tolerance_s: float = 0.1
    pose_wait_s: float = 0.5
    """How long (steady clock) an image waits for its pose / depth / camera_info."""
    pose_buffer_s: float = 10.0
    sync_slop_s: float = 0.02
    """Max stamp difference between image, depth and camera_info of one frame."""
    time_jump_back_s: float = 1.0
    keyframe_min_translation_m: float = 0.0
    keyframe_min_rotation_deg: float = 0.0
    needs_depth: bool = True
    """The model's depth prior is the sensor: an image without depth cannot be mapped."""
    side_buffer: int = 32
    """Depth images and camera_infos kept for matching."""
    max_buffer_bytes: int = 256 * 2**20
    """Byte bound of the pending images and, separately, of the buffered depth images (sizes
    given to ``add_image`` / ``add_depth``); the oldest go first, as with the count bounds."""
    depth_registration: str = "auto"
    """``auto``: depth whose camera_info or frame differs from the colour image's is registered to
    it (``SyncedFrame.T_color_depth``); ``off``: depth is taken as registered (the behaviour before
    registration: same aspect required); ``require_aligned``: such depth is dropped
    (``dropped_depth_unregistered``)."""

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise InputError(f"policy: expected one of {POLICIES}, got {self.policy!r}")
        if self.depth_registration not in DEPTH_REGISTRATION_MODES:
            raise InputError(f"depth_registration: expected one of {DEPTH_REGISTRATION_MODES}, got {self.depth_registration!r}")
        for name in (
            "max_rate_hz",
            "stale_after_s",
            "max_future_s",
            "pose_tolerance_s",
            "pose_wait_s",
            "pose_buffer_s",
            "sync_slop_s",
            "time_jump_back_s",
            "keyframe_min_translation_m",
            "keyframe_min_rotation_deg",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name}: expected a finite number >= 0, got {v!r}")
        if not (isinstance(self.queue_size, int) and self.queue_size >= 1):
            raise InputError(f"queue_size: expected an integer >= 1, got {self.queue_size!r}")
        if isinstance(self.max_buffer_bytes, bool) or not (isinstance(self.max_buffer_bytes, int) and self.max_buffer_bytes >= 1):
            raise InputError(f"max_buffer_bytes: expected an integer >= 1, got {self.max_buffer_bytes!r}")


_INFO_HISTORY = 8
"""How many recent image stamps judge whether camera_info comes once per image."""


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


@dataclass
class SyncedFrame:
    """One image with everything it needs, ready to map."""

    stamp_ns: int
    image: Any
    """The caller's image payload (a message, an array), untouched."""
    image_hw: tuple[int, int]
    K: np.ndarray
    """``[3, 3]`` intrinsics of the image (from the matched camera_info)."""
    T_world_cam: np.ndarray
    """``[4, 4]`` camera optical frame -> map."""
    depth: Any | None
    """The caller's depth payload, or None when the model does not need depth."""
    received_steady_ns: int
    reset_map: bool = False
    """The stamp jumped back by more than ``time_jump_back_s``: reset the map first."""
    T_color_depth: np.ndarray | None = None
    """``[4, 4]`` depth optical -> colour optical when the depth must be registered
    (:meth:`register_depth`); None: the depth is aligned to the image (used as it is)."""
    depth_K: np.ndarray | None = None
    """``[3, 3]`` intrinsics of the depth image (its camera_info), None without one."""
    depth_dist: np.ndarray | None = None
    """plumb_bob coefficients of the depth camera, None without distortion."""

    @property
    def needs_registration(self) -> bool:
        return self.T_color_depth is not None

    def register_depth(self, depth_m: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
        """``depth_m [Hd, Wd]`` metres (this frame's depth, converted) -> ``[out_hw] float32`` in
        the colour view, registered when :attr:`needs_registration`, else returned as it is."""
        if self.T_color_depth is None:
            return depth_m
        return register_depth_to_image(depth_m, self.depth_K, self.T_color_depth, self.K, self.image_hw, out_hw, self.depth_dist)


@dataclass
class Decision:
    kind: Kind
    stamp_ns: int
    reason: Reason | None = None
    """Why (for DROP / SKIP; ``RETRIED`` for a first retry)."""
    detail: str = ""
    """A human-readable explanation (for the log)."""
    frame: SyncedFrame | None = None
    """Set when ``kind`` is READY."""


@dataclass
class _Pending:
    stamp_ns: int
    payload: Any
    hw: tuple[int, int]
    received_steady_ns: int
    first_try_steady_ns: int | None = None
    retried: bool = False
    nbytes: int = 0
    frame_id: str = ""


class _InfoCadence:
    """Whether a camera_info stream comes once per image: the last images' stamps -> whether a
    camera_info within ``sync_slop_s`` was seen for each (at the image's arrival or later)."""

    def __init__(self) -> None:
        self._seen: collections.OrderedDict[int, bool] = collections.OrderedDict()

    def message(self, stamp_ns: int, has_info: bool) -> None:
        """An image (or depth image) arrived; ``has_info``: a camera_info within slop is buffered."""
        self._seen[stamp_ns] = has_info
        self._seen.move_to_end(stamp_ns)
        while len(self._seen) > _INFO_HISTORY:
            self._seen.popitem(last=False)

    def info(self, stamp_ns: int, slop_ns: int) -> None:
        """A camera_info arrived: the images within ``slop_ns`` of it have theirs."""
        for image_stamp in self._seen:
            if abs(image_stamp - stamp_ns) <= slop_ns:
                self._seen[image_stamp] = True

    def per_message(self, stamp_ns: int) -> bool:
        """At least 3 of the other recent images, and at least half of them, got a camera_info
        within slop. A latched or sparse camera_info (or none matched yet) is not per image:
        then an image takes the newest at once."""
        others = [seen for s, seen in self._seen.items() if s != stamp_ns]
        return len(others) >= 3 and 2 * sum(others) >= len(others)


@dataclass
class _Info:
    stamp_ns: int
    K: np.ndarray
    hw: tuple[int, int]


@dataclass
class _Depth:
    stamp_ns: int
    payload: Any
    hw: tuple[int, int]
    frame_id: str = ""


@dataclass
class _DepthInfo(_Info):
    dist: np.ndarray | None = None


@dataclass
class _Mapped:
    stamp_ns: int
    T_world_cam: np.ndarray


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the relative rotation ``R_a^T R_b`` (``[3, 3]`` each), degrees in [0, 180]."""
    c = (float(np.trace(np.asarray(R_a).T @ np.asarray(R_b))) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


class FrameSync:
    """Pairs images with depth, camera_info and pose; decides what to map (see the module doc).

    Thread-safe: ``add_*`` may be called from callback threads while one worker polls.

    Args:
        config: the policy.
        interpolate: SE(3) interpolation for the pose buffer (``msg_conversions.poses.interpolate_pose``).
        camera_pose: where the camera pose comes from when it is not the buffered pose itself:
            called with the stamp, the buffered (interpolated) pose or None with ``tf_only``, and
            the image payload; a :class:`TfError` makes the image wait (up to ``pose_wait_s``) and
            then drop as ``dropped_tf_extrapolation`` / ``dropped_tf_unconnected`` /
            ``dropped_pose_frame_mismatch``. None: the buffered pose is the camera pose.
        tf_only: the pose comes from ``camera_pose`` alone (``pose_source: tf``; no pose topic).
        depth_transform: ``T_color_depth`` of depth in its own frame (see :data:`DepthTransform`);
            None: such depth cannot be registered (``dropped_depth_no_transform``).
    """

    def __init__(
        self,
        config: FrameSyncConfig,
        *,
        interpolate: Interpolate,
        camera_pose: CameraPose | None = None,
        tf_only: bool = False,
        depth_transform: DepthTransform | None = None,
    ) -> None:
        self._lock = threading.Lock()
        self._camera_pose = camera_pose
        self._depth_transform = depth_transform
        self._tf_only = bool(tf_only and camera_pose is not None)
        self.config = config
        self._images: BoundedQueue[_Pending] = BoundedQueue(config.queue_size, config.max_buffer_bytes)
        self._depths: BoundedQueue[_Depth] = BoundedQueue(config.side_buffer, config.max_buffer_bytes)
        self._infos: collections.deque[_Info] = collections.deque(maxlen=config.side_buffer)
        self._depth_infos: collections.deque[_DepthInfo] = collections.deque(maxlen=config.side_buffer)
        # per-image camera_info streams (colour, depth) told from latched / sparse ones
        self._info_cadence = _InfoCadence()
        self._depth_info_cadence = _InfoCadence()
        self.poses = PoseBuffer(_ns(config.pose_buffer_s), _ns(config.pose_tolerance_s), interpolate=interpolate)
        self._last: _Mapped | None = None
        self.max_queue_seen = 0

    # ------------------------------------------------------------------ configuration

    def reconfigure(self, config: FrameSyncConfig) -> None:
        """Apply a new policy (run-time parameter change); pending inputs are kept."""
        with self._lock:
            self.config = config
            self._images.resize(config.queue_size, config.max_buffer_bytes)
            self._depths.resize(config.side_buffer, config.max_buffer_bytes)
            self.poses.tolerance_ns = _ns(config.pose_tolerance_s)
            self.poses.max_age_ns = _ns(config.pose_buffer_s)

    def forget_mapped(self) -> None:
        """Forget the last mapped frame (after a map reset: no rate / keyframe / jump reference)."""
        with self._lock:
            self._last = None

    # ------------------------------------------------------------------ inputs

    def add_image(self, stamp_ns: int, payload: Any, hw: tuple[int, int], steady_ns: int, nbytes: int = 0, frame_id: str = "") -> list[Decision]:
        """Queue an image (``hw`` = its height, width; ``nbytes`` = its size, for the byte
        bound; ``frame_id`` = its optical frame, for depth registration); returns the images
        dropped for room (oldest first)."""
        out = []
        with self._lock:
            item = _Pending(int(stamp_ns), payload, (int(hw[0]), int(hw[1])), int(steady_ns), nbytes=int(nbytes), frame_id=str(frame_id))
            self._info_cadence.message(item.stamp_ns, self._nearest(self._infos, item.stamp_ns) is not None)
            for old in self._images.append(item, item.nbytes):
                out.append(self._evict(old, int(steady_ns)))
            self.max_queue_seen = max(self.max_queue_seen, len(self._images))
        return out

    def _evict(self, old: _Pending, steady_ns: int) -> Decision:
        """The oldest image leaves a full queue. With ``policy="all"`` that is a loss
        (``dropped_queue_full``). With ``policy="newest"`` it is judged as it stands: had it
        everything it needs, a newer image supersedes it (``skipped_superseded``, the policy);
        a frame that could never be mapped keeps its reason (``dropped_size_mismatch``, a skip
        by rate / keyframe, ...); one still waiting for its inputs is ``dropped_queue_full``."""
        full = f"input queue full ({self.config.queue_size} images, max_buffer_bytes={self.config.max_buffer_bytes}): the worker is slower than the images arrive; the oldest is dropped"
        if self.config.policy == "all":
            return Decision(Kind.DROP, old.stamp_ns, Reason.QUEUE_FULL, full)
        d = self._evaluate(old, None, steady_ns, final=False)
        if d.kind is Kind.READY:
            return Decision(
                Kind.SKIP,
                old.stamp_ns,
                Reason.SUPERSEDED,
                "the queue is full of newer frames: the worker is slower than the camera, so the newest frames are kept",
            )
        if d.kind is Kind.RETRY:
            return Decision(Kind.DROP, old.stamp_ns, Reason.QUEUE_FULL, full)
        return d

    def add_depth(self, stamp_ns: int, payload: Any, hw: tuple[int, int], nbytes: int = 0, frame_id: str = "") -> None:
        """Buffer a depth image (``nbytes`` = its size, for the byte bound; oldest evicted;
        ``frame_id`` = its optical frame, '' = the colour image's)."""
        with self._lock:
            self._depths.append(_Depth(int(stamp_ns), payload, (int(hw[0]), int(hw[1])), str(frame_id)), int(nbytes))
            self._depth_info_cadence.message(int(stamp_ns), self._nearest(self._depth_infos, int(stamp_ns)) is not None)

    def add_depth_camera_info(self, stamp_ns: int, K: np.ndarray, hw: tuple[int, int], dist: np.ndarray | None = None) -> None:
        """Buffer the depth image's own camera_info: ``K [3, 3]``, ``(H, W)``, plumb_bob ``dist``."""
        with self._lock:
            d = None if dist is None or not np.any(np.asarray(dist)) else np.asarray(dist, dtype=np.float64)
            self._depth_infos.append(_DepthInfo(int(stamp_ns), np.asarray(K, dtype=np.float64), (int(hw[0]), int(hw[1])), d))
            self._depth_info_cadence.info(int(stamp_ns), _ns(self.config.sync_slop_s))

    @property
    def has_depth_camera_info(self) -> bool:
        """Whether a depth camera_info has been buffered."""
        return bool(self._depth_infos)

    @property
    def buffered_bytes(self) -> int:
        """Bytes held by pending images and buffered depth images (as given to ``add_*``)."""
        return self._images.nbytes + self._depths.nbytes

    def add_camera_info(self, stamp_ns: int, K: np.ndarray, hw: tuple[int, int]) -> None:
        with self._lock:
            self._infos.append(_Info(int(stamp_ns), np.asarray(K), (int(hw[0]), int(hw[1]))))
            self._info_cadence.info(int(stamp_ns), _ns(self.config.sync_slop_s))

    def add_pose(self, stamp_ns: int, T_world_cam: np.ndarray) -> bool:
        """Buffer a pose; a stamp more than ``time_jump_back_s`` before the newest clears the
        buffer first (a looped bag). Returns True when it did."""
        with self._lock:
            newest = self.poses.newest_ns
            jumped = newest is not None and stamp_ns < newest - _ns(self.config.time_jump_back_s)
            if jumped:
                self.poses.clear()
            self.poses.add(int(stamp_ns), T_world_cam)
            return jumped

    def __len__(self) -> int:
        return len(self._images)

    @property
    def queue_len(self) -> int:
        return len(self._images)

    # ------------------------------------------------------------------ decisions

    def poll(self, now_ns: int | None, steady_ns: int, final: bool = False) -> list[Decision]:
        """Decide what can be decided now: every drop / skip / first retry, then at most one
        READY decision, always last. ``final``: no more input will come (end of a bag): nothing
        waits any longer."""
        with self._lock:
            if self.config.policy == "all":
                return self._poll_in_order(now_ns, steady_ns, final)
            return self._poll_newest(now_ns, steady_ns, final)

    def mapped(self, frame: SyncedFrame) -> None:
        """The caller mapped ``frame``: it is the reference for rate, keyframes and jumps."""
        with self._lock:
            self._last = _Mapped(frame.stamp_ns, np.asarray(frame.T_world_cam))

    def _poll_in_order(self, now_ns: int | None, steady_ns: int, final: bool) -> list[Decision]:
        out: list[Decision] = []
        while self._images:
            item = self._images[0]
            d = self._evaluate(item, now_ns, steady_ns, final)
            if d.kind is Kind.RETRY:
                if d.reason is not None:
                    out.append(d)
                return out
            self._images.popleft()
            out.append(d)
            if d.kind is Kind.READY:
                return out
        return out

    def _poll_newest(self, now_ns: int | None, steady_ns: int, final: bool) -> list[Decision]:
        out: list[Decision] = []
        verdicts = [(item, self._evaluate(item, now_ns, steady_ns, final)) for item in self._images]
        ready_at = max((i for i, (_, d) in enumerate(verdicts) if d.kind is Kind.READY), default=None)
        keep: BoundedQueue[_Pending] = BoundedQueue(self._images.max_items, self._images.max_bytes)
        for i, (item, d) in enumerate(verdicts):
            if ready_at is not None and i < ready_at and d.kind in (Kind.READY, Kind.RETRY):
                out.append(
                    Decision(
                        Kind.SKIP,
                        item.stamp_ns,
                        Reason.SUPERSEDED,
                        "a newer frame was ready: the worker is slower than the camera, so the newest frame is mapped and older ones are skipped",
                    )
                )
            elif d.kind is Kind.RETRY:
                if d.reason is not None:
                    out.append(d)
                keep.append(item, item.nbytes)
            elif i != ready_at:
                out.append(d)
        self._images = keep
        if ready_at is not None:
            out.append(verdicts[ready_at][1])
        return out

    def _nearest(self, buf, stamp_ns: int):
        best = min(buf, key=lambda it: abs(it.stamp_ns - stamp_ns), default=None)
        if best is None or abs(best.stamp_ns - stamp_ns) > _ns(self.config.sync_slop_s):
            return None
        return best

    def _evaluate(self, item: _Pending, now_ns: int | None, steady_ns: int, final: bool) -> Decision:
        """The verdict for one pending image (does not remove it)."""
        cfg = self.config
        stamp = item.stamp_ns
        if item.first_try_steady_ns is None:
            item.first_try_steady_ns = steady_ns
        timed_out = final or steady_ns - item.first_try_steady_ns >= _ns(cfg.pose_wait_s)
        if now_ns is not None and now_ns > 0:
            if stamp - now_ns > _ns(cfg.max_future_s):
                if not timed_out:  # sim time: this image may have overtaken its /clock (a bag after a clock jump)
                    return self._retry(item)
                return Decision(
                    Kind.DROP,
                    stamp,
                    Reason.FUTURE,
                    f"image stamped {(stamp - now_ns) / 1e9:.3g} s after the node's clock (max_future_s={cfg.max_future_s}; after waiting pose_wait_s={cfg.pose_wait_s})",
                )
            if now_ns - stamp > _ns(cfg.stale_after_s):
                return Decision(
                    Kind.DROP,
                    stamp,
                    Reason.STALE,
                    f"image is {(now_ns - stamp) / 1e9:.3g} s older than the node's clock (stale_after_s={cfg.stale_after_s}; replaying a bag? use_sim_time with /clock)",
                )
        last = self._last
        if cfg.max_rate_hz > 0 and last is not None and 0 <= stamp - last.stamp_ns < int(1e9 / cfg.max_rate_hz):
            return Decision(Kind.SKIP, stamp, Reason.RATE, f"max_rate_hz={cfg.max_rate_hz}")
        missing: tuple[Reason, str] | None = None
        info = self._nearest(self._infos, stamp)
        if info is None and self._infos and (timed_out or not self._info_cadence.per_message(stamp)):
            info = self._infos[-1]
        depth = None
        registration: tuple[np.ndarray, _DepthInfo] | None = None
        if info is None:
            # none received yet, or (a per-image stream) this image's own is still in flight:
            # wait; once timed out the newest is taken above, so only "none at all" drops
            missing = (Reason.NO_CAMERA_INFO, "no camera_info received yet: images wait, then are dropped")
        elif info.hw != item.hw:
            return Decision(Kind.DROP, stamp, Reason.SIZE_MISMATCH, f"image is {item.hw[1]}x{item.hw[0]} but camera_info says {info.hw[1]}x{info.hw[0]}")
        elif cfg.needs_depth:
            depth = self._nearest(self._depths, stamp)
            if depth is None:
                missing = (Reason.NO_DEPTH, f"no depth image within sync_slop_s={cfg.sync_slop_s} of the colour image (the model's depth prior is 'sensor')")
            else:
                geometry = self._depth_geometry(item, info, depth, timed_out)
                if isinstance(geometry, Decision):
                    return geometry
                if isinstance(geometry, tuple) and isinstance(geometry[0], Reason):
                    missing = geometry
                else:
                    registration = geometry
        T = None
        if missing is None and not self._tf_only:
            res = self.poses.lookup(stamp)
            if res.status is Lookup.OK:
                T = res.T_world_cam
            elif not timed_out:
                missing = (Reason.NO_POSE, "")  # retry: the bracketing pose may still be in flight
            elif res.status is Lookup.RETRY:
                T = nearest_within(self.poses, stamp)
                if T is None:
                    missing = (
                        Reason.NO_POSE,
                        f"no pose within pose_tolerance_s={cfg.pose_tolerance_s} of image stamps after waiting pose_wait_s={cfg.pose_wait_s}: check the pose topic and stamps",
                    )
            else:
                missing = (
                    Reason.NO_POSE,
                    f"no pose for image stamp ({res.status.value}): poses must bracket image stamps within pose_tolerance_s={cfg.pose_tolerance_s}",
                )
        if missing is None and self._camera_pose is not None:
            try:
                T = self._camera_pose(stamp, T, item.payload)
            except TfError as e:  # wait for TF (a transform in flight, a late /tf_static), then drop
                missing = (getattr(Reason, _TF_REASONS.get(e.reason, "TF_UNCONNECTED")), f"{e} (after waiting pose_wait_s={cfg.pose_wait_s})")
        if missing is not None:
            if timed_out:
                return Decision(Kind.DROP, stamp, missing[0], missing[1])
            return self._retry(item)
        jump = last is not None and stamp < last.stamp_ns - _ns(cfg.time_jump_back_s)
        if not jump and last is not None and (cfg.keyframe_min_translation_m > 0 or cfg.keyframe_min_rotation_deg > 0):
            moved = float(np.linalg.norm(T[:3, 3] - last.T_world_cam[:3, 3]))
            turned = rotation_angle_deg(last.T_world_cam[:3, :3], T[:3, :3])
            far = cfg.keyframe_min_translation_m > 0 and moved >= cfg.keyframe_min_translation_m
            rotated = cfg.keyframe_min_rotation_deg > 0 and turned >= cfg.keyframe_min_rotation_deg
            if not (far or rotated):
                return Decision(
                    Kind.SKIP,
                    stamp,
                    Reason.KEYFRAME,
                    f"camera moved {moved:.3f} m and turned {turned:.2f} deg since the last mapped frame "
                    f"(keyframe_min_translation_m={cfg.keyframe_min_translation_m}, keyframe_min_rotation_deg={cfg.keyframe_min_rotation_deg})",
                )
        frame = SyncedFrame(stamp, item.payload, item.hw, info.K, T, depth.payload if depth is not None else None, item.received_steady_ns, reset_map=jump)
        if registration is not None:
            frame.T_color_depth, frame.depth_K, frame.depth_dist = registration[0], registration[1].K, registration[1].dist
        return Decision(Kind.READY, stamp, Reason.TIME_JUMP if jump else None, "time went backwards (a looped bag?): the map is reset" if jump else "", frame)

    @staticmethod
    def _retry(item: _Pending) -> Decision:
        """Try ``item`` again at the next poll (counted once as ``retried``)."""
        first = not item.retried
        item.retried = True
        return Decision(Kind.RETRY, item.stamp_ns, Reason.RETRIED if first else None)

    def _depth_geometry(self, item: _Pending, info: _Info, depth: _Depth, timed_out: bool):
        """How the frame's depth relates to its colour image (step 5 of the module doc): None
        (aligned: used as it is), ``(T_color_depth, depth camera_info)`` (register it), a drop
        :class:`Decision`, or a ``(Reason, detail)`` to wait for (dropped once timed out)."""
        cfg = self.config
        stamp = item.stamp_ns
        same_aspect = depth.hw[0] * item.hw[1] == depth.hw[1] * item.hw[0]
        size = f"depth {depth.hw[1]}x{depth.hw[0]}, colour {item.hw[1]}x{item.hw[0]}"
        aspect = (Reason.DEPTH_ASPECT, f"{size}: depth is not registered to the colour image (different aspect)")
        if cfg.depth_registration == "off":
            return None if same_aspect else Decision(Kind.DROP, stamp, *aspect)
        d_frame, c_frame = depth.frame_id.lstrip("/"), item.frame_id.lstrip("/")
        same_frame = not d_frame or not c_frame or d_frame == c_frame
        dinfo = self._nearest(self._depth_infos, depth.stamp_ns)
        if dinfo is None and self._depth_infos:
            if not timed_out and self._depth_info_cadence.per_message(depth.stamp_ns):  # its own may still be in flight
                return (Reason.SIZE_MISMATCH, f"depth at {depth.stamp_ns} has no camera_info within sync_slop_s={cfg.sync_slop_s} yet; its stream has one per image")
            dinfo = self._depth_infos[-1]
            if dinfo.hw != depth.hw and not timed_out:  # this depth's own camera_info may still be in flight
                return (Reason.SIZE_MISMATCH, f"depth is {depth.hw[1]}x{depth.hw[0]} but its newest camera_info says {dinfo.hw[1]}x{dinfo.hw[0]}")
        if dinfo is None:
            if same_aspect:
                return None  # no depth camera_info: taken as registered, as before (the node checks frames)
            if timed_out:
                return Decision(Kind.DROP, stamp, aspect[0], aspect[1] + " and no depth camera_info arrived to register it")
            return (aspect[0], aspect[1] + " and no depth camera_info arrived to register it")
        if dinfo.hw != depth.hw:
            return Decision(Kind.DROP, stamp, Reason.SIZE_MISMATCH, f"depth is {depth.hw[1]}x{depth.hw[0]} but its camera_info says {dinfo.hw[1]}x{dinfo.hw[0]}")
        if same_frame and depth_is_aligned(info.K, info.hw, dinfo.K, dinfo.hw, dinfo.dist):
            return None
        why = f"depth in frame '{d_frame}'" + (" (the colour image's)" if same_frame else f", colour in '{c_frame}'") + f", {size}, own camera_info"
        if cfg.depth_registration == "require_aligned":
            return Decision(Kind.DROP, stamp, Reason.DEPTH_UNREGISTERED, f"{why}: not aligned to the colour image (depth_registration=require_aligned)")
        if same_frame:
            return (np.eye(4), dinfo)
        if self._depth_transform is None:
            return Decision(Kind.DROP, stamp, Reason.DEPTH_NO_TRANSFORM, f"{why}: no TF here to register it with")
        try:
            return (np.asarray(self._depth_transform(c_frame, d_frame, stamp), dtype=np.float64), dinfo)
        except TfError as e:
            return (Reason.DEPTH_NO_TRANSFORM, f"{why}: no transform '{c_frame}' <- '{d_frame}' to register it ({e}; after waiting pose_wait_s={cfg.pose_wait_s})")
