"""The node's robot-facing input logic without a node: FrameSync's camera-pose hook (TF and a
pose topic composed with TF: retry while TF is in flight, then a drop by reason), the camera
matrix from camera_info (P of the rectified image, distortion as a note, never a warning), and
the depth registration check."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo

from msg_conversions.camera_info import camera_matrix_from_msg
from msg_conversions.errors import ConversionError
from msg_conversions.poses import interpolate_pose
from tgsformer_core.runtime.frame_sync import FrameSync, FrameSyncConfig, Kind, Reason
from tgsformer_core.runtime.tf_tree import TransformTree, camera_pose_from_tf, camera_pose_from_topic
from tgsformer_ros.sensors import depth_registration_problem

MS, S = 1_000_000, 1_000_000_000
HW = (120, 160)
K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
T0 = 1_000 * S
T_BASE_CAM = np.array([[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 0.5], [0, 0, 0, 1]], dtype=float)


def Tx(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


class Img:
    def __init__(self, frame_id: str) -> None:
        self.frame_id = frame_id


def sync_from_tf(tree: TransformTree, **kw) -> FrameSync:
    cfg = FrameSyncConfig(policy="all", pose_wait_s=0.5, **kw)
    return FrameSync(cfg, interpolate=interpolate_pose, camera_pose=lambda stamp, T, img: camera_pose_from_tf(tree.lookup, "map", img.frame_id, stamp), tf_only=True)


def feed(sync: FrameSync, stamp: int, steady: int = 0, frame: str = "cam") -> None:
    sync.add_camera_info(stamp, K, HW)
    sync.add_depth(stamp, "depth", HW)
    sync.add_image(stamp, Img(frame), HW, steady)


def test_tf_pose_retries_while_in_flight_then_maps_interpolated():
    tree = TransformTree(interpolate=interpolate_pose)
    tree.set_transform("base", "cam", T_BASE_CAM, static=True)
    tree.set_transform("map", "base", Tx(0.0), T0 - 100 * MS)
    sync = sync_from_tf(tree)
    feed(sync, T0)
    d = sync.poll(T0, 10 * MS)
    assert [(x.kind, x.reason) for x in d] == [(Kind.RETRY, Reason.RETRIED)]  # newer than the newest /tf
    tree.set_transform("map", "base", Tx(2.0), T0 + 100 * MS)
    d = sync.poll(T0, 20 * MS)
    assert d[-1].kind is Kind.READY
    np.testing.assert_allclose(d[-1].frame.T_world_cam, Tx(1.0) @ T_BASE_CAM, atol=1e-12)


@pytest.mark.parametrize(
    ("build", "reason"),
    [
        (lambda t: t.set_transform("map", "base", Tx(0.0), T0 - 5 * S), Reason.TF_EXTRAPOLATION),  # TF stops 5 s before the image
        (lambda t: t.set_transform("odom", "base", Tx(0.0), T0), Reason.TF_UNCONNECTED),  # no map -> odom
    ],
)
def test_tf_failures_drop_by_reason_after_pose_wait(build, reason):
    tree = TransformTree(interpolate=interpolate_pose)
    tree.set_transform("base", "cam", T_BASE_CAM, static=True)
    build(tree)
    sync = sync_from_tf(tree)
    feed(sync, T0)
    assert sync.poll(T0, 0)[-1].kind is Kind.RETRY
    d = sync.poll(T0, 600 * MS)  # past pose_wait_s
    assert [(x.kind, x.reason) for x in d] == [(Kind.DROP, reason)]
    assert "pose_wait_s" in d[0].detail


def test_topic_pose_of_base_in_odom_composed_with_tf():
    tree = TransformTree(interpolate=interpolate_pose)
    tree.set_transform("map", "odom", Tx(5.0), static=True)
    tree.set_transform("base", "cam", T_BASE_CAM, static=True)
    frames = {"frame": ("odom", "base")}
    sync = FrameSync(
        FrameSyncConfig(policy="all"), interpolate=interpolate_pose,
        camera_pose=lambda stamp, T, img: camera_pose_from_topic(tree.lookup, "map", img.frame_id, T, *frames["frame"], stamp),
    )  # fmt: skip
    feed(sync, T0)
    sync.add_pose(T0 - 10 * MS, Tx(0.0))
    sync.add_pose(T0 + 10 * MS, Tx(1.0))
    fr = sync.poll(T0, 0)[-1].frame
    np.testing.assert_allclose(fr.T_world_cam, Tx(5.0) @ Tx(0.5) @ T_BASE_CAM, atol=1e-12)
    frames["frame"] = ("vio_world", "base")  # a frame TF does not know
    feed(sync, T0 + 5 * MS)
    assert sync.poll(T0, 0)[-1].kind is Kind.RETRY
    d = sync.poll(T0, 600 * MS)
    assert d[-1].kind is Kind.DROP and d[-1].reason is Reason.POSE_FRAME and "vio_world" in d[-1].detail


def _info(d, k=None, p=None) -> CameraInfo:
    k = K if k is None else k
    msg = CameraInfo(height=HW[0], width=HW[1], distortion_model="plumb_bob", d=list(d), k=np.asarray(k, float).reshape(-1))
    if p is not None:
        msg.p = np.asarray(p, float).reshape(-1)
    return msg


def test_camera_matrix_prefers_P_and_notes_distortion_without_warning():
    P = np.zeros((3, 4))
    P[:, :3] = [[90.0, 0, 81], [0, 91.0, 59], [0, 0, 1]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warnings.warn (stderr): the node logs the note
        Km, hw, note = camera_matrix_from_msg(_info([0.1, -0.02, 0, 0, 0], p=P))
    np.testing.assert_array_equal(Km, P[:, :3])
    assert hw == HW and "distortion" in note and "rectified" in note
    Kk, _, _ = camera_matrix_from_msg(_info([0.1, 0, 0, 0, 0], p=P), source="K")
    np.testing.assert_array_equal(Kk, K)
    Kz, _, none = camera_matrix_from_msg(_info([0.0] * 5))  # P all zeros: K
    np.testing.assert_array_equal(Kz, K)
    assert none is None
    with pytest.raises(ConversionError, match="p"):
        camera_matrix_from_msg(_info([], p=np.full((3, 4), 1.0)))  # last row of P[:, :3] is not 0 0 1
    with pytest.raises(ConversionError, match="source"):
        camera_matrix_from_msg(_info([]), source="R")


def test_depth_registration():
    tree = TransformTree(interpolate=interpolate_pose)
    tree.set_transform("camera_link", "camera_color_optical_frame", T_BASE_CAM, static=True)
    T_depth = T_BASE_CAM.copy()
    T_depth[1, 3] = 0.015  # a RealSense-like 15 mm baseline
    tree.set_transform("camera_link", "camera_depth_optical_frame", T_depth, static=True)
    tree.set_transform("camera_link", "same_optical_frame", T_BASE_CAM, static=True)
    assert depth_registration_problem("camera_color_optical_frame", "camera_color_optical_frame", None) is None
    assert depth_registration_problem("same_optical_frame", "camera_color_optical_frame", tree.lookup) is None
    why = depth_registration_problem("camera_depth_optical_frame", "camera_color_optical_frame", tree.lookup)
    assert "1.5 cm" in why and "aligned_depth_to_color" in why
    assert "no TF" in depth_registration_problem("camera_depth_optical_frame", "camera_color_optical_frame", None)
    assert "never received" in depth_registration_problem("elsewhere", "camera_color_optical_frame", tree.lookup)
