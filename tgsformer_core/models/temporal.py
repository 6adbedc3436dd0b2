"""Dual Temporal Encoder (DTE) with Confidence-aware Cross Attention (CCA), paper 3.3.

CCA (eq. 12-13): ``Q = (X_q + pe_q) W_q``, ``K = (X_s + pe_s) W_k``, ``V = X_s W_v``; with the
paper's ``'v+a'`` modulation ``V' = V * C_s`` (per source primitive, broadcast over channels)
and the concatenated heads ``* C_q`` before ``W_o``: ``CCA = (Concat(MHA(Q, K, V')) * C_q) W_o``.
Table 6a's alternatives: ``'q'`` scales the projected queries by ``C_q``, ``'a'`` only the
output, ``'v'`` only the values, ``'none'`` plain cross attention. ``pe`` is an MLP of the means
in the current camera frame (the paper is silent; GaussianFormer-style anchor encodings are
added to queries and keys). Attention runs through ``F.scaled_dot_product_attention``; queries
are chunked so that ``chunk x keys <= max_attention_pairs``.

A temporal encoder is the GSE block (sparse self-encoding, deformable image aggregation, FFN,
refinement) preceded by a residual + LayerNorm CCA. The DTE shares one temporal encoder between
the two streams, run on the *input* features of both (``Q_t^c = CCA(Q_t, Q^, C_t, C^)`` and
``Q^^c = CCA(Q^, Q_t, C^, C_t)``). Monocular mode (no or empty history) is one-stream
self-attention ``CCA(Q_t, Q_t, C_t, C_t)``. The two directions run as one pass over the
concatenated streams (``TemporalEncoder.forward_both_ways``: shared projections, two attentions,
one GSE block whose sparse self-encoding keeps the streams apart); the paper's two calls are
``DualTemporalEncoder.forward_streams_separately``, the reference it is tested against.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.models.config import (
    EncoderBlockConfig,
    LifterConfig,
    TemporalConfig,
)
from tgsformer_core.models.encoder_block import CameraContext, GaussianEncoderBlock

MODULATIONS = ("none", "q", "a", "v", "v+a")


class ConfidenceAwareCrossAttention(nn.Module):
    """Multi-head cross attention whose values / outputs are scaled by per-primitive confidence."""

    def __init__(self, embed_dim: int, n_heads: int, modulation: str = "v+a", max_attention_pairs: int = 2**24) -> None:
        super().__init__()
        if modulation not in MODULATIONS:
            raise InputError(f"modulation: expected one of {list(MODULATIONS)}, got {modulation!r}")
        if embed_dim % n_heads:
            raise InputError(f"n_heads: expected a divisor of embed_dim={embed_dim}, got {n_heads}")
        self.embed_dim, self.n_heads, self.modulation = embed_dim, n_heads, modulation
        self.max_attention_pairs = max_attention_pairs
        self.q = nn.Linear(embed_dim, embed_dim)
        self.k = nn.Linear(embed_dim, embed_dim)
        self.v = nn.Linear(embed_dim, embed_dim)
        self.o = nn.Linear(embed_dim, embed_dim)
        self.pos = nn.Sequential(nn.Linear(3, embed_dim), nn.ReLU(inplace=True), nn.Linear(embed_dim, embed_dim))

    def forward(
        self,
        query: Tensor,  # [Nq, E] query-stream embeddings
        source: Tensor,  # [Ns, E] key/value-stream embeddings
        c_query: Tensor,  # [Nq] confidence of the query primitives in [0, 1]
        c_source: Tensor,  # [Ns] confidence of the source primitives in [0, 1]
        xyz_query: Tensor,  # [Nq, 3] means, current camera frame (metres)
        xyz_source: Tensor,  # [Ns, 3] means, current camera frame (metres)
        pos_query: Tensor | None = None,  # [Nq, E] self.pos(xyz_query) when the caller has it
        pos_source: Tensor | None = None,  # [Ns, E] self.pos(xyz_source) when the caller has it
    ) -> Tensor:  # [Nq, E]
        """``pos_query`` / ``pos_source`` let the DTE encode each stream's means once for both
        directions (the same op on the same input: the same result)."""
        Nq, E = query.shape
        Ns = source.shape[0]
        if source.shape[1:] != (E,) or c_query.shape != (Nq,) or c_source.shape != (Ns,):
            raise InputError(
                f"CCA: expected source [Ns, {E}], c_query [{Nq}], c_source [Ns]; got {list(source.shape)}, {list(c_query.shape)}, {list(c_source.shape)}"
            )
        if Ns == 0:  # nothing to attend to: the aggregated output is zero
            return self.o(query.new_zeros(Nq, E))
        Q = self.q(query + (self.pos(xyz_query) if pos_query is None else pos_query))
        K = self.k(source + (self.pos(xyz_source) if pos_source is None else pos_source))
        Q, V = self._modulate_inputs(Q, self.v(source), c_query, c_source)
        return self.o(self._modulate_output(self._attend(Q, K, V), c_query))

    def _modulate_inputs(self, Q: Tensor, V: Tensor, c_query: Tensor, c_source: Tensor) -> tuple[Tensor, Tensor]:
        """Projected ``Q [Nq, E]`` / ``V [Ns, E]`` scaled as the modulation says (``c_* [N]``)."""
        if self.modulation == "q":
            Q = Q * c_query[:, None]
        if self.modulation in ("v", "v+a"):
            V = V * c_source[:, None]
        return Q, V

    def _modulate_output(self, out: Tensor, c_query: Tensor) -> Tensor:
        """Concatenated heads ``[Nq, E]`` scaled by ``c_query [Nq]`` for 'a' / 'v+a'."""
        return out * c_query[:, None] if self.modulation in ("a", "v+a") else out

    def _attend(
        self,
        Q: Tensor,  # [Nq, E] projected queries
        K: Tensor,  # [Ns, E] projected keys
        V: Tensor,  # [Ns, E] projected (modulated) values
    ) -> Tensor:  # [Nq, E] concatenated heads; zeros when Ns = 0
        """Multi-head scaled dot-product attention, queries chunked to ``max_attention_pairs``."""
        (Nq, E), Ns = Q.shape, K.shape[0]
        if Ns == 0:
            return Q.new_zeros(Nq, E)
        h, d = self.n_heads, E // self.n_heads
        Kh = K.reshape(Ns, h, d).transpose(0, 1)[None]  # [1, h, Ns, d]
        Vh = V.reshape(Ns, h, d).transpose(0, 1)[None]
        chunk = max(1, self.max_attention_pairs // Ns)
        outs = []
        for a in range(0, Nq, chunk):
            Qh = Q[a : a + chunk].reshape(-1, h, d).transpose(0, 1)[None]  # [1, h, n, d]
            outs.append(F.scaled_dot_product_attention(Qh, Kh, Vh)[0].transpose(0, 1).reshape(-1, E))
        return torch.cat(outs, 0) if outs else Q.new_zeros(0, E)

    def forward_both_ways(
        self,
        features: Tensor,  # [Na + Nb, E] embeddings of stream a (rows [:Na]) then stream b
        confidence: Tensor,  # [Na + Nb] confidence of each primitive in [0, 1]
        pos: Tensor,  # [Na + Nb, E] self.pos of the camera-frame means
        n_first: int,  # Na
    ) -> Tensor:  # [Na + Nb, E]
        """``cat([forward(a, b, ...), forward(b, a, ...)])`` of the dual stream in one pass: the
        projections, the modulations and ``W_o`` run once over both streams (the two calls apply
        the same weights to the same rows); only the two attentions stay separate. Equal to the
        two calls up to float summation order in the larger matrix products."""
        x = features + pos
        Q, V = self._modulate_inputs(self.q(x), self.v(features), confidence, confidence)
        K = self.k(x)
        a, b = slice(0, n_first), slice(n_first, None)
        out = torch.cat([self._attend(Q[a], K[b], V[b]), self._attend(Q[b], K[a], V[a])], 0)
        return self.o(self._modulate_output(out, confidence))


class TemporalEncoder(nn.Module):
    """CCA (residual + LayerNorm) followed by a GSE block."""

    def __init__(self, embed_dim: int, cfg: TemporalConfig, block: EncoderBlockConfig, lifter: LifterConfig, n_levels: int = 4) -> None:
        super().__init__()
        self.cca = ConfidenceAwareCrossAttention(embed_dim, cfg.n_heads, cfg.modulation, cfg.max_attention_pairs)
        self.norm = nn.LayerNorm(embed_dim)
        self.block = GaussianEncoderBlock(embed_dim, block, lifter, n_levels, use_image=cfg.image_aggregation)

    def forward(
        self,
        query: GaussianSet,  # Nq Gaussians with features
        source: GaussianSet,  # Ns Gaussians with features
        c_query: Tensor,  # [Nq]
        c_source: Tensor,  # [Ns]
        ctx: CameraContext,
        encoded: tuple[Tensor, Tensor, Tensor, Tensor] | None = None,
    ) -> GaussianSet:
        """``encoded``: ``(xyz_query, xyz_source, pos_query, pos_source)``, the camera-frame means
        ``[N, 3]`` of both sets and their CCA position encodings ``[N, E]`` (:meth:`encode`), when
        the caller computed them once for several calls; None computes them here."""
        if len(query) == 0:
            return query
        if encoded is None:
            xq, xs, pq, ps = ctx.to_cam(query.means), ctx.to_cam(source.means), None, None
        else:
            xq, xs, pq, ps = encoded
        f = query.features
        f = self.norm(f + self.cca(f, source.features, c_query, c_source, xq, xs, pq, ps))
        return self.block(query.replace(features=f), ctx, means_cam=xq)

    def forward_both_ways(
        self,
        local: GaussianSet,  # Na Gaussians with features
        history: GaussianSet,  # Nb Gaussians with features
        c_local: Tensor,  # [Na]
        c_history: Tensor,  # [Nb]
        ctx: CameraContext,
    ) -> tuple[GaussianSet, GaussianSet]:
        """``(self(local, history, ...), self(history, local, ...))`` as one pass over the
        concatenated streams: the CCA (:meth:`ConfidenceAwareCrossAttention.forward_both_ways`)
        and the GSE block (``segment_start`` keeps the streams apart in its sparse
        self-encoding; everything else works per Gaussian) each run once on ``Na + Nb`` rows
        instead of twice, which halves the number of small ops of the dual stream."""
        n = len(local)
        both = GaussianSet.cat([local, history])
        xyz = ctx.to_cam(both.means)
        f = both.features
        f = self.norm(f + self.cca.forward_both_ways(f, torch.cat([c_local, c_history]), self.cca.pos(xyz), n))
        out = self.block(both.replace(features=f), ctx, means_cam=xyz, segment_start=n)
        return out[:n], out[n:]

    def encode(self, gs: GaussianSet, ctx: CameraContext) -> tuple[Tensor, Tensor]:
        """``([N, 3] camera-frame means, [N, E] CCA position encoding)`` of ``gs``."""
        xyz = ctx.to_cam(gs.means)
        return xyz, self.cca.pos(xyz)


class DualTemporalEncoder(nn.Module):
    """Two weight-sharing temporal encoders: current -> history and history -> current."""

    def __init__(self, embed_dim: int, cfg: TemporalConfig, block: EncoderBlockConfig, lifter: LifterConfig, n_levels: int = 4) -> None:
        super().__init__()
        if cfg.mode == "none":
            raise InputError("TemporalConfig.mode: 'none' builds no DTE")
        self.cfg = cfg
        self.encoder = TemporalEncoder(embed_dim, cfg, block, lifter, n_levels)

    def confidence(self, gs: GaussianSet) -> Tensor:
        """``[N]`` CCA confidence of each primitive (paper eq. 11 with the configured transform)."""
        c = self.cfg
        return primitive_confidence(gs.sem_logits, gs.opacities, c.confidence_p, c.confidence_h_max, c.confidence_transform)

    def forward(self, local: GaussianSet, history: GaussianSet | None, ctx: CameraContext) -> tuple[GaussianSet, GaussianSet | None]:
        """Refine ``local`` (and ``history``); ``history`` None or empty -> monocular self-attention.

        Returns:
            ``(local', history')``; ``history'`` is None in monocular mode, and ``history``
            unchanged in ``mode='single'``.
        """
        c_l = self.confidence(local)
        if history is None or len(history) == 0:
            xl, pl = self.encoder.encode(local, ctx)
            return self.encoder(local, local, c_l, c_l, ctx, (xl, xl, pl, pl)), None
        c_h = self.confidence(history)
        if self.cfg.mode == "single":
            return self.encoder(local, history, c_l, c_h, ctx), history
        if len(local) == 0:  # the history stream attends to nothing (zero CCA output)
            return local, self.encoder(history, local, c_h, c_l, ctx)
        return self.encoder.forward_both_ways(local, history, c_l, c_h, ctx)

    def forward_streams_separately(self, local: GaussianSet, history: GaussianSet, ctx: CameraContext) -> tuple[GaussianSet, GaussianSet]:
        """Reference of the dual stream (non-empty ``history``, ``mode='dual'``): the two temporal
        encoder calls of the paper's equations, each with its own encodings (97b7449's path)."""
        c_l, c_h = self.confidence(local), self.confidence(history)
        return self.encoder(local, history, c_l, c_h, ctx), self.encoder(history, local, c_h, c_l, ctx)
