"""Pinhole camera helpers shared by the synthetic writer and the loaders (numpy and torch).

Conventions: ``T_world_cam`` maps camera (OpenCV optical frame: x right, y down, z forward)
coordinates to world coordinates (z up). A point projects to ``u = fx * X / Z + cx``; pixel ``u``
covers ``[u - 0.5, u + 0.5)`` so its index is ``floor(u + 0.5)`` (the rounding the prior-art
loaders use in their ``vox2pix``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.conventions import scale_intrinsics  # noqa: F401  (re-exported for the loaders)

SCANNET_FX_640: float = 577.87
"""ScanNet colour focal length (pixels) once the 1296x968 image is resized to 640x480."""


def default_intrinsics(image_hw: tuple[int, int], fx_640: float = SCANNET_FX_640) -> np.ndarray:
    """``[3, 3]`` ScanNet-like intrinsics for an ``H x W`` image: ``fx = fy = fx_640 * W / 640``,
    principal point at the image centre."""
    H, W = int(image_hw[0]), int(image_hw[1])
    if H <= 0 or W <= 0:
        raise InputError(f"image_hw: expected two positive ints, got {image_hw!r}")
    f = fx_640 * W / 640.0
    return np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]])


def look_rotation(yaw_rad: float, pitch_down_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """``[3, 3]`` rotation camera -> world (columns = camera x, y, z in world, z up).

    ``yaw`` is the heading of the optical axis in the world xy plane (0 = +x, counter-clockwise),
    ``pitch_down`` tilts it towards the floor, ``roll`` turns the image about the optical axis.
    """
    cp, sp = np.cos(pitch_down_rad), np.sin(pitch_down_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    forward = np.array([cy * cp, sy * cp, -sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    if roll_rad != 0.0:
        cr, sr = np.cos(roll_rad), np.sin(roll_rad)
        right, down = cr * right + sr * down, -sr * right + cr * down
    return np.stack([right, down, forward], axis=1)


def pose_matrix(R_world_cam: np.ndarray, t_world_cam: np.ndarray) -> np.ndarray:
    """``[4, 4]`` float64 ``T_world_cam`` from a ``[3, 3]`` rotation and a ``[3]`` position."""
    T = np.eye(4)
    T[:3, :3] = R_world_cam
    T[:3, 3] = t_world_cam
    return T


def project_points(
    points_world: Tensor,  # [N, 3] world metres
    K: Tensor,  # [3, 3] pixels
    T_world_cam: Tensor,  # [4, 4] camera -> world
) -> tuple[Tensor, Tensor]:
    """Pixel coordinates ``[N, 2]`` (u, v; float) and camera depth ``[N]`` (metres, may be <= 0)."""
    T_cam_world = torch.linalg.inv(T_world_cam.to(torch.float64))
    p = points_world.to(torch.float64) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = p[:, 2]
    zs = torch.where(z.abs() < 1e-9, torch.full_like(z, 1e-9), z)
    Kd = K.to(torch.float64)
    u = Kd[0, 0] * p[:, 0] / zs + Kd[0, 2]
    v = Kd[1, 1] * p[:, 1] / zs + Kd[1, 2]
    return torch.stack([u, v], dim=-1), z


def pixel_index(uv: Tensor) -> Tensor:
    """``uv: [N, 2]`` float pixel coordinates -> ``[N, 2] int64`` pixel indices (round half up)."""
    return torch.floor(uv + 0.5).to(torch.int64)


def fov_mask(
    centers_world: Tensor,  # [..., 3] world metres
    K: Tensor,  # [3, 3]
    T_world_cam: Tensor,  # [4, 4]
    image_hw: tuple[int, int],
) -> Tensor:
    """``[...] bool``: the point projects inside the ``H x W`` image with camera depth ``z > 0``."""
    shape = centers_world.shape[:-1]
    uv, z = project_points(centers_world.reshape(-1, 3), K, T_world_cam)
    ij = pixel_index(uv)
    H, W = image_hw
    ok = (z > 0) & (ij[:, 0] >= 0) & (ij[:, 0] < W) & (ij[:, 1] >= 0) & (ij[:, 1] < H)
    return ok.reshape(shape)


def grid_fov_mask(
    origin_m: np.ndarray,  # [3] world corner of voxel (0, 0, 0)
    voxel_size_m: float,
    dims: tuple[int, int, int],
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
    image_hw: tuple[int, int],
) -> np.ndarray:
    """``[X, Y, Z] bool`` :func:`fov_mask` of every voxel centre of a world-aligned grid.

    Uses that camera coordinates are affine in the voxel index, so it costs a few broadcast adds
    instead of a ``[X*Y*Z, 3]`` matrix product (same result as :func:`fov_mask` on the centres).
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    R_cw = T[:3, :3].T
    base = R_cw @ (np.asarray(origin_m, dtype=np.float64) + 0.5 * voxel_size_m - T[:3, 3])
    step = voxel_size_m * R_cw  # column a: camera displacement of one voxel along world axis a
    X, Y, Z = (int(d) for d in dims)
    i = np.arange(X, dtype=np.float64)[:, None, None]
    j = np.arange(Y, dtype=np.float64)[None, :, None]
    k = np.arange(Z, dtype=np.float64)[None, None, :]
    cam = [base[c] + step[c, 0] * i + step[c, 1] * j + step[c, 2] * k for c in range(3)]
    z = cam[2]
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    u = np.floor(K[0, 0] * cam[0] / zs + K[0, 2] + 0.5)
    v = np.floor(K[1, 1] * cam[1] / zs + K[1, 2] + 0.5)
    H, W = image_hw
    return (z > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
