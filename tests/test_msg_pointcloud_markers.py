"""msg_conversions.pointcloud and .markers: byte layout, read-back, MarkerArray structure."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import PointCloud2, PointField
from visualization_msgs.msg import Marker, MarkerArray

from msg_conversions import ConversionError, markers, pointcloud, poses
from tgsformer_core.classes import PALETTE

TS = get_typestore(Stores.ROS2_JAZZY)


def _occupancy(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.uniform(-4, 4, (n, 3)), rng.integers(1, 12, n), rng.uniform(0, 1, n)


def test_occupancy_cloud_layout_is_pcl_xyzrgbl_aligned() -> None:
    pts, lab, conf = _occupancy(9)
    msg = pointcloud.msg_from_occupancy(pts, lab, conf, 5, "map")
    layout = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    F = PointField.FLOAT32
    assert layout == [("x", 0, F, 1), ("y", 4, F, 1), ("z", 8, F, 1), ("rgb", 12, F, 1),
                      ("label", 16, PointField.UINT32, 1), ("confidence", 20, F, 1)]
    assert all(f.offset % 4 == 0 for f in msg.fields) and msg.point_step % 4 == 0
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 9, 24, 9 * 24)
    assert msg.is_dense and not msg.is_bigendian and len(msg.data) == 9 * 24
    assert msg.header.frame_id == "map" and msg.header.stamp.nanosec == 5


def test_occupancy_cloud_exact_bytes() -> None:
    # label 6 = bed = (255, 0, 65) -> 0x00FF0041, little-endian bytes 41 00 FF 00
    assert tuple(PALETTE[6]) == (255, 0, 65)
    msg = pointcloud.msg_from_occupancy([[1.5, -2.0, 0.25]], [6], [0.75], 0, "map")
    data = bytes(msg.data)
    assert len(data) == 24
    assert data[0:12] == struct.pack("<fff", 1.5, -2.0, 0.25)
    assert data[12:16] == bytes([0x41, 0x00, 0xFF, 0x00])
    assert struct.unpack("<I", data[12:16])[0] == 0x00FF0041
    assert data[16:24] == struct.pack("<If", 6, 0.75)


def test_occupancy_from_msg_reads_the_old_uint16_layout() -> None:
    """Bags recorded before the uint32 label (label UINT16 at 16, confidence at 18, point_step 22)."""
    F = PointField.FLOAT32
    fields = [PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in
              [("x", 0, F), ("y", 4, F), ("z", 8, F), ("rgb", 12, F), ("label", 16, PointField.UINT16), ("confidence", 18, F)]]
    data = struct.pack("<fffIHf", 1.0, 2.0, 3.0, 0x00FF0041, 6, 0.5) + struct.pack("<fffIHf", -1.0, 0.0, 0.5, 0, 11, 1.0)
    msg = PointCloud2(height=1, width=2, fields=fields, is_bigendian=False, point_step=22, row_step=44, data=data, is_dense=True)
    back = pointcloud.occupancy_from_msg(msg)
    assert back["label"].tolist() == [6, 11]
    np.testing.assert_array_equal(back["xyz"], [[1, 2, 3], [-1, 0, 0.5]])
    np.testing.assert_array_equal(back["confidence"], [0.5, 1.0])
    assert back["rgb"][0].tolist() == [255, 0, 65]


@pytest.mark.parametrize("n", [0, 1, 257])
def test_occupancy_read_back_rclpy_and_rosbags(n: int) -> None:
    pts, lab, conf = _occupancy(n, seed=n)
    cdr = serialize_message(pointcloud.msg_from_occupancy(pts, lab, conf, 1, "map"))
    for m in (deserialize_message(cdr, PointCloud2), TS.deserialize_cdr(cdr, "sensor_msgs/msg/PointCloud2")):
        back = pointcloud.occupancy_from_msg(m)
        np.testing.assert_array_equal(back["xyz"], pts.astype(np.float32))
        np.testing.assert_array_equal(back["label"], lab)
        np.testing.assert_array_equal(back["rgb"], PALETTE[lab])
        np.testing.assert_array_equal(back["confidence"], conf.astype(np.float32))


def test_custom_palette_and_rgb_packing() -> None:
    palette = np.array([[0, 0, 0], [1, 2, 3], [250, 128, 7]], dtype=np.uint8)
    msg = pointcloud.msg_from_occupancy(np.zeros((2, 3)), [1, 2], [0.0, 1.0], 0, "map", palette=palette)
    back = pointcloud.occupancy_from_msg(msg)
    np.testing.assert_array_equal(back["rgb"], palette[[1, 2]])
    packed = pointcloud.pack_rgb(palette)
    assert packed.tolist() == [0, 0x010203, 0xFA8007]
    np.testing.assert_array_equal(pointcloud.unpack_rgb(packed.view(np.float32)), palette)


def test_structured_from_pointcloud2_generic_bigendian_padded() -> None:
    """Hand-built organised big-endian cloud with padding, a count-3 field and row padding."""
    h, w, point_step, row_pad = 2, 3, 32, 5
    dt = np.dtype({"names": ["a", "v", "i", "rgb"], "formats": [">f8", (">i2", (3,)), "u1", ">f4"],
                   "offsets": [0, 8, 15, 20], "itemsize": point_step})
    rng = np.random.default_rng(7)
    ref = np.zeros(h * w, dtype=dt)
    ref["a"] = rng.normal(size=h * w)
    ref["v"] = rng.integers(-30000, 30000, (h * w, 3))
    ref["i"] = rng.integers(0, 256, h * w)
    ref["rgb"] = np.array([0x00102030] * (h * w), dtype=">u4").view(">f4")
    rows = ref.tobytes()
    data = b"".join(rows[r * w * point_step:(r + 1) * w * point_step] + b"\xee" * row_pad for r in range(h))
    fields = [PointField(name="a", offset=0, datatype=PointField.FLOAT64, count=1),
              PointField(name="v", offset=8, datatype=PointField.INT16, count=3),
              PointField(name="i", offset=15, datatype=PointField.UINT8, count=1),
              PointField(name="rgb", offset=20, datatype=PointField.FLOAT32, count=1)]
    msg = PointCloud2(height=h, width=w, fields=fields, is_bigendian=True, point_step=point_step,
                      row_step=w * point_step + row_pad, data=data, is_dense=True)
    out = pointcloud.structured_from_pointcloud2(msg)
    assert out.shape == (h * w,) and all(out.dtype[n].isnative for n in ("a", "i", "rgb"))
    for name in ("a", "v", "i"):
        np.testing.assert_array_equal(out[name], ref[name])
    np.testing.assert_array_equal(pointcloud.unpack_rgb(out["rgb"]), [[0x10, 0x20, 0x30]] * (h * w))
    # truncated data / bad layout
    msg.data = data[:-1]
    with pytest.raises(ConversionError) as e:
        pointcloud.structured_from_pointcloud2(msg)
    assert e.value.field == "data"
    msg.data = data
    msg.fields = fields[:3] + [PointField(name="rgb", offset=30, datatype=PointField.FLOAT32, count=1)]
    with pytest.raises(ConversionError, match="inside point_step"):
        pointcloud.structured_from_pointcloud2(msg)
    msg.fields = [PointField(name="q", offset=0, datatype=9, count=1)]
    with pytest.raises(ConversionError, match="datatype"):
        pointcloud.structured_from_pointcloud2(msg)
    msg.fields = fields[:1]
    with pytest.raises(ConversionError, match="missing"):
        pointcloud.occupancy_from_msg(msg)


def test_occupancy_input_validation() -> None:
    pts, lab, conf = _occupancy(4)
    bad_pts = pts.copy()
    bad_pts[2, 1] = np.nan
    cases = [
        ((bad_pts, lab, conf), "points_xyz"),
        ((pts[:, :2], lab, conf), "points_xyz"),
        ((pts, lab[:3], conf), "labels"),
        ((pts, lab.astype(float), conf), "labels"),
        ((pts, np.array([1, 2, 12, 3]), conf), "labels"),  # outside the 12-entry palette
        ((pts, np.array([1, 2, 255, 3]), conf), "labels"),
        ((pts, lab, np.array([0.1, np.inf, 0.2, 0.3])), "confidences"),
    ]
    for args, field in cases:
        with pytest.raises(ConversionError) as e:
            pointcloud.msg_from_occupancy(*args, 0, "map")
        assert e.value.field == field
    with pytest.raises(ConversionError, match="palette"):
        pointcloud.msg_from_occupancy(pts, lab, conf, 0, "map", palette=np.zeros((12, 4), np.uint8))


# ------------------------------------------------------------------------------ markers


def test_occupancy_marker_array_structure() -> None:
    pts, lab, _ = _occupancy(300, seed=1)
    lab[lab == 4] = 5  # make one class absent
    arr = markers.marker_array_from_occupancy(pts, lab, 0.08, 1_000, "map", ns="occ")
    arr = deserialize_message(serialize_message(arr), MarkerArray)
    first, rest = arr.markers[0], arr.markers[1:]
    assert first.action == Marker.DELETEALL and first.ns == "occ"
    present = sorted(set(lab.tolist()))
    assert [m.id for m in rest] == present and 4 not in present
    for m in rest:
        sel = pts[lab == m.id]
        assert m.type == Marker.CUBE_LIST and m.action == Marker.ADD and m.ns == "occ"
        assert m.header.frame_id == "map" and m.header.stamp.nanosec == 1_000
        assert (m.scale.x, m.scale.y, m.scale.z) == pytest.approx((0.079, 0.079, 0.079), abs=1e-12)
        assert (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w) == (0, 0, 0, 1)
        assert len(m.colors) == len(m.points) == len(sel)
        got = np.array([[p.x, p.y, p.z] for p in m.points])
        np.testing.assert_array_equal(got[np.lexsort(got.T)], sel[np.lexsort(sel.T)])
        rgb = PALETTE[m.id] / 255.0
        for c in (m.color, m.colors[0], m.colors[-1]):
            assert (c.r, c.g, c.b, c.a) == pytest.approx((*rgb, 1.0), abs=1e-6)


def test_occupancy_marker_array_empty_and_validation() -> None:
    arr = markers.marker_array_from_occupancy(np.zeros((0, 3)), np.zeros(0, np.int64), 0.05, 0, "map")
    assert len(arr.markers) == 1 and arr.markers[0].action == Marker.DELETEALL
    with pytest.raises(ConversionError) as e:
        markers.marker_array_from_occupancy(np.zeros((1, 3)), [1], 0.001, 0, "map")
    assert e.value.field == "voxel_size_m"
    with pytest.raises(ConversionError) as e:
        markers.marker_array_from_occupancy(np.zeros((1, 3)), [99], 0.05, 0, "map")
    assert e.value.field == "labels"


def _gaussians(n: int, seed: int = 2) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return rng.uniform(-3, 3, (n, 3)), rng.uniform(0.01, 0.2, (n, 3)), q / np.linalg.norm(q, axis=1, keepdims=True), rng.integers(1, 12, n)


def test_gaussian_markers_are_oriented_ellipsoids() -> None:
    means, sig, q_wxyz, lab = _gaussians(20)
    arr = markers.marker_array_from_gaussians(means, sig, q_wxyz, lab, 9, "map", n_sigma=3.0)
    arr = deserialize_message(serialize_message(arr), MarkerArray)
    assert arr.markers[0].action == Marker.DELETEALL and arr.markers[0].ns == "gaussians"
    spheres = arr.markers[1:]
    assert [m.id for m in spheres] == list(range(20))
    for i, m in enumerate(spheres):
        assert m.type == Marker.SPHERE and m.ns == "gaussians"
        np.testing.assert_allclose([m.scale.x, m.scale.y, m.scale.z], 2 * 3.0 * sig[i], rtol=1e-12)
        np.testing.assert_allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z], means[i])
        o = m.pose.orientation
        R = poses.matrix_from_position_quat([0, 0, 0], [o.x, o.y, o.z, o.w])[:3, :3]
        np.testing.assert_allclose(R, poses.rotation_from_quat_wxyz(q_wxyz[i]), atol=1e-12)
        assert (m.color.r, m.color.g, m.color.b, m.color.a) == pytest.approx((*(PALETTE[lab[i]] / 255.0), 1.0), abs=1e-6)


def test_gaussian_markers_truncation_and_alpha() -> None:
    means, sig, q_wxyz, lab = _gaussians(50, seed=3)
    opac = np.random.default_rng(3).uniform(0, 1, 50)
    arr = markers.marker_array_from_gaussians(means, sig, q_wxyz, lab, 0, "map", max_markers=10, opacities=opac)
    kept = np.sort(np.argsort(-opac)[:10])
    assert len(arr.markers) == 11
    got = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in arr.markers[1:]])
    np.testing.assert_allclose(got, means[kept])
    np.testing.assert_allclose([m.color.a for m in arr.markers[1:]], np.clip(opac[kept], markers.MIN_ALPHA, 1), atol=1e-6)
    arr = markers.marker_array_from_gaussians(means, sig, q_wxyz, lab, 0, "map", max_markers=5)
    xs = [m.pose.position.x for m in arr.markers[1:]]
    np.testing.assert_allclose(xs, means[[0, 12, 24, 37, 49], 0])  # evenly strided, endpoints kept
    arr = markers.marker_array_from_gaussians(means, sig, q_wxyz * 2.0, lab, 0, "map")  # un-normalised quats
    o = arr.markers[1].pose.orientation
    assert np.linalg.norm([o.x, o.y, o.z, o.w]) == pytest.approx(1.0)
    with pytest.raises(ConversionError) as e:
        markers.marker_array_from_gaussians(means, -sig, q_wxyz, lab, 0, "map")
    assert e.value.field == "scales"
    with pytest.raises(ConversionError) as e:
        markers.marker_array_from_gaussians(means, sig, np.zeros((50, 4)), lab, 0, "map")
    assert e.value.field == "rotations_wxyz"
