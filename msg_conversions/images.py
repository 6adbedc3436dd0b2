"""``sensor_msgs/Image`` <-> numpy.

Readers take rclpy messages, rosbags' message classes (``data`` is a numpy ``uint8`` array) or
anything else with the ``Image`` fields (duck typing: ``height``, ``width``, ``encoding``,
``is_bigendian``, ``step``, ``data`` as bytes / ``array.array('B')`` / ``uint8`` array).
They honour ``step`` row padding and ``is_bigendian`` (for the multi-byte encodings), never loop
over pixels in Python, and always return a fresh, C-contiguous, native-endian array (never a view
of the message buffer).

Encodings read (``image_from_msg``):

==========  =====================================  =====================================
encoding    bytes per pixel                        result
==========  =====================================  =====================================
rgb8        3                                      ``[H, W, 3] uint8`` RGB
bgr8        3                                      ``[H, W, 3] uint8`` RGB (reordered)
rgba8       4                                      ``[H, W, 3] uint8`` RGB (alpha dropped)
bgra8       4                                      ``[H, W, 3] uint8`` RGB (alpha dropped)
mono8       1                                      ``[H, W] uint8``
16UC1       2                                      ``[H, W] uint16`` depth in millimetres
32FC1       4                                      ``[H, W] float32`` depth in metres
==========  =====================================  =====================================

Writers emit little-endian (``is_bigendian = 0``), unpadded (``step = W * bytes_per_pixel``)
rclpy messages.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sensor_msgs.msg import Image

from msg_conversions._fields import field_of, flag_field, int_field, str_field, uint8_buffer
from msg_conversions.errors import ConversionError, ConversionTypeError
from msg_conversions.stamps import StampLike, header

# encoding -> (channels, numpy base type code, bytes per channel)
_LAYOUT: dict[str, tuple[int, str, int]] = {
    "rgb8": (3, "u1", 1),
    "bgr8": (3, "u1", 1),
    "rgba8": (4, "u1", 1),
    "bgra8": (4, "u1", 1),
    "mono8": (1, "u1", 1),
    "16UC1": (1, "u2", 2),
    "32FC1": (1, "f4", 4),
}

SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_LAYOUT)
"""Every encoding ``image_from_msg`` reads."""

COLOR_ENCODINGS: tuple[str, ...] = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
"""Encodings ``rgb_from_msg`` reads."""

DEPTH_ENCODINGS: tuple[str, ...] = ("16UC1", "32FC1")
"""Encodings ``depth_m_from_msg`` reads (16UC1 millimetres, 32FC1 metres)."""

RGB_WRITE_ENCODINGS: tuple[str, ...] = ("rgb8", "bgr8", "rgba8", "bgra8")
"""Encodings ``msg_from_rgb`` writes (alpha written as 255)."""

MM_PER_M: float = 1000.0
"""16UC1 depth is integer millimetres."""


def bytes_per_pixel(encoding: str) -> int:
    """Bytes per pixel of a supported encoding (ConversionError for any other)."""
    if not isinstance(encoding, str):
        raise ConversionTypeError("encoding", "a string", type(encoding).__name__)
    layout = _LAYOUT.get(encoding)
    if layout is None:
        raise ConversionError("encoding", f"one of {list(SUPPORTED_ENCODINGS)}", repr(encoding))
    return layout[0] * layout[2]


def _raw_pixels(msg: Any) -> tuple[np.ndarray, str]:
    """Strided ``[H, W, C]`` view of the message buffer in the wire dtype, and the encoding."""
    encoding = str_field(msg, "encoding", "a sensor_msgs/Image")
    layout = _LAYOUT.get(encoding)
    if layout is None:
        raise ConversionError("encoding", f"one of {list(SUPPORTED_ENCODINGS)}", repr(encoding))
    channels, code, channel_bytes = layout
    height, width, step = (int_field(msg, f, "a sensor_msgs/Image") for f in ("height", "width", "step"))
    if height < 0 or width < 0:
        raise ConversionError("height/width", ">= 0", f"{height}x{width}")
    row_bytes = width * channels * channel_bytes
    if step < row_bytes:
        raise ConversionError(
            "step", f">= width * bytes_per_pixel = {width} * {channels * channel_bytes} = {row_bytes}", step
        )
    buf = uint8_buffer(field_of(msg, "data", "a sensor_msgs/Image"))
    if buf.size < step * height:
        raise ConversionError("data", f">= step * height = {step} * {height} = {step * height} bytes", f"{buf.size} bytes")
    byteorder = ">" if (channel_bytes > 1 and flag_field(msg, "is_bigendian", "a sensor_msgs/Image")) else "<"
    dtype = np.dtype(byteorder + code) if channel_bytes > 1 else np.dtype(code)
    shape = (height, width, channels)
    if height == 0 or width == 0:
        return np.zeros(shape, dtype=dtype), encoding
    # Rows are `step` bytes apart; only the first width*bpp bytes of each row are pixels.
    view = np.ndarray(
        shape=shape, dtype=dtype, buffer=buf, offset=0, strides=(step, channels * channel_bytes, channel_bytes)
    )
    return view, encoding


def image_from_msg(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` -> numpy (see the module table for shapes and dtypes).

    Colour encodings give ``[H, W, 3] uint8`` RGB (alpha dropped), ``mono8`` gives ``[H, W] uint8``,
    ``16UC1`` ``[H, W] uint16`` (millimetres), ``32FC1`` ``[H, W] float32`` (metres).

    Raises ConversionError for an unknown encoding (naming it and the supported list),
    ``step < width * bytes_per_pixel`` or ``len(data) < step * height``.
    """
    raw, encoding = _raw_pixels(msg)
    if encoding == "rgb8":
        out = raw
    elif encoding == "bgr8":
        out = raw[..., ::-1]
    elif encoding == "rgba8":
        out = raw[..., :3]
    elif encoding == "bgra8":
        out = raw[..., 2::-1]
    else:  # single channel
        out = raw[..., 0]
    return np.array(out, dtype=out.dtype.newbyteorder("="), order="C", copy=True)


def rgb_from_msg(msg: Any) -> np.ndarray:
    """Colour image -> ``[H, W, 3] uint8`` RGB; ``mono8`` is expanded to three equal channels."""
    encoding = str_field(msg, "encoding", "a sensor_msgs/Image")
    if encoding not in COLOR_ENCODINGS:
        raise ConversionError("encoding", f"a colour encoding, one of {list(COLOR_ENCODINGS)}", repr(encoding))
    img = image_from_msg(msg)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return img


def depth_m_from_mm(depth_u16: np.ndarray) -> np.ndarray:  # [H, W] uint16 millimetres, 0 = invalid
    """Millimetres -> ``[H, W] float32`` metres (0 stays 0)."""
    return depth_u16.astype(np.float32) / np.float32(MM_PER_M)


def invalid_depth_to_zero(depth_m: np.ndarray) -> np.ndarray:  # [H, W] float32 metres, changed in place
    """NaN, +-inf and negative depths (all physically invalid) -> 0, in place; returns ``depth_m``."""
    depth_m[~np.isfinite(depth_m) | (depth_m < 0)] = 0.0
    return depth_m


def depth_m_from_msg(msg: Any) -> np.ndarray:
    """Depth image -> ``[H, W] float32`` metres; 0 marks invalid pixels.

    ``16UC1`` is divided by 1000 (0 stays 0). ``32FC1`` is taken as metres; NaN, +-inf and
    negative values (all physically invalid) become 0.
    """
    encoding = str_field(msg, "encoding", "a sensor_msgs/Image")
    if encoding not in DEPTH_ENCODINGS:
        raise ConversionError("encoding", f"a depth encoding, one of {list(DEPTH_ENCODINGS)}", repr(encoding))
    img = image_from_msg(msg)
    if encoding == "16UC1":
        return depth_m_from_mm(img)
    return invalid_depth_to_zero(img)


def _image_msg(pixels: np.ndarray, encoding: str, stamp: StampLike, frame_id: str) -> Image:
    """``pixels: [H, W, C]`` already in the wire layout and little-endian dtype -> Image."""
    height, width = int(pixels.shape[0]), int(pixels.shape[1])
    return Image(
        header=header(stamp, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=width * bytes_per_pixel(encoding),
        data=np.ascontiguousarray(pixels).tobytes(),
    )


def check_image_array(name: str, arr: Any, ndim: int, last: int | None = None) -> np.ndarray:
    """``arr`` if it is an ndarray ``[H, W]`` (``ndim`` 2) or ``[H, W, last]``; else ConversionError / ConversionTypeError."""
    if not isinstance(arr, np.ndarray):
        raise ConversionTypeError(name, "a numpy array", type(arr).__name__)
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        want = "[H, W]" if ndim == 2 else f"[H, W, {last}]"
        raise ConversionError(name, f"shape {want}", list(arr.shape))
    return arr


def msg_from_rgb(
    rgb: np.ndarray,  # [H, W, 3] uint8 RGB
    stamp: StampLike,
    frame_id: str,
    encoding: str = "rgb8",
) -> Image:
    """RGB ``uint8`` image -> Image in ``encoding`` (rgb8, bgr8, rgba8 or bgra8; alpha = 255)."""
    rgb = check_image_array("rgb", rgb, 3, 3)
    if rgb.dtype != np.uint8:
        raise ConversionTypeError("rgb", "dtype uint8", rgb.dtype)
    if encoding not in RGB_WRITE_ENCODINGS:
        raise ConversionError("encoding", f"one of {list(RGB_WRITE_ENCODINGS)}", repr(encoding))
    if encoding.startswith("bgr"):
        rgb = rgb[..., ::-1]
    if encoding.endswith("a8"):
        alpha = np.full(rgb.shape[:2] + (1,), 255, dtype=np.uint8)
        rgb = np.concatenate([rgb, alpha], axis=2)
    return _image_msg(rgb, encoding, stamp, frame_id)


def msg_from_depth_mm(
    depth_u16: np.ndarray,  # [H, W] uint16 millimetres, 0 = invalid
    stamp: StampLike,
    frame_id: str,
) -> Image:
    """Millimetre depth -> ``16UC1`` Image (little-endian)."""
    depth_u16 = check_image_array("depth_u16", depth_u16, 2)
    if depth_u16.dtype != np.uint16:
        raise ConversionTypeError("depth_u16", "dtype uint16", depth_u16.dtype)
    return _image_msg(depth_u16.astype("<u2")[:, :, None], "16UC1", stamp, frame_id)


def msg_from_depth_m(
    depth_f32: np.ndarray,  # [H, W] float metres, 0 or NaN = invalid
    stamp: StampLike,
    frame_id: str,
) -> Image:
    """Metric depth (any float dtype, written as float32) -> ``32FC1`` Image (little-endian)."""
    depth_f32 = check_image_array("depth_f32", depth_f32, 2)
    if not np.issubdtype(depth_f32.dtype, np.floating):
        raise ConversionTypeError("depth_f32", "a floating dtype", depth_f32.dtype)
    return _image_msg(depth_f32.astype("<f4")[:, :, None], "32FC1", stamp, frame_id)
