"""Depth registration (``tgsformer_core.geometry.depth_registration``): the C kernel and the numpy
path against the brute-force loop on random inputs (fixed seeds; empty, all-invalid and one-pixel
images included), plumb_bob undistortion, and against depth rendered directly in the colour camera."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from msg_conversions.poses import rotation_from_quat_wxyz
from tgsformer_core.errors import InputError
from tgsformer_core.geometry import native
from tgsformer_core.geometry.depth_registration import depth_is_aligned, register_depth, register_depth_reference, register_depth_to_image, undistorted_rays

DIST = np.array([0.12, -0.21, 0.0012, -0.0008, 0.05])
HAVE_NATIVE = native.depth_register_kernel() is not None


def random_T(rng: np.random.Generator, rot: float = 0.1, trans_m: float = 0.1) -> np.ndarray:
    q = np.concatenate([[1.0], rng.normal(0, rot / 2, 3)])
    T = np.eye(4)
    T[:3, :3] = rotation_from_quat_wxyz(q / np.linalg.norm(q))
    T[:3, 3] = rng.normal(0, trans_m, 3)
    return T


def random_case(seed: int, hw: tuple[int, int], invalid: float = 0.2):
    rng = np.random.default_rng(seed)
    H, W = hw
    depth = rng.uniform(0.3, 4.0, hw).astype(np.float32)
    depth[rng.random(hw) < invalid] = 0.0
    depth[rng.random(hw) < 0.05] = np.nan
    K_depth = np.array([[rng.uniform(8, 14), 0, W / 2], [0, rng.uniform(8, 14), H / 2], [0, 0, 1]])
    K_color = np.array([[rng.uniform(15, 30), rng.uniform(-0.5, 0.5), 12], [0, rng.uniform(15, 30), 9], [0, 0, 1]])
    return depth, K_depth, random_T(rng), K_color


@pytest.mark.parametrize(("seed", "hw", "dist"), [(s, hw, d) for s, (hw, d) in enumerate(itertools.product([(1, 1), (1, 7), (9, 13), (14, 11)], [None, DIST]))])
@pytest.mark.parametrize("use_native", [pytest.param(True, marks=pytest.mark.skipif(not HAVE_NATIVE, reason="no C compiler")), False])
def test_fast_paths_equal_the_brute_force(seed, hw, dist, use_native):
    depth, K_depth, T, K_color = random_case(seed, hw)
    want = register_depth_reference(depth, K_depth, T, K_color, (18, 25), dist)
    got = register_depth(depth, K_depth, T, K_color, (18, 25), dist, native=use_native)
    # the same float64 maths and one float32 rounding of the winning z in all three: exact
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("use_native", [pytest.param(True, marks=pytest.mark.skipif(not HAVE_NATIVE, reason="no C compiler")), False])
@pytest.mark.parametrize("fill", [0.0, np.nan, -1.0, np.inf])
def test_all_invalid_depth_gives_all_zeros(use_native, fill):
    _, K_depth, T, K_color = random_case(3, (6, 8))
    out = register_depth(np.full((6, 8), fill, dtype=np.float32), K_depth, T, K_color, (18, 25), native=use_native)
    assert out.shape == (18, 25) and out.dtype == np.float32 and not out.any()


def test_footprint_cap_and_behind_the_camera_follow_the_reference():
    depth, K_depth, _, K_color = random_case(7, (9, 9), invalid=0.0)
    T = np.eye(4)
    T[2, 3] = -0.9  # the colour camera 0.9 m in front of the depth camera: some points behind it, some very close
    for max_fp in (1, 3, 16):
        want = register_depth_reference(depth, K_depth, T, K_color, (18, 25), max_footprint_px=max_fp)
        np.testing.assert_array_equal(register_depth(depth, K_depth, T, K_color, (18, 25), max_footprint_px=max_fp, native=False), want)
        if HAVE_NATIVE:
            np.testing.assert_array_equal(register_depth(depth, K_depth, T, K_color, (18, 25), max_footprint_px=max_fp, native=True), want)


def test_undistortion_inverts_plumb_bob():
    K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
    rays, corners = undistorted_rays(K, (240, 320), DIST)
    assert rays.shape == (240, 320, 2) and corners.shape == (241, 321, 2) and not rays.flags.writeable
    x, y = rays[..., 0], rays[..., 1]
    k1, k2, p1, p2, k3 = DIST
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    u = K[0, 0] * (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) + K[0, 2]
    v = K[1, 1] * (y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y) + K[1, 2]
    uu, vv = np.meshgrid(np.arange(320), np.arange(240))
    assert np.abs(u - uu).max() < 1e-6 and np.abs(v - vv).max() < 1e-6


def test_identity_registration_of_the_same_camera_is_the_identity():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, (12, 16)).astype(np.float32)
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])
    for use_native in (False, True) if HAVE_NATIVE else (False,):
        np.testing.assert_array_equal(register_depth(depth, K, np.eye(4), K, (12, 16), native=use_native), depth)


def test_aligned_check_and_errors_name_the_field():
    Kc = np.array([[1170.2, 0, 647.8], [0, 1170.2, 483.8], [0, 0, 1]])
    assert depth_is_aligned(Kc, (960, 1280), Kc / 2 + np.diag([0, 0, 0.5]), (480, 640))
    assert not depth_is_aligned(Kc, (968, 1296), np.array([[577.6, 0, 319.5], [0, 577.6, 239.5], [0, 0, 1]]), (480, 640))  # another aspect
    assert not depth_is_aligned(Kc, (960, 1280), Kc / 2 + np.diag([0, 0, 0.5]), (480, 640), DIST)
    with pytest.raises(InputError, match="K_depth"):
        register_depth(np.ones((4, 4), np.float32), np.zeros((3, 3)), np.eye(4), Kc, (8, 8))
    with pytest.raises(InputError, match="depth_m"):
        register_depth(np.ones(4, np.float32), Kc, np.eye(4), Kc, (8, 8))
    with pytest.raises(InputError, match="dist_depth"):
        register_depth(np.ones((4, 4), np.float32), Kc, np.eye(4), Kc, (8, 8), [1.0, 2.0])


def test_registered_depth_equals_the_scene_rendered_in_the_colour_camera():
    """A room rendered in a 640x480 depth camera with its own K, 2.5 cm and 1 deg from a 1296x968
    colour camera, registered, against the same room rendered directly in the colour camera.

    They differ only where the two cameras see different surfaces: at occlusion edges (a
    foreground pixel's footprint spreads by up to a colour pixel over the background; background
    seen by the colour camera but hidden from the depth camera stays 0: a disocclusion, not
    filled) and at the image border (the depth camera's view ends). Elsewhere the footprint
    takes the depth pixel centre's z over the ~2x2 colour pixels it covers, so on a slanted
    surface a value differs from the true one by the depth gradient over half a depth pixel:
    a relative tolerance of 2 % covers it at these ranges. This room gives 0.73 % such pixels
    (and 98.3 % of the pixels valid in both); the bound, 2 %, leaves room for other rooms."""
    from tgsformer_core.data._render import render_frame
    from tgsformer_core.data.synthetic import SyntheticConfig, scene_room_and_poses

    rng, room, poses, _ = scene_room_and_poses("val", 0, 5, SyntheticConfig(frames_per_scene=2, image_hw=(120, 160)))
    K_color = np.array([[1170.2, 0, 647.8], [0, 1170.2, 483.8], [0, 0, 1]])
    K_depth = np.array([[577.6, 0, 319.5], [0, 577.6, 239.5], [0, 0, 1]])
    T_color_depth = np.eye(4)
    c, s = np.cos(np.radians(1.0)), np.sin(np.radians(1.0))
    T_color_depth[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T_color_depth[:3, 3] = [-0.025, 0.002, 0.001]
    T_world_color = poses[0]
    truth = render_frame(room, T_world_color, K_color, (968, 1296), rng).depth_clean_m
    depth = render_frame(room, T_world_color @ T_color_depth, K_depth, (480, 640), rng).depth_clean_m
    reg = register_depth(depth, K_depth, T_color_depth, K_color, (968, 1296))
    both = (reg > 0) & (truth > 0)
    close = both & (np.abs(reg - truth) <= 0.02 * truth)
    border = np.zeros_like(both)
    border[:8], border[-8:], border[:, :16], border[:, -16:] = True, True, True, True
    off = ~close & ~border
    assert both.mean() > 0.9
    assert off.mean() < 0.02, f"{100 * off.mean():.2f} % of the colour pixels differ from the rendered depth"
    # into the model's size the result is the same view, dense
    small = register_depth_to_image(depth, K_depth, T_color_depth, K_color, (968, 1296), (240, 320))
    assert small.shape == (240, 320) and (small > 0).mean() > 0.95
