"""msg_conversions: images, camera_info, stamps and clock (real rclpy message classes + rosbags)."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo, Image

from msg_conversions import ConversionError, camera_info, images
from msg_conversions.clock import clock_ns_from_msg, msg_from_clock_ns
from msg_conversions.stamps import header, stamp_from_ns, stamp_ns_from_msg, time_msg

TS = get_typestore(Stores.ROS2_JAZZY)
H, W = 5, 7


# ------------------------------------------------------------------------------ reference wire bytes


def _pixel_bytes(encoding: str, value: np.ndarray, bigendian: bool) -> bytes:
    """Brute-force encoder of one pixel; ``value`` is RGB(A) uint8 / a scalar depth."""
    if encoding == "rgb8":
        return bytes(value[:3].tolist())
    if encoding == "bgr8":
        return bytes(value[2::-1].tolist())
    if encoding == "rgba8":
        return bytes(value[:4].tolist())
    if encoding == "bgra8":
        return bytes([value[2], value[1], value[0], value[3]])
    if encoding == "mono8":
        return bytes([int(value)])
    order = ">" if bigendian else "<"
    if encoding == "16UC1":
        return struct.pack(order + "H", int(value))
    if encoding == "32FC1":
        return struct.pack(order + "f", float(value))
    raise AssertionError(encoding)


def _reference_image(encoding: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(per-pixel source values, expected image_from_msg output)."""
    if encoding in ("rgb8", "bgr8", "rgba8", "bgra8"):
        src = rng.integers(0, 256, (H, W, 4), dtype=np.uint8)
        return src, src[..., :3].copy()
    if encoding == "mono8":
        src = rng.integers(0, 256, (H, W), dtype=np.uint8)
        return src, src.copy()
    if encoding == "16UC1":
        src = rng.integers(0, 65536, (H, W), dtype=np.uint16)
        return src, src.copy()
    src = rng.uniform(0.1, 9.0, (H, W)).astype(np.float32)
    return src, src.copy()


def _wire(encoding: str, src: np.ndarray, pad: int, bigendian: bool) -> tuple[bytes, int]:
    rows = []
    for v in range(H):
        row = b"".join(_pixel_bytes(encoding, src[v, u], bigendian) for u in range(W))
        rows.append(row + b"\xab" * pad)  # garbage padding that must be ignored
    return b"".join(rows), len(rows[0])


def _rclpy_image(encoding: str, data: bytes, step: int, bigendian: bool = False, h: int = H, w: int = W) -> Image:
    return Image(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian), step=step, data=data)


@pytest.mark.parametrize("encoding", images.SUPPORTED_ENCODINGS)
@pytest.mark.parametrize("pad", [0, 3])
def test_image_from_msg_every_encoding_with_padding(encoding: str, pad: int) -> None:
    rng = np.random.default_rng(0)
    src, expected = _reference_image(encoding, rng)
    data, step = _wire(encoding, src, pad, bigendian=False)
    out = images.image_from_msg(_rclpy_image(encoding, data, step))
    assert out.dtype == expected.dtype and out.shape == expected.shape
    np.testing.assert_array_equal(out, expected)
    assert out.flags.c_contiguous and out.flags.owndata


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
@pytest.mark.parametrize("bigendian", [False, True])
def test_depth_encodings_honour_is_bigendian(encoding: str, bigendian: bool) -> None:
    src, expected = _reference_image(encoding, np.random.default_rng(1))
    data, step = _wire(encoding, src, pad=2, bigendian=bigendian)
    out = images.image_from_msg(_rclpy_image(encoding, data, step, bigendian))
    assert out.dtype.isnative
    np.testing.assert_array_equal(out, expected)
    # the same bytes read with the wrong flag give different values (the flag matters)
    wrong = images.image_from_msg(_rclpy_image(encoding, data, step, not bigendian))
    assert not np.array_equal(wrong, expected)


def test_truncated_data_and_short_step_raise() -> None:
    with pytest.raises(ConversionError) as e:
        images.image_from_msg(_rclpy_image("rgb8", bytes(W * 3 * H - 1), W * 3))
    assert e.value.field == "data" and str(W * 3 * H) in str(e.value)
    with pytest.raises(ConversionError) as e:
        images.image_from_msg(_rclpy_image("16UC1", bytes(1000), W * 2 - 1))
    assert e.value.field == "step" and str(W * 2) in str(e.value)


def test_unknown_encoding_names_it_and_the_supported_list() -> None:
    with pytest.raises(ConversionError) as e:
        images.image_from_msg(_rclpy_image("yuv422", bytes(H * W * 2), W * 2))
    text = str(e.value)
    assert e.value.field == "encoding" and "yuv422" in text
    assert all(enc in text for enc in images.SUPPORTED_ENCODINGS)


def test_empty_image() -> None:
    out = images.image_from_msg(_rclpy_image("rgb8", b"", 0, h=0, w=0))
    assert out.shape == (0, 0, 3) and out.dtype == np.uint8


def test_rgb_from_msg_expands_mono_and_rejects_depth() -> None:
    mono = np.arange(H * W, dtype=np.uint8).reshape(H, W)
    out = images.rgb_from_msg(_rclpy_image("mono8", mono.tobytes(), W))
    assert out.shape == (H, W, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[..., c], mono)
    with pytest.raises(ConversionError, match="colour encoding"):
        images.rgb_from_msg(_rclpy_image("16UC1", bytes(H * W * 2), W * 2))


def test_depth_m_from_msg_units_and_invalid_values() -> None:
    mm = np.array([[0, 1, 1000, 65535]], dtype=np.uint16)
    out = images.depth_m_from_msg(images.msg_from_depth_mm(mm, 0, "cam"))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, (mm.astype(np.float32) / np.float32(1000.0)))
    assert out[0, 0] == 0.0 and out[0, 2] == 1.0
    m = np.array([[1.5, 0.0, np.nan, np.inf, -np.inf, -2.0]], dtype=np.float32)
    out = images.depth_m_from_msg(images.msg_from_depth_m(m, 0, "cam"))
    np.testing.assert_array_equal(out, [[1.5, 0, 0, 0, 0, 0]])
    with pytest.raises(ConversionError, match="depth encoding"):
        images.depth_m_from_msg(_rclpy_image("rgb8", bytes(H * W * 3), W * 3))


@pytest.mark.parametrize("encoding", images.RGB_WRITE_ENCODINGS)
def test_msg_from_rgb_cdr_round_trip(encoding: str) -> None:
    rgb = np.random.default_rng(2).integers(0, 256, (H, W, 3), dtype=np.uint8)
    msg = images.msg_from_rgb(rgb, 1_500_000_123, "camera_color_optical_frame", encoding)
    assert msg.encoding == encoding and msg.step == W * len(encoding[:-1]) and msg.is_bigendian == 0
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_123)
    back = deserialize_message(serialize_message(msg), Image)
    assert back.header.frame_id == "camera_color_optical_frame"
    np.testing.assert_array_equal(images.image_from_msg(back), rgb)
    if encoding.endswith("a8"):  # alpha written as 255
        assert set(np.frombuffer(bytes(back.data), np.uint8)[3::4].tolist()) == {255}


def test_msg_from_depth_round_trips_and_wire_format() -> None:
    rng = np.random.default_rng(3)
    mm = rng.integers(0, 65536, (H, W), dtype=np.uint16)
    msg = deserialize_message(serialize_message(images.msg_from_depth_mm(mm, 7, "cam")), Image)
    assert (msg.encoding, msg.step, msg.is_bigendian) == ("16UC1", W * 2, 0)
    assert bytes(msg.data)[:2] == struct.pack("<H", int(mm[0, 0]))
    np.testing.assert_array_equal(images.image_from_msg(msg), mm)
    m = rng.uniform(0, 5, (H, W))  # float64 input is written as float32
    msg = deserialize_message(serialize_message(images.msg_from_depth_m(m, 7, "cam")), Image)
    assert (msg.encoding, msg.step) == ("32FC1", W * 4)
    np.testing.assert_array_equal(images.image_from_msg(msg), m.astype(np.float32))


def test_writers_validate_inputs() -> None:
    with pytest.raises(ConversionError, match="uint8"):
        images.msg_from_rgb(np.zeros((H, W, 3), np.float32), 0, "cam")
    with pytest.raises(ConversionError, match=r"\[H, W, 3\]"):
        images.msg_from_rgb(np.zeros((H, W), np.uint8), 0, "cam")
    with pytest.raises(ConversionError, match="mono8"):
        images.msg_from_rgb(np.zeros((H, W, 3), np.uint8), 0, "cam", encoding="mono8")
    with pytest.raises(ConversionError, match="uint16"):
        images.msg_from_depth_mm(np.zeros((H, W), np.int32), 0, "cam")
    with pytest.raises(ConversionError, match="floating"):
        images.msg_from_depth_m(np.zeros((H, W), np.uint16), 0, "cam")
    with pytest.raises(ConversionError) as e:
        images.msg_from_rgb(np.zeros((H, W, 3), np.uint8), 0, "")
    assert e.value.field == "frame_id"


def _rosbags_image(encoding: str, data: bytes, step: int, bigendian: bool) -> object:
    Header = TS.types["std_msgs/msg/Header"]
    Time = TS.types["builtin_interfaces/msg/Time"]
    return TS.types["sensor_msgs/msg/Image"](
        header=Header(stamp=Time(sec=3, nanosec=4), frame_id="cam"),
        height=H,
        width=W,
        encoding=encoding,
        is_bigendian=int(bigendian),
        step=step,
        data=np.frombuffer(data, dtype=np.uint8).copy(),
    )


@pytest.mark.parametrize(("encoding", "bigendian"), [("bgr8", False), ("16UC1", True), ("32FC1", True), ("32FC1", False)])
def test_rosbags_typestore_cdr_round_trip(encoding: str, bigendian: bool) -> None:
    src, expected = _reference_image(encoding, np.random.default_rng(4))
    data, step = _wire(encoding, src, pad=1, bigendian=bigendian)
    msg = _rosbags_image(encoding, data, step, bigendian)
    back = TS.deserialize_cdr(TS.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)
    assert isinstance(back.data, np.ndarray) and back.data.dtype == np.uint8
    out = images.image_from_msg(back)
    np.testing.assert_array_equal(out, expected)
    assert not np.shares_memory(out, back.data)


def test_rclpy_cdr_read_by_rosbags_and_back() -> None:
    rgb = np.random.default_rng(5).integers(0, 256, (H, W, 3), dtype=np.uint8)
    cdr = serialize_message(images.msg_from_rgb(rgb, 10, "cam", "bgra8"))
    rb = TS.deserialize_cdr(cdr, "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(images.rgb_from_msg(rb), rgb)
    assert stamp_ns_from_msg(rb.header.stamp) == 10
    # rosbags-serialised bytes read by rclpy
    back = deserialize_message(bytes(TS.serialize_cdr(rb, "sensor_msgs/msg/Image")), Image)
    np.testing.assert_array_equal(images.image_from_msg(back), rgb)


# ------------------------------------------------------------------------------ camera_info

K_SCANNET = np.array([[1170.19, 0.0, 647.75], [0.0, 1170.19, 483.75], [0.0, 0.0, 1.0]])


def test_camera_info_round_trip_rclpy_and_rosbags() -> None:
    msg = camera_info.msg_from_intrinsics(K_SCANNET, (968, 1296), 42, "camera_color_optical_frame")
    assert msg.distortion_model == "plumb_bob" and list(msg.d) == [0.0] * 5
    np.testing.assert_array_equal(np.asarray(msg.p).reshape(3, 4), np.hstack([K_SCANNET, np.zeros((3, 1))]))
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    cdr = serialize_message(msg)
    for m in (deserialize_message(cdr, CameraInfo), TS.deserialize_cdr(cdr, "sensor_msgs/msg/CameraInfo")):
        K, hw = camera_info.intrinsics_from_msg(m)
        assert K.dtype == np.float64 and hw == (968, 1296)
        np.testing.assert_array_equal(K, K_SCANNET)


def _info(d: list[float], k: np.ndarray = K_SCANNET, h: int = 480, w: int = 640) -> CameraInfo:
    return CameraInfo(height=h, width=w, distortion_model="plumb_bob", d=d, k=np.asarray(k, float).reshape(-1))


def test_distortion_warns_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(camera_info, "_distortion_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        camera_info.intrinsics_from_msg(_info([0.0] * 5))
        camera_info.intrinsics_from_msg(_info([]))
        assert caught == []
        for _ in range(3):
            camera_info.intrinsics_from_msg(_info([0.1, -0.02, 0.0, 0.0, 0.0]))
    assert len(caught) == 1 and "distortion" in str(caught[0].message)
    assert issubclass(caught[0].category, UserWarning)


def test_intrinsics_validation() -> None:
    bad_fx = K_SCANNET.copy()
    bad_fx[0, 0] = 0.0
    bad_nan = K_SCANNET.copy()
    bad_nan[0, 2] = np.nan
    bad_row = K_SCANNET.copy()
    bad_row[2, 2] = 2.0
    for K in (bad_fx, bad_nan, bad_row):
        with pytest.raises(ConversionError) as e:
            camera_info.intrinsics_from_msg(_info([], K))
        assert e.value.field == "k"
    with pytest.raises(ConversionError) as e:
        camera_info.intrinsics_from_msg(_info([], h=0))
    assert e.value.field == "height/width"
    with pytest.raises(ConversionError, match="fx > 0"):
        camera_info.msg_from_intrinsics(bad_fx, (480, 640), 0, "cam")


def test_scale_intrinsics_plain_scaling() -> None:
    K1 = camera_info.scale_intrinsics(K_SCANNET, (968, 1296), (480, 640))
    sx, sy = 640 / 1296, 480 / 968
    np.testing.assert_allclose(K1, [[1170.19 * sx, 0, 647.75 * sx], [0, 1170.19 * sy, 483.75 * sy], [0, 0, 1]], rtol=1e-15)
    # Convention check: projections scale exactly, u' = u * sx, v' = v * sy (corner-origin pixels).
    X = np.random.default_rng(6).uniform([-1, -1, 0.5], [1, 1, 4], (50, 3))
    uv0 = (K_SCANNET @ X.T).T
    uv1 = (K1 @ X.T).T
    np.testing.assert_allclose(uv1[:, 0] / uv1[:, 2], uv0[:, 0] / uv0[:, 2] * sx, rtol=1e-12)
    np.testing.assert_allclose(uv1[:, 1] / uv1[:, 2], uv0[:, 1] / uv0[:, 2] * sy, rtol=1e-12)
    np.testing.assert_array_equal(camera_info.scale_intrinsics(K_SCANNET, (480, 640), (480, 640)), K_SCANNET)
    with pytest.raises(ConversionError) as e:
        camera_info.scale_intrinsics(K_SCANNET, (0, 640), (480, 640))
    assert e.value.field == "from_hw"


# ------------------------------------------------------------------------------ stamps, clock


def test_stamps_round_trip_and_validation() -> None:
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789):
        t = stamp_from_ns(ns)
        assert stamp_ns_from_msg(t) == ns and t.nanosec < 1_000_000_000
        assert stamp_ns_from_msg(deserialize_message(serialize_message(msg_from_clock_ns(ns)), type(msg_from_clock_ns(0))).clock) == ns
    assert stamp_ns_from_msg(header(5, "map")) == 5  # a Header is accepted
    assert stamp_ns_from_msg(time_msg(TS.types["builtin_interfaces/msg/Time"](sec=2, nanosec=3))) == 2_000_000_003
    assert clock_ns_from_msg(msg_from_clock_ns(12)) == 12
    with pytest.raises(ConversionError, match=">= 0"):
        stamp_from_ns(-1)
    with pytest.raises(ConversionError, match="integer"):
        stamp_from_ns(1.5)
    with pytest.raises(ConversionError, match="int32"):
        stamp_from_ns(2**31 * 1_000_000_000)
    with pytest.raises(ConversionError) as e:
        stamp_ns_from_msg(TS.types["builtin_interfaces/msg/Time"](sec=0, nanosec=1_000_000_000))
    assert e.value.field == "stamp.nanosec"


def test_msg_conversions_imports_no_model_and_no_node_machinery() -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import msg_conversions.images, msg_conversions.camera_info, msg_conversions.poses\n"
        "import msg_conversions.pointcloud, msg_conversions.markers, msg_conversions.clock\n"
        "import msg_conversions.compressed\n"
        # the light core modules (constants, the one quaternion / intrinsics convention) only
        "light = {'tgsformer_core', 'tgsformer_core.classes', 'tgsformer_core.geometry', 'tgsformer_core.geometry.conventions', 'tgsformer_core.errors'}\n"
        "bad = [m for m in sys.modules if m in ('torch', 'rclpy.node')\n"
        "       or (m.startswith('tgsformer_core.') and m not in light)]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
