"""tgsformer_core.runtime.tf_tree (with the node's SE(3) interpolation) against hand-computed chains: a static and a dynamic link,
interpolation between bracketing samples, extrapolation and unconnected errors, bounded history."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msg_conversions.poses import interpolate_pose, rotation_from_quat_wxyz
from tgsformer_core.runtime.tf_tree import TF_EXTRAPOLATION, TF_UNCONNECTED, TfError, TransformTree

S = 1_000_000_000


def T_of(yaw_rad: float = 0.0, xyz=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = xyz
    return T


# base_link -> camera optical frame (REP-103): camera z = base x, camera x = -base y, camera y = -base z
T_BASE_CAM = np.array([[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 0.5], [0, 0, 0, 1]], dtype=float)


@pytest.fixture
def robot() -> TransformTree:
    tree = TransformTree(interpolate=interpolate_pose)
    tree.set_transform("map", "odom", T_of(0.0, (0.0, 1.0, 0.0)), static=True)
    tree.set_transform("odom", "base_link", T_of(0.0, (1.0, 0.0, 0.0)), 1 * S)
    tree.set_transform("odom", "base_link", T_of(math.pi / 2, (3.0, 0.0, 0.0)), 2 * S)
    tree.set_transform("/base_link", "camera_optical", T_BASE_CAM, static=True)  # a leading '/' is ignored
    return tree


def test_chain_at_sample_and_interpolated(robot):
    p_cam = np.array([0.0, 0.0, 1.0, 1.0])  # 1 m in front of the camera
    # at t = 1 s: base at (1, 0) yaw 0 -> the point is at base (1.1, 0, 0.5) -> map (2.1, 1, 0.5)
    np.testing.assert_allclose(robot.lookup("map", "camera_optical", 1 * S) @ p_cam, [2.1, 1.0, 0.5, 1.0], atol=1e-12)
    # halfway: translation lerped to (2, 0), yaw slerped to 45 deg
    h = math.sqrt(0.5)
    expected = [2.0 + 1.1 * h, 1.0 + 1.1 * h, 0.5, 1.0]
    np.testing.assert_allclose(robot.lookup("map", "camera_optical", int(1.5 * S)) @ p_cam, expected, atol=1e-12)
    # a quarter of the way: yaw 22.5 deg, translation (1.5, 0)
    T = robot.lookup("odom", "base_link", int(1.25 * S))
    np.testing.assert_allclose(T, T_of(math.pi / 8, (1.5, 0.0, 0.0)), atol=1e-12)


def test_inverse_and_cross_branch(robot):
    robot.set_transform("map", "landmark", T_of(1.0, (5.0, -2.0, 0.3)), static=True)
    t = int(1.7 * S)
    A = robot.lookup("landmark", "camera_optical", t)
    B = robot.lookup("camera_optical", "landmark", t)
    np.testing.assert_allclose(A @ B, np.eye(4), atol=1e-12)
    # composing through map by hand
    T_map_cam = robot.lookup("map", "camera_optical", t)
    np.testing.assert_allclose(A, np.linalg.inv(T_of(1.0, (5.0, -2.0, 0.3))) @ T_map_cam, atol=1e-12)
    np.testing.assert_allclose(robot.lookup("odom", "odom", t), np.eye(4))


def test_static_only_path_works_at_any_stamp(robot):
    for t in (0, 1, 10**18):
        np.testing.assert_allclose(robot.lookup("base_link", "camera_optical", t), T_BASE_CAM)


def test_latest_common_time(robot):
    np.testing.assert_allclose(robot.lookup("odom", "base_link", 0), T_of(math.pi / 2, (3.0, 0.0, 0.0)), atol=1e-12)


def test_extrapolation_errors_say_newer_or_older(robot):
    with pytest.raises(TfError) as e:
        robot.lookup("map", "camera_optical", int(2.5 * S))
    assert e.value.reason == TF_EXTRAPOLATION and e.value.newer and "newer" in str(e.value)
    with pytest.raises(TfError) as e:
        robot.lookup("map", "camera_optical", int(0.5 * S))
    assert e.value.reason == TF_EXTRAPOLATION and not e.value.newer and "older" in str(e.value)


def test_unconnected_and_unknown(robot):
    robot.set_transform("world", "other", T_of(), 1 * S)
    with pytest.raises(TfError) as e:
        robot.lookup("map", "other", 1 * S)
    assert e.value.reason == TF_UNCONNECTED and "different trees" in str(e.value)
    with pytest.raises(TfError) as e:
        robot.lookup("map", "nowhere", 1 * S)
    assert e.value.reason == TF_UNCONNECTED and "nowhere" in str(e.value)
    assert not robot.can_transform("map", "nowhere")


def test_bounded_history_and_out_of_order():
    tree = TransformTree(cache_time_ns=2 * S, max_samples=100, interpolate=interpolate_pose)
    for k in (3, 1, 2, 0, 4, 5):  # out of order
        tree.set_transform("odom", "base", T_of(0.0, (float(k), 0, 0)), k * S)
    np.testing.assert_allclose(tree.lookup("odom", "base", int(4.5 * S))[:3, 3], [4.5, 0, 0])
    with pytest.raises(TfError) as e:  # 2 s behind the newest (5 s) is the oldest kept
        tree.lookup("odom", "base", int(2.5 * S))
    assert e.value.reason == TF_EXTRAPOLATION
    tree2 = TransformTree(cache_time_ns=100 * S, max_samples=3, interpolate=interpolate_pose)
    for k in range(10):
        tree2.set_transform("odom", "base", T_of(0.0, (float(k), 0, 0)), k * S)
    assert not tree2.can_transform("odom", "base", 6 * S) and tree2.can_transform("odom", "base", 7 * S)


def test_random_chains_match_brute_force_composition():
    rng = np.random.default_rng(3)
    for n in (1, 2, 5):
        tree = TransformTree(interpolate=interpolate_pose)
        Ts0 = []
        for i in range(n):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            A = np.eye(4)
            A[:3, :3], A[:3, 3] = rotation_from_quat_wxyz(q), rng.normal(size=3)
            tree.set_transform(f"f{i}", f"f{i + 1}", A, 10 * S)
            tree.set_transform(f"f{i}", f"f{i + 1}", A, 20 * S)  # constant: interpolation is exact
            Ts0.append(A)
        want = np.eye(4)
        for A in Ts0:
            want = want @ A
        np.testing.assert_allclose(tree.lookup("f0", f"f{n}", 15 * S), want, atol=1e-9)


def test_bad_input_is_rejected():
    tree = TransformTree(interpolate=interpolate_pose)
    with pytest.raises(ValueError, match="itself"):
        tree.set_transform("a", "a", np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        tree.set_transform("a", "b", np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="rigid"):
        tree.set_transform("a", "b", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="empty"):
        tree.set_transform("", "b", np.eye(4))


def test_topic_pose_composition(robot):
    from tgsformer_core.runtime.tf_tree import POSE_FRAME_MISMATCH, camera_pose_from_topic

    t = int(1.5 * S)
    T_odom_base = robot.lookup("odom", "base_link", t)
    want = robot.lookup("map", "camera_optical", t)
    # an Odometry of base_link in odom: TF gives map <- odom and base_link <- camera
    got = camera_pose_from_topic(robot.lookup, "map", "camera_optical", T_odom_base, "odom", "base_link", t)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # a PoseStamped of the camera in map: used as is
    np.testing.assert_allclose(camera_pose_from_topic(robot.lookup, "map", "camera_optical", want, "map", None, t), want)
    # a frame TF does not connect to map is an error, not a silent "use it as map"
    with pytest.raises(TfError) as e:
        camera_pose_from_topic(robot.lookup, "map", "camera_optical", want, "vio_world", None, t)
    assert e.value.reason == POSE_FRAME_MISMATCH and "vio_world" in str(e.value)
    # body != camera and no TF link: the extrinsic parameter is used, else an error
    bare = TransformTree(interpolate=interpolate_pose)
    T_map_body = T_of(0.3, (1.0, 2.0, 0.0))
    np.testing.assert_allclose(camera_pose_from_topic(bare.lookup, "map", "cam", T_map_body, "map", "body", t, T_body_cam=T_BASE_CAM), T_map_body @ T_BASE_CAM)
    with pytest.raises(TfError) as e:
        camera_pose_from_topic(bare.lookup, "map", "cam", T_map_body, "map", "body", t)
    assert e.value.reason == POSE_FRAME_MISMATCH and "camera_extrinsic" in str(e.value)
