"""A time-indexed transform tree (what ``tf2::BufferCore`` does), in numpy, without ROS.

Frames form a forest: every frame has at most one parent, as in tf2. An edge ``parent -> child``
holds ``T_parent_child`` (``[4, 4] float64``, maps child coordinates to parent coordinates), either
**static** (valid at every time, ``/tf_static``) or **dynamic** (a history of stamped samples,
``/tf``, bounded to ``cache_time_ns`` behind the edge's newest sample).

:meth:`TransformTree.lookup` gives ``T_target_source`` at a stamp: it walks both frames up to their
common ancestor and composes the edges, each evaluated at the stamp by SE(3) interpolation between
its two bracketing samples (translation lerped, rotation slerped on the shortest arc: the
``interpolate`` function passed in, ``msg_conversions.poses.interpolate_pose`` in the node, as for
:class:`~tgsformer_core.runtime.pose_buffer.PoseBuffer`, so there is one copy of the maths). It never
extrapolates: a stamp outside an edge's history raises :class:`TfError` with reason
``tf_extrapolation`` (``newer`` tells "wait for more" from "too old"); frames without a common
ancestor raise reason ``tf_unconnected``. Stamp ``0`` means "the latest time every dynamic edge on
the path has", as in tf2.

No quaternions here: transforms are ``[4, 4]`` matrices; converting ROS messages happens in
``msg_conversions.poses``. Thread-safe (one lock).
"""

from __future__ import annotations

import bisect
import threading
from dataclasses import dataclass, field

import numpy as np

from tgsformer_core.errors import InputError
from tgsformer_core.runtime.pose_buffer import Interpolate

__all__ = ["POSE_FRAME_MISMATCH", "TF_EXTRAPOLATION", "TF_UNCONNECTED", "TfError", "TransformTree", "camera_pose_from_tf", "camera_pose_from_topic"]

TF_EXTRAPOLATION = "tf_extrapolation"
TF_UNCONNECTED = "tf_unconnected"


class TfError(LookupError):
    """A lookup that cannot be answered.

    Attributes:
        reason: ``tf_extrapolation`` or ``tf_unconnected`` (counted under these names).
        newer: for ``tf_extrapolation``, True when the stamp is newer than the newest sample of
            some edge (the sample may still be in flight: retry), False when it is too old.
    """

    def __init__(self, reason: str, message: str, newer: bool = False) -> None:
        super().__init__(message)
        self.reason = reason
        self.newer = newer


# ---------------------------------------------------------------------------- helpers


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _check_T(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"{what}: expected a [4, 4] transform, got shape {list(T.shape)}")
    if not np.isfinite(T).all():
        raise InputError(f"{what}: transform has NaN or Inf")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-3 or np.linalg.det(R) <= 0 or not np.allclose(T[3], (0, 0, 0, 1), atol=1e-9):
        raise InputError(f"{what}: not a rigid transform (max |R^T R - I| = {err:.3g}, det {np.linalg.det(R):.3g}, bottom row {T[3].tolist()})")
    return T.copy()


# ---------------------------------------------------------------------------- the tree


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    """Sorted sample stamps (ns); a static edge has one sample and ignores stamps."""
    transforms: list[np.ndarray] = field(default_factory=list)
    """``T_parent_child [4, 4]`` per stamp."""

    def at(self, stamp_ns: int, child: str, interpolate: Interpolate) -> np.ndarray:
        if self.static:
            return self.transforms[0]
        i = bisect.bisect_left(self.stamps, stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == stamp_ns:
            return self.transforms[i]
        if i == len(self.stamps):
            raise TfError(
                TF_EXTRAPOLATION,
                f"lookup at {stamp_ns} ns is newer than the newest transform {self.parent} -> {child} ({self.stamps[-1]} ns, {(stamp_ns - self.stamps[-1]) / 1e6:.1f} ms ahead)",
                newer=True,
            )
        if i == 0:
            raise TfError(
                TF_EXTRAPOLATION,
                f"lookup at {stamp_ns} ns is older than the oldest kept transform {self.parent} -> {child} ({self.stamps[0]} ns, {(self.stamps[0] - stamp_ns) / 1e6:.1f} ms before)",
            )
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        return interpolate(self.transforms[i - 1], t0, self.transforms[i], t1, stamp_ns)


class TransformTree:
    """Static and dynamic transforms between named frames; lookups at a stamp.

    Args:
        interpolate: SE(3) interpolation between two bracketing samples (see
            :data:`~tgsformer_core.runtime.pose_buffer.Interpolate`).
        cache_time_ns: a dynamic edge keeps samples at most this much older than its newest one
            (tf2's default cache is 10 s).
        max_samples: hard bound on the samples kept per dynamic edge (a 1 kHz publisher with a
            long cache would otherwise grow without bound).
    """

    def __init__(self, cache_time_ns: int = 10_000_000_000, max_samples: int = 10_000, *, interpolate: Interpolate) -> None:
        self.interpolate = interpolate
        if cache_time_ns <= 0 or max_samples < 2:
            raise InputError(f"cache_time_ns must be > 0 and max_samples >= 2, got {cache_time_ns}, {max_samples}")
        self.cache_time_ns = int(cache_time_ns)
        self.max_samples = int(max_samples)
        self._edges: dict[str, _Edge] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------ writing

    def set_transform(self, parent: str, child: str, T_parent_child: np.ndarray, stamp_ns: int = 0, static: bool = False) -> None:
        """Add a sample of edge ``parent -> child``. Frame names are used without a leading '/'.

        A child that already has another parent is re-parented (tf2 does the same, with a
        warning the caller may log); a dynamic sample replaces a static edge and vice versa.
        Out-of-order samples are sorted in; a repeated stamp replaces the sample.

        Raises:
            ValueError: empty names, ``parent == child``, or a non-rigid / non-finite transform.
        """
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child:
            raise InputError(f"transform with an empty frame name: parent {parent!r}, child {child!r}")
        if parent == child:
            raise InputError(f"transform from frame {parent!r} to itself")
        T = _check_T(T_parent_child, f"transform {parent} -> {child}")
        with self._lock:
            edge = self._edges.get(child)
            if edge is None or edge.parent != parent or edge.static != static:
                edge = self._edges[child] = _Edge(parent, static)
            if static:
                edge.stamps, edge.transforms = [int(stamp_ns)], [T]
                return
            i = bisect.bisect_left(edge.stamps, int(stamp_ns))
            if i < len(edge.stamps) and edge.stamps[i] == int(stamp_ns):
                edge.transforms[i] = T
            else:
                edge.stamps.insert(i, int(stamp_ns))
                edge.transforms.insert(i, T)
            cut = max(bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.cache_time_ns), len(edge.stamps) - self.max_samples)
            if cut > 0:
                del edge.stamps[:cut]
                del edge.transforms[:cut]

    def clear(self, dynamic_only: bool = True) -> None:
        """Forget dynamic edges (e.g. after a time jump); static ones too unless ``dynamic_only``."""
        with self._lock:
            self._edges = {c: e for c, e in self._edges.items() if dynamic_only and e.static}

    # ------------------------------------------------------------ reading

    def frames(self) -> set[str]:
        with self._lock:
            return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent_of(self, frame: str) -> str | None:
        with self._lock:
            e = self._edges.get(frame.lstrip("/"))
            return e.parent if e else None

    def _chain(self, frame: str) -> list[str]:
        """``[frame, parent, grandparent, ..., root]`` (a cycle, which tf2 forbids, is cut)."""
        out = [frame]
        while (e := self._edges.get(out[-1])) is not None and e.parent not in out:
            out.append(e.parent)
        return out

    def lookup(self, target: str, source: str, stamp_ns: int = 0) -> np.ndarray:
        """``T_target_source [4, 4] float64`` at ``stamp_ns`` (0 = latest common time).

        Raises:
            TfError: ``tf_unconnected`` (no common ancestor, or an unknown frame) or
                ``tf_extrapolation`` (the stamp is outside some edge's history on the path).
        """
        target, source = target.lstrip("/"), source.lstrip("/")
        with self._lock:
            if target == source:
                return np.eye(4)
            up_s, up_t = self._chain(source), self._chain(target)
            common = next((f for f in up_s if f in set(up_t)), None)
            if common is None:
                known = set(self._edges) | {e.parent for e in self._edges.values()}
                missing = [f for f in (target, source) if f not in known]
                why = (
                    f"frame(s) {missing} never received"
                    if missing
                    else f"'{source}' (root '{up_s[-1]}') and '{target}' (root '{up_t[-1]}') are in different trees"
                )
                raise TfError(TF_UNCONNECTED, f"cannot transform '{source}' -> '{target}': {why}")
            path_s = up_s[: up_s.index(common)]  # frames whose edge goes up towards common
            path_t = up_t[: up_t.index(common)]
            edges = [(f, self._edges[f]) for f in path_s + path_t]
            if stamp_ns == 0:
                dyn = [e.stamps[-1] for _, e in edges if not e.static]
                stamp_ns = min(dyn) if dyn else 0
            # compose up both branches: T_common_source = T_common_a @ ... @ T_parent_source
            T_cs = np.eye(4)
            for f in path_s:  # path_s[0] = source, its edge gives T_parent_source
                T_cs = self._edges[f].at(stamp_ns, f, self.interpolate) @ T_cs
            T_ct = np.eye(4)
            for f in path_t:
                T_ct = self._edges[f].at(stamp_ns, f, self.interpolate) @ T_ct
            return _inverse(T_ct) @ T_cs

    def can_transform(self, target: str, source: str, stamp_ns: int = 0) -> bool:
        try:
            self.lookup(target, source, stamp_ns)
            return True
        except TfError:
            return False


# ---------------------------------------------------------------------------- camera poses

POSE_FRAME_MISMATCH = "pose_frame_mismatch"


def camera_pose_from_tf(lookup, map_frame: str, camera_frame: str, stamp_ns: int) -> np.ndarray:
    """``T_map_cam [4, 4]`` at ``stamp_ns`` from TF alone (``pose_source: tf``).

    ``lookup(target, source, stamp_ns) -> [4, 4]`` is :meth:`TransformTree.lookup` or the node's
    tf2_ros wrapper; it raises :class:`TfError`.
    """
    return lookup(map_frame, camera_frame, stamp_ns)


def camera_pose_from_topic(
    lookup,
    map_frame: str,
    camera_frame: str,
    T_frame_body: np.ndarray,  # [4, 4] the pose message: body -> its header frame
    frame_id: str,
    body_frame: str | None,
    stamp_ns: int,
    T_body_cam: np.ndarray | None = None,  # [4, 4] extrinsic from parameters (used when TF lacks it)
) -> np.ndarray:
    """``T_map_cam [4, 4]`` from a pose message, honouring its frames (``pose_source: topic``).

    ``T_map_cam = T_map_frame @ T_frame_body @ T_body_cam`` where ``frame_id`` is the message's
    header frame (empty = ``map_frame``), ``body_frame`` its ``child_frame_id`` (Odometry /
    TransformStamped; None or empty for PoseStamped, which is taken to be the camera itself).
    ``T_map_frame`` comes from TF unless ``frame_id == map_frame``; ``T_body_cam`` from TF
    (``body_frame <- camera_frame``, usually static) or else the ``T_body_cam`` parameter, unless
    the body is the camera.

    Raises:
        TfError: reason ``pose_frame_mismatch`` when the pose's frame is not ``map_frame`` and
            TF cannot connect them, or when the body is not the camera and no extrinsic is known;
            ``tf_extrapolation`` when TF has the link but not at this stamp (retry / too old).
    """
    frame_id = (frame_id or map_frame).lstrip("/")
    body = (body_frame or "").lstrip("/") or camera_frame.lstrip("/")
    T = np.asarray(T_frame_body, dtype=np.float64)
    if frame_id != map_frame.lstrip("/"):
        try:
            T = lookup(map_frame, frame_id, stamp_ns) @ T
        except TfError as e:
            if e.reason != TF_UNCONNECTED:
                raise
            raise TfError(POSE_FRAME_MISMATCH, f"pose is in frame '{frame_id}' but map_frame is '{map_frame}', and TF does not connect them ({e})") from e
    if camera_frame and body != camera_frame.lstrip("/"):
        try:
            T = T @ lookup(body, camera_frame, stamp_ns)
        except TfError as e:
            if e.reason != TF_UNCONNECTED:
                raise
            if T_body_cam is None:
                raise TfError(
                    POSE_FRAME_MISMATCH,
                    f"pose is of '{body}' but the camera is '{camera_frame}': publish {body} -> {camera_frame} on /tf_static or set the camera_extrinsic parameter ({e})",
                ) from e
            T = T @ np.asarray(T_body_cam, dtype=np.float64)
    return T
