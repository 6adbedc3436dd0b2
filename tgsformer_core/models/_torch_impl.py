"""Reference implementations of the network's fast paths (for tests, never for speed).

Each function here is the previous, straightforward code of an op that ``encoder_block.py`` /
``temporal.py`` now computes faster (the implementation of commit a51de83, kept verbatim where
possible), so the tests can check that the rewrite computes the same thing, forward and
backward, on random inputs with fixed seeds. The shipped model's outputs must not change beyond
float round-off: the golden bag (``tests/test_ros_golden.py``) pins them end to end.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def deformable_sample_reference(
    feats: list[Tensor],  # per level [1, E, h_l, w_l]
    grid: Tensor,  # [N, P, 2] normalised image coordinates (x, y) in [-1, 1], align_corners=False
    weights: Tensor,  # [N, G, L, P] softmax weights over levels x points, per channel group
) -> Tensor:  # [N, E]
    """Per-level ``F.grid_sample`` (bilinear, zero padding), weighted and summed over levels and
    points, one weight per channel group (the a51de83 ``DeformableAggregation.forward`` loop)."""
    N, G, L, P = weights.shape
    E = feats[0].shape[1]
    w = weights.permute(2, 1, 0, 3)  # [L, G, N, P]
    agg = grid.new_zeros(G, E // G, N)
    for lvl, f in enumerate(feats):
        s = F.grid_sample(f, grid[None].to(f.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)[0]  # [E, N, P]
        agg = agg + (s.to(w.dtype).view(G, E // G, N, P) * w[lvl][:, None]).sum(-1)  # (a51de83: view(G, -1, ...), undefined for N = 0)
    return agg.permute(2, 0, 1).reshape(N, E)


def attention_reference(Q: Tensor, K: Tensor, V: Tensor, n_heads: int, max_attention_pairs: int = 2**24) -> Tensor:
    """``Q: [Nq, E]``, ``K, V: [Ns, E]`` -> ``[Nq, E]`` multi-head softmax attention through
    ``F.scaled_dot_product_attention`` on ``[1, h, n, d]`` views, queries chunked (a51de83)."""
    Nq, E = Q.shape
    Ns = K.shape[0]
    h, d = n_heads, E // n_heads
    Kh = K.reshape(Ns, h, d).transpose(0, 1)[None]
    Vh = V.reshape(Ns, h, d).transpose(0, 1)[None]
    chunk = max(1, max_attention_pairs // max(Ns, 1))
    outs = []
    for a in range(0, Nq, chunk):
        Qh = Q[a : a + chunk].reshape(-1, h, d).transpose(0, 1)[None]
        outs.append(F.scaled_dot_product_attention(Qh, Kh, Vh)[0].transpose(0, 1).reshape(-1, E))
    return torch.cat(outs, 0) if outs else Q.new_zeros(0, E)
