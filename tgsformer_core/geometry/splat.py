"""Fast decoupled Gaussian-to-voxel splatting (TGSFormer eqs. 2-5, after SplatSSC).

For a query point ``x`` and the Gaussians ``i`` whose Mahalanobis distance to ``x`` is at most
``radius_sigma`` (the neighbourhood ``N(x)``)::

    alpha(x) = 1 - prod_i (1 - a_i g_i(x)),          g_i(x) = exp(-m_i(x)^2 / 2)
    e(x)     = sum_i p_i(x) softmax(c_i) / sum_i p_i(x),  p_i(x) = g_i(x) / ((2 pi)^1.5 |Sigma_i|^0.5)
    out(x)   = [1 - alpha(x), alpha(x) * e(x)]       # [C = 12], sums to 1

Rows with no Gaussian in range are ``[1, 0, ..., 0]``. The brute-force ground truth is
:func:`tgsformer_core.geometry._torch_impl.splat_reference`; the functions here agree with it up to the
clamp below and float rounding.

How the grid path (:func:`splat_to_grid`) avoids the all-pairs cost. With ``d = x - mu`` the
squared Mahalanobis distance splits into three parabolas, one per world axis::

    m^2 = dx^2 / Sigma_xx + q_y (dy - y_c(dx))^2 + Lambda_zz (dz - z_c(dx, dy))^2

(``q_y = 1 / var(y | x)``, ``y_c`` and ``z_c`` linear in the offsets, ``Lambda = Sigma^-1``), so

1. per Gaussian, the rows ``ix`` of its tight box (world half-extent
   ``radius_sigma * sqrt(Sigma_xx)``; the box's voxel count bounds the chunk sizes);
2. per row, the interval of ``iy`` inside the ellipse (the first two terms ``<= r^2``);
3. per column ``(ix, iy)``, the run of ``iz`` inside the ellipsoid,

are solved in closed form, widened by a float slack of ``1e-3`` voxel. Only voxels in range
(plus that thin shell, zeroed by the exact ``m^2 <= r^2`` test) become (Gaussian, voxel) pairs;
they are enumerated with ``repeat_interleave`` + ``arange`` offsets, evaluated with a few
flops each (``m^2 = base + Lambda_zz t^2``) and accumulated with ``index_add_`` on flat voxel
indices: ``sum log1p(-a g)`` (empty probability = its ``exp``) and ``sum p softmax(c)`` (whose
row sum is ``sum p``, as softmax rows sum to 1). All terms come from ``Sigma`` and
``inverse(Sigma)`` exactly as in the reference, so gradients agree too (also w.r.t. the
quaternion's norm). Gaussians are visited in grid-block order for memory locality.

``a g`` is clamped to ``<= 1 - AG_CLAMP_EPS`` before ``log1p`` so a fully opaque Gaussian whose
centre sits on a voxel centre gives a finite log. Consequence: where a factor ``1 - a g`` would
be below ``1e-6`` the empty probability differs from the reference by at most ``AG_CLAMP_EPS``
(absolute), and such saturated pairs pass no gradient to ``a`` and ``g``.

Memory: Gaussians are processed in chunks whose box voxel count (an upper bound on their
pairs) is at most ``max_pairs_per_chunk``; the z-runs of a chunk are split again by the same
budget, so only a single z-run (at most ``Z`` voxels) can exceed it. Without autograd each
chunk's temporaries (~100 bytes per pair) are freed before the next one; with autograd the
graph keeps O(in-radius pairs) tensors alive. No checkpointing: the exact enumeration already
keeps that number minimal, and recomputation would cost a second forward in backward.

:func:`splat_gaussians` handles arbitrary query points by hashing them into uniform cells and
pairing each Gaussian with the points of the cells its box overlaps.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from tgsformer_core.errors import InputError
from tgsformer_core.geometry.gaussians import GaussianSet, covariance
from tgsformer_core.geometry.grid import VoxelGrid

AG_CLAMP_EPS = 1e-6
"""``a * g`` is clamped to ``1 - AG_CLAMP_EPS`` before ``log1p(-a g)``."""

DEFAULT_MAX_PAIRS_PER_CHUNK = 2**22
"""Default bound on the (Gaussian, voxel) pairs evaluated at once (a few hundred MiB at most)."""

_SLACK_VOXELS = 1e-3
"""Index intervals are widened by this many voxels against float rounding (exact test follows)."""


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _check_radius(radius_sigma: float) -> float:
    r = float(radius_sigma)
    if not (math.isfinite(r) and r > 0):
        raise InputError(f"radius_sigma: expected a finite value > 0, got {radius_sigma!r}")
    return r


def _check_budget(max_pairs_per_chunk: int) -> int:
    if isinstance(max_pairs_per_chunk, bool) or not isinstance(max_pairs_per_chunk, numbers.Integral) or max_pairs_per_chunk < 1:
        raise InputError(f"max_pairs_per_chunk: expected an int >= 1, got {max_pairs_per_chunk!r}")
    return int(max_pairs_per_chunk)


def _check_gaussians(gs: GaussianSet) -> None:
    if not isinstance(gs, GaussianSet):
        raise TypeError(f"gs: expected a GaussianSet, got {type(gs).__name__}")


def _check_points(points: Tensor, gs: GaussianSet) -> None:
    if not isinstance(points, Tensor):
        raise TypeError(f"points: expected a torch.Tensor [P, 3], got {type(points).__name__}")
    if points.dim() != 2 or points.shape[1] != 3:
        raise InputError(f"points: expected shape [P, 3], got {list(points.shape)}")
    if not points.is_floating_point():
        raise InputError(f"points: expected a floating dtype, got {points.dtype}")
    if points.dtype != gs.dtype or points.device != gs.device:
        raise InputError(f"points: expected dtype {gs.dtype} on {gs.device} like the Gaussians, got {points.dtype} on {points.device}")
    if points.numel() and not bool(torch.isfinite(points).all()):
        raise InputError("points: expected finite world coordinates, got NaN or Inf")


# --------------------------------------------------------------------------------------------
# shared steps
# --------------------------------------------------------------------------------------------
@dataclass
class _GaussianTerms:
    """Per-Gaussian quantities of eqs. 2-4 (differentiable functions of the GaussianSet).

    ``sweep`` columns (``Sigma`` covariance, ``Lambda = Sigma^-1``), used to walk x -> y -> z:
    ``0`` ``1 / Sigma_xx``; ``1`` ``Sigma_xy / Sigma_xx`` (y of the 2-D ellipse's centre line per
    metre of dx); ``2`` ``Sigma_xx / det(Sigma[:2, :2])`` (its curvature in dy); ``3`` and ``4``
    the z vertex's slope in dx (at the y centre line) and in dy; ``5`` ``Lambda_zz``.
    """

    means: Tensor  # [N, 3] world metres
    prec: Tensor  # [N, 3, 3] Lambda = Sigma^-1, 1/m^2
    sweep: Tensor  # [N, 6] see above
    extent: Tensor  # [N, 3] radius_sigma * sqrt(Sigma_kk): world half-extents, metres (detached)
    opacities: Tensor  # [N] a, in [0, 1]
    inv_norm: Tensor  # [N] 1 / ((2 pi)^1.5 |Sigma|^0.5), 1/m^3
    probs: Tensor  # [N, C-1] softmax(c)

    def take(self, idx: Tensor) -> _GaussianTerms:
        """Subset ``idx: [K] int64``."""
        return _GaussianTerms(*(getattr(self, f.name).index_select(0, idx) for f in fields(self)))


def _gaussian_terms(gs: GaussianSet, radius_sigma: float, cov: Tensor | None = None) -> _GaussianTerms:
    """Covariance-derived terms, from ``Sigma`` exactly as the reference computes it
    (``cov: [N, 3, 3]`` when the caller already has it)."""
    cov = covariance(gs.scales, gs.rotations) if cov is None else cov  # [N, 3, 3]
    prec = torch.linalg.inv(cov)
    sxx, sxy, syy = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    y_slope = sxy / sxx
    pzz = prec[:, 2, 2]
    z_slope_y = -prec[:, 1, 2] / pzz
    z_slope_x = -prec[:, 0, 2] / pzz + z_slope_y * y_slope
    sweep = torch.stack([1 / sxx, y_slope, sxx / (sxx * syy - sxy * sxy), z_slope_x, z_slope_y, pzz], dim=-1)
    with torch.no_grad():
        extent = radius_sigma * torch.diagonal(cov, dim1=-2, dim2=-1).clamp_min(0).sqrt()
    inv_norm = 1.0 / ((2 * math.pi) ** 1.5 * torch.sqrt(torch.linalg.det(cov)))
    return _GaussianTerms(gs.means, prec, sweep, extent, gs.opacities, inv_norm, torch.softmax(gs.sem_logits, dim=-1))


def _budget_chunks(counts: Tensor, budget: int) -> list[tuple[int, int]]:
    """Consecutive ``[start, end)`` ranges of items whose ``counts`` (``[K] int64``) sum to at most
    ``budget`` (an item larger than the budget gets a range of its own)."""
    n = int(counts.numel())
    if n == 0:
        return []
    cum = torch.cumsum(counts, 0).cpu()
    if int(cum[-1]) <= budget:
        return [(0, n)]
    chunks, start, done = [], 0, 0
    while start < n:
        end = max(int(torch.searchsorted(cum, done + budget, right=True)), start + 1)
        chunks.append((start, end))
        done = int(cum[end - 1])
        start = end
    return chunks


def _pair_offsets(counts: Tensor) -> tuple[Tensor, Tensor]:
    """Enumerate the members of items that have ``counts: [K] int64`` members each.

    Returns ``item: [Q] int64`` (owner of each member) and ``local: [Q] int64`` (``0..count-1``),
    ``Q = sum(counts)``.
    """
    total = int(counts.sum())
    item = torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts, output_size=total)
    starts = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=counts.device) - starts.index_select(0, item)
    return item, local


class _Accumulators:
    """Per-target running sums ``log_empty [T] = sum log1p(-a g)`` and ``num [T, C-1] = sum p softmax(c)``.

    ``num`` is kept transposed, ``[C-1, T]``, and filled one class at a time with 1-D
    ``index_add_``: on CPU that is ~4x faster than one ``scatter_add_`` of ``[Q, C-1]`` rows (and
    materialises no ``[Q, C-1]`` temporaries); it sums the same products, equal to the row-wise
    scatter up to float round-off (tests/test_fast_paths.py).
    """

    def __init__(self, n_targets: int, n_logits: int, like: Tensor) -> None:
        self.log_empty = like.new_zeros(n_targets)
        self.num_t = like.new_zeros(n_logits, n_targets)

    def add(
        self,
        target: Tensor,  # [Q] int64 flat target (voxel / point) index
        m2: Tensor,  # [Q] squared Mahalanobis distance of the pair
        opacity: Tensor,  # [Q] a of the pair's Gaussian
        inv_norm: Tensor,  # [Q] 1 / ((2 pi)^1.5 |Sigma|^0.5) of the pair's Gaussian, 1/m^3
        probs_t: Tensor,  # [C-1, K] softmax(c) of the chunk's Gaussians, transposed
        gauss: Tensor,  # [Q] int64 the pair's Gaussian (column of probs_t)
        radius_sigma: float,
    ) -> None:
        g = torch.exp(-0.5 * m2) * (m2 <= radius_sigma**2)  # eq. 4 kernel, zero outside the radius
        ag = (opacity * g).clamp(max=1.0 - AG_CLAMP_EPS)
        self.log_empty.index_add_(0, target, torch.log1p(-ag))
        p = g * inv_norm  # [Q] p(x | G)
        for c in range(self.num_t.shape[0]):  # p(x | G) softmax(c)_c, one class at a time
            self.num_t[c].index_add_(0, target, p * probs_t[c].index_select(0, gauss))

    def probabilities(self) -> Tensor:
        """``[T, C]``: ``[1 - alpha, alpha * e]`` (``[1, 0, ...]`` where nothing was added)."""
        empty = torch.exp(self.log_empty)[:, None]
        num = self.num_t.t()
        den = num.sum(-1, keepdim=True)  # sum_i p_i (softmax rows sum to 1)
        scale = torch.where(den > 0, (1 - empty) / den.clamp_min(1e-30), torch.zeros_like(den))
        return torch.cat([empty, num * scale], dim=1)


# --------------------------------------------------------------------------------------------
# regular grids
# --------------------------------------------------------------------------------------------
def _grid_boxes(terms: _GaussianTerms, grid: VoxelGrid) -> Tensor:
    """``[N] int64`` voxels in each Gaussian's tight index box (centres within the world extents),
    clipped to the grid: the chunking bound on its pairs."""
    with torch.no_grad():
        o = grid.origin(terms.means.device, terms.means.dtype)
        v = grid.voxel_size_m
        m = terms.means.detach()
        lo = torch.ceil((m - terms.extent - o) / v - 0.5 - _SLACK_VOXELS).clamp_min(0)
        hi = torch.minimum(
            torch.floor((m + terms.extent - o) / v - 0.5 + _SLACK_VOXELS),
            torch.tensor(grid.dims, device=m.device, dtype=m.dtype) - 1,
        )
        return (hi - lo + 1).clamp_min(0).prod(-1).to(torch.int64)


def _spatial_order(means: Tensor, idx: Tensor, grid: VoxelGrid, block_voxels: int = 8) -> Tensor:
    """``idx: [K] int64`` Gaussians reordered by the grid block (``block_voxels``^3) of their mean,
    so that consecutive Gaussians scatter into nearby memory (about 20% faster on big grids)."""
    with torch.no_grad():
        nb = torch.tensor([d // block_voxels + 3 for d in grid.dims], device=idx.device)  # + a rim of 1 block
        block = grid.world_to_index(means.detach().index_select(0, idx)) // block_voxels + 1
        block = torch.minimum(block.clamp_min(0), nb - 1)  # means far outside share the rim blocks
        key = (block[:, 0] * nb[1] + block[:, 1]) * nb[2] + block[:, 2]
        return idx.index_select(0, torch.argsort(key))


def _axis_interval(
    base: Tensor,  # [K] squared distance at the vertex
    quad: Tensor,  # [K] curvature along the axis, 1/m^2
    vertex: Tensor,  # [K] world coordinate (metres) of the parabola's minimum along the axis
    origin_m: float,
    voxel_m: float,
    n: int,
    r2: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """Voxels ``i`` along one grid axis with ``base + quad * (c_i - vertex)^2 <= r2``, where
    ``c_i = origin + voxel * (i + 0.5)``: an interval, widened by ``_SLACK_VOXELS``.

    Returns ``first: [K] int64``, ``count: [K] int64`` and ``t0: [K]`` ``c_first - vertex``
    (metres, differentiable); member ``k`` sits at ``t = voxel * k + t0``.
    """
    with torch.no_grad():
        half = torch.sqrt((r2 - base).clamp_min(0) / quad)
        lo = torch.ceil((vertex - half - origin_m) / voxel_m - 0.5 - _SLACK_VOXELS).clamp(0, n - 1)
        hi = torch.floor((vertex + half - origin_m) / voxel_m - 0.5 + _SLACK_VOXELS).clamp_max(n - 1)
        count = torch.where(base <= r2, (hi - lo + 1).clamp_min(0), torch.zeros_like(hi)).to(torch.int64)
        first = lo.to(torch.int64)
    t0 = origin_m + voxel_m * (first.to(vertex.dtype) + 0.5) - vertex
    return first, count, t0


@dataclass
class _Columns:
    """In-range z runs: one per (Gaussian, ix, iy) column that meets the ellipsoid."""

    flat0: Tensor  # [L] int64 flat index of the run's first voxel
    count: Tensor  # [L] int64 voxels in the run (consecutive flat indices)
    gauss: Tensor  # [L] int64 the column's Gaussian (index into the chunk's terms)
    table: Tensor  # [L, 5]: t0 (metres, first centre z - vertex z), base, Lambda_zz, a, 1/norm

    def take(self, a: int, b: int) -> _Columns:
        return _Columns(self.flat0[a:b], self.count[a:b], self.gauss[a:b], self.table[a:b])


def _grid_columns(terms: _GaussianTerms, grid: VoxelGrid, r2: float) -> _Columns:
    """Sweep each Gaussian's ellipsoid along x, then y, then z (a parabola at each step):
    ``m^2 = dx^2 / Sigma_xx + q_y (dy - y_c(dx))^2 + Lambda_zz (dz - z_c(dx, dy))^2``."""
    X, Y, Z = grid.dims
    v = grid.voxel_size_m
    (ox, oy, oz), m = grid.origin_m, terms.means
    # rows (Gaussian, ix): the x extent
    x_first, x_count, tx0 = _axis_interval(torch.zeros_like(m[:, 0]), terms.sweep[:, 0], m[:, 0], ox, v, X, r2)
    gauss, kx = _pair_offsets(x_count)
    inv_sxx, y_slope, y_quad, z_slope_x, z_slope_y, pzz = terms.sweep.index_select(0, gauss).unbind(1)
    mx, my, mz = terms.means.index_select(0, gauss).unbind(1)
    dx = v * kx.to(m.dtype) + tx0.index_select(0, gauss)
    base_x = dx * dx * inv_sxx
    y_c = my + y_slope * dx  # y of the ellipse's centre line at this dx
    z_row = mz + z_slope_x * dx  # z vertex at (dx, y_c)
    y_first, y_count, ty0 = _axis_interval(base_x, y_quad, y_c, oy, v, Y, r2)
    # columns (Gaussian, ix, iy): the y extent of each row
    row, ky = _pair_offsets(y_count)
    ty = v * ky.to(m.dtype) + ty0.index_select(0, row)
    base_xy = base_x.index_select(0, row) + y_quad.index_select(0, row) * ty * ty
    z_c = z_row.index_select(0, row) + z_slope_y.index_select(0, row) * ty
    pzz = pzz.index_select(0, row)
    z_first, z_count, tz0 = _axis_interval(base_xy, pzz, z_c, oz, v, Z, r2)
    # keep the columns that meet the ellipsoid (index_select: cheap backward)
    keep = torch.nonzero(z_count > 0).squeeze(1)
    row_k = row.index_select(0, keep)
    ix = (x_first.index_select(0, gauss) + kx).index_select(0, row_k)
    iy = (y_first.index_select(0, row) + ky).index_select(0, keep)
    col_gauss = gauss.index_select(0, row_k)
    table = torch.stack(
        [
            tz0.index_select(0, keep),
            base_xy.index_select(0, keep),
            pzz.index_select(0, keep),
            terms.opacities.index_select(0, col_gauss),
            terms.inv_norm.index_select(0, col_gauss),
        ],
        dim=1,
    )
    flat0 = (ix * Y + iy) * Z + z_first.index_select(0, keep)
    return _Columns(flat0, z_count.index_select(0, keep), col_gauss, table)


def _splat_columns(cols: _Columns, probs: Tensor, voxel_m: float, radius_sigma: float, acc: _Accumulators) -> None:
    """Expand the z runs into (Gaussian, voxel) pairs, evaluate eqs. 2-4 and accumulate.

    ``probs: [N, C-1]`` softmax(c) of the chunk's Gaussians.
    """
    col, kz = _pair_offsets(cols.count)
    t0, base, pzz, opacity, inv_norm = cols.table.index_select(0, col).unbind(1)
    t = voxel_m * kz.to(t0.dtype) + t0  # dz - z_c, metres
    m2 = base + pzz * t * t
    acc.add(cols.flat0.index_select(0, col) + kz, m2, opacity, inv_norm, probs.t().contiguous(), cols.gauss.index_select(0, col), radius_sigma)


def splat_to_grid(
    gs: GaussianSet,
    grid: VoxelGrid,
    radius_sigma: float = 3.0,
    max_pairs_per_chunk: int = DEFAULT_MAX_PAIRS_PER_CHUNK,
    use_native: bool | None = None,
) -> Tensor:
    """Splat Gaussians onto every voxel centre of a regular grid (paper eqs. 2-5).

    Args:
        gs: ``N`` Gaussians, world frame.
        grid: the world-aligned voxel grid whose centres are the query points.
        radius_sigma: a (Gaussian, voxel) pair contributes only if its Mahalanobis distance is
            at most this (> 0).
        max_pairs_per_chunk: bound on the pairs evaluated at once (a memory knob; the result
            only changes by float summation order).
        use_native: None (default) runs the C kernel (:mod:`tgsformer_core.geometry.native`)
            when it applies, i.e. float32 CPU Gaussians and no gradient to record (under
            ``torch.no_grad`` or with inputs that require none), and the torch path otherwise or
            when the kernel cannot be built; False always runs the torch path; True requires the
            kernel's conditions (``InputError`` otherwise).

    Returns:
        ``[X, Y, Z, C]`` probabilities in ``gs``'s dtype and device: channel 0 is empty
        (``1 - alpha``), channels 1.. are ``alpha * e^l``; every voxel sums to 1.
    """
    _check_gaussians(gs)
    if not isinstance(grid, VoxelGrid):
        raise TypeError(f"grid: expected a VoxelGrid, got {type(grid).__name__}")
    radius_sigma = _check_radius(radius_sigma)
    budget = _check_budget(max_pairs_per_chunk)
    if use_native is not False and _native_applies(gs):
        out = _splat_to_grid_native(gs, grid, radius_sigma)
        if out is not None:
            return out
    elif use_native is True:
        raise InputError("use_native=True: the native splat needs float32 CPU Gaussians without autograd (torch.no_grad or detached inputs)")
    acc = _Accumulators(grid.num_voxels, gs.sem_logits.shape[1], gs.means)
    if len(gs):
        terms = _gaussian_terms(gs, radius_sigma)
        box = _grid_boxes(terms, grid)
        hit = _spatial_order(terms.means, torch.nonzero(box > 0).squeeze(1), grid)
        # an empty chunk when nothing hits keeps the output attached to the autograd graph
        for a, b in _budget_chunks(box.index_select(0, hit), budget) or [(0, 0)]:
            chunk = terms.take(hit[a:b])
            cols = _grid_columns(chunk, grid, radius_sigma**2)
            for ca, cb in _budget_chunks(cols.count, budget) or [(0, 0)]:
                _splat_columns(cols.take(ca, cb), chunk.probs, grid.voxel_size_m, radius_sigma, acc)
            del chunk, cols
    return acc.probabilities().reshape(*grid.dims, -1)


def _native_applies(gs: GaussianSet) -> bool:
    """The C kernel computes float32 sums on the CPU and records no autograd graph."""
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in (gs.means, gs.scales, gs.rotations, gs.opacities, gs.sem_logits))
    return not needs_grad and gs.means.device.type == "cpu" and gs.dtype == torch.float32


def _splat_to_grid_native(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float) -> Tensor | None:
    """:func:`splat_to_grid` through ``native/splat_grid.c`` (None when the kernel is unavailable).

    The per-Gaussian terms (``Sigma``, ``Lambda``, ``1 / norm``, ``softmax(c)``) come from
    :func:`_gaussian_terms`, as in the torch path, and the Gaussians are visited in the same
    grid-block order, so every voxel sums its pairs in the torch path's order."""
    from tgsformer_core.geometry.native import splat_grid_kernel

    kernels = splat_grid_kernel()
    if kernels is None:
        return None
    accumulate, finish = kernels
    with torch.no_grad():
        C1 = gs.sem_logits.shape[1]
        empty = torch.ones(grid.num_voxels, dtype=torch.float64)  # product of (1 - a g)
        out = torch.zeros(grid.num_voxels, C1 + 1, dtype=torch.float32)  # columns 1..: the class sums, then probabilities
        if len(gs):
            cov = covariance(gs.scales, gs.rotations)
            terms = _gaussian_terms(gs, radius_sigma, cov)
            order = _spatial_order(terms.means, torch.nonzero(_grid_boxes(terms, grid) > 0).squeeze(1), grid).contiguous()
            P = terms.prec
            table = (
                torch.stack(
                    [
                        *terms.means.unbind(1),
                        cov[:, 0, 0],
                        cov[:, 0, 1],
                        cov[:, 1, 1],
                        P[:, 0, 0],
                        P[:, 0, 1],
                        P[:, 0, 2],
                        P[:, 1, 1],
                        P[:, 1, 2],
                        P[:, 2, 2],
                        terms.opacities,
                        terms.inv_norm,
                    ],
                    dim=1,
                )
                .to(torch.float64)
                .contiguous()
            )
            probs = terms.probs.to(torch.float32).contiguous()
            X, Y, Z = grid.dims
            ox, oy, oz = (float(o) for o in grid.origin_m)
            accumulate(
                int(order.numel()),
                order.data_ptr(),
                table.data_ptr(),
                probs.data_ptr(),
                C1,
                ox,
                oy,
                oz,
                float(grid.voxel_size_m),
                X,
                Y,
                Z,
                float(radius_sigma) ** 2,
                empty.data_ptr(),
                out.data_ptr(),
            )
        finish(grid.num_voxels, C1 + 1, empty.data_ptr(), out.data_ptr())
        return out.reshape(*grid.dims, -1)


# --------------------------------------------------------------------------------------------
# arbitrary points
# --------------------------------------------------------------------------------------------
@dataclass
class _PointCells:
    """Query points hashed into uniform cubic cells of edge ``cell_m`` (sorted by cell key)."""

    origin: Tensor  # [3] world corner of cell (0, 0, 0)
    cell_m: float
    dims: tuple[int, int, int]  # cells along x, y, z covering every point
    keys: Tensor  # [U] int64 sorted flat keys of the occupied cells
    start: Tensor  # [U] int64 first position of the cell's points in ``order``
    count: Tensor  # [U] int64 points per cell
    order: Tensor  # [P] int64 point indices sorted by cell key


def _hash_points(points: Tensor, cell_m: float) -> _PointCells:
    """Bin ``points: [P, 3]`` (world) into cells of edge ``cell_m``."""
    lo = points.min(0).values
    span = points.max(0).values - lo
    cell_m = max(cell_m, float(span.max()) / 2**20)  # <= 2^20 cells per axis: flat keys fit int64
    cells = torch.floor(span / cell_m).to(torch.int64) + 1
    idx = torch.floor((points - lo) / cell_m).to(torch.int64)
    idx = torch.minimum(idx, cells - 1)
    dims = tuple(int(c) for c in cells)
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    key_sorted, order = torch.sort(key)
    keys, count = torch.unique_consecutive(key_sorted, return_counts=True)
    return _PointCells(lo, cell_m, dims, keys, torch.cumsum(count, 0) - count, count, order)


def _cell_boxes(terms: _GaussianTerms, cells: _PointCells) -> tuple[Tensor, Tensor]:
    """``lo: [N, 3]``, ``size: [N, 3]`` int64 cell-index boxes of the Gaussians' extents."""
    m = terms.means.detach()
    ext = terms.extent * (1 + 1e-4)  # float slack; the exact test follows
    lo = torch.floor((m - ext - cells.origin) / cells.cell_m)
    hi = torch.floor((m + ext - cells.origin) / cells.cell_m)
    dims = torch.tensor(cells.dims, device=m.device, dtype=m.dtype)
    lo = torch.maximum(lo, torch.zeros_like(lo))
    hi = torch.minimum(hi, dims - 1)
    return lo.to(torch.int64), (hi - lo + 1).clamp_min(0).to(torch.int64)


def _gauss_cells(lo: Tensor, size: Tensor, cells: _PointCells) -> tuple[Tensor, Tensor]:
    """Occupied cells in each Gaussian's box: ``gauss: [K] int64`` and ``cell: [K] int64`` (index
    into ``cells.keys``)."""
    per = size.prod(-1)
    gauss, j = _pair_offsets(per)
    sy, sz = size[:, 1].index_select(0, gauss), size[:, 2].index_select(0, gauss)
    cx = lo[:, 0].index_select(0, gauss) + torch.div(j, sy * sz, rounding_mode="floor")
    cy = lo[:, 1].index_select(0, gauss) + torch.div(j, sz, rounding_mode="floor") % sy
    cz = lo[:, 2].index_select(0, gauss) + j % sz
    key = (cx * cells.dims[1] + cy) * cells.dims[2] + cz
    pos = torch.searchsorted(cells.keys, key).clamp_max(cells.keys.numel() - 1)
    found = cells.keys.index_select(0, pos) == key
    return gauss[found], pos[found]


def _splat_point_pairs(terms: _GaussianTerms, points: Tensor, cells: _PointCells, gauss: Tensor, cell: Tensor, radius_sigma: float, acc: _Accumulators) -> None:
    """Expand (Gaussian, cell) pairs to (Gaussian, point) pairs, evaluate and accumulate."""
    counts = cells.count.index_select(0, cell)
    pair, k = _pair_offsets(counts)
    g_idx = gauss.index_select(0, pair)
    p_idx = cells.order.index_select(0, cells.start.index_select(0, cell).index_select(0, pair) + k)
    d = points.index_select(0, p_idx) - terms.means.index_select(0, g_idx)  # [Q, 3] world metres
    m2 = torch.einsum("qi,qij,qj->q", d, terms.prec.index_select(0, g_idx), d)
    acc.add(
        p_idx,
        m2,
        terms.opacities.index_select(0, g_idx),
        terms.inv_norm.index_select(0, g_idx),
        terms.probs.t().contiguous(),
        g_idx,
        radius_sigma,
    )


def splat_gaussians(
    gs: GaussianSet,
    points: Tensor,  # [P, 3] world metres
    radius_sigma: float = 3.0,
    max_pairs_per_chunk: int = DEFAULT_MAX_PAIRS_PER_CHUNK,
) -> Tensor:
    """Splat Gaussians onto arbitrary query points (paper eqs. 2-5).

    Points are hashed into cubic cells (edge: the median Gaussian half-extent); each Gaussian is
    paired with the points of the occupied cells its extent box overlaps, and pairs are culled
    by the exact Mahalanobis test. Chunked over Gaussians like :func:`splat_to_grid`.

    Args:
        gs: ``N`` Gaussians, world frame.
        points: ``[P, 3]`` world query points (same dtype and device as ``gs``).
        radius_sigma: Mahalanobis cut-off (> 0).
        max_pairs_per_chunk: bound on the candidate pairs evaluated at once.

    Returns:
        ``[P, C]`` probabilities, channel 0 empty; every row sums to 1.
    """
    _check_gaussians(gs)
    _check_points(points, gs)
    radius_sigma = _check_radius(radius_sigma)
    budget = _check_budget(max_pairs_per_chunk)
    acc = _Accumulators(points.shape[0], gs.sem_logits.shape[1], gs.means)
    if len(gs) and points.shape[0]:
        terms = _gaussian_terms(gs, radius_sigma)
        with torch.no_grad():
            cell_m = float(terms.extent.max(-1).values.median().clamp_min(1e-6))
            cells = _hash_points(points.detach(), cell_m)
            lo, size = _cell_boxes(terms, cells)
            box = size.prod(-1)
            hit = torch.nonzero(box > 0).squeeze(1)
        for a, b in _budget_chunks(box.index_select(0, hit), budget) or [(0, 0)]:  # see splat_to_grid
            idx = hit[a:b]
            chunk = terms.take(idx)
            with torch.no_grad():
                gauss, cell = _gauss_cells(lo.index_select(0, idx), size.index_select(0, idx), cells)
            for ca, cb in _budget_chunks(cells.count.index_select(0, cell), budget) or [(0, 0)]:
                _splat_point_pairs(chunk, points, cells, gauss[ca:cb], cell[ca:cb], radius_sigma, acc)
            del chunk
    return acc.probabilities()
