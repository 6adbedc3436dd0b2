"""Brute-force pure-PyTorch references of the fast geometry ops (for tests, never for speed).

Every function here evaluates the paper's equations literally, over all (point, Gaussian) pairs
or group by group in a Python loop, so the fast paths in ``splat.py`` and ``cavf.py`` can be
checked against them on random inputs.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from tgsformer_core.geometry.gaussians import GaussianSet, covariance, normalize_quat


def splat_reference(gs: GaussianSet, points: Tensor, radius_sigma: float = 3.0) -> Tensor:
    """Decoupled Gaussian-to-voxel splatting (paper eqs. 2-5) over every pair.

    Args:
        gs: ``N`` Gaussians.
        points: ``[P, 3]`` world query points (voxel centres).
        radius_sigma: pairs with Mahalanobis distance above this do not contribute.

    Returns:
        ``[P, C]`` probabilities: column 0 ``1 - alpha``, columns 1.. ``alpha * e^l``.
    """
    P, N = points.shape[0], len(gs)
    C1 = gs.sem_logits.shape[1]
    if N == 0:
        out = points.new_zeros(P, C1 + 1)
        out[:, 0] = 1
        return out
    cov = covariance(gs.scales, gs.rotations)  # [N, 3, 3]
    prec = torch.linalg.inv(cov)
    d = points[:, None, :] - gs.means[None]  # [P, N, 3]
    m2 = torch.einsum("pni,nij,pnj->pn", d, prec, d)
    inside = m2 <= radius_sigma**2
    g = torch.exp(-0.5 * m2) * inside  # alpha(x; G_i), zero outside the radius
    alpha = 1 - torch.prod(1 - g * gs.opacities[None], dim=1)  # [P]
    norm = (2 * math.pi) ** 1.5 * torch.sqrt(torch.linalg.det(cov))  # [N]
    pdf = g / norm[None]  # p(x | G_i)
    probs = torch.softmax(gs.sem_logits, dim=-1)  # [N, C-1]
    num = pdf @ probs  # [P, C-1]
    den = pdf.sum(1, keepdim=True)
    e = torch.where(den > 0, num / den.clamp_min(1e-30), torch.zeros_like(num))
    return torch.cat([(1 - alpha)[:, None], alpha[:, None] * e], dim=1)


def voxel_fusion_reference(
    gs: GaussianSet,
    confidence: Tensor,  # [N]
    voxel_size_m: float = 0.12,
    temperature: float = 0.2,
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[GaussianSet, Tensor]:
    """CAVF (paper eqs. 16-17), one voxel at a time.

    Groups by ``floor((mean - origin) / voxel)``; weights ``softmax(C / T)`` within each voxel;
    every attribute and the features are the weighted sum. Quaternions are first flipped into the
    hemisphere of the group's most confident member, and the sum is normalised.

    Returns:
        The fused set ``[M]`` ordered by voxel key (lexicographic ``(kx, ky, kz)``) and the keys
        ``[M, 3] int64``.
    """
    origin = torch.tensor(origin_m, dtype=gs.dtype, device=gs.device)
    keys = torch.floor((gs.means - origin) / voxel_size_m).to(torch.int64)
    if len(gs) == 0:
        return gs, keys
    uniq = torch.unique(keys, dim=0)
    rows = {name: [] for name in ("means", "scales", "rotations", "opacities", "sem_logits", "features")}
    for key in uniq:
        members = (keys == key).all(-1).nonzero().squeeze(1)
        w = torch.softmax(confidence[members] / temperature, dim=0)
        ref = members[torch.argmax(confidence[members])]
        q = gs.rotations[members]
        sign = torch.where((q * gs.rotations[ref]).sum(-1) < 0, -1.0, 1.0).to(q.dtype)
        rows["means"].append((w[:, None] * gs.means[members]).sum(0))
        rows["scales"].append((w[:, None] * gs.scales[members]).sum(0))
        rows["rotations"].append(normalize_quat((w[:, None] * sign[:, None] * q).sum(0)))
        rows["opacities"].append((w * gs.opacities[members]).sum(0))
        rows["sem_logits"].append((w[:, None] * gs.sem_logits[members]).sum(0))
        if gs.features is not None:
            rows["features"].append((w[:, None] * gs.features[members]).sum(0))
    fused = GaussianSet(
        **{k: torch.stack(v) for k, v in rows.items() if k != "features"},
        features=torch.stack(rows["features"]) if gs.features is not None else None,
    )
    return fused, uniq
