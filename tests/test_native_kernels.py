"""The C splat kernel (``tgsformer_core/geometry/native``) against the torch path and the brute force.

The kernel runs only where nothing needs a gradient (float32, CPU); ``splat_to_grid`` picks it by
default there. It evaluates the interval maths in double and the kernel in float32 with a
recurrence for ``exp``, so a (Gaussian, voxel) pair whose Mahalanobis distance sits within float
rounding of the radius may fall on the other side than in the float64 reference: such voxels are
found by brute force and left out of the comparison (their share is asserted to be tiny).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from tgsformer_core.errors import InputError
from tgsformer_core.geometry import native
from tgsformer_core.geometry._torch_impl import splat_reference
from tgsformer_core.geometry.gaussians import GaussianSet, covariance, normalize_quat
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import splat_to_grid

ATTRS = ("means", "scales", "rotations", "opacities", "sem_logits")


def random_gaussians(n: int, seed: int, grid: VoxelGrid, smin: float = 0.01, smax: float = 0.3, margin_m: float = 0.4) -> GaussianSet:
    """float32 anisotropic rotated Gaussians, means uniform in the grid's box grown by ``margin_m``
    (some reach the grid only partly, some not at all)."""
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor(grid.origin_m) - margin_m
    size = torch.tensor(grid.size_m) + 2 * margin_m
    return GaussianSet(
        means=(lo + torch.rand(n, 3, generator=g) * size).float(),
        scales=(smin + (smax - smin) * torch.rand(n, 3, generator=g)).float(),
        rotations=normalize_quat(torch.randn(n, 4, generator=g)).float(),
        opacities=(0.02 + 0.97 * torch.rand(n, generator=g)).float(),
        sem_logits=(3 * torch.randn(n, 11, generator=g)).float(),
    )


def as64(gs: GaussianSet) -> GaussianSet:
    return GaussianSet(*(getattr(gs, a).double() for a in ATTRS))


def ambiguous_voxels(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float, rel: float = 1e-4) -> torch.Tensor:
    """``[X, Y, Z] bool``: voxels with a pair whose squared distance is within ``rel`` of ``r^2``."""
    g = as64(gs)
    pts = grid.centers(dtype=torch.float64).reshape(-1, 3)
    prec = torch.linalg.inv(covariance(g.scales, g.rotations))
    d = pts[:, None] - g.means[None]  # [V, N, 3]
    m2 = torch.einsum("vni,nij,vnj->vn", d, prec, d)
    return ((m2 - radius_sigma**2).abs() < rel * radius_sigma**2).any(1).reshape(grid.dims)


def native_available() -> bool:
    return native.splat_grid_kernel() is not None


needs_native = pytest.mark.skipif(not native_available(), reason="no C compiler: the native kernel cannot be built here")


@needs_native
@pytest.mark.parametrize(
    ("n", "seed", "grid", "radius_sigma"),
    [
        (60, 0, VoxelGrid((-0.31, 0.17, -0.05), 0.08, (19, 14, 11)), 3.0),
        (200, 1, VoxelGrid((1.0, -2.0, 0.3), 0.05, (24, 20, 16)), 3.0),
        (150, 2, VoxelGrid((0.0, 0.0, 0.0), 0.1, (12, 30, 9)), 1.5),
        (40, 3, VoxelGrid((-5.0, 7.0, -1.0), 0.04, (30, 8, 25)), 2.2),
    ],
)
def test_native_matches_reference_and_torch_path(n, seed, grid, radius_sigma):
    gs = random_gaussians(n, seed, grid)
    with torch.no_grad():
        fast = splat_to_grid(gs, grid, radius_sigma, use_native=True)
        torch_path = splat_to_grid(gs, grid, radius_sigma, use_native=False)
    ref = splat_reference(as64(gs), grid.centers(dtype=torch.float64).reshape(-1, 3), radius_sigma).reshape(*grid.dims, -1)
    assert fast.shape == (*grid.dims, 12) and fast.dtype == torch.float32
    amb = ambiguous_voxels(gs, grid, radius_sigma)
    assert amb.float().mean() < 0.01
    ok = ~amb
    assert int((ref[..., 0] < 1).sum()) > 50  # the case covers many reached voxels
    torch.testing.assert_close(fast[ok].double(), ref[ok], atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(fast[ok], torch_path[ok], atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(fast.sum(-1), torch.ones(grid.dims), atol=1e-5, rtol=0)


@needs_native
def test_native_edge_cases():
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (6, 5, 4))
    empty = GaussianSet.empty()
    unreached = torch.zeros(*grid.dims, 12)
    unreached[..., 0] = 1
    with torch.no_grad():
        assert torch.equal(splat_to_grid(empty, grid, use_native=True), unreached)
        far = random_gaussians(30, 5, grid, margin_m=0.0)
        far = far.replace(means=far.means + 100.0)  # every Gaussian far outside the grid
        assert torch.equal(splat_to_grid(far, grid, use_native=True), unreached)
        one = random_gaussians(1, 6, grid, smin=0.05, smax=0.2, margin_m=-0.2)
        fast = splat_to_grid(one, grid, use_native=True)
    ref = splat_reference(as64(one), grid.centers(dtype=torch.float64).reshape(-1, 3)).reshape(*grid.dims, -1)
    ok = ~ambiguous_voxels(one, grid, 3.0)
    assert int((ref[..., 0] < 1).sum()) > 5
    torch.testing.assert_close(fast[ok].double(), ref[ok], atol=2e-5, rtol=1e-4)


@needs_native
def test_saturated_gaussian_matches_the_clamp():
    """A fully opaque Gaussian centred on a voxel centre: the empty probability is clamped like the torch path."""
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (5, 5, 5))
    gs = GaussianSet(
        means=torch.tensor([[0.25, 0.25, 0.25]]),
        scales=torch.tensor([[0.1, 0.1, 0.1]]),
        rotations=torch.tensor([[1.0, 0.0, 0.0, 0.0]]),
        opacities=torch.tensor([1.0]),
        sem_logits=torch.zeros(1, 11),
    )
    with torch.no_grad():
        fast, slow = splat_to_grid(gs, grid, use_native=True), splat_to_grid(gs, grid, use_native=False)
    assert 0 < float(fast[2, 2, 2, 0]) <= 2e-6
    torch.testing.assert_close(fast, slow, atol=2e-6, rtol=1e-5)


def test_autograd_takes_the_torch_path():
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (6, 6, 6))
    gs = random_gaussians(20, 7, grid)
    leaves = [getattr(gs, a).clone().requires_grad_(True) for a in ATTRS]
    out = splat_to_grid(GaussianSet(*leaves), grid)  # grad enabled, inputs need grad: torch path
    assert out.requires_grad
    out[..., 1:].sum().backward()
    assert leaves[0].grad is not None and bool(torch.isfinite(leaves[0].grad).all())
    with pytest.raises(InputError, match="use_native=True"):
        splat_to_grid(GaussianSet(*leaves), grid, use_native=True)
    with pytest.raises(InputError, match="use_native=True"):
        splat_to_grid(as64(gs), grid, use_native=True)  # float64: the kernel is float32 only


def _run(code: str, **env) -> subprocess.CompletedProcess:
    full = {**os.environ, **env}
    return subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=300)


STATUS = """
import json, torch
from tgsformer_core.geometry import native
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.geometry.splat import splat_to_grid
grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (4, 4, 4))
g = GaussianSet(torch.tensor([[0.2, 0.2, 0.2]]), torch.tensor([[0.1, 0.1, 0.1]]), torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([0.5]), torch.zeros(1, 11))
with torch.no_grad():
    a = splat_to_grid(g, grid)
    b = splat_to_grid(g, grid, use_native=False)
print(json.dumps({"status": native.native_status().get("splat_grid", "not used"), "same_as_torch": bool(torch.equal(a, b))}))
"""


def test_disabled_and_missing_compiler_fall_back_to_torch(tmp_path):
    import json

    off = _run(STATUS, TGSFORMER_NATIVE="0", TGSFORMER_NATIVE_CACHE=str(tmp_path / "c0"))
    assert off.returncode == 0, off.stderr
    res = json.loads(off.stdout.strip().splitlines()[-1])
    assert res["status"].startswith("disabled") and res["same_as_torch"]
    bad_cc = tmp_path / "broken-cc"
    bad_cc.write_text("#!/bin/sh\necho 'broken compiler' >&2\nexit 1\n")
    bad_cc.chmod(0o755)
    broken = _run(STATUS, CC=str(bad_cc), TGSFORMER_NATIVE_CACHE=str(tmp_path / "c1"))
    assert broken.returncode == 0, broken.stderr
    res = json.loads(broken.stdout.strip().splitlines()[-1])
    assert res["status"].startswith("unavailable") and "broken compiler" in res["status"] and res["same_as_torch"]
    assert "using the torch implementation" in broken.stderr  # logged once, not silent
    assert not any((tmp_path / "c1").glob("*.so"))


@needs_native
def test_build_is_cached_per_source(tmp_path):
    import json

    first = _run(STATUS, TGSFORMER_NATIVE_CACHE=str(tmp_path))
    assert first.returncode == 0, first.stderr
    status = json.loads(first.stdout.strip().splitlines()[-1])["status"]
    assert status.startswith("loaded ")
    libs = list(tmp_path.glob("splat_grid-*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    second = _run(STATUS, TGSFORMER_NATIVE_CACHE=str(tmp_path))
    assert second.returncode == 0 and json.loads(second.stdout.strip().splitlines()[-1])["status"] == status
    assert libs[0].stat().st_mtime_ns == mtime  # reused, not rebuilt
    assert not list(tmp_path.glob(".splat_grid-*"))  # no temporary left behind


# --------------------------------------------------------------------------------------------
# deformable image aggregation
# --------------------------------------------------------------------------------------------
def _deformable_case(seed: int, E: int = 48, G: int = 4, L: int = 4, P: int = 9, N: int = 300):
    g = torch.Generator().manual_seed(seed)
    feats = [torch.randn(1, E, 30 // 2**lv + 1, 40 // 2**lv + 3, generator=g) for lv in range(L)]
    grid = torch.rand(N, P, 2, generator=g) * 2.6 - 1.3  # about a fifth of the points outside the image
    grid[::9] = -2.0  # points behind the camera (as DeformableAggregation marks them)
    grid[1, 0] = torch.tensor([-1.0, 1.0])  # on the image border: half the corners outside
    grid[2, -1] = torch.tensor([1.0 - 1e-7, -1.0 + 1e-7])
    weights = torch.rand(N, G, L, P, generator=g).reshape(N, G, -1).softmax(-1).reshape(N, G, L, P)
    return feats, grid, weights


@needs_native
@pytest.mark.parametrize(("seed", "E", "G", "L", "P"), [(0, 48, 4, 4, 9), (1, 32, 8, 3, 7), (2, 16, 1, 1, 1), (3, 24, 2, 4, 13)])
def test_native_deformable_sample_matches_torch_and_reference(seed, E, G, L, P):
    from tgsformer_core.models._torch_impl import deformable_sample_reference
    from tgsformer_core.models.encoder_block import deformable_sample

    feats, grid, weights = _deformable_case(seed, E, G, L, P)
    with torch.no_grad():
        fast = deformable_sample(feats, grid, weights)
        slow = deformable_sample(feats, grid, weights, use_native=False)
        ref = deformable_sample_reference(feats, grid, weights)
    assert native.native_status().get("deformable_sample", "").startswith("loaded")
    assert fast.shape == (grid.shape[0], E) and bool(fast.abs().sum() > 0)
    assert torch.equal(fast[::9], torch.zeros_like(fast[::9]))  # behind the camera: zeros
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast, ref, atol=1e-5, rtol=1e-5)


def test_deformable_sample_with_autograd_takes_the_torch_path():
    from tgsformer_core.models.encoder_block import deformable_sample

    feats, grid, weights = _deformable_case(4, N=20)
    weights.requires_grad_(True)
    out = deformable_sample(feats, grid, weights)
    assert out.requires_grad
    out.sum().backward()
    assert weights.grad is not None and bool(weights.grad.abs().sum() > 0)


# --------------------------------------------------------------------------------------------
# max / argmax over the class axis
# --------------------------------------------------------------------------------------------
@needs_native
def test_max_last_dim_matches_torch_max_with_ties_and_nan():
    g = torch.Generator().manual_seed(11)
    x = torch.rand(7, 5, 3, 12, generator=g)
    x[0, 0, 0] = 0.25  # a row of ties: the first index wins, as torch.max
    x[1, 2, 1, 3:6] = 2.0
    x[2, 1, 2, 4] = float("nan")  # NaN is the row's maximum
    x[3, 3, 0, 0] = float("nan")
    x[3, 3, 0, 7] = float("nan")
    values, indices = native.max_last_dim(x)
    ref_v, ref_i = torch.max(x, -1)
    assert torch.equal(indices, ref_i)
    torch.testing.assert_close(values, ref_v, equal_nan=True, rtol=0, atol=0)
    assert native.max_last_dim(x.double()) is None  # only float32 qualifies
    assert native.max_last_dim(x[..., :0]) is None
