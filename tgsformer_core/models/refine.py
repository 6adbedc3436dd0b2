"""Bounded Gaussian attribute refinement (GaussianFormer-style refinement module).

An MLP on ``embedding + anchor encoding`` predicts 22 numbers per Gaussian, applied as:

- means: ``mu += R_world_cam (max_mean_delta_m * tanh(d_xyz))``: at most ``max_mean_delta_m`` per
  camera axis per block, predicted in the current camera frame (pose-equivariant);
- scales: in logit space, ``s = s_min + (s_max - s_min) sigmoid(logit((s - s_min) / (s_max -
  s_min)) + d_s)`` (the lifter's activation; the normalised scale is clamped to ``[1e-4, 1-1e-4]``
  before the logit);
- rotations: ``q <- normalize(q * normalize((1, 0, 0, 0) + d_q))``: a delta rotation composed in
  the Gaussian's own frame (pose-equivariant; zero output = no change);
- opacities: ``a = sigmoid(logit(a) + d_a)`` (``a`` clamped to ``[1e-4, 1 - 1e-4]``);
- semantic logits: ``c += d_c`` (residual).

Attributes are stored activated in ``GaussianSet``; the raw (logit) values are recomputed here,
which also works for history Gaussians read back from the memory.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from tgsformer_core.classes import N_OCCUPIED_CLASSES
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat, quat_multiply

N_REFINE_OUTPUTS = 3 + 3 + 4 + 1 + N_OCCUPIED_CLASSES
"""Outputs of the refinement MLP: d_xyz, d_scale_logit, d_quat, d_opacity_logit, d_sem_logits."""

_EPS = 1e-4


def scale_to_logit(scales: Tensor, scale_min_m: float, scale_max_m: float) -> Tensor:
    """Inverse of the scale activation. ``scales: [N, 3] m`` -> ``[N, 3]`` logits."""
    u = ((scales - scale_min_m) / (scale_max_m - scale_min_m)).clamp(_EPS, 1 - _EPS)
    return torch.logit(u)


def logit_to_scale(logits: Tensor, scale_min_m: float, scale_max_m: float) -> Tensor:
    """Scale activation ``s_min + (s_max - s_min) sigmoid(.)``. ``[N, 3]`` -> ``[N, 3] m``."""
    return scale_min_m + (scale_max_m - scale_min_m) * torch.sigmoid(logits)


def apply_refinement(
    gs: GaussianSet,
    delta: Tensor,  # [N, 22] raw refinement outputs
    R_world_cam: Tensor,  # [3, 3] rotation of the current camera
    features: Tensor,  # [N, E] new embeddings
    scale_min_m: float,
    scale_max_m: float,
    max_mean_delta_m: float,
) -> GaussianSet:
    """Apply the bounded updates documented in the module docstring; returns a new set."""
    if delta.shape != (len(gs), N_REFINE_OUTPUTS):
        raise InputError(f"delta: expected [{len(gs)}, {N_REFINE_OUTPUTS}], got {list(delta.shape)}")
    d_xyz, d_s, d_q, d_a, d_c = delta.split([3, 3, 4, 1, N_OCCUPIED_CLASSES], dim=-1)
    means = gs.means + (max_mean_delta_m * torch.tanh(d_xyz)) @ R_world_cam.transpose(0, 1)
    scales = logit_to_scale(scale_to_logit(gs.scales, scale_min_m, scale_max_m) + d_s, scale_min_m, scale_max_m)
    identity = torch.zeros_like(d_q)
    identity[:, 0] = 1
    rotations = normalize_quat(quat_multiply(gs.rotations, normalize_quat(identity + d_q)))
    opacities = torch.sigmoid(torch.logit(gs.opacities.clamp(_EPS, 1 - _EPS)) + d_a[:, 0])
    return GaussianSet(means, scales, rotations, opacities, gs.sem_logits + d_c, features)


class RefinementHead(nn.Module):
    """``Linear-ReLU-Linear`` from embed to the 22 attribute deltas."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU(inplace=True), nn.Linear(embed_dim, N_REFINE_OUTPUTS))
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, x: Tensor) -> Tensor:  # x: [N, E] -> [N, 22]
        return self.mlp(x)
