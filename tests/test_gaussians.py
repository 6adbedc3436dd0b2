"""GaussianSet validation, container ops, quaternion helpers and the voxel grid."""

import math

import pytest
import torch

from tgsformer_core.classes import CLASS_NAMES, IGNORE_INDEX, N_CLASSES, PALETTE, class_name
from tgsformer_core.geometry.confidence import primitive_confidence, semantic_entropy
from tgsformer_core.geometry.gaussians import (
    GaussianSet,
    covariance,
    inverse_covariance,
    normalize_quat,
    quat_multiply,
    quat_to_rotmat,
    rotmat_to_quat,
)
from tgsformer_core.geometry.grid import VoxelGrid


def random_set(n: int, d: int = 4, seed: int = 0) -> GaussianSet:
    g = torch.Generator().manual_seed(seed)
    return GaussianSet(
        means=torch.rand(n, 3, generator=g),
        scales=torch.rand(n, 3, generator=g) * 0.1 + 0.01,
        rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=torch.rand(n, generator=g),
        sem_logits=torch.randn(n, 11, generator=g),
        features=torch.randn(n, d, generator=g) if d else None,
    )


def test_classes():
    assert N_CLASSES == 12 and len(CLASS_NAMES) == 12 and CLASS_NAMES[0] == "empty" and CLASS_NAMES[11] == "objects"
    assert PALETTE.shape == (12, 3) and PALETTE.dtype.name == "uint8"
    assert class_name(IGNORE_INDEX) == "unknown" and class_name(3) == "wall"
    with pytest.raises(ValueError, match="label"):
        class_name(12)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("means", torch.full((3, 3), float("nan")), "means: contains NaN"),
        ("scales", torch.zeros(3, 3), "scales: expected > 0"),
        ("scales", torch.ones(3, 2), r"scales: expected shape \[N, 3\]"),
        ("rotations", torch.ones(3, 4), "rotations: expected unit quaternions"),
        ("opacities", torch.full((3,), 1.5), r"opacities: expected values in \[0, 1\]"),
        ("sem_logits", torch.zeros(3, 12), r"sem_logits: expected shape \[N, 11\]"),
        ("features", torch.zeros(2, 4), "features: expected 3 rows"),
        ("means", torch.zeros(3, 3, dtype=torch.int64), "means: expected a floating dtype"),
    ],
)
def test_validation_names_the_field(field, value, match):
    gs = random_set(3)
    with pytest.raises(ValueError, match=match):
        gs.replace(**{field: value})


def test_container_ops():
    a, b = random_set(5, seed=1), random_set(3, seed=2)
    c = GaussianSet.cat([a, b])
    assert len(c) == 8
    torch.testing.assert_close(c[5:].means, b.means, rtol=0, atol=0)
    assert len(c[torch.tensor([0, 2])]) == 2 and len(c[c.opacities > 2]) == 0 and len(c[0]) == 1
    assert c.to(dtype=torch.float64).dtype == torch.float64
    assert c.nbytes() == 8 * (3 + 3 + 4 + 1 + 11 + 4) * 4
    e = GaussianSet.empty(feature_dim=4)
    assert len(e) == 0 and e.feature_dim == 4
    with pytest.raises(ValueError, match="some sets have features"):
        GaussianSet.cat([a, random_set(2, d=0)])


def test_quaternions_against_axis_angle():
    torch.manual_seed(3)
    axis = torch.nn.functional.normalize(torch.randn(16, 3), dim=-1)
    angle = torch.rand(16) * math.pi
    q = torch.cat([torch.cos(angle / 2)[:, None], torch.sin(angle / 2)[:, None] * axis], -1)
    # Rodrigues' formula is an independent reference for wxyz -> R.
    Kx = torch.zeros(16, 3, 3)
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    Kx = Kx - Kx.transpose(1, 2)
    R = torch.eye(3) + torch.sin(angle)[:, None, None] * Kx + (1 - torch.cos(angle))[:, None, None] * Kx @ Kx
    torch.testing.assert_close(quat_to_rotmat(q), R, atol=1e-5, rtol=0)  # float32 trig
    torch.testing.assert_close(quat_to_rotmat(rotmat_to_quat(R)), R, atol=1e-5, rtol=0)
    q2 = normalize_quat(torch.randn(16, 4))
    torch.testing.assert_close(quat_to_rotmat(quat_multiply(q, q2)), R @ quat_to_rotmat(q2), atol=1e-5, rtol=0)


def test_covariance_and_inverse():
    gs = random_set(10)
    cov = covariance(gs.scales, gs.rotations)
    torch.testing.assert_close(cov @ inverse_covariance(gs.scales, gs.rotations), torch.eye(3).expand(10, 3, 3), atol=1e-3, rtol=0)


def test_voxel_grid():
    g = VoxelGrid((1.0, -2.0, 0.5), 0.08, (60, 60, 36))
    c = g.centers()
    assert c.shape == (60, 60, 36, 3)
    torch.testing.assert_close(c[0, 0, 0], torch.tensor([1.04, -1.96, 0.54]))
    torch.testing.assert_close(c[59, 1, 35], torch.tensor([1 + 0.08 * 59.5, -2 + 0.08 * 1.5, 0.5 + 0.08 * 35.5]))
    idx = g.world_to_index(c.reshape(-1, 3))
    assert torch.equal(idx.reshape(60, 60, 36, 3), torch.stack(torch.meshgrid(*[torch.arange(d) for d in g.dims], indexing="ij"), -1))
    assert torch.equal(g.flat_index(idx), torch.arange(g.num_voxels))
    assert not bool(g.contains_index(torch.tensor([60, 0, 0])))
    with pytest.raises(ValueError, match="voxel_size_m"):
        VoxelGrid((0, 0, 0), 0.0, (1, 1, 1))
    with pytest.raises(ValueError, match="dims"):
        VoxelGrid((0, 0, 0), 0.1, (1, 0, 1))


def test_confidence():
    logits = torch.tensor([[20.0] + [0.0] * 10, [0.0] * 11])
    a = torch.tensor([0.5, 1.0])
    c = primitive_confidence(logits, a)
    H = semantic_entropy(logits)
    torch.testing.assert_close(H[1], torch.tensor(math.log(11)))
    torch.testing.assert_close(c[0], torch.tensor(0.5), atol=1e-4, rtol=0)  # entropy ~ 0
    torch.testing.assert_close(c[1], torch.tensor((1 - math.log(11) / 3) ** 3))
    s = primitive_confidence(logits, a, transform="sharp_sigmoid")
    torch.testing.assert_close(s[1], torch.sigmoid(torch.tensor(-10 * (math.log(11) - 1.5))))
    assert not torch.allclose(c, s)
    logits.requires_grad_(True)
    primitive_confidence(logits * 0.3, a).sum().backward()
    assert torch.isfinite(logits.grad).all()
    with pytest.raises(ValueError, match="opacities"):
        primitive_confidence(logits, torch.ones(3))
    with pytest.raises(ValueError, match="transform"):
        primitive_confidence(logits, a, transform="bogus")
