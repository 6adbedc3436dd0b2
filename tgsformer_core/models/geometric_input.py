"""Gravity-aligned geometry of lifted pixels, as extra input of the lifter (issue 24; not in the
paper, off unless ``LifterConfig.geometric_input``).

A class is a shape at a height more than it is a colour: floors are horizontal at z = 0, table
tops horizontal at 0.7 m, walls vertical, ceilings horizontal overhead. The pose gives gravity
(world +z is up), the depth map gives the surface, so every lifted pixel gets, before any
learning:

- ``height``: world z of the point minus the floor's (``floor_z_m``, metres), encoded as
  ``z / 2`` and ``sin / cos(2 pi z / lambda)`` for ``lambda`` in :data:`HEIGHT_WAVELENGTHS_M`;
- ``below_camera``: camera z minus point z, ``/ 2`` (the same without trusting the floor height);
- ``normal``: the unit surface normal in the world frame, from the back-projected neighbours
  ``STEP_PX`` pixels left / right / up / down (central differences), facing the camera; zero with
  a ``normal_valid`` flag of 0 where a neighbour has no depth or lies across a depth edge
  (relative depth jump above :data:`EDGE_RATIO`).

:class:`GeometricInput` projects them to the embedding width through a two-layer MLP whose last
layer starts at zero, so a trained model that gains the branch predicts exactly what it did.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

HEIGHT_WAVELENGTHS_M = (0.25, 0.5, 1.0, 2.0, 4.0)
STEP_PX = 2
EDGE_RATIO = 0.05
N_FEATURES = 1 + 2 * len(HEIGHT_WAVELENGTHS_M) + 1 + 3 + 1


def _gather_depth(depth_m: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """``depth_m: [B, 1, H, W]``, integer ``u, v: [B, P]`` (clamped) -> ``[B, P]`` depth."""
    B, _, H, W = depth_m.shape
    flat = depth_m.reshape(B, H * W)
    return flat.gather(1, (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).long())


def _backproject_cam(u: Tensor, v: Tensor, d: Tensor, K: Tensor) -> Tensor:
    """Pixels ``u, v: [B, P]`` at depth ``d: [B, P]`` -> ``[B, P, 3]`` camera-frame points."""
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    return torch.stack([(u - cx) / fx * d, (v - cy) / fy * d, d], -1)


def geometric_features(
    depth_m: Tensor,  # [B, 1, H, W] metres, 0 / NaN invalid
    uv: Tensor,  # [B, P, 2] integer-valued pixel coordinates (u column, v row) of the samples
    depth: Tensor,  # [B, P] metres: depth of each sample (as lifted)
    K: Tensor,  # [B, 3, 3]
    T_world_cam: Tensor,  # [B, 4, 4] camera optical frame -> world (z up, floor at z = floor_z_m)
    min_depth_m: float,
    max_depth_m: float,
    floor_z_m: float = 0.0,
) -> Tensor:
    """``[B, P, N_FEATURES]``: height encoding, height below the camera, world normal, its flag
    (see the module docstring). Invalid samples (depth 0) get finite values the caller masks."""
    dt = depth.dtype
    K = K.to(dt)
    R = T_world_cam[:, :3, :3].to(dt)
    t = T_world_cam[:, :3, 3].to(dt)
    u, v = uv[..., 0].to(dt), uv[..., 1].to(dt)
    p_cam = _backproject_cam(u, v, depth, K)
    z_world = (p_cam @ R.transpose(-1, -2) + t[:, None])[..., 2]
    z = z_world - floor_z_m
    feats = [z[..., None] / 2]
    for lam in HEIGHT_WAVELENGTHS_M:
        a = (2 * math.pi / lam) * z
        feats += [torch.sin(a)[..., None], torch.cos(a)[..., None]]
    feats.append(((t[:, None, 2] - z_world) / 2)[..., None])

    ui, vi = uv[..., 0].long(), uv[..., 1].long()
    s = STEP_PX
    nbr = []
    ok = torch.ones_like(depth, dtype=torch.bool)
    depth_m = depth_m.to(dt)
    for du, dv in ((s, 0), (-s, 0), (0, s), (0, -s)):
        dn = _gather_depth(depth_m, ui + du, vi + dv)
        good = torch.isfinite(dn) & (dn >= min_depth_m) & (dn <= max_depth_m)
        good &= (dn - depth).abs() <= EDGE_RATIO * depth * s
        ok &= good
        dn = torch.where(good, dn, depth)
        nbr.append(_backproject_cam(u + du, v + dv, dn, K))
    n_cam = torch.linalg.cross(nbr[0] - nbr[1], nbr[2] - nbr[3], dim=-1)
    norm = n_cam.norm(dim=-1, keepdim=True)
    ok &= norm[..., 0] > 1e-12
    n_cam = n_cam / norm.clamp_min(1e-12)
    facing = torch.where((n_cam * p_cam).sum(-1, keepdim=True) > 0, -1.0, 1.0).to(dt)
    n_world = (n_cam * facing) @ R.transpose(-1, -2)
    n_world = torch.where(ok[..., None], n_world, torch.zeros_like(n_world))
    feats += [n_world, ok.to(dt)[..., None]]
    return torch.cat(feats, -1)


class GeometricInput(nn.Module):
    """``[B, P, N_FEATURES]`` geometry -> ``[B, P, embed_dim]`` added to the lifted embeddings;
    the last layer starts at zero (a checkpoint gaining the branch keeps its outputs)."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(N_FEATURES, embed_dim), nn.GELU(), nn.Linear(embed_dim, embed_dim))
        nn.init.zeros_(self.mlp[2].weight)
        nn.init.zeros_(self.mlp[2].bias)

    def forward(self, geo: Tensor) -> Tensor:
        return self.mlp(geo)
