"""``sensor_msgs/PointCloud2`` <-> numpy structured arrays, and our semantic occupancy clouds.

Occupancy cloud layout (little-endian, every field 4-byte aligned, one row: ``height = 1``,
``is_dense = True``), the layout of PCL's ``PointXYZRGBL`` minus its padding:

===========  ========  ==========================  ================================
field        offset    PointField datatype         content
===========  ========  ==========================  ================================
x, y, z      0, 4, 8   FLOAT32                     voxel centre, metres, in frame_id
rgb          12        FLOAT32 (uint32 bits)       ``0x00RRGGBB`` from the palette
label        16        UINT32                      class label
confidence   20        FLOAT32                     per-point confidence
===========  ========  ==========================  ================================

``point_step`` = 24, ``row_step = point_step * width``. ``rgb`` is declared FLOAT32 but holds
the integer bits, which is how RViz, PCL and Foxglove read it. ``occupancy_from_msg`` reads any
cloud carrying these fields (older bags wrote a UINT16 label at offset 16, ``point_step`` 22).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from msg_conversions._fields import field_of, flag_field, int_field, str_field, uint8_buffer
from msg_conversions.errors import ConversionError, ConversionTypeError
from msg_conversions.stamps import StampLike, header
from tgsformer_core.classes import PALETTE

# PointField datatype -> numpy base type code (byte order added per message).
_DATATYPE_CODES: dict[int, str] = {
    PointField.INT8: "i1",
    PointField.UINT8: "u1",
    PointField.INT16: "i2",
    PointField.UINT16: "u2",
    PointField.INT32: "i4",
    PointField.UINT32: "u4",
    PointField.FLOAT32: "f4",
    PointField.FLOAT64: "f8",
}

OCCUPANCY_FIELDS: tuple[str, ...] = ("x", "y", "z", "rgb", "label", "confidence")

OCCUPANCY_POINT_DTYPE: np.dtype = np.dtype(
    {
        "names": list(OCCUPANCY_FIELDS),
        "formats": ["<f4", "<f4", "<f4", "<u4", "<u4", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 20],
        "itemsize": 24,
    }
)
"""Little-endian structured dtype of one occupancy point (see the module table)."""

_MAX_POINT_STEP: int = 2**20
"""Largest ``point_step`` read (1 MiB per point; numpy dtypes need a C int itemsize)."""

_OCCUPANCY_DATATYPES: tuple[int, ...] = (PointField.FLOAT32,) * 4 + (PointField.UINT32, PointField.FLOAT32)


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """``rgb: [N, 3] uint8`` -> ``[N] uint32`` holding ``0x00RRGGBB``."""
    rgb = np.asarray(rgb, dtype=np.uint32)
    return (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """``[N] uint32`` (or float32 carrying the bits) ``0x00RRGGBB`` -> ``[N, 3] uint8``."""
    packed = np.asarray(packed)
    if packed.dtype.kind == "f":
        packed = packed.astype("=f4").view(np.uint32)
    packed = packed.astype(np.uint32)
    return np.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=-1).astype(np.uint8)


def validate_palette(palette: Any) -> np.ndarray:
    """``palette: [C, 3]`` integers in 0..255 -> uint8 copy."""
    pal = np.asarray(palette)
    if pal.ndim != 2 or pal.shape[1] != 3 or pal.shape[0] == 0:
        raise ConversionError("palette", "shape [C, 3] RGB", list(pal.shape))
    if not np.issubdtype(pal.dtype, np.integer) or pal.min() < 0 or pal.max() > 255:
        raise ConversionError("palette", "integers in 0..255", f"{pal.dtype}, range {pal.min()}..{pal.max()}")
    return pal.astype(np.uint8)


def validate_labels(labels: Any, n: int, n_classes: int, field: str = "labels") -> np.ndarray:
    """``labels: [N]`` integers in ``0..n_classes-1`` -> int64 copy."""
    lab = np.asarray(labels)
    if lab.shape != (n,):
        raise ConversionError(field, f"shape [{n}]", list(lab.shape))
    if n and not np.issubdtype(lab.dtype, np.integer):
        raise ConversionError(field, "an integer dtype", lab.dtype)
    lab = lab.astype(np.int64)
    if n and (lab.min() < 0 or lab.max() >= n_classes):
        raise ConversionError(field, f"labels in 0..{n_classes - 1} (palette size)", f"range {lab.min()}..{lab.max()}")
    return lab


def validate_points(points_xyz: Any, field: str = "points_xyz") -> np.ndarray:
    """``points_xyz: [N, 3]`` finite -> float64 copy."""
    pts = np.asarray(points_xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ConversionError(field, "shape [N, 3]", list(pts.shape))
    if not np.isfinite(pts).all():
        raise ConversionError(field, "finite values", f"{int((~np.isfinite(pts)).any(axis=1).sum())} non-finite rows")
    return pts


def msg_from_occupancy(
    points_xyz: np.ndarray,  # [N, 3] metres in frame_id (voxel centres)
    labels: np.ndarray,  # [N] int class labels, indices into palette
    confidences: np.ndarray,  # [N] float
    stamp: StampLike,
    frame_id: str,
    palette: np.ndarray = PALETTE,  # [C, 3] uint8 RGB per label
) -> PointCloud2:
    """Semantic occupancy points -> PointCloud2 with fields x, y, z, rgb, label, confidence."""
    pts = validate_points(points_xyz)
    n = pts.shape[0]
    pal = validate_palette(palette)
    lab = validate_labels(labels, n, pal.shape[0])
    conf = np.asarray(confidences, dtype=np.float64)
    if conf.shape != (n,):
        raise ConversionError("confidences", f"shape [{n}]", list(conf.shape))
    if not np.isfinite(conf).all():
        raise ConversionError("confidences", "finite values", "NaN or Inf")
    dtype = OCCUPANCY_POINT_DTYPE
    cloud = np.zeros(n, dtype=dtype)
    cloud["x"], cloud["y"], cloud["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    cloud["rgb"] = pack_rgb(pal[lab])
    cloud["label"] = lab
    cloud["confidence"] = conf
    fields = [
        PointField(name=name, offset=int(dtype.fields[name][1]), datatype=dt, count=1)
        for name, dt in zip(OCCUPANCY_FIELDS, _OCCUPANCY_DATATYPES, strict=True)
    ]
    return PointCloud2(
        header=header(stamp, frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=dtype.itemsize,
        row_step=dtype.itemsize * n,
        data=cloud.tobytes(),
        is_dense=True,
    )


def pointcloud2_dtype(msg: Any) -> np.dtype:
    """Structured dtype (explicit offsets, ``itemsize = point_step``, message byte order) of a cloud."""
    what = "a sensor_msgs/PointCloud2"
    order = ">" if flag_field(msg, "is_bigendian", what) else "<"
    point_step = int_field(msg, "point_step", what)
    if not 0 < point_step <= _MAX_POINT_STEP:
        raise ConversionError("point_step", f"in 1..{_MAX_POINT_STEP}", point_step)
    names, formats, offsets = [], [], []
    fields = field_of(msg, "fields", what)
    if isinstance(fields, (str, bytes)) or not hasattr(fields, "__iter__"):
        raise ConversionTypeError("fields", "a sequence of sensor_msgs/PointField", type(fields).__name__)
    for f in fields:
        name = str_field(f, "name", "a sensor_msgs/PointField")
        offset, datatype, count = (int_field(f, a, "a sensor_msgs/PointField") for a in ("offset", "datatype", "count"))
        code = _DATATYPE_CODES.get(datatype)
        if code is None:
            raise ConversionError(f"fields[{name!r}].datatype", f"one of {sorted(_DATATYPE_CODES)}", datatype)
        if count < 1:
            raise ConversionError(f"fields[{name!r}].count", ">= 1", count)
        if name in names:
            raise ConversionError("fields", "unique field names", f"duplicate {name!r}")
        base = np.dtype(order + code) if code[1] != "1" else np.dtype(code)
        end = offset + base.itemsize * count
        if offset < 0 or end > point_step:
            raise ConversionError(f"fields[{name!r}].offset", f"field inside point_step = {point_step}", f"bytes {offset}..{end}")
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def structured_from_pointcloud2(msg: Any) -> np.ndarray:
    """Any PointCloud2 (rclpy or rosbags) -> ``[height * width]`` structured array, native byte order.

    Honours field offsets, ``point_step``, ``row_step`` (row padding) and ``is_bigendian``;
    organised clouds are flattened row-major. Returns a copy, never a view of ``msg.data``.
    """
    what = "a sensor_msgs/PointCloud2"
    height, width = int_field(msg, "height", what), int_field(msg, "width", what)
    point_step, row_step = int_field(msg, "point_step", what), int_field(msg, "row_step", what)
    if point_step <= 0:
        raise ConversionError("point_step", "> 0", point_step)
    if height < 0 or width < 0:
        raise ConversionError("height/width", ">= 0", f"{height}x{width}")
    if row_step < width * point_step:
        raise ConversionError("row_step", f">= width * point_step = {width * point_step}", row_step)
    dtype = pointcloud2_dtype(msg)
    buf = uint8_buffer(field_of(msg, "data", what))
    if buf.size < row_step * height:
        raise ConversionError("data", f">= row_step * height = {row_step * height} bytes", f"{buf.size} bytes")
    if height == 0 or width == 0:
        return np.zeros(0, dtype=dtype.newbyteorder("="))
    rows = buf[: row_step * height].reshape(height, row_step)[:, : width * point_step]
    points = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    return points.astype(dtype.newbyteorder("="))


def occupancy_from_msg(msg: Any) -> dict[str, np.ndarray]:
    """Our occupancy cloud -> ``{"xyz": [N, 3] float32, "rgb": [N, 3] uint8, "label": [N] int64,
    "confidence": [N] float32}``. Raises ConversionError naming the missing fields."""
    pts = structured_from_pointcloud2(msg)
    missing = [f for f in OCCUPANCY_FIELDS if f not in (pts.dtype.names or ())]
    if missing:
        raise ConversionError("fields", f"{list(OCCUPANCY_FIELDS)}", f"{list(pts.dtype.names or ())} (missing {missing})")
    return {
        "xyz": np.stack([pts["x"], pts["y"], pts["z"]], axis=-1).astype(np.float32),
        "rgb": unpack_rgb(pts["rgb"]),
        "label": pts["label"].astype(np.int64),
        "confidence": pts["confidence"].astype(np.float32),
    }
