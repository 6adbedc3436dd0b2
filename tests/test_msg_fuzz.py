"""Property-based fuzz of msg_conversions: every input converts or raises ConversionError, nothing else.

Inputs are random messages (rclpy classes, rosbags classes and duck-typed objects with wrong
field types), random encodings, sizes, steps, truncated buffers, NaN / inf in camera_info and
poses, big-endian flags, random PointCloud2 layouts and compressed garbage. A conversion that
succeeds must return what its docstring promises (shape, dtype, finiteness); any exception other
than ``ConversionError`` (and its ``ConversionTypeError``) fails the test. Derandomised with a
bounded number of examples, so it costs seconds and reruns the same cases in CI.
"""

from __future__ import annotations

import io
import struct
import warnings
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image as PILImage
from rosbags.typesys import Stores, get_typestore

from msg_conversions import ConversionError, ConversionTypeError, camera_info, compressed, images, pointcloud, poses, stamps

TS = get_typestore(Stores.ROS2_JAZZY)
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # numpy overflow / NaN warnings count as bugs too
FUZZ = settings(
    max_examples=100,
    deadline=3000,  # ms per example; the slowest (a PNG decode) takes ~10 ms on a quiet core
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def outcome(fn, *args: Any, **kwargs: Any) -> tuple[Any, ConversionError | None]:
    """``(result, None)`` or ``(None, the ConversionError)``; any other exception propagates (= a bug)."""
    try:
        return fn(*args, **kwargs), None
    except ConversionError as err:
        return None, err


# ------------------------------------------------------------------------------------------ strategies

finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e308, -1e-308]))
small_ints = st.integers(min_value=-3, max_value=24)
odd_ints = st.one_of(small_ints, st.sampled_from([2**31, 2**32 + 1, 2**63, -(2**40)]))
odd_values = st.one_of(st.none(), st.text(max_size=4), finite_or_not, st.booleans(), st.just([1, 2]), st.just(object()))
byte_data = st.one_of(
    st.binary(max_size=700),
    st.binary(max_size=64).map(bytearray),
    st.lists(st.integers(min_value=-2, max_value=300), max_size=40),
    st.binary(max_size=64).map(lambda b: np.frombuffer(b, np.uint8).copy()),
    st.sampled_from([np.zeros(8, np.float32), np.zeros((2, 3), np.uint8), "abc", None, 3.5]),
    st.builds(lambda: memoryview(b"\x00" * 8).cast("H")),
)
encodings = st.one_of(st.sampled_from(list(images.SUPPORTED_ENCODINGS) + ["yuv422", "", "RGB8", "16UC3"]), st.text(max_size=6))


@st.composite
def image_like(draw) -> Any:
    """A duck-typed Image: plausible layouts most of the time, any value some of the time."""
    enc = draw(encodings)
    h, w = draw(odd_ints), draw(odd_ints)
    bpp = images.bytes_per_pixel(enc) if enc in images.SUPPORTED_ENCODINGS else draw(st.integers(1, 4))
    step = draw(st.one_of(st.just(max(w, 0) * bpp), st.just(max(w, 0) * bpp + draw(st.integers(0, 5))), odd_ints))
    n = draw(st.one_of(st.just(max(step * h, 0)), st.integers(0, 900)))
    data = draw(st.one_of(st.binary(min_size=min(n, 900), max_size=min(n, 900)), byte_data))
    fields = {"height": h, "width": w, "encoding": enc, "is_bigendian": draw(st.sampled_from([0, 1, True, 2])),
              "step": step, "data": data}  # fmt: skip
    if draw(st.integers(0, 9)) == 0:  # a wrong type or a missing field
        name = draw(st.sampled_from(sorted(fields)))
        if draw(st.booleans()):
            fields[name] = draw(odd_values)
        else:
            del fields[name]
    return SimpleNamespace(**fields)


def _check_image_result(img: np.ndarray, msg: Any) -> None:
    assert isinstance(img, np.ndarray) and img.flags.c_contiguous and img.dtype.isnative
    assert img.shape[:2] == (msg.height, msg.width)


# ------------------------------------------------------------------------------------------ images


@FUZZ
@given(msg=image_like())
def test_fuzz_image_readers(msg: Any) -> None:
    img, err = outcome(images.image_from_msg, msg)
    if err is None:
        _check_image_result(img, msg)
    rgb, err = outcome(images.rgb_from_msg, msg)
    if err is None:
        _check_image_result(rgb, msg)
        assert rgb.dtype == np.uint8 and rgb.shape[2] == 3
    depth, err = outcome(images.depth_m_from_msg, msg)
    if err is None:
        _check_image_result(depth, msg)
        assert depth.dtype == np.float32 and np.isfinite(depth).all() and (depth >= 0).all()


@FUZZ
@given(enc=st.sampled_from(images.SUPPORTED_ENCODINGS), h=st.integers(0, 6), w=st.integers(0, 6),
       pad=st.integers(0, 3), cut=st.integers(0, 5), big=st.booleans())  # fmt: skip
def test_fuzz_rosbags_image_truncated_and_big_endian(enc: str, h: int, w: int, pad: int, cut: int, big: bool) -> None:
    step = w * images.bytes_per_pixel(enc) + pad
    data = np.arange(max(step * h - cut, 0), dtype=np.int64).astype(np.uint8)
    hdr = TS.types["std_msgs/msg/Header"](stamp=TS.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c")
    msg = TS.types["sensor_msgs/msg/Image"](header=hdr, height=h, width=w, encoding=enc, is_bigendian=int(big), step=step, data=data)
    img, err = outcome(images.image_from_msg, msg)
    if cut and h and step:
        assert err is not None and err.field == "data"
    else:
        assert err is None
        _check_image_result(img, msg)


@FUZZ
@given(arr=st.one_of(
    st.tuples(st.integers(0, 5), st.integers(0, 5), st.sampled_from([1, 3, 4])).map(lambda s: np.zeros(s, np.uint8)),
    st.tuples(st.integers(0, 5), st.integers(0, 5)).map(lambda s: np.full(s, np.nan, np.float32)),
    st.sampled_from([np.zeros((2, 2), np.uint16), np.zeros((2, 2, 3), np.float64), np.zeros(3, np.uint8), [[1, 2]], None, "x"]),
), encoding=st.sampled_from(["rgb8", "bgr8", "rgba8", "bgra8", "mono8", 3]), stamp=st.one_of(st.integers(-5, 2**63), odd_values),
   frame_id=st.one_of(st.just("cam"), st.just(""), odd_values))  # fmt: skip
def test_fuzz_image_writers(arr: Any, encoding: Any, stamp: Any, frame_id: Any) -> None:
    for fn, args in ((images.msg_from_rgb, (arr, stamp, frame_id, encoding)), (images.msg_from_depth_mm, (arr, stamp, frame_id)),
                     (images.msg_from_depth_m, (arr, stamp, frame_id))):  # fmt: skip
        msg, err = outcome(fn, *args)
        if err is None:
            back = images.image_from_msg(msg)
            assert back.shape[:2] == arr.shape[:2]


# ------------------------------------------------------------------------------------------ camera info, stamps


@FUZZ
@given(k=st.one_of(st.lists(finite_or_not, max_size=12), st.lists(st.floats(1, 500), min_size=9, max_size=9), odd_values),
       h=odd_ints, w=odd_ints, d=st.one_of(st.lists(finite_or_not, max_size=6), odd_values),
       model=st.one_of(st.just("plumb_bob"), odd_values))  # fmt: skip
def test_fuzz_camera_info(k: Any, h: Any, w: Any, d: Any, model: Any) -> None:
    msg = SimpleNamespace(k=k, height=h, width=w, d=d, distortion_model=model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the one-time distortion warning is expected
        res, err = outcome(camera_info.intrinsics_from_msg, msg)
    if err is None:
        K, hw = res
        assert K.shape == (3, 3) and np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and min(hw) > 0


@FUZZ
@given(K=st.one_of(st.lists(st.lists(finite_or_not, min_size=3, max_size=3), min_size=3, max_size=3), odd_values),
       from_hw=st.one_of(st.tuples(odd_ints, odd_ints), odd_values), to_hw=st.one_of(st.tuples(st.integers(1, 9), st.floats(0.5, 9)), odd_values),
       stamp=st.one_of(st.integers(-5, 2**63), st.builds(SimpleNamespace, sec=odd_values, nanosec=odd_ints), odd_values))  # fmt: skip
def test_fuzz_intrinsics_and_stamps(K: Any, from_hw: Any, to_hw: Any, stamp: Any) -> None:
    K2, err = outcome(camera_info.scale_intrinsics, K, from_hw, to_hw)
    if err is None:
        assert K2.shape == (3, 3) and np.isfinite(K2).all()
    info, err = outcome(camera_info.msg_from_intrinsics, K, from_hw, stamp, "cam")
    if err is None:
        assert camera_info.intrinsics_from_msg(info)[1] == (info.height, info.width)
    ns, err = outcome(stamps.stamp_ns_from_msg, stamp)
    if err is None:
        assert isinstance(ns, int)
    t, err = outcome(stamps.time_msg, stamp)
    if err is None:
        assert 0 <= t.nanosec < 10**9


# ------------------------------------------------------------------------------------------ poses


class PoseStamped(SimpleNamespace):
    """Duck-typed: dispatched as a PoseStamped by its class name."""


def _pose_msg(kind: str, xyz: list, q: list, child: Any, nanosec: int) -> Any:
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry

    cls = {"PoseStamped": PoseStamped, "PoseWithCovarianceStamped": PoseWithCovarianceStamped,
           "Odometry": Odometry, "TransformStamped": TransformStamped}[kind]  # fmt: skip
    msg = cls()
    msg.header.frame_id = "map"
    msg.header.stamp.nanosec = nanosec
    if kind == "TransformStamped":
        p, r = msg.transform.translation, msg.transform.rotation
    elif kind == "PoseStamped":
        p, r = msg.pose.position, msg.pose.orientation
    else:
        p, r = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = xyz
    r.x, r.y, r.z, r.w = q
    if isinstance(child, str) and kind in ("Odometry", "TransformStamped"):
        msg.child_frame_id = child
    return msg


@FUZZ
@given(kind=st.sampled_from(poses.POSE_KINDS), xyz=st.lists(finite_or_not, min_size=3, max_size=3),
       q=st.one_of(st.lists(finite_or_not, min_size=4, max_size=4), st.lists(st.floats(-1, 1), min_size=4, max_size=4)),
       child=st.one_of(st.just("cam"), st.just("")), nanosec=st.integers(0, 2**32 - 1))  # fmt: skip
def test_fuzz_pose_messages(kind: str, xyz: list, q: list, child: str, nanosec: int) -> None:
    msg = _pose_msg(kind, xyz, q, child, nanosec)
    res, err = outcome(poses.T_world_cam_from_msg, msg)
    if err is None:
        T, stamp_ns, frame, _ = res
        assert T.shape == (4, 4) and np.isfinite(T).all() and frame == "map"
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        # and back: the rigid transform is written again
        back, err = outcome(poses.msg_from_T, T, stamp_ns, "map", kind, "cam" if kind == "TransformStamped" else None)
        assert err is None, err
    # a duck-typed message of the same kind with a wrong-typed field
    bad = PoseStamped(header=SimpleNamespace(stamp=SimpleNamespace(sec="x", nanosec=0), frame_id=3),
                      pose=SimpleNamespace(position=SimpleNamespace(x="1", y=None, z=[]), orientation=q))  # fmt: skip
    _, err = outcome(poses.T_world_cam_from_msg, bad)
    assert isinstance(err, ConversionTypeError)


@FUZZ
@given(T=st.one_of(st.lists(st.lists(finite_or_not, min_size=4, max_size=4), min_size=4, max_size=4),
                   st.lists(st.floats(-2, 2), min_size=16, max_size=16).map(lambda v: np.array(v).reshape(4, 4)), odd_values),
       kind=st.one_of(st.sampled_from(poses.POSE_KINDS), odd_values), child=st.one_of(st.none(), st.just("c"), odd_values),
       t=st.integers(-5, 10), q=st.one_of(st.lists(finite_or_not, min_size=4, max_size=4), odd_values))  # fmt: skip
def test_fuzz_pose_math(T: Any, kind: Any, child: Any, t: int, q: Any) -> None:
    outcome(poses.msg_from_T, T, 0, "map", kind, child)
    out, err = outcome(poses.interpolate_pose, T, 0, np.eye(4), 10, t)
    if err is None:
        assert out.shape == (4, 4) and np.isfinite(out).all()
    for fn in (poses.quat_wxyz_from_ros, poses.ros_quat_from_wxyz, poses.orthonormalize_rotation, poses.position_quat_from_matrix):
        outcome(fn, q if fn in (poses.quat_wxyz_from_ros, poses.ros_quat_from_wxyz) else T)
    outcome(poses.matrix_from_position_quat, [0, 0, 0], q)


# ------------------------------------------------------------------------------------------ point clouds


@st.composite
def cloud_like(draw) -> Any:
    fields = [SimpleNamespace(name=draw(st.sampled_from(["x", "y", "z", "rgb", "label", "confidence", "q", ""])),
                              offset=draw(st.integers(-2, 30)), datatype=draw(st.integers(-1, 10)), count=draw(st.integers(-1, 4)))
              for _ in range(draw(st.integers(0, 7)))]  # fmt: skip
    point_step = draw(st.one_of(st.integers(-1, 40), st.just(2**40)))
    h, w = draw(st.integers(0, 4)), draw(st.integers(0, 5))
    row_step = draw(st.one_of(st.just(max(point_step, 0) * w), st.integers(-1, 200)))
    data = draw(st.one_of(st.binary(min_size=max(min(row_step * h, 800), 0), max_size=max(min(row_step * h, 800), 0)), byte_data))
    msg = SimpleNamespace(height=h, width=w, fields=fields, is_bigendian=draw(st.booleans()), point_step=point_step,
                          row_step=row_step, data=data)  # fmt: skip
    if draw(st.integers(0, 9)) == 0:
        setattr(msg, draw(st.sampled_from(["height", "fields", "point_step", "data", "is_bigendian"])), draw(odd_values))
    return msg


@FUZZ
@given(msg=cloud_like())
def test_fuzz_pointcloud_readers(msg: Any) -> None:
    pts, err = outcome(pointcloud.structured_from_pointcloud2, msg)
    if err is None:
        assert pts.shape == (msg.height * msg.width,)
    occ, err = outcome(pointcloud.occupancy_from_msg, msg)
    if err is None:
        assert occ["xyz"].shape == (msg.height * msg.width, 3)


@FUZZ
@given(n=st.integers(0, 6), bad=st.sampled_from(["none", "nan_pts", "nan_conf", "label_range", "label_float", "shape", "palette"]))
def test_fuzz_occupancy_writer_round_trip(n: int, bad: str) -> None:
    rng = np.random.default_rng(n)
    pts, lab, conf, pal = rng.normal(size=(n, 3)), rng.integers(0, 12, n), rng.uniform(size=n), pointcloud.PALETTE
    if bad == "nan_pts" and n:
        pts[0, 1] = np.nan
    elif bad == "nan_conf" and n:
        conf[-1] = np.inf
    elif bad == "label_range" and n:
        lab[0] = 12
    elif bad == "label_float" and n:
        lab = lab.astype(np.float64)
    elif bad == "shape":
        pts = pts[:, :2]
    elif bad == "palette":
        pal = np.zeros((0, 3), np.uint8)
    msg, err = outcome(pointcloud.msg_from_occupancy, pts, lab, conf, 0, "map", palette=pal)
    if err is None:
        back = pointcloud.occupancy_from_msg(msg)
        np.testing.assert_array_equal(back["label"], lab)
    else:
        assert bad != "none" and n or bad in ("shape", "palette")


# ------------------------------------------------------------------------------------------ compressed


def _png_bytes(arr: np.ndarray, mode: str | None = None) -> bytes:
    buf = io.BytesIO()
    if mode == "I;16":
        PILImage.frombytes("I;16", (arr.shape[1], arr.shape[0]), arr.astype("<u2").tobytes()).save(buf, format="PNG")
    else:
        PILImage.fromarray(arr).save(buf, format="PNG")
    return buf.getvalue()


VALID_PAYLOADS = [
    _png_bytes(np.arange(48, dtype=np.uint8).reshape(4, 4, 3)),
    _png_bytes(np.arange(16, dtype=np.uint8).reshape(4, 4)),
    _png_bytes(np.arange(16, dtype=np.uint16).reshape(4, 4) * 1000, "I;16"),
    bytes(compressed.compressed_msg_from_rgb(np.full((8, 8, 3), 90, np.uint8), 0, "c", fmt="jpeg").data),
]
FORMATS = ["jpeg", "png", "rgb8; jpeg compressed bgr8", "16UC1; compressedDepth png", "32FC1; compressedDepth png",
           "32FC1; compressedDepth", "32FC1; compressedDepth rvl", "8UC1; compressedDepth png", "", "tiff"]  # fmt: skip


@st.composite
def compressed_like(draw) -> Any:
    payload = draw(st.one_of(st.sampled_from(VALID_PAYLOADS), st.binary(max_size=200)))
    kind = draw(st.sampled_from(["as_is", "truncated", "flipped", "prefixed"]))
    if kind == "truncated":
        payload = payload[: draw(st.integers(0, max(len(payload) - 1, 0)))]
    elif kind == "flipped" and payload:
        i = draw(st.integers(0, len(payload) - 1))
        payload = payload[:i] + bytes([payload[i] ^ draw(st.integers(1, 255))]) + payload[i + 1 :]
    if draw(st.booleans()):  # a compressedDepth ConfigHeader in front, with any parameters
        f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
        payload = struct.pack("<iff", draw(st.sampled_from([0, 0, 1, -1])), draw(f32), draw(f32)) + payload
    fmt = draw(st.one_of(st.sampled_from(FORMATS), st.text(max_size=12)))
    data = draw(st.one_of(st.just(payload), st.just(np.frombuffer(payload, np.uint8).copy()), byte_data))
    return SimpleNamespace(format=draw(st.one_of(st.just(fmt), odd_values)) if draw(st.integers(0, 9)) == 0 else fmt, data=data)


@FUZZ
@given(msg=compressed_like())
def test_fuzz_compressed_readers(msg: Any) -> None:
    rgb, err = outcome(compressed.rgb_from_compressed_msg, msg)
    if err is None:
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
    depth, err = outcome(compressed.depth_m_from_compressed_depth_msg, msg)
    if err is None:
        assert depth.dtype == np.float32 and depth.ndim == 2 and np.isfinite(depth).all() and (depth >= 0).all()


@FUZZ
@given(depth=st.lists(finite_or_not, min_size=1, max_size=12).map(lambda v: np.array(v, np.float64).reshape(1, -1)),
       dmax=st.one_of(st.floats(0.01, 100), finite_or_not, odd_values), z0=st.one_of(st.floats(1, 1000), finite_or_not))  # fmt: skip
def test_fuzz_compressed_depth_writer_invalid_stays_invalid(depth: np.ndarray, dmax: Any, z0: Any) -> None:
    msg, err = outcome(compressed.compressed_depth_msg_from_depth_m, depth, 0, "c", depth_max_m=dmax, depth_quantization=z0)
    if err is not None:
        return
    back, _ = compressed.raw_depth_from_compressed_depth_msg(msg)
    assert back.shape == depth.shape
    bad = ~np.isfinite(depth) | (depth <= 0)
    assert np.isnan(back[bad]).all()  # NaN, inf, 0 and negative depth never become a depth
    ok = np.isfinite(back)
    assert (back[ok] >= depth[ok] * (1 - 1e-5)).all()  # never nearer than the truth


# ------------------------------------------------------------------------------------------ wrong types


@pytest.mark.parametrize(("fn", "args"), [
    (images.image_from_msg, (object(),)),
    (images.image_from_msg, (SimpleNamespace(height="4", width=4, encoding="mono8", is_bigendian=0, step=4, data=b"\0" * 16),)),
    (images.image_from_msg, (SimpleNamespace(height=1, width=1, encoding="mono8", is_bigendian=0, step=1, data="x"),)),
    (images.rgb_from_msg, (SimpleNamespace(height=1, width=1, encoding=None, is_bigendian=0, step=1, data=b"x"),)),
    (images.msg_from_rgb, ([[[0, 0, 0]]], 0, "cam")),
    (images.msg_from_depth_mm, (np.zeros((2, 2), np.int32), 0, "cam")),
    (camera_info.intrinsics_from_msg, (SimpleNamespace(k="abc", height=1, width=1, d=[], distortion_model=""),)),
    (camera_info.intrinsics_from_msg, (SimpleNamespace(k=[1, 0, 0, 0, 1, 0, 0, 0, 1], height=1.5, width=1, d=[], distortion_model=""),)),
    (stamps.stamp_ns_from_msg, (SimpleNamespace(sec=1.5, nanosec=0),)),
    (stamps.header, (0, 7)),
    (stamps.stamp_from_ns, ("5",)),
    (poses.T_world_cam_from_msg, (SimpleNamespace(),)),
    (poses.matrix_from_position_quat, ([0, 0, 0], ["a", "b", "c", "d"])),
    (poses.msg_from_T, (np.eye(4), 0, "map", "TransformStamped", 5)),
    (pointcloud.structured_from_pointcloud2, (SimpleNamespace(height=1, width=1, fields=3, is_bigendian=False, point_step=4, row_step=4, data=b"1234"),)),
    (compressed.rgb_from_compressed_msg, (SimpleNamespace(format=b"png", data=b""),)),
    (compressed.depth_m_from_compressed_depth_msg, (SimpleNamespace(format="16UC1; compressedDepth png", data=1.5),)),
    (compressed.compressed_depth_msg_from_depth_m, (np.ones((2, 2), np.float32), 0, "cam", "10")),
])  # fmt: skip
def test_wrong_types_raise_type_error_that_is_a_conversion_error(fn, args) -> None:
    with pytest.raises(TypeError) as e:
        fn(*args)
    assert isinstance(e.value, ConversionTypeError), type(e.value)


def test_library_errors_are_chained() -> None:
    with pytest.raises(ConversionError) as e:
        camera_info.intrinsics_from_msg(SimpleNamespace(k=[[1, 2], [3]], height=1, width=1, d=[], distortion_model=""))
    assert e.value.__cause__ is not None
    png = _png_bytes(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ConversionError) as e:
        compressed.rgb_from_compressed_msg(SimpleNamespace(format="png", data=png[:40]))
    assert isinstance(e.value.__cause__, (OSError, SyntaxError, ValueError))
