"""msg_conversions.compressed: JPEG / PNG colour and image_transport's compressedDepth, both ways."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
from PIL import Image as PILImage
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CompressedImage

from msg_conversions import ConversionError
from msg_conversions import compressed as C

TS = get_typestore(Stores.ROS2_JAZZY)


def _smooth_rgb(h: int = 48, w: int = 64) -> np.ndarray:
    """A smooth colour image (JPEG's error on noise says nothing about a camera image)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([127 + 100 * np.sin(u / 9.0), 127 + 100 * np.cos(v / 7.0), 255 * u / (w - 1)], axis=-1)
    return img.round().clip(0, 255).astype(np.uint8)


def _png(arr: np.ndarray, mode: str) -> bytes:
    buf = io.BytesIO()
    if mode == "I;16":
        PILImage.frombytes("I;16", (arr.shape[1], arr.shape[0]), arr.astype("<u2").tobytes()).save(buf, format="PNG")
    else:
        PILImage.fromarray(arr, mode=mode).save(buf, format="PNG")
    return buf.getvalue()


def _both_classes(msg: CompressedImage) -> list:
    """The rclpy message after a CDR round trip, and rosbags' class of the same bytes."""
    cdr = serialize_message(msg)
    return [deserialize_message(cdr, CompressedImage), TS.deserialize_cdr(cdr, "sensor_msgs/msg/CompressedImage")]


# ------------------------------------------------------------------------------------------ colour


def test_png_colour_round_trip_is_exact_for_rclpy_and_rosbags() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (17, 23, 3), dtype=np.uint8)
    msg = C.compressed_msg_from_rgb(rgb, 1_500_000_000, "cam", fmt="png")
    assert msg.format == "rgb8; png compressed bgr8" and msg.header.frame_id == "cam"
    assert bytes(msg.data[:8]) == b"\x89PNG\r\n\x1a\n"
    for m in _both_classes(msg):
        out = C.rgb_from_compressed_msg(m)
        assert out.dtype == np.uint8 and out.flags.c_contiguous
        np.testing.assert_array_equal(out, rgb)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_jpeg_colour_round_trip_within_tolerance(encoding: str) -> None:
    rgb = _smooth_rgb()
    msg = C.compressed_msg_from_rgb(rgb, 0, "cam", fmt="jpeg", quality=90, encoding=encoding)
    assert msg.format == f"{encoding}; jpeg compressed bgr8"
    assert bytes(msg.data[:3]) == b"\xff\xd8\xff"
    for m in _both_classes(msg):
        out = C.rgb_from_compressed_msg(m).astype(np.int64)
        err = np.abs(out - rgb)
        # quality 90 on a smooth image: mean error ~1 level, worst pixel a few levels (chroma subsampling)
        assert err.mean() < 2.0 and err.max() <= 24, (err.mean(), err.max())
        # channel order kept: red stays red (a swapped image would differ by ~100 levels on average)
        assert np.abs(out[..., 0] - rgb[..., 2]).mean() > 30


def test_reads_foreign_format_strings_and_greyscale() -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (5, 6, 3), dtype=np.uint8)
    grey = rgb[..., 0].copy()
    for fmt, data, expected in [
        ("png", _png(rgb, "RGB"), rgb),  # foxglove-style bare format
        ("bgr8; png compressed bgr8", _png(rgb, "RGB"), rgb),
        ("mono8; png compressed ", _png(grey, "L"), np.repeat(grey[..., None], 3, axis=2)),
        ("rgba8; png compressed bgr8", _png(np.dstack([rgb, np.full((5, 6), 7, np.uint8)]), "RGBA"), rgb),
    ]:
        msg = CompressedImage(format=fmt, data=data)
        np.testing.assert_array_equal(C.rgb_from_compressed_msg(msg), expected)
    np.testing.assert_array_equal(C.image_from_compressed_msg(CompressedImage(format="png", data=_png(grey, "L"))), grey)


def test_colour_reader_refuses_garbage_depth_and_huge_images() -> None:
    with pytest.raises(ConversionError, match="JPEG or PNG") as e:
        C.rgb_from_compressed_msg(CompressedImage(format="jpeg", data=b"GIF89a" + bytes(20)))
    assert e.value.field == "data"
    with pytest.raises(ConversionError) as e:  # a truncated PNG: Pillow's error is the cause
        C.rgb_from_compressed_msg(CompressedImage(format="png", data=_png(_smooth_rgb(), "RGB")[:60]))
    assert e.value.__cause__ is not None
    with pytest.raises(ConversionError, match="compressedDepth"):
        C.rgb_from_compressed_msg(CompressedImage(format="16UC1; compressedDepth png", data=b""))
    with pytest.raises(ConversionError, match="max_pixels"):
        C.rgb_from_compressed_msg(CompressedImage(format="png", data=_png(_smooth_rgb(), "RGB")), max_pixels=100)
    with pytest.raises(ConversionError, match="16-bit|8-bit"):  # a 16-bit grey PNG is depth, not colour
        C.rgb_from_compressed_msg(CompressedImage(format="png", data=_png(np.ones((3, 3), np.uint16), "I;16")))
    with pytest.raises(TypeError):
        C.compressed_msg_from_rgb([[0, 0, 0]], 0, "cam")
    with pytest.raises(ConversionError, match="fmt"):
        C.compressed_msg_from_rgb(_smooth_rgb(), 0, "cam", fmt="webp")


# ------------------------------------------------------------------------------------------ depth


def _reference_quantise(d: float, depth_max: float = 10.0, z0: float = 100.0) -> tuple[int, float, float]:
    """compressed_depth_image_transport's per-pixel rule, in float32, one pixel at a time."""
    f = np.float32
    a = f(f(z0) * (f(z0) + f(1.0)))
    b = f(f(1.0) - a / f(depth_max))
    if not (np.isfinite(d) and 0 < d < depth_max):
        return 0, float(a), float(b)
    x = a / f(d) + b
    return (int(x) if 1.0 <= x < 65536.0 else 0), float(a), float(b)


def test_compressed_depth_16uc1_round_trip_is_exact() -> None:
    depth = np.random.default_rng(2).integers(0, 65536, (19, 13), dtype=np.uint16)
    depth[0, :4] = [0, 1, 65535, 0]
    msg = C.compressed_depth_msg_from_depth_mm(depth, 7, "depth_cam")
    assert msg.format == "16UC1; compressedDepth png"
    assert struct.unpack("<iff", bytes(msg.data[:12]))[0] == C.INV_DEPTH
    assert bytes(msg.data[12:20]) == b"\x89PNG\r\n\x1a\n"
    for m in _both_classes(msg):
        raw, enc = C.raw_depth_from_compressed_depth_msg(m)
        assert enc == "16UC1" and raw.dtype == np.uint16
        np.testing.assert_array_equal(raw, depth)
        metres = C.depth_m_from_compressed_depth_msg(m)
        np.testing.assert_array_equal(metres, depth.astype(np.float32) / np.float32(1000.0))
        assert (metres[depth == 0] == 0).all()


def test_compressed_depth_32fc1_matches_the_reference_and_its_error_bound() -> None:
    rng = np.random.default_rng(3)
    depth = rng.uniform(0.05, 12.0, (16, 21)).astype(np.float32)
    depth[0, :6] = [np.nan, np.inf, -1.0, 0.0, 10.0, 9.999]
    msg = C.compressed_depth_msg_from_depth_m(depth, 0, "cam")
    assert msg.format == "32FC1; compressedDepth png"
    _, a_hdr, b_hdr = struct.unpack("<iff", bytes(msg.data[:12]))
    # the quantised image in the PNG equals the per-pixel reference rule
    v = np.asarray(PILImage.open(io.BytesIO(bytes(msg.data[12:])))).astype(np.int64)
    ref = np.array([[_reference_quantise(float(d))[0] for d in row] for row in depth])
    np.testing.assert_array_equal(v, ref)
    _, a, b = _reference_quantise(1.0)
    assert (a_hdr, b_hdr) == (np.float32(a), np.float32(b)) == (10100.0, -1009.0)
    for m in _both_classes(msg):
        raw, enc = C.raw_depth_from_compressed_depth_msg(m)
        assert enc == "32FC1" and raw.dtype == np.float32
        valid = ref > 0
        assert np.isnan(raw[~valid]).all() and np.isfinite(raw[valid]).all()
        np.testing.assert_allclose(raw[valid], np.float32(a) / (ref[valid].astype(np.float32) - np.float32(b)), rtol=1e-6)
        err = raw[valid].astype(np.float64) - depth[valid]
        bound = C.depth_error_bound_m(depth[valid])
        # never nearer than the truth (float32 rounding: 1e-6 relative), never further than d^2 / (a - d)
        assert (err >= -1e-6 * depth[valid]).all()
        assert (err <= bound * (1 + 1e-5) + 1e-6).all(), float((err / bound).max())
        metres = C.depth_m_from_compressed_depth_msg(m)
        assert (metres[~valid] == 0).all() and (metres[valid] > 0).all()
    # invalid stays invalid: NaN, inf, negative, 0, >= depth_max, and nearer than a / (65535 - b)
    assert (ref[0, :5] == 0).all() and ref[0, 5] > 0
    assert (ref[depth < np.float32(a) / (65535 - np.float32(b)) - 1e-3] == 0).all()


def test_compressed_depth_reads_a_hand_built_message_and_old_format() -> None:
    """Bytes laid out by hand as the C++ publisher writes them (header then a 16-bit PNG)."""
    a, b = 10100.0, -1009.0
    v = np.array([[0, 1, 2000], [65535, 1010, 0]], dtype=np.uint16)
    data = struct.pack("<iff", 0, a, b) + _png(v, "I;16")
    for fmt in ("32FC1; compressedDepth png", "32FC1; compressedDepth"):
        raw, _ = C.raw_depth_from_compressed_depth_msg(CompressedImage(format=fmt, data=data))
        with np.errstate(divide="ignore"):
            want = np.where(v > 0, np.float32(a) / (v.astype(np.float32) - np.float32(b)), np.nan)
        np.testing.assert_array_equal(raw, want.astype(np.float32))
    assert raw[0, 1] == pytest.approx(10.0) and raw[1, 0] == pytest.approx(a / (65535 - b))


@pytest.mark.parametrize(("fmt", "data", "match"), [
    ("32FC1; compressedDepth rvl", struct.pack("<iff", 0, 1.0, 0.0) + bytes(20), "rvl"),
    ("8UC1; compressedDepth png", struct.pack("<iff", 0, 1.0, 0.0) + bytes(20), "16UC1"),
    ("16UC1; compressedDepth png", bytes(12), "ConfigHeader"),
    ("16UC1; compressedDepth png", struct.pack("<iff", -1, 0.0, 0.0) + _png(np.ones((2, 2), np.uint16), "I;16"), "INV_DEPTH"),
    ("16UC1; compressedDepth png", struct.pack("<iff", 0, 0.0, 0.0) + b"\xff\xd8\xff" + bytes(9), "PNG"),
    ("32FC1; compressedDepth png", struct.pack("<iff", 0, float("nan"), 0.0) + _png(np.ones((2, 2), np.uint16), "I;16"), "depthParam"),
    ("16UC1; compressedDepth png", struct.pack("<iff", 0, 0.0, 0.0) + _png(np.ones((2, 2, 3), np.uint8), "RGB"), "16-bit"),
])
def test_compressed_depth_bad_input_raises_conversion_error(fmt: str, data: bytes, match: str) -> None:
    with pytest.raises(ConversionError, match=match):
        C.depth_m_from_compressed_depth_msg(CompressedImage(format=fmt, data=data))


def test_compressed_depth_writer_validation() -> None:
    with pytest.raises(TypeError):
        C.compressed_depth_msg_from_depth_mm(np.zeros((2, 2), np.float32), 0, "cam")
    with pytest.raises(TypeError):
        C.compressed_depth_msg_from_depth_m(np.zeros((2, 2), np.uint16), 0, "cam")
    with pytest.raises(ConversionError, match="depth_max_m"):
        C.compressed_depth_msg_from_depth_m(np.ones((2, 2), np.float32), 0, "cam", depth_max_m=float("inf"))
    with pytest.raises(ConversionError, match="shape"):
        C.compressed_depth_msg_from_depth_mm(np.zeros((0, 3), np.uint16), 0, "cam")
    assert C.is_compressed_depth_format("32FC1; compressedDepth png")
    assert not C.is_compressed_depth_format("rgb8; jpeg compressed bgr8")
