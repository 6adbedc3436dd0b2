"""Gaussian encoder (GSE) block, GaussianFormer style (paper 3.2; details from the prior art).

One block refines ``N`` Gaussians of one frame in four steps, each residual + LayerNorm:

1. **self-encoding**: a submanifold-style sparse 3D conv over the Gaussians voxelised in the
   *current camera frame* (edge ``sparse_voxel_m``). Pure PyTorch: voxel keys are packed into one
   int64 (``cavf.pack_keys``), sorted, and each occupied voxel gathers its 27 neighbours with
   ``searchsorted``; the output at voxel ``v`` is ``b + sum_o W_o f[v + o]`` (missing neighbours
   contribute 0), where ``f[v]`` is the mean embedding of the voxel's Gaussians. Every Gaussian
   receives its voxel's output. (GaussianFormer uses spconv's ``SubMConv3d`` the same way; this
   chooses the hash + gather form to stay CUDA-extension free. Camera-frame voxels keep the block
   exactly equivariant to the camera pose.)
2. **deformable image aggregation**: 7 fixed keypoints (centre and ``+- fixed_point_scale``
   scales along each Gaussian axis) plus ``n_learned_points`` learned ones (offsets in units of
   the scales, ``tanh``-bounded), rotated into the world, projected with ``K`` and
   ``T_cam_world`` onto each of the 4 feature levels, sampled bilinearly (``grid_sample``'s
   ``align_corners=False`` convention, zero padding; points behind the camera read zeros), and
   combined with softmax weights over levels x points predicted from the embedding, one softmax
   per channel group (``deformable_sample``; its previous layout is
   ``_torch_impl.deformable_sample_reference``).
3. **FFN** ``E -> ffn_ratio E -> E``.
4. **refinement** of the attributes (``refine.py``).

An anchor encoding (MLP of the camera-frame mean, log-scales, camera-frame quaternion, opacity
and class probabilities) is added to the embedding wherever attributes matter (steps 1, 2, 4),
as GaussianFormer adds its anchor embedding.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tgsformer_core.classes import N_OCCUPIED_CLASSES
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.cavf import keys_in_packing_range, pack_keys, unpack_keys, voxel_keys
from tgsformer_core.geometry.gaussians import (
    GaussianSet,
    quat_multiply,
    quat_to_rotmat,
    rotmat_to_quat,
)
from tgsformer_core.models.config import EncoderBlockConfig, LifterConfig
from tgsformer_core.models.refine import RefinementHead, apply_refinement

NEIGHBOUR_OFFSETS = torch.tensor(list(itertools.product((-1, 0, 1), repeat=3)), dtype=torch.int64)
"""``[27, 3]`` voxel offsets of the 3x3x3 neighbourhood (index 13 is the voxel itself)."""


@dataclass
class CameraContext:
    """The current frame seen by the encoder blocks (one batch item).

    Attributes:
        K: ``[3, 3]`` intrinsics of the ``image_hw`` image.
        T_world_cam: ``[4, 4]`` camera optical frame -> world.
        image_hw: rows, columns of the network input.
        feats: per level ``[1, E, h_l, w_l]`` image features (strides 4..32).
    """

    K: Tensor
    T_world_cam: Tensor
    image_hw: tuple[int, int]
    feats: list[Tensor]

    def __post_init__(self) -> None:
        if self.K.shape != (3, 3) or self.T_world_cam.shape != (4, 4):
            raise InputError(f"CameraContext: expected K [3, 3] and T_world_cam [4, 4], got {list(self.K.shape)} and {list(self.T_world_cam.shape)}")
        self.R_world_cam = self.T_world_cam[:3, :3]
        self.R_cam_world = self.R_world_cam.transpose(0, 1)
        self.t_cam_world = -self.R_cam_world @ self.T_world_cam[:3, 3]
        q = rotmat_to_quat(self.R_world_cam)
        self.q_cam_world = q * q.new_tensor([1.0, -1.0, -1.0, -1.0])  # conjugate

    def feats_channels_last(self) -> list[Tensor]:
        """Per level ``[h_l, w_l, E]`` contiguous copies of ``feats`` (batch item 0), made once per
        context: the native deformable sampler reads each pixel's E-vector contiguously."""
        if getattr(self, "_feats_hwc", None) is None:
            self._feats_hwc = [f[0].permute(1, 2, 0).contiguous() for f in self.feats]
        return self._feats_hwc

    def to_cam(self, points: Tensor) -> Tensor:
        """``points: [..., 3]`` world -> ``[..., 3]`` camera optical frame."""
        return points @ self.R_cam_world.transpose(0, 1) + self.t_cam_world

    def quat_to_cam(self, q: Tensor) -> Tensor:
        """``q: [N, 4]`` world wxyz -> ``[N, 4]`` camera-frame wxyz with ``w >= 0``."""
        qc = quat_multiply(self.q_cam_world.expand_as(q), q)
        return torch.where(qc[:, :1] < 0, -qc, qc)


class AnchorEncoder(nn.Module):
    """``[N, 3+3+4+1+11]`` camera-frame attributes -> ``[N, E]`` anchor encoding."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(11 + N_OCCUPIED_CLASSES, embed_dim), nn.ReLU(inplace=True), nn.Linear(embed_dim, embed_dim), nn.LayerNorm(embed_dim))

    def forward(self, gs: GaussianSet, ctx: CameraContext, means_cam: Tensor | None = None) -> Tensor:
        """``means_cam``: ``[N, 3]`` ``ctx.to_cam(gs.means)`` when the caller has it."""
        x = torch.cat(
            [ctx.to_cam(gs.means) if means_cam is None else means_cam, gs.scales.log(), ctx.quat_to_cam(gs.rotations), gs.opacities[:, None], gs.sem_logits.softmax(-1)],
            dim=-1,
        )
        return self.mlp(x)


DENSE_LOOKUP_MAX_CELLS = 1 << 22
"""Neighbour lookup uses a dense index volume over the keys' bounding box up to this many cells
(4M int32 = 16 MiB), else a sorted-key ``searchsorted``."""


def neighbour_table(keys: Tensor) -> Tensor:
    """``keys: [V, 3] int64`` unique voxel keys -> ``[V, 27] int64`` row of each neighbour or -1.

    Column ``o`` is the neighbour at ``NEIGHBOUR_OFFSETS[o]``. Brute-force reference:
    ``(keys[:, None, None] + OFFSETS[None, :, None] == keys[None, None]).all(-1)``.
    """
    V = keys.shape[0]
    if V == 0:
        return keys.new_zeros(0, 27)
    offsets = NEIGHBOUR_OFFSETS.to(keys.device)
    lo = keys.min(0).values - 1
    size = keys.max(0).values + 2 - lo  # box padded by one voxel: every neighbour is inside
    if int(size.prod()) <= DENSE_LOOKUP_MAX_CELLS:
        sy, sz = int(size[1]), int(size[2])
        flat = lambda k: ((k[..., 0] - lo[0]) * sy + (k[..., 1] - lo[1])) * sz + (k[..., 2] - lo[2])  # noqa: E731
        table = torch.full((int(size.prod()),), -1, dtype=torch.int64, device=keys.device)
        table[flat(keys)] = torch.arange(V, device=keys.device)
        return table.index_select(0, flat(keys[:, None, :] + offsets[None]).reshape(-1)).reshape(V, 27)  # 1-D index_select: ~3x a 2-D gather on CPU
    if not keys_in_packing_range(keys + 1) or not keys_in_packing_range(keys - 1):
        raise InputError("keys: voxel keys out of the packable range (|k| < 2**20 - 1)")
    packed = pack_keys(keys)
    order = torch.argsort(packed)
    sorted_packed = packed[order]
    nb = pack_keys((keys[:, None, :] + offsets[None]).reshape(-1, 3)).reshape(V, 27)
    pos = torch.searchsorted(sorted_packed, nb).clamp_max(V - 1)
    hit = sorted_packed[pos] == nb
    return torch.where(hit, order[pos], torch.full_like(pos, -1))


class SparseSelfEncoding(nn.Module):
    """Submanifold 3x3x3 sparse conv over Gaussians voxelised in the camera frame."""

    def __init__(self, embed_dim: int, voxel_m: float) -> None:
        super().__init__()
        self.voxel_m = voxel_m
        self.weight = nn.Parameter(torch.randn(27 * embed_dim, embed_dim) * (1.0 / (27 * embed_dim)) ** 0.5)
        self.bias = nn.Parameter(torch.zeros(embed_dim))

    def forward(
        self,
        x: Tensor,  # [N, E] embeddings (+ anchor encoding)
        means_cam: Tensor,  # [N, 3] camera-frame means, metres
        segment_start: int | None = None,
    ) -> Tensor:  # [N, E]
        """``segment_start``: rows ``[:s]`` and ``[s:]`` are two sets that never share a voxel or
        see each other as neighbours (the DTE's two streams in one call); the result equals two
        calls on the halves, up to float summation order in the one ``addmm``."""
        N, E = x.shape
        keys = voxel_keys(means_cam, self.voxel_m, site="gse_sparse")  # floor(means_cam / voxel_m)
        if segment_start is not None and 0 < segment_start < N:
            # shift the second set past the first along x with a gap of at least one empty voxel
            shift = torch.zeros_like(keys[0])
            shift[0] = keys[:, 0].max() - keys[:, 0].min() + 2
            keys = torch.cat([keys[:segment_start], keys[segment_start:] + shift])
        if keys_in_packing_range(keys):  # one int64 per key: a fast 1-D unique
            packed, inv = torch.unique(pack_keys(keys), return_inverse=True)
            uniq = unpack_keys(packed)
        else:
            uniq, inv = torch.unique(keys, dim=0, return_inverse=True)
        V = uniq.shape[0]
        count = torch.zeros(V, dtype=x.dtype, device=x.device).index_add_(0, inv, torch.ones_like(x[:, 0]))
        vox = torch.zeros(V, E, dtype=x.dtype, device=x.device).index_add(0, inv, x) / count[:, None]
        nbr = neighbour_table(uniq)  # [V, 27]
        padded = torch.cat([vox, vox.new_zeros(1, E)], 0)  # row V = missing neighbour
        rows = torch.where(nbr < 0, torch.full_like(nbr, V), nbr).reshape(-1)
        gathered = padded.index_select(0, rows).reshape(V, 27 * E)  # [V, 27 E]; 1-D index_select: ~5x the 2-D gather on CPU
        out = torch.addmm(self.bias, gathered, self.weight)
        return out[inv]


def _native_deformable_applies(feats: list[Tensor], grid: Tensor, weights: Tensor) -> bool:
    """The C sampler computes float32 on the CPU, at most 1,024 channels, and records no autograd graph."""
    tensors = [*feats, grid, weights]
    if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return False
    return all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors) and feats[0].shape[-3] <= 1024


def _deformable_sample_native(feats_hwc: list[Tensor], grid: Tensor, weights: Tensor) -> Tensor | None:
    """:func:`deformable_sample` through ``geometry/native/deformable_sample.c`` (None when unavailable).

    ``feats_hwc``: per level ``[h_l, w_l, E]`` contiguous float32."""
    from tgsformer_core.geometry.native import deformable_sample_kernel

    kernel = deformable_sample_kernel()
    if kernel is None:
        return None
    N, G, L, P = weights.shape
    E = feats_hwc[0].shape[2]
    grid_c, w_c = grid.contiguous(), weights.contiguous()
    ptrs = torch.tensor([f.data_ptr() for f in feats_hwc], dtype=torch.int64)
    hw = torch.tensor([[f.shape[0], f.shape[1]] for f in feats_hwc], dtype=torch.int64)
    out = torch.empty(N, E, dtype=torch.float32)
    kernel(N, P, L, G, E, ptrs.data_ptr(), hw.data_ptr(), grid_c.data_ptr(), w_c.data_ptr(), out.data_ptr())
    return out


def deformable_sample(
    feats: list[Tensor],  # per level [1, E, h_l, w_l]
    grid: Tensor,  # [N, P, 2] normalised (x, y), grid_sample's align_corners=False convention
    weights: Tensor,  # [N, G, L, P] weight of each level x point, per channel group
    feats_hwc: list[Tensor] | None = None,  # per level [h_l, w_l, E] contiguous copies of feats (for the C sampler)
    use_native: bool | None = None,
) -> Tensor:  # [N, E]
    """``out[n, g-th channel group] = sum_{l, p} weights[n, g, l, p] * bilinear(feats_l, grid[n, p])``.

    Where no gradient is needed (float32 CPU; ``use_native`` None) the C sampler of
    :mod:`tgsformer_core.geometry.native` computes it in one pass over the points, reading
    ``feats_hwc`` (made here when not given); ``use_native=False`` forces the torch path below
    (also the fallback when the kernel cannot be built).

    One ``F.grid_sample`` per level (bilinear, zero padding, ``align_corners=False``) with the
    points laid out ``[P, N]``, so the sampled ``[E, P, N]`` keeps the long ``N`` axis innermost
    and the weighting is a broadcast multiply and a sum over the middle ``P`` axis (vectorised
    over ``N``), not a reduction over an innermost axis of 9. Equals
    ``_torch_impl.deformable_sample_reference`` (``[E, N, P]`` layout) up to float summation order.
    """
    N, G, L, P = weights.shape
    if len(feats) != L or grid.shape != (N, P, 2):
        raise InputError(f"deformable_sample: expected {L} feature levels and grid [{N}, {P}, 2], got {len(feats)} and {list(grid.shape)}")
    E = feats[0].shape[1]
    if E % G:
        raise InputError(f"weights: expected a number of groups dividing E={E}, got {G}")
    if use_native is not False and feats[0].shape[0] == 1 and _native_deformable_applies(feats, grid, weights):
        hwc = feats_hwc if feats_hwc is not None else [f[0].permute(1, 2, 0).contiguous() for f in feats]
        out = _deformable_sample_native(hwc, grid, weights)
        if out is not None:
            return out
    grid_pn = grid.transpose(0, 1)[None]  # [1, P, N, 2]
    w = weights.permute(2, 1, 3, 0)[:, :, None]  # [L, G, 1, P, N]
    agg = None
    for lvl, f in enumerate(feats):
        s = F.grid_sample(f, grid_pn.to(f.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)[0]  # [E, P, N]
        t = (s.to(w.dtype).view(G, E // G, P, N) * w[lvl]).sum(2)  # [G, E/G, N]
        agg = t if agg is None else agg + t
    return agg.permute(2, 0, 1).reshape(N, E)


class DeformableAggregation(nn.Module):
    """Keypoint sampling of the multi-level image features (GaussianFormer's DeformableFeatureAggregation)."""

    def __init__(self, embed_dim: int, cfg: EncoderBlockConfig, n_levels: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_levels = n_levels
        s = cfg.fixed_point_scale
        fixed = [[0.0, 0.0, 0.0]] + [[s * sign * (i == a) for i in range(3)] for a in range(3) for sign in (1, -1)]
        self.register_buffer("fixed_offsets", torch.tensor(fixed), persistent=False)  # [7, 3] in scale units
        self.n_points = 7 + cfg.n_learned_points
        self.learned = nn.Linear(embed_dim, 3 * cfg.n_learned_points) if cfg.n_learned_points else None
        self.groups = cfg.n_weight_groups
        self.weights = nn.Linear(embed_dim, self.groups * n_levels * self.n_points)
        self.out = nn.Linear(embed_dim, embed_dim)
        if self.learned is not None:
            nn.init.zeros_(self.learned.weight)
            nn.init.uniform_(self.learned.bias, -1.0, 1.0)  # spread initial learned points

    def keypoints(self, x: Tensor, gs: GaussianSet) -> Tensor:
        """``x: [N, E]`` -> ``[N, P, 3]`` world keypoints."""
        N = len(gs)
        off = self.fixed_offsets.to(gs.dtype).expand(N, -1, -1)
        if self.learned is not None:
            lo = self.cfg.learned_offset_max * torch.tanh(self.learned(x)).reshape(N, -1, 3)
            off = torch.cat([off, lo], 1)
        R = quat_to_rotmat(gs.rotations)  # [N, 3, 3] Gaussian axes -> world
        return gs.means[:, None] + (off * gs.scales[:, None]) @ R.transpose(-1, -2)

    def forward(self, x: Tensor, gs: GaussianSet, ctx: CameraContext) -> Tensor:  # x: [N, E] -> [N, E]
        N, E = x.shape
        H, W = ctx.image_hw
        if len(ctx.feats) != self.n_levels:
            raise InputError(f"ctx.feats: expected {self.n_levels} feature levels, got {len(ctx.feats)}")
        kp = ctx.to_cam(self.keypoints(x, gs))  # [N, P, 3]
        z = kp[..., 2]
        front = z > 1e-3
        uvw = kp @ ctx.K.to(kp.dtype).transpose(0, 1)
        uv = uvw[..., :2] / torch.where(front, z, torch.ones_like(z))[..., None]
        grid = torch.stack([(uv[..., 0] + 0.5) / W * 2 - 1, (uv[..., 1] + 0.5) / H * 2 - 1], -1)
        grid = torch.where(front[..., None], grid, torch.full_like(grid, -2.0))  # behind: outside -> 0
        w = self.weights(x).reshape(N, self.groups, -1).softmax(-1).reshape(N, self.groups, self.n_levels, self.n_points)
        hwc = ctx.feats_channels_last() if _native_deformable_applies(ctx.feats, grid, w) else None
        return self.out(deformable_sample(ctx.feats, grid, w, hwc))


class FFN(nn.Module):
    """``E -> ratio E -> E`` with ReLU and dropout."""

    def __init__(self, embed_dim: int, ratio: int, dropout: float) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(embed_dim, ratio * embed_dim), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ratio * embed_dim, embed_dim), nn.Dropout(dropout)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class GaussianEncoderBlock(nn.Module):
    """One GSE block: ``GaussianSet (features = embeddings) -> GaussianSet`` (see module docstring)."""

    def __init__(self, embed_dim: int, cfg: EncoderBlockConfig, lifter: LifterConfig, n_levels: int = 4, use_image: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.scale_bounds = (lifter.scale_min_m, lifter.scale_max_m)
        self.anchor = AnchorEncoder(embed_dim)
        self.self_enc = SparseSelfEncoding(embed_dim, cfg.sparse_voxel_m)
        self.norm_self = nn.LayerNorm(embed_dim)
        self.use_image = use_image
        if use_image:
            self.deform = DeformableAggregation(embed_dim, cfg, n_levels)
            self.norm_deform = nn.LayerNorm(embed_dim)
        self.ffn = FFN(embed_dim, cfg.ffn_ratio, cfg.dropout)
        self.norm_ffn = nn.LayerNorm(embed_dim)
        self.refine = RefinementHead(embed_dim)

    def forward(self, gs: GaussianSet, ctx: CameraContext, means_cam: Tensor | None = None, segment_start: int | None = None) -> GaussianSet:
        """``means_cam``: ``[N, 3]`` ``ctx.to_cam(gs.means)`` when the caller has it (computed
        once per block either way: the anchor encoding and the sparse self-encoding share it).
        ``segment_start``: ``gs[:s]`` and ``gs[s:]`` are refined as two independent sets (every
        step but the sparse self-encoding works per Gaussian; that one keeps them apart)."""
        if gs.features is None:
            raise InputError("gs.features: expected [N, E] embeddings, got None")
        if len(gs) == 0:
            return gs
        f = gs.features
        if means_cam is None:
            means_cam = ctx.to_cam(gs.means)
        pos = self.anchor(gs, ctx, means_cam)
        f = self.norm_self(f + self.self_enc(f + pos, means_cam, segment_start))
        if self.use_image:
            f = self.norm_deform(f + self.deform(f + pos, gs, ctx))
        f = self.norm_ffn(f + self.ffn(f))
        delta = self.refine(f + pos)
        return apply_refinement(gs, delta, ctx.R_world_cam, f, *self.scale_bounds, self.cfg.max_mean_delta_m)
