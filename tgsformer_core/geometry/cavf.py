"""Confidence-aware Voxel Fusion, CAVF (TGSFormer section 3.3, eqs. 16-17).

Every primitive is assigned to the world-anchored voxel ``floor((mean - origin) / voxel_size_m)``
(a grouping step only: no gradient flows through the key). Within each voxel the members are
weighted by ``softmax(C_i / T)`` and every attribute (means, scales, opacities, semantic logits,
features) becomes the weighted sum. Quaternions ``q`` and ``-q`` are the same rotation, so before
summing, each member is flipped into the hemisphere of the group's most confident member; the sum
is normalised. ``_torch_impl.voxel_fusion_reference`` is the loop-per-voxel ground truth.

Because keys are anchored to the world (not to the input), a fused set fused again is unchanged:
each voxel then holds a single member whose weight is exactly 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat
from tgsformer_core.geometry.voxel_decisions import active_probe

KEY_BITS = 21
"""Bits per axis of a packed voxel key; keys must lie in ``[-2**20, 2**20)`` per axis."""

_KEY_OFFSET = 1 << (KEY_BITS - 1)
_KEY_MASK = (1 << KEY_BITS) - 1


def voxel_keys(
    means: Tensor,  # [N, 3] metres (world, or the camera frame for the GSE's sparse voxels)
    voxel_size_m: float,
    origin_m: Sequence[float] = (0.0, 0.0, 0.0),
    site: str = "cavf",
) -> Tensor:
    """``[N, 3] int64`` voxel keys ``floor((means - origin) / voxel_size_m)``.

    ``site`` names the caller for an active :class:`~tgsformer_core.geometry.voxel_decisions.DecisionProbe`
    (the golden check's record of decisions within float rounding of a voxel face)."""
    origin = torch.as_tensor(origin_m, dtype=means.dtype, device=means.device)
    rel = means.detach() - origin
    keys = torch.floor(rel / voxel_size_m).to(torch.int64)
    probe = active_probe()
    return keys if probe is None else probe.observe(rel, voxel_size_m, keys, site)


def keys_in_packing_range(keys: Tensor) -> bool:
    """True when every ``keys: [N, 3] int64`` fits :func:`pack_keys` (``|k| <= 2**20`` roughly)."""
    if keys.numel() == 0:
        return True
    return bool(((keys >= -_KEY_OFFSET) & (keys < _KEY_OFFSET)).all())


def pack_keys(keys: Tensor) -> Tensor:  # [N, 3] int64 -> [N] int64
    """One int64 per key whose order is the lexicographic ``(kx, ky, kz)`` order.

    Raises:
        ValueError: a key lies outside ``[-2**20, 2**20)`` (more than ~125 km at 0.12 m voxels).
    """
    if keys.dim() != 2 or keys.shape[1] != 3:
        raise InputError(f"keys: expected [N, 3], got {list(keys.shape)}")
    if not keys_in_packing_range(keys):
        lo, hi = int(keys.min()), int(keys.max())
        raise InputError(f"keys: expected every voxel index in [{-_KEY_OFFSET}, {_KEY_OFFSET}), got [{lo}, {hi}]")
    k = keys + _KEY_OFFSET
    return (k[:, 0] << (2 * KEY_BITS)) | (k[:, 1] << KEY_BITS) | k[:, 2]


def unpack_keys(packed: Tensor) -> Tensor:  # [N] int64 -> [N, 3] int64
    """Inverse of :func:`pack_keys`."""
    k = torch.stack([(packed >> (2 * KEY_BITS)) & _KEY_MASK, (packed >> KEY_BITS) & _KEY_MASK, packed & _KEY_MASK], dim=1)
    return k - _KEY_OFFSET


def _check_scalar(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{name}: expected a finite number > 0, got {value!r}")
    return v


def _check_origin(origin_m: Sequence[float]) -> tuple[float, float, float]:
    try:
        origin = tuple(float(v) for v in (origin_m.tolist() if hasattr(origin_m, "tolist") else origin_m))
    except (TypeError, ValueError):
        raise InputError(f"origin_m: expected 3 finite metres, got {origin_m!r}") from None
    if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
        raise InputError(f"origin_m: expected 3 finite metres, got {origin_m!r}")
    return origin  # type: ignore[return-value]


def voxel_fusion(
    gs: GaussianSet,  # N Gaussians
    confidence: Tensor,  # [N] per-primitive confidence (any real; paper: in [0, 1])
    voxel_size_m: float = 0.12,
    temperature: float = 0.2,
    origin_m: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[GaussianSet, Tensor]:
    """Merge every voxel's primitives into one, weighted by ``softmax(confidence / temperature)``.

    Vectorised equivalent of ``_torch_impl.voxel_fusion_reference``; differentiable w.r.t. every
    attribute of ``gs`` and ``confidence`` (not through the voxel assignment). CPU and CUDA.

    Args:
        gs: ``N`` Gaussians (means in world metres).
        confidence: ``[N]`` finite confidence, same dtype and device as ``gs``.
        voxel_size_m: voxel edge in metres (paper: 0.12).
        temperature: softmax temperature ``T`` (paper: 0.2).
        origin_m: world xyz of the corner of voxel ``(0, 0, 0)``.

    Returns:
        ``(fused, keys)``: ``fused`` holds ``M <= N`` Gaussians, one per occupied voxel, ordered by
        lexicographic voxel key (as ``torch.unique(dim=0)``); ``keys: [M, 3] int64``.

    Raises:
        ValueError: bad ``confidence`` shape / dtype / values, or non-positive size / temperature.
    """
    if not isinstance(gs, GaussianSet):
        raise TypeError(f"gs: expected a GaussianSet, got {type(gs).__name__}")
    voxel_size_m = _check_scalar("voxel_size_m", voxel_size_m)
    temperature = _check_scalar("temperature", temperature)
    origin = _check_origin(origin_m)
    n = len(gs)
    if not isinstance(confidence, Tensor):
        raise TypeError(f"confidence: expected a torch.Tensor, got {type(confidence).__name__}")
    if confidence.shape != (n,):
        raise InputError(f"confidence: expected shape [{n}] (one per Gaussian), got {list(confidence.shape)}")
    if not confidence.is_floating_point():
        raise InputError(f"confidence: expected a floating dtype, got {confidence.dtype}")
    if confidence.device != gs.device:
        raise InputError(f"confidence: on {confidence.device}, Gaussians on {gs.device}")
    if n and not bool(torch.isfinite(confidence).all()):
        raise InputError("confidence: contains NaN or Inf")

    keys = voxel_keys(gs.means, voxel_size_m, origin)  # [N, 3]
    if n == 0:
        return gs, keys
    confidence = confidence.to(gs.dtype)

    if keys_in_packing_range(keys):
        packed_uniq, inv = torch.unique(pack_keys(keys), sorted=True, return_inverse=True)
        uniq = unpack_keys(packed_uniq)
    else:  # very far from the origin: slower generic path, same ordering
        uniq, inv = torch.unique(keys, dim=0, sorted=True, return_inverse=True)
    m = uniq.shape[0]

    # Per-voxel softmax of C / T, shifted by the per-voxel max for stability. The shift is a
    # constant per voxel, so detaching it leaves the gradient of the softmax unchanged.
    c_det = confidence.detach()
    cmax = torch.full((m,), -math.inf, dtype=gs.dtype, device=gs.device)
    cmax = cmax.scatter_reduce(0, inv, c_det, reduce="amax", include_self=True)  # [M]
    e = torch.exp((confidence - cmax[inv]) / temperature)  # [N], the group max maps to exp(0)
    denom = torch.zeros(m, dtype=gs.dtype, device=gs.device).index_add(0, inv, e)
    w = e / denom[inv]  # [N], sums to 1 per voxel

    # Most confident member per voxel (first by index on ties, like torch.argmax).
    idx = torch.arange(n, device=gs.device)
    cand = torch.where(c_det == cmax[inv], idx, torch.full_like(idx, n))
    ref = torch.full((m,), n, dtype=torch.int64, device=gs.device).scatter_reduce(0, inv, cand, reduce="amin")
    q = gs.rotations
    dots = (q.detach() * q.detach()[ref][inv]).sum(-1)
    sign = torch.where(dots < 0, -1.0, 1.0).to(q.dtype)  # [N]

    def wsum(t: Tensor) -> Tensor:  # [N, K] -> [M, K]
        return torch.zeros(m, t.shape[1], dtype=t.dtype, device=t.device).index_add(0, inv, w[:, None] * t)

    fused = GaussianSet(
        means=wsum(gs.means),
        scales=wsum(gs.scales),
        rotations=normalize_quat(wsum(sign[:, None] * q)),
        # A convex combination of values in [0, 1] can exceed 1 by one rounding step.
        opacities=wsum(gs.opacities[:, None]).squeeze(1).clamp(0.0, 1.0),
        sem_logits=wsum(gs.sem_logits),
        features=None if gs.features is None else wsum(gs.features),
    )
    return fused, uniq


class VoxelFusion(nn.Module):
    """``nn.Module`` wrapper of :func:`voxel_fusion` (no parameters; training-free).

    Args:
        voxel_size_m: voxel edge in metres (paper: 0.12).
        temperature: softmax temperature over confidences (paper: 0.2).
        origin_m: world xyz of the corner of voxel ``(0, 0, 0)``.
    """

    def __init__(self, voxel_size_m: float = 0.12, temperature: float = 0.2, origin_m: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        super().__init__()
        self.voxel_size_m = _check_scalar("voxel_size_m", voxel_size_m)
        self.temperature = _check_scalar("temperature", temperature)
        self.origin_m = _check_origin(origin_m)

    def forward(self, gs: GaussianSet, confidence: Tensor) -> tuple[GaussianSet, Tensor]:  # confidence: [N]
        return voxel_fusion(gs, confidence, self.voxel_size_m, self.temperature, self.origin_m)

    def extra_repr(self) -> str:
        return f"voxel_size_m={self.voxel_size_m}, temperature={self.temperature}, origin_m={self.origin_m}"
