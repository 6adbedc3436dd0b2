"""Physical plausibility of camera poses and depth images before a frame may touch the map.

One outlier pose (a VIO glitch, a malicious publisher) fused into the persistent memory moves
every later query and splat: the map's extent explodes and its old content is overwritten
where the bad frame "looked". :class:`PoseGate` rejects a frame whose camera moved further
since the last accepted frame than ``max_jump_m + max_speed_m_s * dt`` allows, unless the
rejected poses agree with each other over ``relocalize_frames`` consecutive frames: then the
pose source has relocalised (a loop closure, a kidnapped robot) and the gate accepts the new
place and says so.

:func:`valid_depth_fraction` is the share of depth pixels that carry a measurement (finite,
inside the model's ``[min_depth_m, max_depth_m]``); the node does not fuse frames below its
``min_valid_depth_fraction`` parameter. Pure numpy, no ROS, no torch.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from tgsformer_core.errors import InputError


class PoseVerdict(enum.Enum):
    ACCEPT = "accept"
    """Plausible motion since the last accepted frame (or the first frame)."""
    REJECT = "reject"
    """Too far from the last accepted frame; not (yet) confirmed by following frames."""
    RELOCALIZED = "relocalized"
    """Too far from the last accepted frame, but ``relocalize_frames`` consecutive frames agree:
    accepted as the new place."""
    OUT_OF_RANGE = "out_of_range"
    """Not finite, or further than ``max_abs_position_m`` from the map origin: never accepted."""


@dataclass(frozen=True)
class PoseDecision:
    verdict: PoseVerdict
    jump_m: float
    """Distance to the last accepted camera position (0 for the first frame)."""
    allowed_m: float
    """``max_jump_m + max_speed_m_s * |dt|`` for this frame (inf for the first frame)."""

    @property
    def accepted(self) -> bool:
        return self.verdict in (PoseVerdict.ACCEPT, PoseVerdict.RELOCALIZED)


def _check_positive(name: str, v: float) -> float:
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name}: expected a finite number > 0, got {v!r}")
    return v


class PoseGate:
    """Accepts or rejects the camera pose of each frame before it is fused.

    Args:
        max_speed_m_s: fastest plausible camera speed (metres per second of stamp time).
        max_jump_m: distance always allowed between consecutive accepted frames, whatever the
            time between them (pose noise, small stamp errors).
        relocalize_frames: this many consecutive rejected frames whose poses are plausible
            *relative to each other* are accepted as a relocalisation (>= 2).
        max_abs_position_m: a camera further than this from the origin is never accepted
            (the memory's voxel keys cover about +-125 km at 0.12 m).

    Not thread-safe: the worker owns it.
    """

    def __init__(self, max_speed_m_s: float = 5.0, max_jump_m: float = 1.0, relocalize_frames: int = 3, max_abs_position_m: float = 100_000.0) -> None:
        self.max_speed_m_s = _check_positive("max_speed_m_s", max_speed_m_s)
        self.max_jump_m = _check_positive("max_jump_m", max_jump_m)
        if isinstance(relocalize_frames, bool) or not isinstance(relocalize_frames, int) or relocalize_frames < 2:
            raise InputError(f"relocalize_frames: expected an int >= 2, got {relocalize_frames!r}")
        self.relocalize_frames = relocalize_frames
        self.max_abs_position_m = _check_positive("max_abs_position_m", max_abs_position_m)
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted pose (after a map reset the next frame is accepted)."""
        self._last: tuple[int, np.ndarray] | None = None
        self._candidates: list[tuple[int, np.ndarray]] = []

    @property
    def last_accepted(self) -> tuple[int, np.ndarray] | None:
        """``(stamp_ns, position [3] world metres)`` of the last accepted frame."""
        return self._last

    def allowed_m(self, dt_ns: int) -> float:
        return self.max_jump_m + self.max_speed_m_s * abs(dt_ns) * 1e-9

    def check(self, stamp_ns: int, T_world_cam: np.ndarray) -> PoseDecision:
        """Decide for one frame; an accepted frame becomes the reference of the next.

        Args:
            stamp_ns: the frame's stamp (ns).
            T_world_cam: ``[4, 4]`` camera optical frame -> world.
        """
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4):
            raise InputError(f"T_world_cam: expected [4, 4], got {list(T.shape)}")
        p = T[:3, 3].copy()
        if not np.all(np.isfinite(T)) or float(np.abs(p).max()) > self.max_abs_position_m:
            return PoseDecision(PoseVerdict.OUT_OF_RANGE, float("inf"), 0.0)
        stamp_ns = int(stamp_ns)
        if self._last is None:
            self._accept(stamp_ns, p)
            return PoseDecision(PoseVerdict.ACCEPT, 0.0, float("inf"))
        t0, p0 = self._last
        jump = float(np.linalg.norm(p - p0))
        allowed = self.allowed_m(stamp_ns - t0)
        if jump <= allowed:
            self._accept(stamp_ns, p)
            return PoseDecision(PoseVerdict.ACCEPT, jump, allowed)
        if self._candidates:
            tc, pc = self._candidates[-1]
            if float(np.linalg.norm(p - pc)) > self.allowed_m(stamp_ns - tc):
                self._candidates = []  # the outliers disagree with each other: start over
        self._candidates.append((stamp_ns, p))
        if len(self._candidates) >= self.relocalize_frames:
            self._accept(stamp_ns, p)
            return PoseDecision(PoseVerdict.RELOCALIZED, jump, allowed)
        return PoseDecision(PoseVerdict.REJECT, jump, allowed)

    def _accept(self, stamp_ns: int, p: np.ndarray) -> None:
        self._last = (stamp_ns, p)
        self._candidates = []


def valid_depth_mask(depth_m: np.ndarray, min_depth_m: float, max_depth_m: float) -> np.ndarray:
    """``[H, W] bool``: the pixel holds a measurement (finite and in ``[min_depth_m, max_depth_m]``).

    0, NaN, +-inf and values beyond the range are "no return", never "free space up to here".
    """
    d = np.asarray(depth_m)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d >= min_depth_m) & (d <= max_depth_m)


def valid_depth_fraction(depth_m: np.ndarray, min_depth_m: float, max_depth_m: float) -> float:
    """Share of pixels of ``depth_m: [H, W]`` (metres) that :func:`valid_depth_mask` keeps (0 when empty)."""
    d = np.asarray(depth_m)
    if d.size == 0:
        return 0.0
    return float(valid_depth_mask(d, min_depth_m, max_depth_m).mean())
