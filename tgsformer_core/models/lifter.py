"""Gaussian lifter (paper 3.2, "Modified Gaussian Lifter"; sampling as in SplatSSC).

The ``H x W`` depth map is cut into ``gh x gw`` equal cells. Each cell yields at most one
Gaussian: the cell-centre pixel if its depth is valid (finite, within ``[min_depth_m,
max_depth_m]``), otherwise the valid pixel of the cell nearest to the centre (ties: first in
row-major order); cells without valid depth are dropped, so ``N <= gh * gw`` varies per frame.
Pixel ``(row v, column u)`` has image coordinates ``(u, v)`` (OpenCV: integer coordinates at
pixel centres) and is back-projected as ``p_cam = d K^-1 [u, v, 1]``, then ``p_world = T_world_cam
p_cam``. ``F_d`` is sampled bilinearly at the same pixel centres (``align_corners=False``) and
projected to ``embed_dim``: the initial embeddings.

Other attributes (the paper says "randomly initialised"; fixed constants as in SplatSSC /
GaussianFormer's anchor init, so identical inputs give identical Gaussians):

- scales: ``scale_min + (scale_max - scale_min) * sigmoid(init_scale_logit)`` on every axis
  (SplatSSC's sigmoid activation into ``[0.01, 0.16]`` m; 0.085 m for logit 0);
- rotations: identity *in the camera frame*, i.e. the world quaternion of ``R_world_cam``
  (so the lifted set moves rigidly with the camera pose);
- opacities: ``sigmoid(init_opacity_logit)`` (0.5);
- semantic logits: zeros, or ``N(0, init_sem_std^2)`` if ``init_sem_std > 0``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tgsformer_core.classes import N_OCCUPIED_CLASSES
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.camera import backproject
from tgsformer_core.geometry.gaussians import GaussianSet, rotmat_to_quat
from tgsformer_core.models.config import LifterConfig
from tgsformer_core.models.geometric_input import GeometricInput, geometric_features


def valid_depth_pixels(depth_m: Tensor, min_depth_m: float, max_depth_m: float) -> Tensor:
    """``depth_m: [..., H, W]`` metres -> same-shape bool: a usable return (finite, in
    ``[min_depth_m, max_depth_m]``). 0 / NaN / inf / beyond range carry no evidence at all."""
    return torch.isfinite(depth_m) & (depth_m >= min_depth_m) & (depth_m <= max_depth_m)


def sample_depth_grid(
    depth_m: Tensor,  # [B, 1, H, W] metres
    grid_hw: tuple[int, int],
    min_depth_m: float,
    max_depth_m: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """One pixel per cell of a ``gh x gw`` grid: centre pixel or nearest valid pixel of the cell.

    Returns:
        ``depth [B, gh*gw]`` metres, ``uv [B, gh*gw, 2]`` pixel coordinates (u column, v row,
        float), ``valid [B, gh*gw] bool`` (cell had a valid pixel). Cells row-major.
    """
    B, _, H, W = depth_m.shape
    gh, gw = grid_hw
    if H % gh or W % gw:
        raise InputError(f"depth_m: expected H, W divisible by grid_hw={grid_hw}, got {H}x{W}")
    ch, cw = H // gh, W // gw
    d = depth_m.reshape(B, gh, ch, gw, cw).permute(0, 1, 3, 2, 4).reshape(B, gh * gw, ch * cw)
    ok = valid_depth_pixels(d, min_depth_m, max_depth_m)
    r = torch.arange(ch, device=d.device, dtype=torch.float64)
    c = torch.arange(cw, device=d.device, dtype=torch.float64)
    dist = ((r[:, None] - (ch - 1) / 2) ** 2 + (c[None, :] - (cw - 1) / 2) ** 2).reshape(-1)  # [ch*cw]
    score = torch.where(ok, dist.to(d.dtype).expand_as(d), torch.full_like(d, float("inf")))
    pick = score.argmin(-1)  # [B, gh*gw]
    valid = ok.any(-1)
    depth = d.gather(-1, pick[..., None]).squeeze(-1)
    depth = torch.where(valid, depth, torch.zeros_like(depth))
    cell = torch.arange(gh * gw, device=d.device)
    v = (cell // gw) * ch + pick // cw
    u = (cell % gw) * cw + pick % cw
    uv = torch.stack([u, v], -1).to(depth_m.dtype)
    return depth, uv, valid


class GaussianLifter(nn.Module):
    """``(depth_m, F_d, K, T_world_cam)`` -> per-batch-item ``GaussianSet`` with embeddings."""

    def __init__(self, cfg: LifterConfig, fd_channels: int, embed_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.proj = nn.Linear(fd_channels, embed_dim)
        self.norm = nn.LayerNorm(embed_dim)
        self.geometric = GeometricInput(embed_dim) if cfg.geometric_input else None

    def forward(
        self,
        depth_m: Tensor,  # [B, 1, H, W] metres (0 / NaN invalid)
        F_d: Tensor,  # [B, D, h, w] depth features aligned with the image
        K: Tensor,  # [B, 3, 3] intrinsics of the H x W image
        T_world_cam: Tensor,  # [B, 4, 4] camera optical frame -> world
    ) -> list[GaussianSet]:
        B, _, H, W = depth_m.shape
        if F_d.dim() != 4 or F_d.shape[0] != B:
            raise InputError(f"F_d: expected [{B}, D, h, w], got {list(F_d.shape)}")
        if K.shape != (B, 3, 3) or T_world_cam.shape != (B, 4, 4):
            raise InputError(f"K / T_world_cam: expected [{B}, 3, 3] / [{B}, 4, 4], got {list(K.shape)} / {list(T_world_cam.shape)}")
        c = self.cfg
        depth, uv, valid = sample_depth_grid(depth_m, c.grid_hw, c.min_depth_m, c.max_depth_m)
        means = backproject(uv, depth, K.to(depth.dtype), T_world_cam.to(depth.dtype))  # [B, P, 3]
        grid = torch.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], -1)  # [B, P, 2]
        fd = F.grid_sample(F_d, grid[:, None].to(F_d.dtype), mode="bilinear", align_corners=False)  # [B, D, 1, P]
        x = self.proj(fd[:, :, 0].transpose(1, 2))  # [B, P, E]
        if self.geometric is not None:
            geo = geometric_features(depth_m, uv, depth, K, T_world_cam, c.min_depth_m, c.max_depth_m, c.floor_z_m)
            x = x + self.geometric(geo.to(x.dtype))
        emb = self.norm(x)
        q_cam = rotmat_to_quat(T_world_cam[:, :3, :3].to(depth.dtype))  # [B, 4]
        smin, smax = c.scale_min_m, c.scale_max_m
        scale = smin + (smax - smin) * torch.sigmoid(torch.tensor(c.init_scale_logit, dtype=depth.dtype))
        opacity = torch.sigmoid(torch.tensor(c.init_opacity_logit, dtype=depth.dtype))
        out = []
        for b in range(B):
            m = valid[b]
            n = int(m.sum())
            sem = torch.zeros(n, N_OCCUPIED_CLASSES, dtype=depth.dtype, device=depth.device)
            if c.init_sem_std > 0:
                sem = sem + c.init_sem_std * torch.randn_like(sem)
            out.append(
                GaussianSet(
                    means=means[b][m],
                    scales=scale.to(depth.device).expand(n, 3).clone(),
                    rotations=q_cam[b].expand(n, 4).clone(),
                    opacities=opacity.to(depth.device).expand(n).clone(),
                    sem_logits=sem,
                    features=emb[b][m],
                )
            )
        return out
