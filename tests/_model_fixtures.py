"""Synthetic posed RGB-D frames with a known voxel target, for the model tests.

Scene (world frame, z up, metres): a floor plane ``z = 0`` (label 2 floor), a wall plane
``y = 3`` (label 3 wall) and an axis-aligned box ``[0.05, 0.65] x [1.65, 2.25] x [0, 0.65]``
(label 10 furniture). A pinhole camera at ``(0, 0, 1.2)`` looks along +y, pitched down 20 deg.
Every pixel centre ``(u = column, v = row)`` is ray-cast analytically (numpy): depth is the
optical-frame z of the first hit, RGB the class palette colour shaded by depth.

Voxel target (``voxel_target``), on a world-aligned grid:

- a voxel containing at least one visible surface point (ray-cast at ``supersample`` x the image
  resolution) gets that surface's label (1..11);
- otherwise, a voxel whose centre projects inside the image in front of the camera and lies in
  front of the rendered surface along that pixel's ray (``z_voxel < depth``) is empty (0);
- everything else (outside the view, or behind the visible surface) is 255 (ignored).

The overfit test scores geometry IoU (occupied = class != 0) over the non-ignored voxels, i.e.
the visible surface voxels and the observed free space in front of them.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from tgsformer_core.classes import PALETTE
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.mapping.frame import Frame
from tgsformer_core.models.config import TGSFormerConfig, apply_overrides, load_preset

FLOOR, WALL, FURNITURE = 2, 3, 10
WALL_Y = 3.0
BOX_LO = np.array([0.05, 1.65, 0.0])
BOX_HI = np.array([0.65, 2.25, 0.65])


def camera_pose(position=(0.0, 0.0, 1.2), yaw_deg: float = 0.0, pitch_deg: float = 20.0) -> np.ndarray:
    """``[4, 4]`` T_world_cam of an optical-frame camera looking along +y (rotated by yaw about z),
    pitched down by ``pitch_deg``."""
    p = math.radians(pitch_deg)
    x_cam = np.array([1.0, 0.0, 0.0])
    z_cam = np.array([0.0, math.cos(p), -math.sin(p)])
    y_cam = np.cross(z_cam, x_cam)
    R = np.stack([x_cam, y_cam, z_cam], axis=1)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = Rz @ R
    T[:3, 3] = position
    return T


def intrinsics(H: int, W: int) -> np.ndarray:
    """``[3, 3]`` pinhole intrinsics with ScanNet-like field of view (fx = 0.9 W)."""
    f = 0.9 * W
    return np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def ray_cast(uv: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``uv: [P, 2]`` pixel coordinates -> (optical-frame depth ``[P]`` (inf: no hit), label ``[P]``)."""
    rays_cam = np.concatenate([uv, np.ones((uv.shape[0], 1))], 1) @ np.linalg.inv(K).T  # z = 1
    d = rays_cam @ T_world_cam[:3, :3].T  # world directions; t along them is the camera depth
    o = T_world_cam[:3, 3]
    inf = np.full(uv.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[:, 2] < 0, -o[2] / d[:, 2], inf)
        t_wall = np.where(d[:, 1] > 0, (WALL_Y - o[1]) / d[:, 1], inf)
        t0 = (BOX_LO - o) / d
        t1 = (BOX_HI - o) / d
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    t_box = np.where((tmax >= tmin) & (tmin > 0), tmin, inf)
    ts = np.stack([t_floor, t_wall, t_box], 1)
    ts = np.where(ts > 0, ts, np.inf)
    hit = ts.argmin(1)
    labels = np.array([FLOOR, WALL, FURNITURE])[hit]
    return ts[np.arange(len(hit)), hit], labels


def render(H: int, W: int, K: np.ndarray, T_world_cam: np.ndarray, supersample: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB ``[H, W, 3]`` in [0, 1], depth ``[H, W]`` metres, labels ``[H, W]`` at pixel centres.

    With ``supersample > 1`` the arrays are ``[sH, sW]`` on a sub-pixel lattice of the same camera.
    """
    s = supersample
    v, u = np.meshgrid(np.arange(H * s), np.arange(W * s), indexing="ij")
    uv = np.stack([(u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5], -1).reshape(-1, 2)
    depth, labels = ray_cast(uv, K, T_world_cam)
    shade = np.clip(1.2 - 0.15 * depth, 0.3, 1.0)[:, None]
    rgb = PALETTE[labels].astype(np.float64) / 255.0 * shade
    return rgb.reshape(H * s, W * s, 3), depth.reshape(H * s, W * s), labels.reshape(H * s, W * s)


def scene_grid() -> VoxelGrid:
    """0.08 m grid over the visible part of the scene (faces of the scene are off voxel faces)."""
    return VoxelGrid((-1.72, 1.04, -0.04), 0.08, (44, 27, 18))


def voxel_target(grid: VoxelGrid, H: int, W: int, K: np.ndarray, T_world_cam: np.ndarray, supersample: int = 3) -> np.ndarray:
    """``[X, Y, Z] int64`` labels (see module docstring)."""
    _, depth_s, labels_s = render(H, W, K, T_world_cam, supersample)
    s = supersample
    v, u = np.meshgrid(np.arange(H * s), np.arange(W * s), indexing="ij")
    uv = np.stack([(u + 0.5) / s - 0.5, (v + 0.5) / s - 0.5], -1).reshape(-1, 2)
    d = depth_s.reshape(-1)
    ok = np.isfinite(d)
    pts_cam = np.concatenate([uv, np.ones((uv.shape[0], 1))], 1) @ np.linalg.inv(K).T * d[:, None]
    pts = pts_cam[ok] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    dims = np.array(grid.dims)
    idx = np.floor((pts - np.array(grid.origin_m)) / grid.voxel_size_m).astype(np.int64)
    inside = ((idx >= 0) & (idx < dims)).all(1)
    target = np.full(grid.dims, 255, dtype=np.int64)
    # free space: voxel centres in view and in front of the surface seen through their pixel
    centres = grid.centers(dtype=torch.float64).reshape(-1, 3).numpy()
    c_cam = (centres - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    z = c_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u_c = K[0, 0] * c_cam[:, 0] / z + K[0, 2]
        v_c = K[1, 1] * c_cam[:, 1] / z + K[1, 2]
    in_view = (z > 0.05) & (u_c >= -0.5) & (u_c < W - 0.5) & (v_c >= -0.5) & (v_c < H - 0.5)
    d_pix = np.full(z.shape, -np.inf)
    d_pix[in_view], _ = ray_cast(np.stack([u_c[in_view], v_c[in_view]], 1), K, T_world_cam)
    flat = target.reshape(-1)
    flat[in_view & (z < d_pix)] = 0
    target[tuple(idx[inside].T)] = labels_s.reshape(-1)[ok][inside]
    return target


def synthetic_frame(H: int = 240, W: int = 320, T_world_cam: np.ndarray | None = None) -> tuple[Frame, VoxelGrid, torch.Tensor]:
    """``(Frame with depth, grid, target [X, Y, Z] int64)`` of the synthetic scene."""
    T = camera_pose() if T_world_cam is None else T_world_cam
    K = intrinsics(H, W)
    rgb, depth, _ = render(H, W, K, T)
    depth = np.where(np.isfinite(depth), depth, 0.0)
    frame = Frame(
        image=torch.from_numpy(rgb).float().permute(2, 0, 1)[None].contiguous(),
        K=torch.from_numpy(K).float()[None],
        T_world_cam=torch.from_numpy(T).float()[None],
        depth=torch.from_numpy(depth).float()[None, None],
        stamp_ns=[0],
    )
    grid = scene_grid()
    return frame, grid, torch.from_numpy(voxel_target(grid, H, W, K, T))


def small_tiny_config(**overrides) -> TGSFormerConfig:
    """The tiny preset made cheaper for unit tests (fewer Gaussians and blocks), plus overrides."""
    base = {"lifter.grid_hw": (15, 20), "encoder_block.n_blocks": 2}
    base.update(overrides)
    return apply_overrides(load_preset("tiny"), base)


def random_frame(cfg: TGSFormerConfig, B: int = 1, seed: int = 0, with_depth: bool = True) -> Frame:
    """Random image, plausible depth (1.5..3 m, some holes) and random poses near the origin."""
    g = torch.Generator().manual_seed(seed)
    H, W = cfg.image_hw
    K = torch.from_numpy(intrinsics(H, W)).float().expand(B, 3, 3).clone()
    Ts = []
    for _b in range(B):
        yaw = float(torch.rand(1, generator=g)) * 60 - 30
        pos = (torch.rand(3, generator=g) * 0.4 - 0.2).tolist()
        Ts.append(torch.from_numpy(camera_pose(pos, yaw_deg=yaw)).float())
    depth = 1.5 + 1.5 * torch.rand(B, 1, H, W, generator=g)
    depth[:, :, : H // 8, : W // 8] = 0.0  # a hole: cells there are dropped or use neighbours
    return Frame(torch.rand(B, 3, H, W, generator=g), K, torch.stack(Ts), depth if with_depth else None, list(range(B)))
