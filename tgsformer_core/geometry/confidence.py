"""Per-primitive confidence (TGSFormer section 3.3).

``C_i = (1 - min(H(softmax(c_i)) / H_max, 1)) ** p * a_i``: low semantic entropy and high opacity
mean a trusted primitive. The supplementary's ablation alternative replaces the power transform
by a sharp sigmoid ``sigmoid(-beta * (H - gamma))``.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from tgsformer_core.errors import InputError

ConfidenceTransform = Literal["power", "sharp_sigmoid"]


def semantic_entropy(sem_logits: Tensor) -> Tensor:
    """Shannon entropy (nats) of ``softmax(sem_logits)``. ``sem_logits: [N, C-1]`` -> ``[N]``."""
    logp = torch.log_softmax(sem_logits, dim=-1)
    return -(logp.exp() * logp).sum(-1)


def primitive_confidence(
    sem_logits: Tensor,  # [N, C-1]
    opacities: Tensor,  # [N] in [0, 1]
    p: float = 3.0,
    h_max: float = 3.0,
    transform: ConfidenceTransform = "power",
    beta: float = 10.0,
    gamma: float = 1.5,
) -> Tensor:
    """Confidence ``[N]`` in ``[0, 1]`` of each primitive; differentiable.

    Args:
        sem_logits: ``[N, C-1]`` semantic logits.
        opacities: ``[N]`` opacities in ``[0, 1]`` (geometric certainty).
        p: sharpness of the power transform (paper: 3).
        h_max: entropy (nats) mapped to zero semantic confidence (paper: 3).
        transform: ``"power"`` (paper) or ``"sharp_sigmoid"`` (supplementary ablation).
        beta, gamma: slope and centre (nats) of the sharp sigmoid (supplementary: 10, 1.5).
    """
    if sem_logits.dim() != 2:
        raise InputError(f"sem_logits: expected [N, C-1], got {list(sem_logits.shape)}")
    if opacities.shape != sem_logits.shape[:1]:
        raise InputError(f"opacities: expected [{sem_logits.shape[0]}], got {list(opacities.shape)}")
    if h_max <= 0:
        raise InputError(f"h_max: expected > 0, got {h_max}")
    if p <= 0:
        raise InputError(f"p: expected > 0, got {p}")
    H = semantic_entropy(sem_logits)
    if transform == "power":
        c_sem = (1.0 - torch.clamp(H / h_max, max=1.0)).pow(p)
    elif transform == "sharp_sigmoid":
        c_sem = torch.sigmoid(-beta * (H - gamma))
    else:
        raise InputError(f"transform: expected 'power' or 'sharp_sigmoid', got {transform!r}")
    return c_sem * opacities
