"""The block-sparse global map against the dense splat it replaces (random scenes, fixed seeds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _gaussian_fixtures import one_thread, random_gaussians  # noqa: F401  (one_thread: autouse)

from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import splat_to_grid
from tgsformer_core.mapping.block_map import BlockMap
from tgsformer_core.mapping.memory import GaussianMemory

V = 0.08


def _random_set(rng: np.random.Generator, n: int, lo, hi, scale=(0.02, 0.16)) -> GaussianSet:
    return random_gaussians(rng, n, lo, hi, scale)


def _dense(gs: GaussianSet, margin_m: float = 0.6):
    """The old ``MappingPipeline.global_map``: one grid over the bounding box, on the lattice."""
    lo = (gs.means.min(0).values - margin_m).double().numpy()
    hi = (gs.means.max(0).values + margin_m).double().numpy()
    lo = np.floor(lo / V) * V
    dims = np.maximum(1, np.ceil((hi - lo) / V).astype(int))
    grid = VoxelGrid(lo.tolist(), V, tuple(int(d) for d in dims))
    conf, lab = splat_to_grid(gs, grid).max(-1)
    occ = lab > 0
    idx = occ.nonzero() + torch.from_numpy(np.round(lo / V).astype(np.int64))  # global voxel index
    return _as_dict(idx.numpy(), lab[occ].numpy(), conf[occ].numpy())


def _as_dict(idx, lab, conf) -> dict:
    return {tuple(int(x) for x in i): (int(label), float(c)) for i, label, c in zip(idx, lab, conf)}


def _sparse(bm: BlockMap) -> dict:
    c, lab, conf = bm.occupied()
    idx = np.floor(c.astype(np.float64) / V).astype(np.int64)
    return _as_dict(idx, lab, conf)


def _assert_same(a: dict, b: dict) -> None:
    """Same occupied voxels and labels; probabilities equal up to float summation order.

    A voxel whose two best channels are within float rounding of each other may flip either way
    with the summation order; such near-ties are tolerated, nothing else is.
    """
    only = set(a) ^ set(b)
    diff_lab = [k for k in set(a) & set(b) if a[k][0] != b[k][0]]
    assert len(only) + len(diff_lab) <= max(1, (len(a) + len(b)) // 20000), (len(only), len(diff_lab), len(a))
    common = [k for k in set(a) & set(b) if a[k][0] == b[k][0]]
    ca = np.array([a[k][1] for k in common])
    cb = np.array([b[k][1] for k in common])
    # float32 sums over <= a few hundred Gaussians in a different order: ~1e-6 relative
    np.testing.assert_allclose(ca, cb, rtol=1e-4, atol=1e-5)


def _memory_source(mem: GaussianMemory):
    return mem.query_box


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_block_map_equals_dense_splat(seed):
    rng = np.random.default_rng(seed)
    # a 3 x 2.5 x 2 m scene across block borders (blocks are 1.28 m) and across the origin
    gs = _random_set(rng, 600, (-1.3, -0.9, -0.4), (1.7, 1.6, 1.6))
    # primitives straddling block borders: means within a voxel of a face of the 1.28 m lattice
    border = _random_set(rng, 60, (-0.05, -0.05, -0.05), (0.05, 0.05, 0.05))
    border = border.replace(means=border.means + torch.tensor([1.28, 0.0, 1.28]))
    gs = GaussianSet.cat([gs, border])
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    mem.insert(gs)
    bm = BlockMap(voxel_size_m=V, block_voxels=16, tile_blocks=2)
    bm.update(mem.drain_changes(), _memory_source(mem))
    dense = _dense(mem.all())
    assert len(dense) > 500
    _assert_same(_sparse(bm), dense)
    assert len(bm.blocks) >= 8  # the scene spans several blocks per axis


def test_block_map_small_blocks_and_empty():
    bm = BlockMap(voxel_size_m=V, block_voxels=4, tile_blocks=3)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    bm.update(mem.drain_changes(), mem.query_box)
    assert bm.occupied()[0].shape == (0, 3) and len(bm) == 0
    # one primitive
    one = _random_set(np.random.default_rng(5), 1, (0.3, 0.3, 0.3), (0.31, 0.31, 0.31), scale=(0.1, 0.12))
    one = one.replace(opacities=torch.ones(1))
    mem.insert(one)
    bm.update(mem.drain_changes(), mem.query_box)
    _assert_same(_sparse(bm), _dense(mem.all()))
    assert len(bm) > 1  # 4-voxel blocks: a 0.1 m Gaussian at 3 sigma spans several


@pytest.mark.parametrize("seed", [3, 4])
def test_incremental_updates_equal_rebuild(seed):
    """update / replace / remove / reset through the memory's journal, then compare with a map
    built from scratch from the final memory."""
    rng = np.random.default_rng(seed)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    bm = BlockMap(voxel_size_m=V, tile_blocks=2)
    mem.insert(_random_set(rng, 500, (0, 0, 0), (4, 3, 2)))
    bm.update(mem.drain_changes(), mem.query_box)
    first_blocks = set(bm.blocks)
    bm.take_changed()
    for step in range(3):
        # a frame: query a region, replace it by new primitives (some removed, some added)
        lo = rng.uniform(0, 2.5, 3)
        gs_new = _random_set(rng, 80, lo, lo + 1.5)
        # replace through the public update path: handles from query_fov of a camera over the box
        T = torch.eye(4)
        T[:3, 3] = torch.tensor((lo + 0.6).tolist()) - torch.tensor([0, 0, 3.0])
        Kc = torch.tensor([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
        _, handles = mem.query_fov(Kc, T, (240, 320), 0.1, 8.0)
        mem.update(handles, gs_new)
        if step == 2:  # forget a region (journaled removal)
            mem.take(mem.slots_in_box([3.0, 0, 0], [4.0, 3.0, 2.0]), record=True)
        changes = mem.drain_changes()
        assert changes.n_written > 0 and changes.n_removed >= len(handles) > 0  # merges remove stored ones too
        bm.update(changes, mem.query_box)
        assert bm.n_dirty == 0
    changed = bm.take_changed()
    assert changed  # something was re-splatted and differs
    fresh = BlockMap(voxel_size_m=V, tile_blocks=2)
    all_mem = GaussianMemory(voxel_size_m=0.12)
    all_mem.track_changes()
    all_mem.insert(mem.all())
    fresh.update(all_mem.drain_changes(), all_mem.query_box)
    assert set(fresh.blocks) == set(bm.blocks)
    for k in fresh.blocks:  # identical gathers -> identical splats, bit for bit
        a, b = fresh.blocks[k], bm.blocks[k]
        np.testing.assert_array_equal(a.index, b.index)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_allclose(a.confidences, b.confidences, rtol=1e-5, atol=1e-6)
    _assert_same(_sparse(bm), _dense(mem.all()))
    # a reset empties the map and reports every former block as changed
    mem.reset()
    bm.update(mem.drain_changes(), mem.query_box)
    assert len(bm) == 0 and bm.n_voxels == 0
    assert set(bm.take_changed()) >= first_blocks & set(fresh.blocks)


def test_two_rooms_far_apart_no_dense_grid():
    """Two clusters 80 m apart (the dense bounding box would be ~10^9 voxels)."""
    rng = np.random.default_rng(7)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    mem.insert(GaussianSet.cat([_random_set(rng, 300, (0, 0, 0), (2, 2, 2)), _random_set(rng, 300, (80, 40, 0), (82, 42, 2))]))
    bm = BlockMap(voxel_size_m=V)
    bm.update(mem.drain_changes(), mem.query_box)
    c, _, _ = bm.occupied()
    assert c[:, 0].min() < 2.5 and c[:, 0].max() > 79.5
    assert len(bm) < 100  # a few blocks per room, none in between
    span = (c.max(0) - c.min(0)) / V
    assert math.prod(span.tolist()) > 1e7


def test_blocks_reached_brute_force():
    """The dirty-block bound against a loop over voxel centres near each primitive."""
    rng = np.random.default_rng(11)
    bm = BlockMap(voxel_size_m=V, block_voxels=4)
    means = torch.tensor(rng.uniform(-1, 1, size=(40, 3)))
    sc = torch.tensor(rng.uniform(0.01, 0.2, size=40))
    got = set(bm.blocks_reached(means, sc).tolist())
    from tgsformer_core.geometry.cavf import pack_keys

    for m, s in zip(means.numpy(), sc.numpy()):
        e = 3.0 * s
        lo = np.ceil((m - e) / V - 0.5).astype(int)
        hi = np.floor((m + e) / V - 0.5).astype(int)
        for ix in range(lo[0], hi[0] + 1):
            for iy in range(lo[1], hi[1] + 1):
                for iz in range(lo[2], hi[2] + 1):
                    b = np.floor_divide([ix, iy, iz], 4)
                    assert int(pack_keys(torch.tensor([b]))[0]) in got
    assert bm.blocks_reached(means[:0], sc[:0]).size == 0
