"""``sensor_msgs/CameraInfo`` <-> pinhole intrinsics ``K``.

The model takes rectified (undistorted) images with a 3x3 pinhole ``K`` in pixels. Distortion
coefficients in a CameraInfo are therefore ignored; a non-zero one triggers a single warning per
process (``warnings.warn``, UserWarning) so a wrong camera setup is noticed without flooding the
log at 30 Hz. ``binning_x/y`` and ``roi`` are not applied (they are expected to be 0 / full frame).

Scaling convention (``scale_intrinsics``): plain scaling, ``K' = diag(sx, sy, 1) @ K`` with
``sx = W'/W``, ``sy = H'/H``, i.e. ``fx' = fx*sx``, ``cx' = cx*sx`` (and the skew ``s' = s*sx``).
This is exact when pixel coordinates have their origin at the top-left *corner* of the image; in
OpenCV's pixel-centre convention the exact formula would be ``cx' = (cx + 0.5)*sx - 0.5``, which
differs by ``0.5*(sx - 1)`` px (-0.25 px for ScanNet's 1296 -> 640). We use plain scaling because
the ScanNet / Occ-ScanNet tools that produced the training data do, so the network sees the
same ``K`` at training and run time.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from sensor_msgs.msg import CameraInfo

from msg_conversions._fields import field_of, float_array, int_field, str_field
from msg_conversions.errors import ConversionError, ConversionTypeError
from msg_conversions.stamps import StampLike, header
from tgsformer_core.geometry.conventions import scale_intrinsics as _scale_intrinsics

_distortion_warned: bool = False


def validate_K(K: Any, field: str = "K") -> np.ndarray:
    """``K: [3, 3]`` -> float64 copy; finite, ``fx, fy > 0``, last row ``(0, 0, 1)``."""
    K = float_array(K, field)
    if K.shape != (3, 3):
        raise ConversionError(field, "shape [3, 3]", list(K.shape))
    if not np.isfinite(K).all():
        raise ConversionError(field, "finite values", K.tolist())
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ConversionError(field, "fx > 0 and fy > 0", f"fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], (0.0, 0.0, 1.0), rtol=0.0, atol=1e-9):
        raise ConversionError(field, "last row (0, 0, 1)", K[2].tolist())
    return K


def _is_integral(v: Any) -> bool:
    if isinstance(v, bool):
        return False
    if hasattr(v, "__index__"):
        return True
    return isinstance(v, (float, np.floating)) and bool(np.isfinite(v)) and float(v).is_integer()


def _check_hw(hw: Any, field: str) -> tuple[int, int]:
    try:
        H, W = hw
    except (TypeError, ValueError) as err:
        raise ConversionTypeError(field, "(H, W) integers", repr(hw)) from err
    if not all(_is_integral(v) for v in (H, W)):
        raise ConversionTypeError(field, "(H, W) integers", repr(hw))
    H, W = int(H), int(W)
    if H <= 0 or W <= 0:
        raise ConversionError(field, "H > 0 and W > 0", (H, W))
    return H, W


def _warn_distortion_once(model: str, d: np.ndarray) -> None:
    global _distortion_warned
    if _distortion_warned:
        return
    _distortion_warned = True
    warnings.warn(
        f"CameraInfo has non-zero distortion ({model!r}, d={d.tolist()}); it is ignored: "
        "feed rectified images (this warning is shown once per process)",
        UserWarning,
        stacklevel=3,
    )


def intrinsics_from_msg(msg: Any) -> tuple[np.ndarray, tuple[int, int]]:
    """CameraInfo (rclpy or rosbags) -> ``(K [3, 3] float64, (H, W))``.

    Raises ConversionError when ``k`` is not 9 finite values with ``fx, fy > 0`` and last row
    ``(0, 0, 1)``, or when ``height`` / ``width`` are not positive. Warns once per process when any
    distortion coefficient is non-zero (the coefficients are ignored).
    """
    what = "a sensor_msgs/CameraInfo"
    k = float_array(field_of(msg, "k", what), "k").reshape(-1)
    if k.size != 9:
        raise ConversionError("k", "9 values (row-major 3x3)", k.size)
    K = validate_K(k.reshape(3, 3), field="k")
    hw = _check_hw((int_field(msg, "height", what), int_field(msg, "width", what)), field="height/width")
    d = float_array(field_of(msg, "d", what), "d").reshape(-1)
    if d.size and np.any(d != 0.0):
        _warn_distortion_once(str_field(msg, "distortion_model", what), d)
    return K, hw


def scale_intrinsics(
    K: np.ndarray,  # [3, 3] pixels, for an image of size from_hw
    from_hw: tuple[int, int],
    to_hw: tuple[int, int],
) -> np.ndarray:
    """``K`` for an image resized from ``from_hw`` to ``to_hw`` -> ``K' [3, 3] float64``.

    Plain scaling (see the module docstring): ``fx' = fx*sx``, ``cx' = cx*sx``, ``fy' = fy*sy``,
    ``cy' = cy*sy`` with ``sx = W'/W``, ``sy = H'/H``.
    """
    K = validate_K(K)
    H0, W0 = _check_hw(from_hw, "from_hw")
    H1, W1 = _check_hw(to_hw, "to_hw")
    return _scale_intrinsics(K, (H0, W0), (H1, W1))


def msg_from_intrinsics(
    K: np.ndarray,  # [3, 3] pixels
    hw: tuple[int, int],
    stamp: StampLike,
    frame_id: str,
) -> CameraInfo:
    """``K`` and ``(H, W)`` -> CameraInfo: plumb_bob with zero distortion, ``R = I``, ``P = [K | 0]``."""
    K = validate_K(K)
    H, W = _check_hw(hw, "hw")
    P = np.zeros((3, 4), dtype=np.float64)
    P[:, :3] = K
    return CameraInfo(
        header=header(stamp, frame_id),
        height=H,
        width=W,
        distortion_model="plumb_bob",
        d=[0.0] * 5,
        k=K.reshape(-1),
        r=np.eye(3).reshape(-1),
        p=P.reshape(-1),
    )


def camera_matrix_from_msg(msg: Any, source: str = "P") -> tuple[np.ndarray, tuple[int, int], str | None]:
    """CameraInfo -> ``(K [3, 3] float64, (H, W), distortion note or None)``, without warning.

    ``source="P"``: the left 3x3 of the projection matrix ``P``, the camera matrix of the
    *rectified* image (``image_rect``; equal to ``K`` for a camera without distortion), falling
    back to ``K`` when ``P`` is all zeros (many hand-made CameraInfos). ``source="K"``: ``K``.
    The note says that non-zero distortion coefficients were found and are ignored, for the
    caller to log once (the node: through its ROS logger).
    """
    if source not in ("P", "K"):
        raise ConversionError("source", "'P' or 'K'", repr(source))
    hw = _check_hw((msg.height, msg.width), field="height/width")
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    p = np.asarray(msg.p, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise ConversionError("k", "9 values (row-major 3x3)", k.size)
    # K is checked even when P is used: a zero / NaN / negative-focal K beside a valid P is a
    # corrupted or uncalibrated message (sensor_msgs: an uncalibrated camera zeroes K *and* P)
    K = validate_K(k.reshape(3, 3), field="k")
    if source == "P" and p.size == 12 and np.any(p != 0.0):
        K = validate_K(p.reshape(3, 4)[:, :3], field="p")
    d = np.asarray(msg.d, dtype=np.float64).reshape(-1)
    note = None
    if d.size and np.any(d != 0.0):
        note = (
            f"camera_info has non-zero distortion ({msg.distortion_model!r}, d={np.round(d, 5).tolist()}): it is ignored and "
            f"{'P' if source == 'P' else 'K'} is used; feed the rectified image (image_rect / image_rect_color) so the pixels match it"
        )
    return K, hw, note


PLUMB_BOB_MODELS = ("plumb_bob", "rational_polynomial")
"""Distortion models whose first five coefficients are (k1, k2, p1, p2, k3)."""


def depth_camera_from_msg(msg: Any) -> tuple[np.ndarray, tuple[int, int], np.ndarray | None, str | None]:
    """The depth image's own CameraInfo -> ``(K [3, 3], (H, W), dist [5] or None, note or None)``.

    A raw depth image is in the depth camera's own (possibly distorted) pixels, so ``K`` is used
    (not ``P``) with its ``plumb_bob`` coefficients (k1, k2, p1, p2, k3) for registration; a
    ``rational_polynomial`` model keeps its first five (the rest are ignored, said in the note),
    another model with non-zero coefficients is taken as undistorted (said in the note)."""
    K, hw, _ = camera_matrix_from_msg(msg, "K")
    d = np.asarray(msg.d, dtype=np.float64).reshape(-1)
    if not d.size or not np.any(d != 0.0):
        return K, hw, None, None
    if not np.isfinite(d).all():
        raise ConversionError("d", "finite distortion coefficients", d.tolist())
    model = str(msg.distortion_model)
    if model in PLUMB_BOB_MODELS:
        dist = np.zeros(5)
        dist[: min(5, d.size)] = d[:5]
        note = None if model == "plumb_bob" or not np.any(d[5:]) else f"depth camera_info {model!r}: only k1, k2, p1, p2, k3 are used for registration"
        return K, hw, dist, note
    return K, hw, None, f"depth camera_info distortion model {model!r} is not supported for registration: its coefficients are ignored"
