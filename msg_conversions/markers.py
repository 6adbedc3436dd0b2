"""``visualization_msgs/MarkerArray`` views of the occupancy map and of the Gaussians.

Both builders start the array with one ``DELETEALL`` marker (same ``ns``) so that a new array
replaces the previous one in RViz instead of leaving stale markers behind.

Occupancy: one ``CUBE_LIST`` per class present (``id`` = class label), cube edge
``voxel_size_m - CUBE_GAP_M`` (1 mm smaller than the voxel, as nvblox does, so adjacent cubes
show a hairline gap instead of z-fighting faces), ``pose.orientation.w = 1``, alpha 1, one
colour per point (RViz uses per-point colours only when ``len(colors) == len(points)``).

Gaussians: one ``SPHERE`` per primitive, scaled as an ellipsoid: ``scale = 2 * n_sigma * sigma``
per principal axis (a SPHERE's scale is its diameter, so the surface drawn is the ``n_sigma``
iso-surface of the Gaussian), oriented by the primitive's quaternion.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from msg_conversions.errors import ConversionError
from msg_conversions.pointcloud import validate_labels, validate_palette, validate_points
from msg_conversions.poses import ros_quat_from_wxyz
from msg_conversions.stamps import StampLike, header
from tgsformer_core.classes import PALETTE

CUBE_GAP_M: float = 0.001
"""Cube edge = voxel edge minus this (nvblox's convention)."""

DEFAULT_N_SIGMA: float = 2.0
"""Gaussian ellipsoids are drawn at ``n_sigma`` standard deviations (semi-axis ``n_sigma*sigma``)."""

MIN_ALPHA: float = 0.05
"""Lowest alpha written for a Gaussian marker (RViz warns on alpha 0)."""


def _delete_all(stamp: StampLike, frame_id: str, ns: str) -> Marker:
    return Marker(header=header(stamp, frame_id), ns=ns, id=0, action=Marker.DELETEALL)


def _color(rgb: np.ndarray, alpha: float = 1.0) -> ColorRGBA:
    r, g, b = (float(c) / 255.0 for c in rgb)
    return ColorRGBA(r=r, g=g, b=b, a=float(alpha))


def marker_array_from_occupancy(
    points_xyz: np.ndarray,  # [N, 3] voxel centres, metres in frame_id
    labels: np.ndarray,  # [N] int class labels, indices into palette
    voxel_size_m: float,
    stamp: StampLike,
    frame_id: str,
    ns: str = "occupancy",
    palette: np.ndarray = PALETTE,  # [C, 3] uint8 RGB per label
) -> MarkerArray:
    """DELETEALL, then one CUBE_LIST per class present (ascending label, ``id`` = label)."""
    pts = validate_points(points_xyz)
    pal = validate_palette(palette)
    lab = validate_labels(labels, pts.shape[0], pal.shape[0])
    voxel = float(voxel_size_m)
    if not np.isfinite(voxel) or voxel <= CUBE_GAP_M:
        raise ConversionError("voxel_size_m", f"> {CUBE_GAP_M} (cube gap)", voxel_size_m)
    out = MarkerArray()
    markers = [_delete_all(stamp, frame_id, ns)]
    order = np.argsort(lab, kind="stable")
    classes, starts = np.unique(lab[order], return_index=True)
    bounds = list(starts[1:]) + [len(order)]
    for cls, start, stop in zip(classes.tolist(), starts.tolist(), bounds, strict=False):
        m = cube_list_marker(pts[order[start:stop]], cls, int(cls), voxel, stamp, frame_id, ns, pal)
        m.colors = [m.color] * len(m.points)  # one shared ColorRGBA per class; serialised per point
        markers.append(m)
    out.markers = markers
    return out


def marker_array_from_gaussians(
    means: np.ndarray,  # [N, 3] metres in frame_id
    scales: np.ndarray,  # [N, 3] standard deviations (metres) along the principal axes, > 0
    rotations_wxyz: np.ndarray,  # [N, 4] quaternions (w, x, y, z), ~unit
    labels: np.ndarray,  # [N] int class labels, indices into palette
    stamp: StampLike,
    frame_id: str,
    ns: str = "gaussians",
    max_markers: int = 5000,
    n_sigma: float = DEFAULT_N_SIGMA,
    opacities: np.ndarray | None = None,  # [N] in [0, 1]; alpha, and the ranking when truncating
    palette: np.ndarray = PALETTE,  # [C, 3] uint8 RGB per label
) -> MarkerArray:
    """DELETEALL, then up to ``max_markers`` SPHERE markers (``id`` 0.., ``scale = 2*n_sigma*sigma``).

    When ``N > max_markers`` the most opaque primitives are kept if ``opacities`` is given,
    otherwise an evenly strided subset; kept primitives stay in input order. Alpha is the
    opacity clipped to ``[MIN_ALPHA, 1]`` (1 without opacities).
    """
    mu = validate_points(means, "means")
    n = mu.shape[0]
    sig = np.asarray(scales, dtype=np.float64)
    if sig.shape != (n, 3):
        raise ConversionError("scales", f"shape [{n}, 3]", list(sig.shape))
    if n and not (np.isfinite(sig).all() and (sig > 0).all()):
        raise ConversionError("scales", "finite values > 0", f"min {np.nanmin(sig)}")
    q = np.asarray(rotations_wxyz, dtype=np.float64)
    if q.shape != (n, 4):
        raise ConversionError("rotations_wxyz", f"shape [{n}, 4]", list(q.shape))
    norms = np.linalg.norm(q, axis=1)
    if n and not (np.isfinite(q).all() and (norms > 1e-6).all()):
        raise ConversionError("rotations_wxyz", "finite, non-zero quaternions", "NaN, Inf or zero rows")
    pal = validate_palette(palette)
    lab = validate_labels(labels, n, pal.shape[0])
    if opacities is not None:
        alpha = np.asarray(opacities, dtype=np.float64)
        if alpha.shape != (n,) or not np.isfinite(alpha).all():
            raise ConversionError("opacities", f"[{n}] finite values", list(alpha.shape))
    else:
        alpha = np.ones(n)
    if int(max_markers) < 0:
        raise ConversionError("max_markers", ">= 0", max_markers)
    if not (np.isfinite(n_sigma) and n_sigma > 0):
        raise ConversionError("n_sigma", "> 0", n_sigma)
    keep = np.arange(n)
    if n > max_markers:
        if opacities is not None:
            keep = np.sort(np.argsort(-alpha, kind="stable")[:max_markers])
        else:
            keep = np.unique(np.linspace(0, n - 1, int(max_markers)).round().astype(np.int64))
    q_xyzw = ros_quat_from_wxyz(q[keep] / norms[keep, None])
    diam = 2.0 * float(n_sigma) * sig[keep]
    alpha_kept = np.clip(alpha[keep], MIN_ALPHA, 1.0)
    markers = [_delete_all(stamp, frame_id, ns)]
    for i, (p, r, d, c, a) in enumerate(
        zip(mu[keep].tolist(), q_xyzw.tolist(), diam.tolist(), lab[keep].tolist(), alpha_kept.tolist(), strict=True)
    ):
        markers.append(
            Marker(
                header=header(stamp, frame_id),
                ns=ns,
                id=i,
                type=Marker.SPHERE,
                action=Marker.ADD,
                pose=Pose(
                    position=Point(x=p[0], y=p[1], z=p[2]),
                    orientation=Quaternion(x=r[0], y=r[1], z=r[2], w=r[3]),
                ),
                scale=Vector3(x=d[0], y=d[1], z=d[2]),
                color=_color(pal[c], a),
            )
        )
    out = MarkerArray()
    out.markers = markers
    return out


# --------------------------------------------------------------------------------------------
# block-sparse map: one CUBE_LIST per (block, class), stable ids, one colour per class
# --------------------------------------------------------------------------------------------
def cube_list_marker(
    points_xyz: np.ndarray,  # [N, 3] voxel centres, metres in frame_id
    label: int,  # class of every point, index into palette
    marker_id: int,  # stable id (int32) of this (block, class)
    voxel_size_m: float,
    stamp: StampLike,
    frame_id: str,
    ns: str = "map",
    palette: np.ndarray = PALETTE,  # [C, 3] uint8 RGB per label
) -> Marker:
    """One ``CUBE_LIST`` (``ADD``, which RViz treats as "create or replace" for ``(ns, id)``)
    whose cubes share ``color``: ``colors`` stays empty, so the message carries one colour per
    marker instead of one per point (RViz then draws every point in ``color``)."""
    pts = validate_points(points_xyz)
    pal = validate_palette(palette)
    if not 0 <= int(label) < pal.shape[0]:
        raise ConversionError("label", f"0..{pal.shape[0] - 1} (palette size)", label)
    if not -(2**31) <= int(marker_id) < 2**31:
        raise ConversionError("marker_id", "an int32", marker_id)
    voxel = float(voxel_size_m)
    if not np.isfinite(voxel) or voxel <= CUBE_GAP_M:
        raise ConversionError("voxel_size_m", f"> {CUBE_GAP_M} (cube gap)", voxel_size_m)
    edge = voxel - CUBE_GAP_M
    m = Marker(
        header=header(stamp, frame_id),
        ns=ns,
        id=int(marker_id),
        type=Marker.CUBE_LIST,
        action=Marker.ADD,
        pose=Pose(orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=Vector3(x=edge, y=edge, z=edge),
        color=_color(pal[int(label)]),
    )
    m.points = [Point(x=x, y=y, z=z) for x, y, z in pts.tolist()]
    return m


def delete_marker(marker_id: int, stamp: StampLike, frame_id: str, ns: str = "map") -> Marker:
    """``DELETE`` of one marker ``(ns, marker_id)``."""
    return Marker(header=header(stamp, frame_id), ns=ns, id=int(marker_id), action=Marker.DELETE)


def delete_all_marker(stamp: StampLike, frame_id: str, ns: str = "map") -> Marker:
    """``DELETEALL`` of every marker in ``ns`` (a map reset)."""
    return _delete_all(stamp, frame_id, ns)
