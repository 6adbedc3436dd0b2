"""GaussianMemory: indexed frustum query vs brute force, update invariants, files, reset."""

from __future__ import annotations

import math
import os

import pytest
import torch

from tgsformer_core.geometry._torch_impl import voxel_fusion_reference
from tgsformer_core.geometry.cavf import voxel_fusion
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat, quat_to_rotmat
from tgsformer_core.mapping import memory as memory_module
from tgsformer_core.mapping.memory import GaussianMemory

VOX = 0.12
HW = (48, 64)
K = torch.tensor([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])


def random_prims(n: int, g: torch.Generator, lo_m, hi_m, feature_dim: int = 0, dtype=torch.float32) -> GaussianSet:
    lo, hi = torch.tensor(lo_m, dtype=dtype), torch.tensor(hi_m, dtype=dtype)
    return GaussianSet(
        means=lo + (hi - lo) * torch.rand(n, 3, generator=g, dtype=dtype),
        scales=0.01 + 0.05 * torch.rand(n, 3, generator=g, dtype=dtype),
        rotations=normalize_quat(torch.randn(n, 4, generator=g, dtype=dtype)),
        opacities=torch.rand(n, generator=g, dtype=dtype),
        sem_logits=3 * torch.randn(n, 11, generator=g, dtype=dtype),
        features=torch.randn(n, feature_dim, generator=g, dtype=dtype) if feature_dim else None,
    )


def random_map(n_voxels: int, seed: int, extent_m=(6.0, 6.0, 3.0), feature_dim: int = 0, dtype=torch.float32, **kw) -> GaussianMemory:
    """A memory with one random primitive in each of ``n_voxels`` distinct random voxels."""
    g = torch.Generator().manual_seed(seed)
    dims = [int(e / VOX) for e in extent_m]
    flat = torch.randperm(math.prod(dims), generator=g)[:n_voxels]
    idx = torch.stack([flat // (dims[1] * dims[2]), (flat // dims[2]) % dims[1], flat % dims[2]], 1)
    idx = idx - torch.tensor([dims[0] // 2, dims[1] // 2, 0])  # straddle the origin: negative keys too
    gs = random_prims(n_voxels, g, (0, 0, 0), (1, 1, 1), feature_dim, dtype)
    gs = gs.replace(means=((idx.to(dtype) + 0.05 + 0.9 * gs.means) * VOX))
    mem = GaussianMemory(voxel_size_m=VOX, feature_dim=feature_dim, dtype=dtype, **kw)
    mem.insert(gs)
    return mem


def random_pose(g: torch.Generator, centre_m=(0.0, 0.0, 1.5), spread_m: float = 2.0, dtype=torch.float32) -> torch.Tensor:
    q = normalize_quat(torch.randn(4, generator=g, dtype=torch.float64))
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = quat_to_rotmat(q)
    T[:3, 3] = torch.tensor(centre_m, dtype=torch.float64) + spread_m * (2 * torch.rand(3, generator=g, dtype=torch.float64) - 1)
    return T.to(dtype)


def brute_force_fov(means: torch.Tensor, K, T, hw, near, far) -> torch.Tensor:
    """Independent per-point projection (float64) -> [N] bool."""
    Kd, Td = K.double(), T.double()
    out = []
    for p in means.double():
        pc = Td[:3, :3].T @ (p - Td[:3, 3])
        z = float(pc[2])
        if not (near <= z <= far):
            out.append(False)
            continue
        uvw = Kd @ pc
        u, v = float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])
        out.append(0 <= u < hw[1] and 0 <= v < hw[0])
    return torch.tensor(out, dtype=torch.bool)


def sorted_by_key(gs: GaussianSet, voxel=VOX):
    k = torch.floor(gs.means / voxel).long()
    order = torch.argsort((k[:, 0] * 10**6 + k[:, 1]) * 10**6 + k[:, 2])
    return gs[order], k[order]


def assert_same_set(a: GaussianSet, b: GaussianSet, **tol):
    (a, ka), (b, kb) = sorted_by_key(a), sorted_by_key(b)
    assert torch.equal(ka, kb)
    for name in ("means", "scales", "rotations", "opacities", "sem_logits", "features"):
        ta, tb = getattr(a, name), getattr(b, name)
        assert (ta is None) == (tb is None)
        if ta is not None:
            torch.testing.assert_close(ta, tb, **tol, msg=lambda m, name=name: f"{name}: {m}")


def check_invariants(mem: GaussianMemory):
    gs, keys = mem.all(), mem.keys()
    assert len(gs) == len(mem) == keys.shape[0]
    assert torch.equal(keys, torch.floor(gs.means / mem.voxel_size_m).long())
    assert torch.unique(keys, dim=0).shape[0] == len(mem)  # at most one primitive per voxel


# -- query_fov ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("cell_size_m", [0.05, 0.5, 1.0, 3.0])
def test_query_fov_matches_brute_force(seed, cell_size_m):
    # float64 storage so the index and the independent float64 projection agree on boundaries.
    mem = random_map(1500, seed, dtype=torch.float64, cell_size_m=cell_size_m)
    all_gs = mem.all()
    g = torch.Generator().manual_seed(100 + seed)
    for near, far in ((0.1, 2.0), (0.5, 4.0), (0.0, 50.0)):  # 50 m: box larger than the map
        T = random_pose(g, dtype=torch.float64)
        gs, handles = mem.query_fov(K, T, HW, near, far)
        expect = brute_force_fov(all_gs.means, K, T, HW, near, far)
        assert len(gs) == int(expect.sum()) == handles.numel()
        assert_same_set(gs, all_gs[expect], rtol=0, atol=0)  # copies of stored values: exact
        bf, h_bf = mem.query_fov(K, T, HW, near, far, method="brute_force")
        assert torch.equal(handles, h_bf)
    assert len(all_gs) == 1500


def test_query_fov_nonempty_and_outside_map():
    mem = random_map(3000, 3)
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.0, 0.0, 1.5])  # looking along +z (up) from inside the slab
    gs, h = mem.query_fov(K, T, HW, 0.1, 4.0)
    assert len(gs) > 10
    T[:3, 3] = torch.tensor([500.0, 500.0, 0.0])  # far from every primitive
    gs, h = mem.query_fov(K, T, HW, 0.1, 4.0)
    assert len(gs) == 0 and h.numel() == 0 and h.dtype == torch.int64


def test_query_fov_validation():
    mem = random_map(10, 0)
    T = torch.eye(4)
    with pytest.raises(ValueError, match="K: expected a"):
        mem.query_fov(K[:2], T, HW, 0.1, 2.0)
    with pytest.raises(ValueError, match="T_world_cam"):
        mem.query_fov(K, T[:3], HW, 0.1, 2.0)
    with pytest.raises(ValueError, match="near_m, far_m"):
        mem.query_fov(K, T, HW, 2.0, 1.0)
    with pytest.raises(ValueError, match="image_hw"):
        mem.query_fov(K, T, (0, 10), 0.1, 2.0)
    bad = K.clone()
    bad[2, 2] = 2.0
    with pytest.raises(ValueError, match="last row"):
        mem.query_fov(bad, T, HW, 0.1, 2.0)
    with pytest.raises(ValueError, match="method"):
        mem.query_fov(K, T, HW, 0.1, 2.0, method="fast")


# -- update ------------------------------------------------------------------------------------
def expected_after_update(stored: GaussianSet, removed: torch.Tensor, fused: GaussianSet, mem: GaussianMemory) -> GaussianSet:
    """Reference result: stored minus removed, plus fused, voxels with >1 member merged by CAVF."""
    keep = stored[~removed]
    combined = GaussianSet.cat([keep, fused])
    keys = torch.floor(combined.means / VOX).long()
    _, inv, counts = torch.unique(keys, dim=0, return_inverse=True, return_counts=True)
    multi = counts[inv] > 1
    conf = primitive_confidence(combined.sem_logits, combined.opacities, mem.confidence_p, mem.confidence_h_max)
    merged, _ = voxel_fusion_reference(combined[multi], conf[multi], VOX, mem.temperature)
    return GaussianSet.cat([combined[~multi], merged])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_update_frame_cycle_matches_reference(seed):
    mem = random_map(2500, seed, feature_dim=3)
    g = torch.Generator().manual_seed(seed)
    for _ in range(3):
        T = random_pose(g, spread_m=1.0)
        before = mem.all()
        hist, handles = mem.query_fov(K, T, HW, 0.1, 3.0)
        in_fov = brute_force_fov(before.means, K, T, HW, 0.1, 3.0)
        # "network output": the retrieved primitives nudged, plus new local primitives around the
        # camera (some land in out-of-FOV voxels that are still stored -> must merge there).
        moved = hist.replace(means=hist.means + 0.03 * torch.randn(hist.means.shape, generator=g))
        local = random_prims(400, g, (T[:3, 3] - 1.0).tolist(), (T[:3, 3] + 1.0).tolist(), feature_dim=3)
        both = GaussianSet.cat([moved, local])
        conf = primitive_confidence(both.sem_logits, both.opacities)
        fused, _ = voxel_fusion(both, conf, VOX, 0.2)
        mem.update(handles, fused)
        check_invariants(mem)
        # float32 CAVF, fast vs reference order of sums: a few ulps.
        assert_same_set(mem.all(), expected_after_update(before, in_fov, fused, mem), rtol=1e-5, atol=1e-6)


def test_collision_with_out_of_fov_primitive_fuses():
    mem = GaussianMemory(voxel_size_m=VOX)
    a = GaussianSet(
        means=torch.tensor([[0.05, 0.05, -1.0 + 0.05]]),  # voxel (0, 0, -9): behind the camera
        scales=torch.full((1, 3), 0.05),
        rotations=torch.tensor([[1.0, 0, 0, 0]]),
        opacities=torch.tensor([0.9]),
        sem_logits=torch.tensor([[8.0] + [0.0] * 10]),
    )
    mem.insert(a)
    hist, handles = mem.query_fov(K, torch.eye(4), HW, 0.1, 3.0)  # looks along +z: a is not seen
    assert len(hist) == 0
    b = a.replace(means=torch.tensor([[0.1, 0.02, -1.0 + 0.1]]), opacities=torch.tensor([0.3]), sem_logits=torch.zeros(1, 11))
    mem.update(handles, b)
    assert len(mem) == 1
    both = GaussianSet.cat([a, b])
    conf = primitive_confidence(both.sem_logits, both.opacities, 3.0, 3.0)
    expect, _ = voxel_fusion_reference(both, conf, VOX, 0.2)
    assert_same_set(mem.all(), expect, rtol=1e-6, atol=1e-7)  # one 2-member CAVF in float32


def test_duplicates_inside_inserted_set_fuse():
    g = torch.Generator().manual_seed(5)
    gs = random_prims(300, g, (-0.4, -0.4, -0.4), (0.4, 0.4, 0.4), feature_dim=2)  # ~300 into ~300 voxels
    mem = GaussianMemory(voxel_size_m=VOX, feature_dim=2)
    mem.insert(gs)
    check_invariants(mem)
    conf = primitive_confidence(gs.sem_logits, gs.opacities)
    expect, _ = voxel_fusion_reference(gs, conf, VOX, 0.2)
    assert len(mem) == len(expect) < 300
    assert_same_set(mem.all(), expect, rtol=1e-5, atol=1e-6)  # float32 CAVF vs reference: ulps


def test_replacing_handles_and_len():
    mem = random_map(800, 4)
    n0 = len(mem)
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.0, 0.0, 0.2])
    hist, handles = mem.query_fov(K, T, HW, 0.1, 3.0)
    assert len(hist) > 0
    mem.update(handles, GaussianSet.empty())  # drop everything seen
    assert len(mem) == n0 - len(hist)
    assert len(mem.query_fov(K, T, HW, 0.1, 3.0)[0]) == 0
    hist2, h2 = mem.query_fov(K, T, HW, 0.1, 3.0)
    mem.update(h2, hist)  # put them back (their voxels are free again)
    assert len(mem) == n0
    check_invariants(mem)


def test_handles_invalid_after_update_and_errors_leave_memory_unchanged():
    mem = random_map(500, 6, feature_dim=2)
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.0, 0.0, 0.2])
    hist, handles = mem.query_fov(K, T, HW, 0.1, 3.0)
    assert handles.numel() > 1
    before = mem.all()
    with pytest.raises(ValueError, match="features: expected feature_dim 2"):
        mem.update(handles, GaussianSet.empty(feature_dim=3))
    with pytest.raises(ValueError, match="duplicates"):
        mem.update(torch.cat([handles, handles[:1]]), hist)
    with pytest.raises(ValueError, match="handles: expected a \\[K\\] int64"):
        mem.update(handles.int(), hist)
    with pytest.raises(ValueError, match="handles: unknown"):
        mem.update(handles | 0xFFFFFF, hist)
    far = hist[:1].replace(means=torch.tensor([[1.0e6, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="fused.means"):
        mem.update(handles, far)
    assert_same_set(mem.all(), before, rtol=0, atol=0)
    mem.update(handles, hist)
    with pytest.raises(ValueError, match="stale"):
        mem.update(handles, hist)  # consumed
    _, h = mem.query_fov(K, T, HW, 0.1, 3.0)
    mem.insert(GaussianSet.empty(feature_dim=2))  # any mutation invalidates outstanding handles
    with pytest.raises(ValueError, match="stale"):
        mem.update(h, hist)


def test_growth_free_slots_and_detached_storage():
    g = torch.Generator().manual_seed(7)
    mem = GaussianMemory(voxel_size_m=VOX, initial_capacity=4)
    gs = random_prims(100, g, (0, 0, 0), (10, 10, 1))
    gs = gs.replace(means=gs.means.clone().requires_grad_(True))
    mem.insert(gs)
    assert mem.capacity >= len(mem) and not mem.all().means.requires_grad
    for _ in range(5):  # steady state: replace what is seen, capacity no longer grows
        cap = mem.capacity
        T = random_pose(g, centre_m=(5.0, 5.0, 0.5), spread_m=3.0)
        hist, h = mem.query_fov(K, T, HW, 0.0, 20.0)
        mem.update(h, hist)
        assert mem.capacity == cap
    check_invariants(mem)
    assert mem.nbytes() == len(mem) * (4 * 22 + 8)  # float32 attributes + int64 key
    assert_same_set(mem.all(), voxel_fusion(gs.detach(), primitive_confidence(gs.sem_logits, gs.opacities).detach())[0], rtol=1e-6, atol=1e-6)


def test_dtype_and_device_conversion_on_insert():
    g = torch.Generator().manual_seed(8)
    mem = GaussianMemory(dtype=torch.float32)
    mem.insert(random_prims(20, g, (0, 0, 0), (5, 5, 5), dtype=torch.float64))
    assert mem.all().dtype == torch.float32 and len(mem) == 20


def test_reset():
    mem = random_map(300, 9)
    _, h = mem.query_fov(K, torch.eye(4), HW, 0.1, 3.0)
    mem.reset()
    assert len(mem) == 0 and mem.nbytes() == 0 and len(mem.all()) == 0 and mem.keys().shape == (0, 3)
    assert len(mem.query_fov(K, torch.eye(4), HW, 0.1, 3.0)[0]) == 0
    if h.numel():
        with pytest.raises(ValueError, match="stale"):
            mem.update(h, GaussianSet.empty())
    mem.insert(random_prims(5, torch.Generator().manual_seed(0), (0, 0, 0), (3, 3, 3)))
    assert len(mem) == 5


def test_constructor_validation():
    with pytest.raises(ValueError, match="voxel_size_m"):
        GaussianMemory(voxel_size_m=0)
    with pytest.raises(ValueError, match="feature_dim"):
        GaussianMemory(feature_dim=-1)
    with pytest.raises(ValueError, match="cell_size_m"):
        GaussianMemory(cell_size_m=float("nan"))
    assert GaussianMemory(voxel_size_m=0.12, cell_size_m=1.0).cell_size_m == pytest.approx(0.96)


# -- files ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("feature_dim,dtype", [(0, torch.float32), (5, torch.float64)])
def test_save_load_round_trip_exact(tmp_path, feature_dim, dtype):
    mem = random_map(700, 10, feature_dim=feature_dim, dtype=dtype, temperature=0.3, confidence_p=2.0, cell_size_m=0.5)
    path = tmp_path / "map.safetensors"
    mem.save(path)
    back = GaussianMemory.load(path)
    assert back.config() == mem.config() and back.dtype == dtype and len(back) == len(mem)
    (a, ka), (b, kb) = sorted_by_key(mem.all()), sorted_by_key(back.all())
    assert torch.equal(ka, kb)
    for name in ("means", "scales", "rotations", "opacities", "sem_logits", "features"):
        ta, tb = getattr(a, name), getattr(b, name)
        assert (ta is None and tb is None) or torch.equal(ta, tb), name  # bit-exact
    T = random_pose(torch.Generator().manual_seed(1))
    assert_same_set(back.query_fov(K, T, HW, 0.1, 3.0)[0], mem.query_fov(K, T, HW, 0.1, 3.0)[0], rtol=0, atol=0)
    empty = GaussianMemory(feature_dim=feature_dim)
    empty.save(tmp_path / "empty.safetensors")
    assert len(GaussianMemory.load(tmp_path / "empty.safetensors")) == 0


def test_load_errors(tmp_path):
    mem = random_map(50, 11, feature_dim=4)
    path = tmp_path / "map.safetensors"
    mem.save(path)
    with pytest.raises(ValueError, match="feature_dim: expected 8, the file holds 4"):
        GaussianMemory.load(path, feature_dim=8)
    data = path.read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable safetensors"):
        GaussianMemory.load(tmp_path / "trunc.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x07" * 100)
    with pytest.raises(ValueError, match="not a readable safetensors"):
        GaussianMemory.load(tmp_path / "junk.safetensors")
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(2)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(ValueError, match="format"):
        GaussianMemory.load(tmp_path / "other.safetensors")
    # flip bytes inside the tensor data (the header stays valid): the key check catches it
    header_len = int.from_bytes(data[:8], "little")
    bad = bytearray(data)
    start = 8 + header_len
    bad[start : start + 64] = bytes(64 * [0x3F])
    (tmp_path / "flipped.safetensors").write_bytes(bytes(bad))
    with pytest.raises(ValueError, match="corrupted|invalid"):
        GaussianMemory.load(tmp_path / "flipped.safetensors")
    with pytest.raises(FileNotFoundError):
        GaussianMemory.load(tmp_path / "missing.safetensors")


def test_atomic_save_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "map.safetensors"
    first = random_map(100, 12)
    first.save(path)
    before = path.read_bytes()

    def crashing_write(p, data):  # writes part of the file, then the process "dies"
        with open(p, "wb") as f:
            f.write(data[: len(data) // 3])
        raise OSError("disk full")

    monkeypatch.setattr(memory_module, "_write_file", crashing_write)
    with pytest.raises(OSError, match="disk full"):
        random_map(900, 13).save(path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["map.safetensors"]  # no temp file left behind
    assert len(GaussianMemory.load(path)) == 100


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_query_and_update_match_cpu():
    cpu = random_map(3000, 14, feature_dim=2)
    gpu = GaussianMemory(voxel_size_m=VOX, feature_dim=2, device="cuda")
    gpu.insert(cpu.all())
    g = torch.Generator().manual_seed(0)
    for _ in range(3):
        T = random_pose(g, spread_m=1.0)
        hc, h_cpu = cpu.query_fov(K, T, HW, 0.1, 3.0)
        hg, h_gpu = gpu.query_fov(K.cuda(), T.cuda(), HW, 0.1, 3.0)
        assert_same_set(hg.to("cpu"), hc, rtol=0, atol=0)
        cpu.update(h_cpu, hc)
        gpu.update(h_gpu, hg)
    # GPU matmul rounding may differ on boundary points: compare the final maps with ulps.
    assert_same_set(gpu.all().to("cpu"), cpu.all(), rtol=1e-5, atol=1e-6)


def test_accumulating_memory_keeps_every_primitive(tmp_path):
    """fuse=False (the no-CAVF / TGSFormer-C baselines): nothing merges, size grows per insert."""
    from tgsformer_core.geometry.gaussians import normalize_quat

    g = torch.Generator().manual_seed(5)
    n = 50
    gs = GaussianSet(
        means=torch.rand(n, 3, generator=g) * 0.1,  # all in one 0.12 m voxel
        scales=torch.full((n, 3), 0.05),
        rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=torch.rand(n, generator=g),
        sem_logits=torch.randn(n, 11, generator=g),
    )
    acc = GaussianMemory(fuse=False)
    acc.insert(gs)
    acc.insert(gs)
    assert len(acc) == 2 * n
    fused = GaussianMemory()
    fused.insert(gs)
    fused.insert(gs)
    assert len(fused) == 1
    acc.save(tmp_path / "acc.safetensors")
    back = GaussianMemory.load(tmp_path / "acc.safetensors")
    assert not back.fuse and len(back) == 2 * n
