"""Pose messages <-> ``4x4`` homogeneous transforms; where ROS quaternions enter and leave the project.

ROS messages store quaternions as ``(x, y, z, w)``; tgsformer_core (``GaussianSet.rotations``) uses
``(w, x, y, z)``. Only ``quat_wxyz_from_ros`` / ``ros_quat_from_wxyz`` (and ``quat_msg_from_wxyz``,
which calls the latter) reorder components on the ROS side, through the project's one reordering
(``tgsformer_core.geometry.conventions``); every other function here and in the other modules
goes through them.

``T_parent_child`` maps points in the child frame to the parent frame: a ``PoseStamped`` of the
camera in ``map`` gives ``T_map_cam`` (``translation`` = camera position, rotation = camera axes
in ``map``), the same thing as a ``TransformStamped`` with ``header.frame_id = map`` and
``child_frame_id = cam``.

Accepted messages (dispatch by type name, so rclpy's and rosbags' classes both work):
``PoseStamped``, ``PoseWithCovarianceStamped``, ``Odometry`` (its ``pose``), ``TransformStamped``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseStamped,
    PoseWithCovariance,
    PoseWithCovarianceStamped,
    Quaternion,
    Transform,
    TransformStamped,
    Vector3,
)
from nav_msgs.msg import Odometry

from msg_conversions._fields import field_of, float_array, str_field
from msg_conversions.errors import ConversionError, ConversionTypeError
from msg_conversions.stamps import StampLike, header, stamp_from_ns, stamp_ns_from_msg
from tgsformer_core.geometry.conventions import wxyz_from_xyzw, xyzw_from_wxyz

__all__ = [
    "POSE_KINDS",
    "QUAT_NORM_TOL",
    "T_world_cam_from_msg",
    "interpolate_pose",
    "matrix_from_position_quat",
    "msg_from_T",
    "orthonormalize_rotation",
    "position_quat_from_matrix",
    "quat_msg_from_wxyz",
    "quat_wxyz_from_ros",
    "quat_wxyz_from_rotation",
    "ros_quat_from_wxyz",
    "rotation_from_quat_wxyz",
    "stamp_from_ns",
    "stamp_ns_from_msg",
]

POSE_KINDS: tuple[str, ...] = ("PoseStamped", "PoseWithCovarianceStamped", "Odometry", "TransformStamped")
"""Message types ``T_world_cam_from_msg`` reads and ``msg_from_T`` writes."""

QUAT_NORM_TOL: float = 0.05
"""Quaternions with ``| |q| - 1 | > QUAT_NORM_TOL`` are rejected; closer ones are normalised."""

ROTATION_TOL: float = 1e-3
"""Max ``|R^T R - I|`` entry accepted for a transform's rotation block (then re-orthonormalised)."""


# ---------------------------------------------------------------------------- quaternion order


def quat_wxyz_from_ros(q: Any) -> np.ndarray:
    """ROS quaternion -> ``[..., 4] float64`` ``(w, x, y, z)``.

    ``q`` is a ``geometry_msgs/Quaternion``-like object (``x, y, z, w`` attributes) or an array
    ``[..., 4]`` in ROS order ``(x, y, z, w)``. No normalisation.
    """
    if all(hasattr(q, a) for a in ("x", "y", "z", "w")):
        return float_array([q.w, q.x, q.y, q.z], "q_xyzw")
    arr = float_array(q, "q_xyzw")
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ConversionError("q_xyzw", "shape [..., 4] (x, y, z, w)", list(arr.shape))
    return wxyz_from_xyzw(arr)


def ros_quat_from_wxyz(q_wxyz: Any) -> np.ndarray:
    """``[..., 4]`` ``(w, x, y, z)`` -> ``[..., 4] float64`` in ROS order ``(x, y, z, w)``."""
    arr = float_array(q_wxyz, "q_wxyz")
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ConversionError("q_wxyz", "shape [..., 4] (w, x, y, z)", list(arr.shape))
    return xyzw_from_wxyz(arr)


def quat_msg_from_wxyz(q_wxyz: Any) -> Quaternion:
    """One ``(w, x, y, z)`` quaternion -> ``geometry_msgs.msg.Quaternion`` (no normalisation)."""
    x, y, z, w = (float(v) for v in ros_quat_from_wxyz(np.asarray(q_wxyz).reshape(4)))
    return Quaternion(x=x, y=y, z=z, w=w)


# ---------------------------------------------------------------------------- rotations


def _unit_quat_wxyz(q_wxyz: np.ndarray, field: str) -> np.ndarray:
    """Reject non-finite or far-from-unit quaternions; normalise the rest."""
    if not np.isfinite(q_wxyz).all():
        raise ConversionError(field, "finite quaternion", q_wxyz.tolist())
    with np.errstate(over="ignore"):  # |q| ~ 1e154 overflows to inf: rejected below
        norm = float(np.linalg.norm(q_wxyz))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ConversionError(field, f"unit quaternion (| |q| - 1 | <= {QUAT_NORM_TOL})", f"|q| = {norm:.6g}")
    return q_wxyz / norm


def rotation_from_quat_wxyz(q_wxyz: Any) -> np.ndarray:
    """Unit ``(w, x, y, z)`` quaternion ``[4]`` -> rotation matrix ``[3, 3] float64``."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64).reshape(4)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_wxyz_from_rotation(R: np.ndarray) -> np.ndarray:
    """Rotation matrix ``[3, 3]`` -> unit ``(w, x, y, z)`` ``[4]`` with ``w >= 0`` (Shepperd)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    diag = (R[0, 0], R[1, 1], R[2, 2])
    if tr >= max(diag):
        s = 2.0 * np.sqrt(max(1.0 + tr, 0.0))
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif diag[0] >= diag[1] and diag[0] >= diag[2]:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif diag[1] >= diag[2]:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def orthonormalize_rotation(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to ``R: [3, 3]`` via SVD: ``U @ diag(1, 1, det) @ Vt``.

    Raises ConversionError for a non-finite or non-3x3 input.
    """
    R = float_array(R, "R")
    if R.shape != (3, 3):
        raise ConversionError("R", "shape [3, 3]", list(R.shape))
    if not np.isfinite(R).all():
        raise ConversionError("R", "finite values", R.tolist())
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def _validate_T(T: Any, field: str) -> np.ndarray:
    """``[4, 4]`` finite rigid transform (bottom row 0 0 0 1, rotation within ROTATION_TOL)."""
    T = float_array(T, field)
    if T.shape != (4, 4):
        raise ConversionError(field, "shape [4, 4]", list(T.shape))
    if not np.isfinite(T).all():
        raise ConversionError(field, "finite values", "NaN or Inf")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), rtol=0.0, atol=1e-6):
        raise ConversionError(f"{field}[3]", "bottom row (0, 0, 0, 1)", T[3].tolist())
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_TOL or np.linalg.det(R) <= 0:
        raise ConversionError(
            f"{field}[:3, :3]",
            f"a rotation (max |R^T R - I| <= {ROTATION_TOL}, det > 0)",
            f"max |R^T R - I| = {err:.3g}, det = {np.linalg.det(R):.3g}",
        )
    out = T.copy()
    out[:3, :3] = orthonormalize_rotation(R)
    return out


# ---------------------------------------------------------------------------- matrices


def matrix_from_position_quat(xyz: Any, q_xyzw: Any, field: str = "q_xyzw") -> np.ndarray:
    """Position ``[3]`` and ROS-order quaternion ``[4] (x, y, z, w)`` -> ``T [4, 4] float64``.

    Rejects non-finite inputs and quaternions with ``| |q| - 1 | > QUAT_NORM_TOL``; quaternions
    closer to unit length are normalised silently. ``field`` names the quaternion in errors.
    """
    t = float_array(xyz, "xyz").reshape(-1)
    if t.shape != (3,):
        raise ConversionError("xyz", "3 values", t.size)
    if not np.isfinite(t).all():
        raise ConversionError("xyz", "finite position", t.tolist())
    q = _unit_quat_wxyz(quat_wxyz_from_ros(q_xyzw).reshape(-1), field)
    T = np.eye(4)
    T[:3, :3] = rotation_from_quat_wxyz(q)
    T[:3, 3] = t
    return T


def position_quat_from_matrix(T: Any) -> tuple[np.ndarray, np.ndarray]:
    """``T [4, 4]`` rigid transform -> (position ``[3]``, ROS-order quaternion ``[4] (x, y, z, w)``, w >= 0)."""
    T = _validate_T(T, "T")
    return T[:3, 3].copy(), ros_quat_from_wxyz(quat_wxyz_from_rotation(T[:3, :3]))


def _type_name(msg: Any) -> str:
    """``"PoseStamped"`` for rclpy's ``PoseStamped`` and rosbags' ``geometry_msgs__msg__PoseStamped``."""
    msgtype = getattr(type(msg), "__msgtype__", None)
    if isinstance(msgtype, str):
        return msgtype.rsplit("/", 1)[-1]
    return type(msg).__name__.rsplit("__", 1)[-1]


def T_world_cam_from_msg(msg: Any) -> tuple[np.ndarray, int, str, str | None]:
    """Pose message -> ``(T [4, 4] float64, stamp_ns, frame_id, child_frame_id or None)``.

    ``T`` maps child (e.g. camera optical frame) coordinates to ``header.frame_id`` coordinates.
    ``child_frame_id`` is ``None`` for PoseStamped / PoseWithCovarianceStamped (they have none).
    """
    kind = _type_name(msg)
    what = f"a {kind}"
    child: str | None = None
    if kind == "PoseStamped":
        pose, field = field_of(msg, "pose", what), "pose.orientation"
    elif kind in ("PoseWithCovarianceStamped", "Odometry"):
        pose, field = field_of(field_of(msg, "pose", what), "pose", what), "pose.pose.orientation"
        if kind == "Odometry":
            child = str_field(msg, "child_frame_id", what)
    elif kind == "TransformStamped":
        pose, field = field_of(msg, "transform", what), "transform.rotation"
        child = str_field(msg, "child_frame_id", what)
    else:
        raise ConversionTypeError("msg", f"one of {list(POSE_KINDS)}", kind)
    names = ("translation", "rotation") if kind == "TransformStamped" else ("position", "orientation")
    pos, rot = (field_of(pose, name, what) for name in names)
    xyz = [field_of(pos, a, "a position") for a in "xyz"]
    q_xyzw = [field_of(rot, a, "a quaternion") for a in "xyzw"]
    T = matrix_from_position_quat(xyz, q_xyzw, field=field)
    hdr = field_of(msg, "header", what)
    return T, stamp_ns_from_msg(field_of(hdr, "stamp", "a std_msgs/Header")), str_field(hdr, "frame_id", "a std_msgs/Header"), child


def msg_from_T(
    T: np.ndarray,  # [4, 4] rigid, child -> frame_id
    stamp: StampLike,
    frame_id: str,
    kind: str = "PoseStamped",
    child_frame_id: str | None = None,
) -> PoseStamped | PoseWithCovarianceStamped | Odometry | TransformStamped:
    """``T`` -> a ``kind`` message (one of ``POSE_KINDS``) stamped ``stamp`` in ``frame_id``.

    ``child_frame_id`` is required (non-empty) for TransformStamped, optional for Odometry
    (default ``""``) and must be None for the other two. Covariances and twist are zero. The
    rotation block is re-orthonormalised; the quaternion is written with ``w >= 0``.
    """
    if not isinstance(kind, str):
        raise ConversionTypeError("kind", f"one of {list(POSE_KINDS)}", type(kind).__name__)
    if kind not in POSE_KINDS:
        raise ConversionError("kind", f"one of {list(POSE_KINDS)}", repr(kind))
    xyz, q_xyzw = position_quat_from_matrix(T)
    hdr = header(stamp, frame_id)
    quat = Quaternion(x=float(q_xyzw[0]), y=float(q_xyzw[1]), z=float(q_xyzw[2]), w=float(q_xyzw[3]))
    if kind == "TransformStamped":
        if not isinstance(child_frame_id, str):
            raise ConversionTypeError("child_frame_id", "a non-empty string for TransformStamped", repr(child_frame_id))
        if not child_frame_id:
            raise ConversionError("child_frame_id", "a non-empty string for TransformStamped", repr(child_frame_id))
        tr = Transform(translation=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])), rotation=quat)
        return TransformStamped(header=hdr, child_frame_id=child_frame_id, transform=tr)
    pose = Pose(position=Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])), orientation=quat)
    if kind == "Odometry":
        if child_frame_id is not None and not isinstance(child_frame_id, str):
            raise ConversionTypeError("child_frame_id", "a string or None", repr(child_frame_id))
        return Odometry(header=hdr, child_frame_id=child_frame_id or "", pose=PoseWithCovariance(pose=pose))
    if child_frame_id is not None:
        raise ConversionError("child_frame_id", f"None for {kind} (it has no child frame)", repr(child_frame_id))
    if kind == "PoseWithCovarianceStamped":
        return PoseWithCovarianceStamped(header=hdr, pose=PoseWithCovariance(pose=pose))
    return PoseStamped(header=hdr, pose=pose)


# ---------------------------------------------------------------------------- interpolation


def _slerp_wxyz(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Shortest-arc slerp of unit quaternions ``[4]``; normalised lerp when nearly parallel."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 1.0 - 1e-12:
        q = (1.0 - alpha) * q0 + alpha * q1
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    sin_theta = np.sin(theta)
    q = (np.sin((1.0 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / sin_theta
    return q / np.linalg.norm(q)


def interpolate_pose(
    T0: np.ndarray,  # [4, 4] pose at t0_ns
    t0_ns: int,
    T1: np.ndarray,  # [4, 4] pose at t1_ns
    t1_ns: int,
    t_ns: int,
) -> np.ndarray:
    """SE(3) interpolation between bracketing poses -> ``T [4, 4] float64`` at ``t_ns``.

    Translation is lerped and rotation slerped (shortest arc) with ``alpha = (t - t0) / (t1 - t0)``.
    Requires ``t0_ns <= t_ns <= t1_ns`` (no extrapolation); ``t0_ns == t1_ns`` returns ``T0``.
    """
    A = _validate_T(T0, "T0")
    B = _validate_T(T1, "T1")
    t0, t1, t = int(t0_ns), int(t1_ns), int(t_ns)
    if t1 < t0:
        raise ConversionError("t1_ns", f">= t0_ns = {t0}", t1)
    if not t0 <= t <= t1:
        raise ConversionError("t_ns", f"within [t0_ns, t1_ns] = [{t0}, {t1}]", t)
    if t1 == t0:
        return A
    alpha = (t - t0) / (t1 - t0)
    q = _slerp_wxyz(quat_wxyz_from_rotation(A[:3, :3]), quat_wxyz_from_rotation(B[:3, :3]), alpha)
    out = np.eye(4)
    out[:3, :3] = rotation_from_quat_wxyz(q)
    out[:3, 3] = (1.0 - alpha) * A[:3, 3] + alpha * B[:3, 3]
    return out
