"""Pinhole projection of world points into a posed camera (optical frame: z forward, x right,
y down), shared by the memory's field-of-view query and the metrics' frustum mask, and its
inverse, pixels at a depth back to world points (the lifter's means, the training labels of
:mod:`~tgsformer_core.data.class_recolour`)."""

from __future__ import annotations

import torch
from torch import Tensor

from tgsformer_core.checks import check_image_hw

__all__ = ["backproject", "check_image_hw", "in_frustum", "project_to_image"]


def project_to_image(
    points: Tensor,  # [P, 3] world metres
    K: Tensor,  # [3, 3] pinhole intrinsics, last row (0, 0, 1)
    T_world_cam: Tensor,  # [4, 4] camera optical frame -> world
) -> tuple[Tensor, Tensor, Tensor]:
    """Pixel coordinates ``u, v: [P]`` and optical-frame depth ``z: [P]`` (metres) of world points."""
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    p_cam = (points - t) @ R  # rows of R^T (p - t)
    z = p_cam[:, 2]
    uvw = p_cam @ K.T
    return uvw[:, 0] / z, uvw[:, 1] / z, z


def in_frustum(
    points: Tensor,  # [P, 3] world metres
    K: Tensor,  # [3, 3]
    T_world_cam: Tensor,  # [4, 4] camera optical -> world
    image_hw: tuple[int, int],
    near_m: float,
    far_m: float,
) -> Tensor:
    """``[P] bool``: ``0 <= u < W``, ``0 <= v < H`` and ``near_m <= z <= far_m``."""
    H, W = image_hw
    u, v, z = project_to_image(points, K, T_world_cam)
    return (z >= near_m) & (z <= far_m) & (u >= 0) & (u < W) & (v >= 0) & (v < H)


def backproject(
    uv: Tensor,  # [B, P, 2] pixel coordinates (u column, v row)
    depth: Tensor,  # [B, P] metres (camera z)
    K: Tensor,  # [B, 3, 3]
    T_world_cam: Tensor,  # [B, 4, 4] camera optical frame -> world
) -> Tensor:
    """``[B, P, 3]`` world points of pixels at depth ``z``: ``T_world_cam (z K^-1 [u, v, 1])``."""
    ones = torch.ones_like(uv[..., :1])
    rays = torch.cat([uv, ones], -1) @ torch.linalg.inv(K).transpose(-1, -2)  # [B, P, 3], z = 1
    p_cam = rays * depth[..., None]
    return p_cam @ T_world_cam[:, :3, :3].transpose(-1, -2) + T_world_cam[:, None, :3, 3]
