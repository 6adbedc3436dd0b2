"""``sensor_msgs/CompressedImage`` <-> numpy: JPEG / PNG colour and image_transport's ``compressedDepth``.

Colour (the ``compressed`` transport of image_transport_plugins). ``format`` is written the way
``compressed_image_transport`` writes it, ``"<raw encoding>; jpeg compressed bgr8"`` or
``"<raw encoding>; png compressed bgr8"`` (``mono8`` images: ``"mono8; jpeg compressed mono8"`` /
``"mono8; png compressed "``); bags from other tools often say only ``"jpeg"`` or ``"png"``. The
reader accepts all of these and decides by the data itself: JPEG or PNG, decoded with Pillow
(``formats=("JPEG", "PNG")``, nothing else is tried). The "bgr8" in the string names OpenCV's
in-memory order; the file holds ordinary RGB, so nothing is swapped.

Depth (the ``compressedDepth`` transport, ``compressed_depth_image_transport``): ``format`` is
``"16UC1; compressedDepth png"`` or ``"32FC1; compressedDepth png"`` (older publishers wrote
``"...; compressedDepth"``), and ``data`` is a 12-byte ``ConfigHeader`` -- little-endian
``int32 format`` (0 = ``INV_DEPTH``), ``float32 depthParam[2]`` -- followed by a 16-bit
greyscale PNG.

- ``16UC1``: the PNG holds the millimetres unchanged (0 = invalid); depthParam is unused.
- ``32FC1``: the PNG holds quantised inverse depth ``v = uint16(a / d + b)`` (truncated), with
  ``a = z0 * (z0 + 1)`` and ``b = 1 - a / depth_max`` from the publisher's ``depth_quantization``
  (``z0``, default 100) and ``depth_max`` (default 10 m). ``v = 0`` marks invalid (NaN, and
  every depth >= ``depth_max``); decoding gives ``d' = a / (v - b)``. Because ``v`` is truncated,
  ``0 <= 1/d - 1/d' < 1/a``: the decoded depth is never nearer than the true one and is at most
  ``d * d' / a`` further (about ``d^2 / a``: 1 cm at 10 m, 0.25 mm at 0.5 m with the
  defaults; ``depth_error_bound_m``). Our writer marks depths it cannot represent as invalid
  instead of wrapping them: non-finite or <= 0, >= ``depth_max``, and nearer than
  ``a / (65535 - b)`` (0.15 m with the defaults; the C++ publisher's float -> uint16 cast is
  undefined there). The ``rvl`` variant is not read (ConversionError names it).

Readers accept rclpy messages and rosbags' classes (``data`` as a ``uint8`` array); every
failure, including any Pillow decoding error on garbage data, raises ``ConversionError`` chained
to its cause, and a decoded size over ``max_pixels`` is refused before decoding.
"""

from __future__ import annotations

import io
import struct
import warnings
from typing import Any

import numpy as np
from PIL import Image as PILImage
from sensor_msgs.msg import CompressedImage

from msg_conversions._fields import field_of, str_field, uint8_buffer
from msg_conversions.errors import ConversionError, ConversionTypeError
from msg_conversions.images import check_image_array, depth_m_from_mm, invalid_depth_to_zero
from msg_conversions.stamps import StampLike, header

COLOR_FORMATS: tuple[str, ...] = ("jpeg", "png")
"""What ``compressed_msg_from_rgb`` writes (``fmt``)."""

COMPRESSED_DEPTH_HEADER = struct.Struct("<iff")
"""image_transport_plugins' ``ConfigHeader``: int32 format, float32 depthParam[2] (12 bytes)."""

INV_DEPTH: int = 0
"""``ConfigHeader.format`` value written by compressed_depth_image_transport."""

DEFAULT_DEPTH_MAX_M: float = 10.0
"""compressed_depth_image_transport's default ``depth_max``."""

DEFAULT_DEPTH_QUANTIZATION: float = 100.0
"""compressed_depth_image_transport's default ``depth_quantization`` (``z0``)."""

DEFAULT_MAX_PIXELS: int = 64_000_000
"""Images claiming more pixels than this are refused before they are decoded."""

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_DEPTH_ENCODINGS = ("16UC1", "32FC1")


# ---------------------------------------------------------------------------- format strings


def _format(msg: Any) -> str:
    return str_field(msg, "format", "a sensor_msgs/CompressedImage")


def is_compressed_depth_format(fmt: str) -> bool:
    """True for a ``compressedDepth`` format string (``"32FC1; compressedDepth png"``)."""
    if not isinstance(fmt, str):
        raise ConversionTypeError("format", "a string", type(fmt).__name__)
    return "compresseddepth" in fmt.lower()


def _data(msg: Any) -> bytes:
    return uint8_buffer(field_of(msg, "data", "a sensor_msgs/CompressedImage")).tobytes()


# ---------------------------------------------------------------------------- decoding


def _decode(data: bytes, field: str, max_pixels: int) -> PILImage.Image:
    """JPEG / PNG bytes -> a loaded Pillow image; ConversionError (chained) for anything else."""
    if not (data.startswith(_JPEG_MAGIC) or data.startswith(_PNG_MAGIC)):
        raise ConversionError(field, "JPEG or PNG data", f"{len(data)} bytes starting {data[:8].hex() or 'nothing'}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", PILImage.DecompressionBombWarning)
            img = PILImage.open(io.BytesIO(data), formats=("JPEG", "PNG"))
            w, h = img.size
            if w * h > max_pixels:
                raise ConversionError(field, f"at most max_pixels = {max_pixels} pixels", f"{w}x{h}")
            img.load()
    except ConversionError:
        raise
    except (OSError, ValueError, SyntaxError, EOFError, struct.error, PILImage.DecompressionBombWarning,
            PILImage.DecompressionBombError) as err:  # fmt: skip
        raise ConversionError(field, "decodable JPEG / PNG data", f"{type(err).__name__}: {err}") from err
    return img


def image_from_compressed_msg(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Colour CompressedImage (JPEG / PNG) -> ``[H, W, 3] uint8`` RGB, or ``[H, W] uint8`` for greyscale.

    Alpha is dropped, palette PNGs are expanded, 16-bit greyscale PNGs are refused (that is
    depth: use ``depth_m_from_compressed_depth_msg`` or a raw 16UC1 image).
    """
    fmt = _format(msg)
    if is_compressed_depth_format(fmt):
        raise ConversionError("format", "a colour format (jpeg / png), not compressedDepth", repr(fmt))
    img = _decode(_data(msg), "data", max_pixels)
    if img.mode in ("L", "1"):
        out = np.asarray(img.convert("L"), dtype=np.uint8)
    elif img.mode in ("RGB", "RGBA", "P", "PA", "LA", "CMYK", "YCbCr", "RGBX"):
        out = np.asarray(img.convert("RGB"), dtype=np.uint8)
    else:
        raise ConversionError("data", "an 8-bit colour or greyscale image", f"Pillow mode {img.mode!r}")
    return np.array(out, order="C", copy=True)


def rgb_from_compressed_msg(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """Colour CompressedImage (JPEG / PNG) -> ``[H, W, 3] uint8`` RGB (greyscale repeated to 3 channels)."""
    img = image_from_compressed_msg(msg, max_pixels)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return img


def _split_depth_format(fmt: str) -> str:
    """``"32FC1; compressedDepth png"`` -> ``"32FC1"``; ConversionError for rvl or another encoding."""
    encoding, _, rest = fmt.partition(";")
    encoding, rest = encoding.strip(), rest.strip().lower()
    if encoding not in _DEPTH_ENCODINGS:
        raise ConversionError("format", f"'<{' | '.join(_DEPTH_ENCODINGS)}>; compressedDepth png'", repr(fmt))
    if rest not in ("compresseddepth", "compresseddepth png"):
        raise ConversionError("format", "compressedDepth png (rvl is not supported)", repr(fmt))
    return encoding


def raw_depth_from_compressed_depth_msg(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> tuple[np.ndarray, str]:
    """compressedDepth CompressedImage -> ``(depth, encoding)`` as the raw Image would hold it.

    ``16UC1``: ``[H, W] uint16`` millimetres (0 = invalid). ``32FC1``: ``[H, W] float32`` metres
    with NaN where the quantised value is 0 (invalid / beyond depth_max), as image_transport's
    decoder gives it.
    """
    encoding = _split_depth_format(_format(msg))
    data = _data(msg)
    if len(data) <= COMPRESSED_DEPTH_HEADER.size:
        raise ConversionError("data", f"> {COMPRESSED_DEPTH_HEADER.size} bytes (ConfigHeader + PNG)", f"{len(data)} bytes")
    config, a, b = COMPRESSED_DEPTH_HEADER.unpack_from(data)
    if config != INV_DEPTH:
        raise ConversionError("data[0:4]", f"ConfigHeader.format = {INV_DEPTH} (INV_DEPTH)", config)
    payload = data[COMPRESSED_DEPTH_HEADER.size :]
    if not payload.startswith(_PNG_MAGIC):
        raise ConversionError("data[12:]", "a PNG after the 12-byte ConfigHeader", f"bytes starting {payload[:8].hex()}")
    img = _decode(payload, "data[12:]", max_pixels)
    if img.mode not in ("I;16", "I;16B", "I;16L", "I"):
        raise ConversionError("data[12:]", "a 16-bit greyscale PNG", f"Pillow mode {img.mode!r}")
    arr = np.asarray(img)
    if arr.ndim != 2 or (arr.dtype.kind == "i" and arr.size and (arr.min() < 0 or arr.max() > 65535)):
        raise ConversionError("data[12:]", "a 16-bit greyscale PNG", f"{arr.dtype} {list(arr.shape)}")
    quantised = arr.astype(np.uint16)
    if encoding == "16UC1":
        return np.ascontiguousarray(quantised), encoding
    if not (np.isfinite(a) and np.isfinite(b) and a > 0):
        raise ConversionError("depthParam", "finite a > 0 and finite b", f"a={a}, b={b}")
    valid = quantised > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        depth = np.float32(a) / (quantised.astype(np.float32) - np.float32(b))
    depth[~valid] = np.nan
    return depth.astype(np.float32), encoding


def depth_m_from_compressed_depth_msg(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> np.ndarray:
    """compressedDepth CompressedImage -> ``[H, W] float32`` metres, 0 = invalid (as ``depth_m_from_msg``).

    16UC1 is divided by 1000; 32FC1 is dequantised (see the module docstring for the error
    bound); NaN, infinite and negative values become 0.
    """
    depth, encoding = raw_depth_from_compressed_depth_msg(msg, max_pixels)
    if encoding == "16UC1":
        return depth_m_from_mm(depth)
    return invalid_depth_to_zero(depth)


depth_from_compressed_depth_msg = depth_m_from_compressed_depth_msg
"""Alias of ``depth_m_from_compressed_depth_msg`` (the result is in metres)."""


def depth_error_bound_m(
    depth_m: np.ndarray,  # [...] true depth, metres
    depth_quantization: float = DEFAULT_DEPTH_QUANTIZATION,
) -> np.ndarray:
    """Largest ``decoded - true`` of a 32FC1 compressedDepth round trip at ``depth_m``: ``d^2 / (a - d)``.

    From ``1/d - 1/d' < 1/a`` with ``a = z0 * (z0 + 1)`` (valid for ``d < a``); never negative.
    """
    a = float(depth_quantization) * (float(depth_quantization) + 1.0)
    d = np.asarray(depth_m, dtype=np.float64)
    return d * d / (a - d)


# ---------------------------------------------------------------------------- encoding


def _encode(img: PILImage.Image, fmt: str, quality: int, png_level: int) -> bytes:
    buf = io.BytesIO()
    if fmt == "jpeg":
        img.save(buf, format="JPEG", quality=int(quality))
    else:
        img.save(buf, format="PNG", compress_level=int(png_level))
    return buf.getvalue()


def _compressed_msg(data: bytes, fmt: str, stamp: StampLike, frame_id: str) -> CompressedImage:
    return CompressedImage(header=header(stamp, frame_id), format=fmt, data=data)


def _check_image(name: str, arr: Any, dtype: Any, ndim: int) -> np.ndarray:
    """A non-empty ``[H, W]`` / ``[H, W, 3]`` array of ``dtype`` (None: any); JPEG / PNG need H, W > 0."""
    arr = check_image_array(name, arr, ndim, 3 if ndim == 3 else None)
    if 0 in arr.shape[:2]:
        raise ConversionError(name, "a shape with H > 0 and W > 0", list(arr.shape))
    if dtype is not None and arr.dtype != dtype:
        raise ConversionTypeError(name, f"dtype {np.dtype(dtype)}", arr.dtype)
    return arr


def compressed_msg_from_rgb(
    rgb: np.ndarray,  # [H, W, 3] uint8 RGB
    stamp: StampLike,
    frame_id: str,
    fmt: str = "jpeg",
    quality: int = 90,
    png_level: int = 3,
    encoding: str = "rgb8",
) -> CompressedImage:
    """RGB image -> CompressedImage (``fmt`` ``"jpeg"`` or ``"png"``) with image_transport's format string.

    ``encoding`` is the raw encoding the image stands for (``rgb8`` / ``bgr8``; it only goes in the
    format string: the file holds RGB either way). JPEG ``quality`` 1..95, PNG ``png_level`` 0..9.
    """
    rgb = _check_image("rgb", rgb, np.uint8, 3)
    if fmt not in COLOR_FORMATS:
        raise ConversionError("fmt", f"one of {list(COLOR_FORMATS)}", repr(fmt))
    if encoding not in ("rgb8", "bgr8"):
        raise ConversionError("encoding", "'rgb8' or 'bgr8'", repr(encoding))
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 1 <= quality <= 95:
        raise ConversionError("quality", "an int in 1..95", repr(quality))
    if isinstance(png_level, bool) or not isinstance(png_level, (int, np.integer)) or not 0 <= png_level <= 9:
        raise ConversionError("png_level", "an int in 0..9", repr(png_level))
    data = _encode(PILImage.fromarray(np.ascontiguousarray(rgb), mode="RGB"), fmt, quality, png_level)
    return _compressed_msg(data, f"{encoding}; {fmt} compressed bgr8", stamp, frame_id)


def _png16(values: np.ndarray, png_level: int) -> bytes:
    """``[H, W] uint16`` -> 16-bit greyscale PNG bytes (big-endian samples, as PNG stores them)."""
    img = PILImage.frombytes("I;16", (values.shape[1], values.shape[0]), values.astype("<u2").tobytes())
    return _encode(img, "png", 0, png_level)


def compressed_depth_msg_from_depth_mm(
    depth_u16: np.ndarray,  # [H, W] uint16 millimetres, 0 = invalid
    stamp: StampLike,
    frame_id: str,
    png_level: int = 3,
) -> CompressedImage:
    """Millimetre depth -> compressedDepth ``"16UC1; compressedDepth png"`` (lossless).

    Unlike the C++ publisher, values beyond a ``depth_max`` are not zeroed: every value is kept.
    """
    depth_u16 = _check_image("depth_u16", depth_u16, np.uint16, 2)
    config = COMPRESSED_DEPTH_HEADER.pack(INV_DEPTH, 0.0, 0.0)
    return _compressed_msg(config + _png16(depth_u16, png_level), "16UC1; compressedDepth png", stamp, frame_id)


def quantise_inverse_depth(
    depth_m: np.ndarray,  # [H, W] float metres; NaN / inf / <= 0 = invalid
    depth_max_m: float = DEFAULT_DEPTH_MAX_M,
    depth_quantization: float = DEFAULT_DEPTH_QUANTIZATION,
) -> tuple[np.ndarray, float, float]:
    """32FC1 depth -> ``(v [H, W] uint16, a, b)`` as compressed_depth_image_transport quantises it.

    ``a = z0 (z0 + 1)``, ``b = 1 - a / depth_max`` in float32; ``v = trunc(a / d + b)``; 0 for
    invalid, ``>= depth_max`` and too-near depths (see the module docstring).
    """
    for name, value in (("depth_max_m", depth_max_m), ("depth_quantization", depth_quantization)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ConversionTypeError(name, "a number", type(value).__name__)
        if not (np.isfinite(value) and value > 0):
            raise ConversionError(name, "a finite number > 0", value)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore", under="ignore"):  # checked just below
        z0, dmax = np.float32(depth_quantization), np.float32(depth_max_m)
        a = np.float32(z0 * (z0 + np.float32(1.0)))
        b = np.float32(np.float32(1.0) - a / dmax)
        usable = bool(dmax > 0 and a > 0 and np.isfinite(a) and np.isfinite(b) and a / (np.float32(65535.0) - b) < dmax)
    if not usable:  # float32 underflow / overflow of the parameters, or no depth left to represent
        raise ConversionError(
            "depth_quantization", "float32 a = z0 (z0 + 1) > 0, finite b, a / (65535 - b) < depth_max", f"a={a}, b={b}"
        )
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        d = np.asarray(depth_m).astype(np.float32)  # float64 beyond float32 becomes inf: invalid
        x = a / d + b
    ok = np.isfinite(d) & (d > 0) & (d < dmax) & np.isfinite(x) & (x >= 1.0) & (x < 65536.0)
    v = np.zeros(d.shape, dtype=np.uint16)
    v[ok] = np.trunc(x[ok]).astype(np.uint16)
    return v, float(a), float(b)


def compressed_depth_msg_from_depth_m(
    depth_f32: np.ndarray,  # [H, W] float metres, 0 / NaN = invalid
    stamp: StampLike,
    frame_id: str,
    depth_max_m: float = DEFAULT_DEPTH_MAX_M,
    depth_quantization: float = DEFAULT_DEPTH_QUANTIZATION,
    png_level: int = 3,
) -> CompressedImage:
    """Metric depth -> compressedDepth ``"32FC1; compressedDepth png"`` (inverse-depth quantised)."""
    depth_f32 = _check_image("depth_f32", depth_f32, None, 2)
    if not np.issubdtype(depth_f32.dtype, np.floating):
        raise ConversionTypeError("depth_f32", "a floating dtype", depth_f32.dtype)
    v, a, b = quantise_inverse_depth(depth_f32, depth_max_m, depth_quantization)
    config = COMPRESSED_DEPTH_HEADER.pack(INV_DEPTH, a, b)
    return _compressed_msg(config + _png16(v, png_level), "32FC1; compressedDepth png", stamp, frame_id)


__all__ = [
    "COLOR_FORMATS",
    "COMPRESSED_DEPTH_HEADER",
    "DEFAULT_DEPTH_MAX_M",
    "DEFAULT_DEPTH_QUANTIZATION",
    "DEFAULT_MAX_PIXELS",
    "INV_DEPTH",
    "compressed_depth_msg_from_depth_m",
    "compressed_depth_msg_from_depth_mm",
    "compressed_msg_from_rgb",
    "depth_error_bound_m",
    "depth_from_compressed_depth_msg",
    "depth_m_from_compressed_depth_msg",
    "image_from_compressed_msg",
    "is_compressed_depth_format",
    "quantise_inverse_depth",
    "raw_depth_from_compressed_depth_msg",
    "rgb_from_compressed_msg",
]
