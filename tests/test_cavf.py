"""CAVF fast path (cavf.voxel_fusion) against the loop-per-voxel reference, forward and backward."""

from __future__ import annotations

import math

import pytest
import torch

from tgsformer_core.geometry._torch_impl import voxel_fusion_reference
from tgsformer_core.geometry.cavf import VoxelFusion, pack_keys, unpack_keys, voxel_fusion
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat

ATTRS = ("means", "scales", "rotations", "opacities", "sem_logits", "features")


def random_set(n: int, seed: int, feature_dim: int = 4, extent_m: float = 0.5, offset_m: float = -0.25, dtype=torch.float32):
    """``n`` random Gaussians in a cube of ``extent_m`` (a few 0.12 m voxels: groups form)."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=dtype)  # noqa: E731
    gs = GaussianSet(
        means=offset_m + extent_m * r(n, 3),
        scales=0.01 + 0.1 * r(n, 3),
        rotations=normalize_quat(torch.randn(n, 4, generator=g, dtype=dtype)),
        opacities=r(n),
        sem_logits=torch.randn(n, 11, generator=g, dtype=dtype),
        features=torch.randn(n, feature_dim, generator=g, dtype=dtype) if feature_dim else None,
    )
    conf = r(n)
    return gs, conf


def assert_sets_close(a: GaussianSet, b: GaussianSet, **tol) -> None:
    assert len(a) == len(b)
    for name in ATTRS:
        ta, tb = getattr(a, name), getattr(b, name)
        assert (ta is None) == (tb is None), name
        if ta is not None:
            torch.testing.assert_close(ta, tb, **tol, msg=lambda m, name=name: f"{name}: {m}")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("n,feature_dim", [(1, 0), (7, 3), (200, 0), (300, 8)])
def test_forward_matches_reference(seed, n, feature_dim):
    gs, conf = random_set(n, seed, feature_dim)
    fast, k_fast = voxel_fusion(gs, conf)
    ref, k_ref = voxel_fusion_reference(gs, conf)
    assert torch.equal(k_fast, k_ref)  # integer keys: exact, same lexicographic order
    # float32 sums of a few terms in a different order: a few ulps.
    assert_sets_close(fast, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_matches_reference_custom_params(seed):
    gs, conf = random_set(150, seed, 2, extent_m=2.0, offset_m=-1.0)
    kw = dict(voxel_size_m=0.3, temperature=0.05, origin_m=(0.1, -0.2, 0.05))
    fast, k_fast = voxel_fusion(gs, 3.0 * conf - 1.0, **kw)  # confidences need not lie in [0, 1]
    ref, k_ref = voxel_fusion_reference(gs, 3.0 * conf - 1.0, **kw)
    assert torch.equal(k_fast, k_ref)
    # low temperature -> large exponents before the shift; still only a few float32 ulps.
    assert_sets_close(fast, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gradients_match_reference(seed):
    gs0, conf0 = random_set(60, seed, 3, dtype=torch.float64)
    w = {name: torch.randn_like(getattr(gs0, name)) for name in ATTRS}

    def grads(fn):
        leaves = {name: getattr(gs0, name).clone().requires_grad_(True) for name in ATTRS}
        conf = conf0.clone().requires_grad_(True)
        out, _ = fn(GaussianSet(**leaves), conf)
        loss = sum((getattr(out, name) * w[name][: len(out)]).sum() for name in ATTRS)
        loss.backward()
        return {**{name: leaves[name].grad for name in ATTRS}, "confidence": conf.grad}

    g_fast, g_ref = grads(voxel_fusion), grads(voxel_fusion_reference)
    for name, g in g_ref.items():
        assert g_fast[name] is not None, name
        # float64 end to end: only summation-order differences.
        torch.testing.assert_close(g_fast[name], g, rtol=1e-9, atol=1e-11, msg=lambda m, name=name: f"d/d{name}: {m}")
    assert g_fast["confidence"].abs().sum() > 0  # the weights really depend on the confidence


def test_empty():
    gs = GaussianSet.empty(feature_dim=5)
    out, keys = voxel_fusion(gs, torch.zeros(0))
    assert len(out) == 0 and keys.shape == (0, 3) and keys.dtype == torch.int64
    assert out.feature_dim == 5


def test_single_is_identity():
    gs, conf = random_set(1, 0, 2)
    out, keys = voxel_fusion(gs, conf)
    # weight exp(0)/exp(0) = 1 exactly; the quaternion is renormalised (one rounding step).
    assert_sets_close(out, gs, rtol=1e-6, atol=1e-7)
    assert torch.equal(keys, torch.floor(gs.means / 0.12).long())


def test_all_in_one_voxel_hand_computed():
    gs, _ = random_set(5, 4, 2, extent_m=0.1, offset_m=0.01)  # inside voxel (0, 0, 0)
    conf = torch.tensor([0.1, 0.9, 0.3, 0.5, 0.2])
    out, keys = voxel_fusion(gs, conf, temperature=0.2)
    assert keys.tolist() == [[0, 0, 0]]
    w = torch.exp(conf / 0.2) / torch.exp(conf / 0.2).sum()
    # float32 weighted sums of 5 terms.
    torch.testing.assert_close(out.means[0], (w[:, None] * gs.means).sum(0), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(out.opacities[0], (w * gs.opacities).sum(), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(out.features[0], (w[:, None] * gs.features).sum(0), rtol=1e-6, atol=1e-6)
    ref, _ = voxel_fusion_reference(gs, conf)
    assert_sets_close(out, ref, rtol=1e-5, atol=1e-6)


def test_antipodal_quaternions_same_rotation():
    q = normalize_quat(torch.tensor([[0.3, -0.5, 0.7, 0.2]]))
    gs = GaussianSet(
        means=torch.tensor([[0.05, 0.05, 0.05], [0.06, 0.04, 0.02]]),
        scales=torch.full((2, 3), 0.05),
        rotations=torch.cat([q, -q]),
        opacities=torch.tensor([0.5, 0.8]),
        sem_logits=torch.zeros(2, 11),
    )
    for conf, expect in ((torch.tensor([0.2, 0.7]), -q), (torch.tensor([0.9, 0.1]), q)):
        out, _ = voxel_fusion(gs, conf)
        # without the hemisphere flip the sum would be ~0; with it the result is the most
        # confident member's sign of the same rotation (renormalised: ulps).
        torch.testing.assert_close(out.rotations, expect, rtol=1e-6, atol=1e-6)
        ref, _ = voxel_fusion_reference(gs, conf)
        assert_sets_close(out, ref, rtol=1e-5, atol=1e-6)


def test_tied_confidence_uses_first_member_like_argmax():
    q = normalize_quat(torch.tensor([[1.0, 0.2, 0.0, 0.0], [-1.0, 0.1, 0.3, 0.0], [0.0, 1.0, 0.0, 0.0]]))
    gs = GaussianSet(torch.full((3, 3), 0.05), torch.full((3, 3), 0.05), q, torch.full((3,), 0.5), torch.zeros(3, 11))
    conf = torch.tensor([0.4, 0.4, 0.1])
    out, _ = voxel_fusion(gs, conf)
    ref, _ = voxel_fusion_reference(gs, conf)
    # tie between members 0 and 1: both pick member 0's hemisphere (ulps after normalising).
    torch.testing.assert_close(out.rotations, ref.rotations, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_idempotent(seed):
    gs, conf = random_set(400, seed, 3, extent_m=1.0, offset_m=-0.5)
    once, k1 = voxel_fusion(gs, conf)
    twice, k2 = voxel_fusion(once, torch.rand(len(once), generator=torch.Generator().manual_seed(seed)))
    assert torch.equal(k1, k2)
    # every voxel now holds one member with weight exactly 1; quaternions renormalised (ulps).
    assert_sets_close(twice, once, rtol=1e-6, atol=1e-7)


def test_output_order_is_lexicographic_like_unique():
    gs, conf = random_set(500, 7, 0, extent_m=3.0, offset_m=-1.5)
    _, keys = voxel_fusion(gs, conf)
    all_keys = torch.floor(gs.means / 0.12).long()
    assert torch.equal(keys, torch.unique(all_keys, dim=0))


def test_far_from_origin_generic_path_matches_reference():
    # keys beyond the packed range (~|k| > 2**20) take the torch.unique(dim=0) path.
    gs, conf = random_set(80, 5, 0, extent_m=0.5, offset_m=2.0e5, dtype=torch.float64)
    fast, k_fast = voxel_fusion(gs, conf)
    ref, k_ref = voxel_fusion_reference(gs, conf)
    assert k_fast.abs().max() > 2**20
    assert torch.equal(k_fast, k_ref)
    # float64, only summation order differs.
    assert_sets_close(fast, ref, rtol=1e-12, atol=1e-9)


def test_pack_unpack_round_trip_and_order():
    g = torch.Generator().manual_seed(0)
    keys = torch.randint(-(2**20), 2**20, (1000, 3), generator=g)
    packed = pack_keys(keys)
    assert torch.equal(unpack_keys(packed), keys)
    assert torch.equal(unpack_keys(torch.unique(packed)), torch.unique(keys, dim=0))
    with pytest.raises(ValueError, match="keys"):
        pack_keys(torch.tensor([[2**20, 0, 0]]))


def test_module_wrapper():
    gs, conf = random_set(50, 3, 2)
    mod = VoxelFusion(voxel_size_m=0.2, temperature=0.5, origin_m=(0.01, 0.02, 0.03))
    a, ka = mod(gs, conf)
    b, kb = voxel_fusion(gs, conf, 0.2, 0.5, (0.01, 0.02, 0.03))
    assert torch.equal(ka, kb)
    assert_sets_close(a, b, rtol=0, atol=0)  # the same computation: bit-identical
    assert "voxel_size_m=0.2" in repr(mod)
    with pytest.raises(ValueError, match="temperature"):
        VoxelFusion(temperature=0)


def test_validation():
    gs, conf = random_set(4, 0, 0)
    with pytest.raises(ValueError, match=r"confidence: expected shape \[4\]"):
        voxel_fusion(gs, conf[:3])
    with pytest.raises(ValueError, match="confidence: contains NaN"):
        voxel_fusion(gs, torch.tensor([0.1, math.nan, 0.2, 0.3]))
    with pytest.raises(ValueError, match="confidence: expected a floating"):
        voxel_fusion(gs, torch.ones(4, dtype=torch.int64))
    with pytest.raises(ValueError, match="voxel_size_m"):
        voxel_fusion(gs, conf, voxel_size_m=0.0)
    with pytest.raises(ValueError, match="voxel_size_m"):
        voxel_fusion(gs, conf, voxel_size_m=math.inf)
    with pytest.raises(ValueError, match="temperature"):
        voxel_fusion(gs, conf, temperature=-1.0)
    with pytest.raises(ValueError, match="origin_m"):
        voxel_fusion(gs, conf, origin_m=(0.0, 0.0))
    with pytest.raises(TypeError, match="gs: expected a GaussianSet"):
        voxel_fusion(gs.means, conf)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    gs, conf = random_set(5000, 0, 8, extent_m=3.0, offset_m=-1.5)
    cpu, k_cpu = voxel_fusion(gs, conf)
    gpu, k_gpu = voxel_fusion(gs.to("cuda"), conf.cuda())
    assert torch.equal(k_gpu.cpu(), k_cpu)
    # float32 atomics on the GPU sum in another order: a few ulps.
    assert_sets_close(gpu.to("cpu"), cpu, rtol=1e-5, atol=1e-6)
