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

:func:`geometric_image` computes the same geometry for every pixel, as extra input channels of
the image encoder (``ImageEncoderConfig.geometric_channels``): the lifter's MLP sees one pixel at
a time, the encoder's convolutions see the shape around it (a TV's rim standing off the wall, a
table top's edge, a chair's back), which colour does not give when colours are drawn apart from
classes. Channels (:data:`GEOMETRIC_IMAGE_CHANNELS`, HHA-like: Gupta et al., ECCV 2014): valid
flag, depth ``/ 5``, height above the floor ``/ 2``, height below the camera ``/ 2``, the world
normal's up component; 0 where the pixel has no depth (and the normal 0 where it has no normal).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

HEIGHT_WAVELENGTHS_M = (0.25, 0.5, 1.0, 2.0, 4.0)
STEP_PX = 2
EDGE_RATIO = 0.05
N_FEATURES = 1 + 2 * len(HEIGHT_WAVELENGTHS_M) + 1 + 3 + 1
GEOMETRIC_IMAGE_CHANNELS = 5
IMAGE_DEPTH_SCALE_M = 5.0


def _gather_depth(depth_m: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """``depth_m: [B, 1, H, W]``, integer ``u, v: [B, P]`` (clamped) -> ``[B, P]`` depth."""
    B, _, H, W = depth_m.shape
    flat = depth_m.reshape(B, H * W)
    return flat.gather(1, (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).long())


def _backproject_cam(u: Tensor, v: Tensor, d: Tensor, K: Tensor) -> Tensor:
    """Pixels ``u, v: [B, P]`` at depth ``d: [B, P]`` -> ``[B, P, 3]`` camera-frame points."""
    fx, fy, cx, cy = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 2, None], K[:, 1, 2, None]
    return torch.stack([(u - cx) / fx * d, (v - cy) / fy * d, d], -1)


def surface_geometry(
    depth_m: Tensor,  # [B, 1, H, W] metres, 0 / NaN invalid
    uv: Tensor,  # [B, P, 2] integer-valued pixel coordinates (u column, v row) of the samples
    depth: Tensor,  # [B, P] metres: depth of each sample
    K: Tensor,  # [B, 3, 3]
    T_world_cam: Tensor,  # [B, 4, 4] camera optical frame -> world (z up)
    min_depth_m: float,
    max_depth_m: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``(z_world [B, P], camera_z [B, 1], n_world [B, P, 3], normal_ok [B, P] bool)`` of the
    samples: world height of the point, of the camera, and the world normal facing the camera
    (zero where ``normal_ok`` is False: a neighbour without depth or across a depth edge)."""
    dt = depth.dtype
    K = K.to(dt)
    R = T_world_cam[:, :3, :3].to(dt)
    t = T_world_cam[:, :3, 3].to(dt)
    u, v = uv[..., 0].to(dt), uv[..., 1].to(dt)
    p_cam = _backproject_cam(u, v, depth, K)
    z_world = (p_cam @ R.transpose(-1, -2) + t[:, None])[..., 2]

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
    return z_world, t[:, None, 2], n_world, ok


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
    z_world, cam_z, n_world, ok = surface_geometry(depth_m, uv, depth, K, T_world_cam, min_depth_m, max_depth_m)
    z = z_world - floor_z_m
    feats = [z[..., None] / 2]
    for lam in HEIGHT_WAVELENGTHS_M:
        a = (2 * math.pi / lam) * z
        feats += [torch.sin(a)[..., None], torch.cos(a)[..., None]]
    feats.append(((cam_z - z_world) / 2)[..., None])
    feats += [n_world, ok.to(dt)[..., None]]
    return torch.cat(feats, -1)


def geometric_image(
    depth_m: Tensor,  # [B, 1, H, W] metres, 0 / NaN invalid
    K: Tensor,  # [B, 3, 3] intrinsics of the H x W depth image
    T_world_cam: Tensor,  # [B, 4, 4] camera optical frame -> world (z up, floor at z = floor_z_m)
    min_depth_m: float,
    max_depth_m: float,
    floor_z_m: float = 0.0,
) -> Tensor:
    """``[B, GEOMETRIC_IMAGE_CHANNELS, H, W]``: valid, depth / 5, height above the floor / 2,
    height below the camera / 2, world normal z, per pixel (the module docstring); every channel
    0 at a pixel without a usable return.

    The same geometry as :func:`surface_geometry` at every pixel, computed on shifted copies of
    the whole map instead of gathers (about 10x faster at 240 x 320): the depth is padded by
    ``STEP_PX`` with its border values, which is what the gathers' clamped indices read."""
    B, _, H, W = depth_m.shape
    dt = depth_m.dtype
    K = K.to(dt)
    R = T_world_cam[:, :3, :3].to(dt)
    t_z = T_world_cam[:, 2, 3].to(dt)[:, None, None]  # [B, 1, 1]
    d = depth_m[:, 0]
    valid = torch.isfinite(d) & (d >= min_depth_m) & (d <= max_depth_m)
    d = torch.where(valid, d, torch.zeros_like(d))  # [B, H, W]
    s = STEP_PX
    d_pad = F.pad(d[:, None], (s, s, s, s), mode="replicate")[:, 0]  # [B, H + 2s, W + 2s]
    valid_pad = F.pad(valid[:, None].to(dt), (s, s, s, s), mode="replicate")[:, 0] > 0
    u = torch.arange(-s, W + s, device=d.device, dtype=dt)
    v = torch.arange(-s, H + s, device=d.device, dtype=dt)
    fx, fy, cx, cy = (K[:, 0, 0, None, None], K[:, 1, 1, None, None], K[:, 0, 2, None, None], K[:, 1, 2, None, None])
    ray_x = ((u[None, None, :] - cx) / fx).expand(B, H + 2 * s, W + 2 * s)
    ray_y = ((v[None, :, None] - cy) / fy).expand(B, H + 2 * s, W + 2 * s)
    p_pad = torch.stack([ray_x * d_pad, ray_y * d_pad, d_pad], 1)  # [B, 3, H + 2s, W + 2s] camera frame

    def shifted(x: Tensor, du: int, dv: int) -> Tensor:  # x[..., H + 2s, W + 2s] -> x at (v + dv, u + du), [..., H, W]
        return x[..., s + dv : s + dv + H, s + du : s + du + W]

    ok = valid.clone()
    pts = {}
    for du, dv in ((s, 0), (-s, 0), (0, s), (0, -s)):
        dn = shifted(d_pad, du, dv)
        ok &= shifted(valid_pad, du, dv) & ((dn - d).abs() <= EDGE_RATIO * d * s)
        pts[du, dv] = shifted(p_pad, du, dv)
    p_cam = shifted(p_pad, 0, 0)
    # the cross product and its norm by components: over the channel dim of [B, 3, H, W] torch's
    # reductions stride through memory and cost several times the rest together
    ax, ay, az = (pts[s, 0] - pts[-s, 0]).unbind(1)
    bx, by, bz = (pts[0, s] - pts[0, -s]).unbind(1)
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx  # [B, H, W] each, camera frame
    norm = (nx * nx + ny * ny + nz * nz).sqrt()
    ok &= norm > 1e-12
    px, py, pz = p_cam.unbind(1)
    facing = torch.where(nx * px + ny * py + nz * pz > 0, -1.0, 1.0).to(dt)
    r20, r21, r22 = (R[:, 2, i, None, None] for i in range(3))  # [B, 1, 1]: world z of each camera axis
    n_z = (nx * r20 + ny * r21 + nz * r22) * facing / norm.clamp_min(1e-12)
    z_world = px * r20 + py * r21 + pz * r22 + t_z
    vf = valid.to(dt)
    n_z = torch.where(ok, n_z, torch.zeros_like(n_z))
    return torch.stack([vf, d / IMAGE_DEPTH_SCALE_M, (z_world - floor_z_m) / 2 * vf, (t_z - z_world) / 2 * vf, n_z], 1)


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
