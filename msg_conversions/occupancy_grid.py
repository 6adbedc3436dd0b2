"""``nav_msgs/OccupancyGrid`` <-> a row-major ``int8`` grid, as Nav2's ``static_layer`` reads it.

``data[iy * width + ix]`` is the cell whose corner is ``origin + (ix, iy) * resolution`` in the
grid's frame: 100 occupied, 0 free, -1 unknown (values 1..99 are probabilities, which we do not
write). ``info.origin`` is the pose of cell (0, 0)'s corner; we write it axis-aligned (identity
rotation) at height ``origin_z_m``. ``info.map_load_time`` is the stamp.

Updates: ``map_msgs/OccupancyGridUpdate`` has no PyPI wheel, so the node's
``~/projected_map_updates`` is itself a ``nav_msgs/OccupancyGrid``: the smallest window of the full
grid that changed since the previous publish, with its own ``origin`` (on the same lattice) and
size. A consumer pastes it at ``round((patch.origin - map.origin) / resolution)``; when the full
grid's extent changes the node publishes the whole grid on both topics.
"""

from __future__ import annotations

import array
from typing import Any

import numpy as np
from nav_msgs.msg import MapMetaData, OccupancyGrid

from msg_conversions.errors import ConversionError
from msg_conversions.stamps import StampLike, header, time_msg

__all__ = ["grid_from_msg", "msg_from_grid"]


def msg_from_grid(
    data: np.ndarray,  # [height, width] int8, row iy = y, column ix = x
    origin_xy: tuple[float, float],  # world corner of cell (0, 0), metres in frame_id
    resolution_m: float,
    stamp: StampLike,
    frame_id: str,
    origin_z_m: float = 0.0,
) -> OccupancyGrid:
    """Row-major grid -> ``OccupancyGrid`` (values must be -1 or 0..100)."""
    data = np.asarray(data)
    if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] < 1:
        raise ConversionError("data", "[height, width] with height, width >= 1", list(data.shape))
    if data.size and (data.min() < -1 or data.max() > 100):
        raise ConversionError("data", "values -1 (unknown) or 0..100", f"range [{int(data.min())}, {int(data.max())}]")
    if not (np.isfinite(resolution_m) and resolution_m > 0):
        raise ConversionError("resolution_m", "> 0", resolution_m)
    info = MapMetaData(map_load_time=time_msg(stamp), resolution=float(resolution_m), width=int(data.shape[1]), height=int(data.shape[0]))
    info.origin.position.x, info.origin.position.y, info.origin.position.z = float(origin_xy[0]), float(origin_xy[1]), float(origin_z_m)
    info.origin.orientation.w = 1.0
    msg = OccupancyGrid(header=header(stamp, frame_id), info=info)
    msg.data = array.array("b", np.ascontiguousarray(data, dtype=np.int8).tobytes())
    return msg


def grid_from_msg(msg: Any) -> tuple[np.ndarray, tuple[float, float], float]:
    """``OccupancyGrid`` (rclpy or rosbags) -> ``(data [height, width] int8, origin_xy, resolution_m)``.

    Reads it the way Nav2's static_layer does: ``data`` row-major, index ``iy * width + ix``.
    Rotated origins are rejected (we neither write nor need them).
    """
    info = msg.info
    W, H = int(info.width), int(info.height)
    flat = np.asarray(msg.data, dtype=np.int8).reshape(-1)
    if flat.size != W * H:
        raise ConversionError("data", f"width * height = {W} * {H} = {W * H} cells", flat.size)
    q = info.origin.orientation
    if abs(abs(float(q.w)) - 1.0) > 1e-6:
        raise ConversionError("info.origin.orientation", "identity (an axis-aligned grid)", (q.x, q.y, q.z, q.w))
    return flat.reshape(H, W), (float(info.origin.position.x), float(info.origin.position.y)), float(info.resolution)
