"""Fast Gaussian-to-voxel splatting (``tgsformer_core.geometry.splat``) vs the brute-force reference.

Most comparisons run in float64: there the fast path and ``splat_reference`` differ only by
float summation order (and a different but algebraically identical evaluation of the
Mahalanobis form), so tolerances can be tight and a pair sitting on the radius cannot flip
sides between the two.
"""

from __future__ import annotations

import math

import pytest
import torch

from tgsformer_core.geometry._torch_impl import splat_reference
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import AG_CLAMP_EPS, _budget_chunks, splat_gaussians, splat_to_grid

F64 = torch.float64
GRID = VoxelGrid((-0.31, 0.17, -0.05), 0.08, (9, 10, 7))
ATTRS = ("means", "scales", "rotations", "opacities", "sem_logits")


def random_gaussians(n: int, seed: int, grid: VoxelGrid = GRID, dtype=F64, smin: float = 0.01, smax: float = 0.2, margin_m: float = 0.25) -> GaussianSet:
    """Anisotropic rotated Gaussians, means uniform in the grid's box grown by ``margin_m``."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor(grid.origin_m, dtype=dtype) - margin_m
    size = torch.tensor(grid.size_m, dtype=dtype) + 2 * margin_m
    return GaussianSet(
        means=lo + torch.rand(n, 3, generator=g, dtype=dtype) * size,
        scales=smin + (smax - smin) * torch.rand(n, 3, generator=g, dtype=dtype),
        rotations=normalize_quat(torch.randn(n, 4, generator=g, dtype=dtype)),
        opacities=0.05 + 0.9 * torch.rand(n, generator=g, dtype=dtype),
        sem_logits=2 * torch.randn(n, 11, generator=g, dtype=dtype),
    )


def one_gaussian(mean, scale, opacity=0.7, dtype=F64) -> GaussianSet:
    return GaussianSet(
        means=torch.tensor([mean], dtype=dtype),
        scales=torch.tensor([scale], dtype=dtype),
        rotations=torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype),
        opacities=torch.tensor([opacity], dtype=dtype),
        sem_logits=torch.linspace(-1, 1, 11, dtype=dtype)[None],
    )


def reference_grid(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float = 3.0) -> torch.Tensor:
    pts = grid.centers(dtype=gs.dtype).reshape(-1, 3)
    return splat_reference(gs, pts, radius_sigma).reshape(*grid.dims, -1)


def with_grad(gs: GaussianSet) -> tuple[GaussianSet, list[torch.Tensor]]:
    leaves = [getattr(gs, a).detach().clone().requires_grad_(True) for a in ATTRS]
    return GaussianSet(*leaves), leaves


# --------------------------------------------------------------------------------------------
# forward / backward vs the reference
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_grid_matches_reference_forward(seed):
    gs = random_gaussians(40, seed)
    out = splat_to_grid(gs, GRID)
    assert out.shape == (*GRID.dims, 12) and out.dtype == F64
    # float64, same maths: only summation order differs -> ~1e-15; 1e-12 leaves room.
    torch.testing.assert_close(out, reference_grid(gs, GRID), rtol=0, atol=1e-12)
    assert float(out[..., 0].min()) < 0.9  # the scene is not trivially empty


@pytest.mark.parametrize("seed", [0, 5])
def test_grid_matches_reference_backward(seed):
    gs = random_gaussians(25, seed)
    w = torch.randn(*GRID.dims, 12, generator=torch.Generator().manual_seed(100 + seed), dtype=F64)
    fast_gs, fast_leaves = with_grad(gs)
    (splat_to_grid(fast_gs, GRID) * w).sum().backward()
    ref_gs, ref_leaves = with_grad(gs)
    (reference_grid(ref_gs, GRID) * w).sum().backward()
    for name, a, b in zip(ATTRS, fast_leaves, ref_leaves):
        assert a.grad is not None and bool(torch.isfinite(a.grad).all()), name
        assert float(b.grad.abs().max()) > 0, name  # the check is not vacuous
        # float64 gradients of the same function: relative 1e-9 of the largest entry.
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-8, atol=1e-9 * float(b.grad.abs().max()), msg=name)


def test_grid_float32_matches_reference():
    gs = random_gaussians(40, 7, dtype=torch.float32)
    out = splat_to_grid(gs, GRID)
    assert out.dtype == torch.float32
    # float32 rounding of the Mahalanobis form (different but equivalent evaluation) and of
    # the sums: ~1e-6 absolute on probabilities in [0, 1].
    torch.testing.assert_close(out, reference_grid(gs, GRID), rtol=0, atol=2e-5)


def test_flat_gaussians_match_reference():
    """Degenerate: 1e-3 m along one (rotated) axis, the others large."""
    gs = random_gaussians(30, 11, smin=0.05, smax=0.2)
    scales = gs.scales.clone()
    scales[torch.arange(30), torch.arange(30) % 3] = 1e-3
    gs = gs.replace(scales=scales)
    out = splat_to_grid(gs, GRID)
    # condition number (0.2 / 1e-3)^2 = 4e4 amplifies float64 rounding to ~1e-11.
    torch.testing.assert_close(out, reference_grid(gs, GRID), rtol=0, atol=1e-9)
    torch.testing.assert_close(out.sum(-1), torch.ones(GRID.dims, dtype=F64), rtol=0, atol=1e-12)


@pytest.mark.parametrize("radius_sigma", [1.0, 2.5, 4.0])
def test_radius_sigma_matches_reference(radius_sigma):
    gs = random_gaussians(30, 3)
    # float64, as in the forward test.
    torch.testing.assert_close(splat_to_grid(gs, GRID, radius_sigma), reference_grid(gs, GRID, radius_sigma), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# special cases
# --------------------------------------------------------------------------------------------
def test_empty_set_gives_empty_grid():
    out = splat_to_grid(GaussianSet.empty(dtype=F64), GRID)
    expected = torch.zeros(*GRID.dims, 12, dtype=F64)
    expected[..., 0] = 1
    torch.testing.assert_close(out, expected, rtol=0, atol=0)  # exact: nothing is accumulated
    torch.testing.assert_close(splat_gaussians(GaussianSet.empty(dtype=F64), torch.zeros(5, 3, dtype=F64)), expected[0, 0, :5], rtol=0, atol=0)


def test_single_gaussian_on_a_voxel_centre():
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (5, 5, 5))
    centre = grid.index_to_world(torch.tensor([2, 2, 2]), F64).tolist()
    gs = one_gaussian(centre, [0.05, 0.08, 0.03], opacity=0.6)
    out = splat_to_grid(gs, grid)
    probs = torch.softmax(gs.sem_logits[0], -1)
    # g = 1 at the mean: empty = 1 - a, classes = a * softmax(c) (float64 rounding only).
    torch.testing.assert_close(out[2, 2, 2], torch.cat([torch.tensor([0.4], dtype=F64), 0.6 * probs]), rtol=0, atol=1e-14)
    torch.testing.assert_close(out, reference_grid(gs, grid), rtol=0, atol=1e-14)
    # axis-aligned, scale 0.03 m along z: the z-neighbours (0.1 m = 3.33 sigma) are out of range.
    assert out[2, 2, 1, 0] == 1 and out[2, 2, 3, 0] == 1
    assert out[2, 3, 2, 0] < 1  # 0.1 m = 1.25 sigma along y: in range


def test_gaussians_outside_the_grid_change_nothing():
    gs = random_gaussians(20, 4)
    shift = torch.tensor(GRID.size_m, dtype=F64) + 1.0  # >= 1 m beyond the far corner
    far, leaves = with_grad(gs.replace(means=gs.means + shift))
    out = splat_to_grid(far, GRID)
    assert bool((out[..., 0] == 1).all()) and bool((out[..., 1:] == 0).all())
    (out * torch.rand_like(out)).sum().backward()
    for name, t in zip(ATTRS, leaves):
        assert t.grad is None or float(t.grad.abs().max()) == 0, name


def test_saturated_pair_is_clamped():
    """Opacity 1 on a voxel centre: the reference gives empty = 0, the fast path 1e-6."""
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (3, 3, 3))
    gs = one_gaussian(grid.index_to_world(torch.tensor([1, 1, 1]), F64).tolist(), [0.05, 0.05, 0.05], opacity=1.0)
    out = splat_to_grid(gs, grid)
    assert bool(torch.isfinite(out).all())
    # documented clamp a*g <= 1 - AG_CLAMP_EPS: absolute error <= AG_CLAMP_EPS.
    torch.testing.assert_close(out, reference_grid(gs, grid), rtol=0, atol=AG_CLAMP_EPS * (1 + 1e-9))
    assert 0 < float(out[1, 1, 1, 0]) <= AG_CLAMP_EPS * (1 + 1e-9)


@pytest.mark.parametrize("side, contributes", [(1 + 1e-6, False), (1 - 1e-6, True)])
def test_pair_at_the_radius(side, contributes):
    """An isotropic Gaussian whose distance to voxel (2, 2, 2) is radius_sigma * (1 +- 1e-6)."""
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (5, 5, 5))
    radius_sigma, s = 2.0, 0.1
    c = grid.index_to_world(torch.tensor([2, 2, 2]), F64)
    u = torch.tensor([0.48, 0.6, 0.64], dtype=F64)  # unit vector, not axis-aligned
    gs = one_gaussian((c + u * radius_sigma * s * side).tolist(), [s, s, s])
    for out in (splat_to_grid(gs, grid, radius_sigma)[2, 2, 2], splat_gaussians(gs, c[None], radius_sigma)[0]):
        if contributes:
            expected_empty = 1 - 0.7 * math.exp(-0.5 * (radius_sigma * side) ** 2)
            # float64 evaluation of one exp: 1e-12 absolute.
            torch.testing.assert_close(out[0], torch.tensor(expected_empty, dtype=F64), rtol=0, atol=1e-12)
        else:
            assert out[0] == 1 and bool((out[1:] == 0).all())


def test_rows_sum_to_one():
    gs = random_gaussians(60, 9, dtype=torch.float32, smax=0.3)
    out = splat_to_grid(gs, GRID)
    assert bool((out >= 0).all())
    # float32: 1 - empty + empty * sum(e) with sum(e) = 1 up to ~1e-7 per class.
    torch.testing.assert_close(out.sum(-1), torch.ones(GRID.dims), rtol=0, atol=1e-5)


# --------------------------------------------------------------------------------------------
# arbitrary points
# --------------------------------------------------------------------------------------------
def test_points_equal_grid_on_voxel_centres():
    gs = random_gaussians(40, 12)
    pts = GRID.centers(dtype=F64).reshape(-1, 3)
    perm = torch.randperm(pts.shape[0], generator=torch.Generator().manual_seed(0))
    out = splat_gaussians(gs, pts[perm])
    grid_out = splat_to_grid(gs, GRID).reshape(-1, 12)[perm]
    # float64, two evaluations of the same sums: summation order only.
    torch.testing.assert_close(out, grid_out, rtol=0, atol=1e-12)


def test_points_match_reference_forward_and_backward():
    gs = random_gaussians(30, 13)
    g = torch.Generator().manual_seed(1)
    pts = torch.tensor(GRID.origin_m, dtype=F64) + torch.rand(300, 3, generator=g, dtype=F64) * torch.tensor(GRID.size_m, dtype=F64)
    w = torch.randn(300, 12, generator=g, dtype=F64)
    fast_gs, fast_leaves = with_grad(gs)
    out = splat_gaussians(fast_gs, pts)
    ref_gs, ref_leaves = with_grad(gs)
    ref = splat_reference(ref_gs, pts)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)  # float64, summation order only
    (out * w).sum().backward()
    (ref * w).sum().backward()
    for name, a, b in zip(ATTRS, fast_leaves, ref_leaves):
        # float64 gradients of the same function: relative 1e-9 of the largest entry.
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-8, atol=1e-9 * float(b.grad.abs().max()), msg=name)


def test_points_far_apart_and_single_point():
    gs = random_gaussians(10, 14)
    pts = torch.tensor([[0.0, 0.3, 0.1], [1e4, -1e4, 5e3]], dtype=F64)  # a 1e4 m spread of cells
    out = splat_gaussians(gs, pts)
    torch.testing.assert_close(out, splat_reference(gs, pts), rtol=0, atol=1e-12)  # float64
    assert out[1, 0] == 1
    assert splat_gaussians(gs, pts[:1]).shape == (1, 12)
    assert splat_gaussians(gs, pts[:0]).shape == (0, 12)


# --------------------------------------------------------------------------------------------
# chunking
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("budget", [1, 37, 500])
def test_chunking_does_not_change_the_result(budget):
    gs = random_gaussians(40, 15)
    pts = GRID.centers(dtype=F64).reshape(-1, 3)
    one = splat_to_grid(gs, GRID)
    # float64: only the order of the index_add_ sums changes between chunkings.
    torch.testing.assert_close(splat_to_grid(gs, GRID, max_pairs_per_chunk=budget), one, rtol=0, atol=1e-12)
    torch.testing.assert_close(splat_gaussians(gs, pts, max_pairs_per_chunk=budget), one.reshape(-1, 12), rtol=0, atol=1e-12)


def test_chunked_backward_matches_single_chunk():
    gs = random_gaussians(15, 16)
    w = torch.randn(*GRID.dims, 12, dtype=F64)
    grads = []
    for budget in (2**22, 10):
        g, leaves = with_grad(gs)
        (splat_to_grid(g, GRID, max_pairs_per_chunk=budget) * w).sum().backward()
        grads.append([t.grad for t in leaves])
    for name, a, b in zip(ATTRS, *grads):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12, msg=name)  # float64, order only


def test_budget_chunks_respect_the_budget():
    counts = torch.tensor([3, 4, 0, 9, 2, 2, 1, 12, 5])
    chunks = _budget_chunks(counts, 8)
    assert chunks[0][0] == 0 and chunks[-1][1] == len(counts)
    assert all(a[1] == b[0] for a, b in zip(chunks, chunks[1:]))  # contiguous cover
    for a, b in chunks:
        assert int(counts[a:b].sum()) <= 8 or b - a == 1  # only a lone oversize item exceeds
    assert _budget_chunks(counts, 1000) == [(0, len(counts))]
    assert _budget_chunks(counts[:0], 8) == []


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "points, field, error",
    [
        (torch.zeros(4, 2, dtype=F64), "points", ValueError),
        (torch.zeros(4, 3, 1, dtype=F64), "points", ValueError),
        (torch.zeros(4, 3, dtype=torch.int64), "points", ValueError),
        (torch.zeros(4, 3, dtype=torch.float32), "points", ValueError),
        (torch.tensor([[0.0, float("nan"), 0.0]], dtype=F64), "points", ValueError),
        ([[0.0, 0.0, 0.0]], "points", TypeError),  # not a tensor at all: a wrong type
    ],
)
def test_bad_points_raise(points, field, error):
    with pytest.raises(error, match=field):
        splat_gaussians(random_gaussians(3, 0), points)


@pytest.mark.parametrize("radius_sigma", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_radius_raises(radius_sigma):
    gs = random_gaussians(3, 0)
    with pytest.raises(ValueError, match="radius_sigma"):
        splat_to_grid(gs, GRID, radius_sigma)
    with pytest.raises(ValueError, match="radius_sigma"):
        splat_gaussians(gs, torch.zeros(2, 3, dtype=F64), radius_sigma)


def test_bad_other_arguments_raise():
    gs = random_gaussians(3, 0)
    with pytest.raises(ValueError, match="max_pairs_per_chunk"):
        splat_to_grid(gs, GRID, max_pairs_per_chunk=0)
    with pytest.raises(TypeError, match="grid"):  # a tuple, not a VoxelGrid: a wrong type
        splat_to_grid(gs, (9, 10, 7))
    with pytest.raises(TypeError, match="gs"):  # a tensor, not a GaussianSet
        splat_to_grid(gs.means, GRID)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    gs = random_gaussians(40, 17, dtype=torch.float32)
    cpu = splat_to_grid(gs, GRID)
    cuda = splat_to_grid(gs.to("cuda"), GRID)
    assert cuda.device.type == "cuda"
    # float32 on two devices: different summation order of the atomics.
    torch.testing.assert_close(cuda.cpu(), cpu, rtol=0, atol=1e-5)
    pts = GRID.centers(dtype=torch.float32).reshape(-1, 3)
    torch.testing.assert_close(splat_gaussians(gs.to("cuda"), pts.cuda()).cpu(), cpu.reshape(-1, 12), rtol=0, atol=1e-5)


def test_chunks_bound_the_pairs_evaluated_at_once(monkeypatch):
    from tgsformer_core.geometry import splat as splat_mod

    sizes = []
    inner = splat_mod._splat_columns

    def spy(cols, *args):
        sizes.append((int(cols.count.sum()), int(cols.count.max()) if cols.count.numel() else 0))
        return inner(cols, *args)

    monkeypatch.setattr(splat_mod, "_splat_columns", spy)
    gs = random_gaussians(40, 15)
    out = splat_to_grid(gs, GRID, max_pairs_per_chunk=50)
    assert len(sizes) > 10  # really chunked
    assert all(total <= 50 or total == longest for total, longest in sizes)  # a lone z-run may exceed
    torch.testing.assert_close(out, reference_grid(gs, GRID), rtol=0, atol=1e-12)  # float64, as above
