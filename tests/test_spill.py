"""Bounded RAM: spill far regions to safetensors shards, page them back, save / load them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _gaussian_fixtures import one_thread, random_gaussians  # noqa: F401  (one_thread: autouse)

from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.mapping.memory import GaussianMemory
from tgsformer_core.mapping.spill import SpillConfig, SpillError, SpillStore


def _set(rng, n, lo, hi, D=0) -> GaussianSet:
    return random_gaussians(rng, n, lo, hi, opacity=(0.1, 1.0), logit_scale=1.0, feature_dim=D)


def _by_key(mem_or_gs, voxel=0.12) -> dict:
    gs = mem_or_gs.all() if isinstance(mem_or_gs, GaussianMemory) else mem_or_gs
    keys = torch.floor(gs.means / voxel).to(torch.int64)
    order = np.lexsort(keys.numpy().T[::-1])
    return {n: getattr(gs, n)[torch.from_numpy(order)] for n in ("means", "scales", "rotations", "opacities", "sem_logits", "features") if getattr(gs, n) is not None}


def _assert_bit_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for n in a:
        assert a[n].dtype == b[n].dtype and torch.equal(a[n], b[n]), n


def _street(rng, D=4) -> tuple[GaussianMemory, GaussianSet]:
    """Primitives along a 100 m corridor (regions of 8 cells x 0.96 m)."""
    mem = GaussianMemory(voxel_size_m=0.12, feature_dim=D)
    gs = GaussianSet.cat([_set(rng, 150, (x, 0, 0), (x + 3, 3, 2.5), D) for x in range(0, 100, 6)])
    mem.insert(gs)
    return mem, mem.all()


def test_spill_and_page_in_round_trip_bit_equal(tmp_path):
    rng = np.random.default_rng(0)
    mem, before = _street(rng)
    n = len(mem)
    cfg = SpillConfig(max_primitives=n // 2, spill_dir=str(tmp_path / "spill"))
    store = SpillStore(cfg, mem)
    mem.track_changes()
    mem.drain_changes()
    spilled = store.after_frame([0.0, 1.5, 1.2])  # camera at the corridor's start
    assert spilled > 0 and len(mem) <= cfg.low_water * cfg.max_primitives
    assert len(mem) + store.n_spilled == n
    assert len(list((tmp_path / "spill").glob("region_*.safetensors"))) == sum(len(v) for v in store.shards.values())
    # paging is not a map change: nothing journaled
    assert len(mem.drain_changes()) == 0
    # the far regions are on disk; everything near the camera stayed
    means = mem.all().means
    assert float(means[:, 0].max()) < 100 - 1 and float(means[:, 0].min()) < 3
    # walk back to the far end: its regions come back
    store.before_frame([97.0, 1.5, 1.2])
    assert float(mem.all().means[:, 0].max()) > 97
    store.page_in_all()
    assert not store.shards and len(mem) == n
    _assert_bit_equal(_by_key(mem), _by_key(before))
    assert not list((tmp_path / "spill").glob("*.safetensors"))


def test_cap_holds_along_a_walk(tmp_path):
    """A camera walks 120 m inserting primitives around itself; RAM stays under the cap and no
    primitive is lost (in RAM + on disk == inserted)."""
    rng = np.random.default_rng(1)
    mem = GaussianMemory(voxel_size_m=0.12)
    cap = 1500
    store = SpillStore(SpillConfig(max_primitives=cap, page_in_radius_m=6.0, keep_radius_m=8.0), mem)
    inserted = 0
    peak = 0
    for step in range(40):
        x = 3.0 * step
        store.before_frame([x, 1.0, 1.0])
        gs = _set(rng, 150, (x, 0, 0), (x + 2.5, 2.5, 2.5))
        before = len(mem)
        mem.insert(gs)
        inserted += len(mem) - before  # new voxels (merges into the same voxel do not add)
        store.after_frame([x, 1.0, 1.0])
        peak = max(peak, len(mem))
        assert len(mem) <= cap, step
    assert store.stats["spilled_regions"] > 0 and store.stats["cap_unreachable"] == 0
    assert len(mem) + store.n_spilled == inserted
    store.close()


def test_nbytes_cap_and_forget_mode():
    rng = np.random.default_rng(2)
    mem, _ = _street(rng, D=0)
    mb = mem.nbytes() / 2**20
    store = SpillStore(SpillConfig(max_memory_mb=mb / 3, mode="forget"), mem)
    mem.track_changes()
    mem.drain_changes()
    n0 = len(mem)
    forgotten = store.after_frame([0.0, 1.5, 1.0])
    assert forgotten > 0 and not store.shards
    assert mem.nbytes() <= 0.75 * mb / 3 * 2**20 + 1
    ch = mem.drain_changes()  # forgetting is a map change: journaled as removals
    assert ch.n_removed == forgotten == n0 - len(mem)
    store.close()


def test_clearing_radius():
    rng = np.random.default_rng(3)
    mem, _ = _street(rng, D=0)
    store = SpillStore(SpillConfig(clearing_radius_m=20.0), mem)
    store.after_frame([50.0, 1.5, 1.0])
    x = mem.all().means[:, 0]
    region_m = store.region_m
    # whole regions farther than 20 m from the camera are gone; nearer ones stay
    assert float(x.min()) >= 50 - 20 - region_m and float(x.max()) <= 50 + 20 + region_m
    assert float(x.min()) < 35 and float(x.max()) > 65
    store.close()


def test_save_load_with_spilled_shards(tmp_path):
    """pipeline.save_map / load_map keep what is on disk: nothing saved is lost, and the loaded
    global map covers the spilled regions too."""
    from tgsformer_core.runtime.pipeline import MappingPipeline

    rng = np.random.default_rng(4)
    cfg = SpillConfig(max_primitives=300, spill_dir=str(tmp_path / "work"))
    pipe = MappingPipeline.from_checkpoint(spill=cfg)
    D = pipe.memory.feature_dim
    gs = GaussianSet.cat([_set(rng, 120, (x, 0, 0), (x + 2, 2, 2), D) for x in range(0, 60, 10)])
    pipe.memory.insert(gs)
    pipe.spill.after_frame([0.0, 1.0, 1.0])
    assert pipe.spill.n_spilled > 0
    everything = _by_key(pipe.all_gaussians())
    c0, l0, _, _ = pipe.global_map()
    path = tmp_path / "map.safetensors"
    pipe.save_map(path)
    assert (tmp_path / "map.safetensors.spill" / "manifest.json").is_file()
    other = MappingPipeline.from_checkpoint(spill=SpillConfig(max_primitives=300, spill_dir=str(tmp_path / "work2")))
    other.load_map(path)
    assert other.num_primitives == pipe.num_primitives
    _assert_bit_equal(_by_key(other.all_gaussians()), everything)
    c1, l1, _, _ = other.global_map()
    assert len(c0) > 100
    k0 = {tuple(np.floor(c / 0.08).astype(int)): lab for c, lab in zip(c0.astype(np.float64), l0)}
    k1 = {tuple(np.floor(c / 0.08).astype(int)): lab for c, lab in zip(c1.astype(np.float64), l1)}
    assert k0 == k1
    # paging in on the loaded map deletes only its working copies, never the saved shards
    other.spill.page_in_all()
    assert len(list((tmp_path / "map.safetensors.spill").glob("*.safetensors"))) > 0
    # a pipeline without a spill policy still loads every saved primitive
    plain = MappingPipeline.from_checkpoint()
    plain.load_map(path)
    _assert_bit_equal(_by_key(plain.all_gaussians()), everything)
    # saving with nothing spilled removes the stale shard folder
    other.save_map(path)
    assert not (tmp_path / "map.safetensors.spill").exists()


def test_corrupt_shard_is_a_clear_error(tmp_path):
    rng = np.random.default_rng(5)
    mem, _ = _street(rng, D=0)
    store = SpillStore(SpillConfig(max_primitives=len(mem) // 2, spill_dir=str(tmp_path)), mem)
    store.after_frame([0.0, 1.5, 1.0])
    shard = next(iter(store.shards.values()))[0]
    shard.path.write_bytes(shard.path.read_bytes()[:100])
    with pytest.raises(SpillError, match="not a readable shard"):
        store.page_in_all()
