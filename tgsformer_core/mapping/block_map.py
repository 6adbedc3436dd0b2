"""A block-sparse global occupancy map, re-splatted only where the memory changed.

The global map is the Gaussian memory splatted (paper eqs. 2-5) on the world lattice of
``voxel_size_m`` voxels (voxel ``i`` spans ``[i v, (i + 1) v)`` per axis, as
``MappingPipeline.global_map`` always placed it). Voxels live in cubic blocks of
``block_voxels``^3 keyed by the block index ``floor(i / block_voxels)``, created on demand: there
is no bounding-box grid and no extent limit other than memory (and the ~10^5 km key range).

Updates are incremental. The memory journals every primitive it writes or removes
(:class:`~tgsformer_core.mapping.memory.MemoryChanges`); a primitive can only change the voxels
whose centre lies within ``radius_sigma * max_scale_m`` of its mean on every axis (the ellipsoid's
axis-aligned bound), so :meth:`BlockMap.mark` marks the blocks holding such centres dirty, and
:meth:`BlockMap.update` re-splats only those, from every primitive that can reach them. The
result equals splatting the whole memory on one dense grid voxel for voxel, up to float
summation order (tests/test_block_map.py checks both, and incremental vs rebuilt).

Work is done per *tile* of ``tile_blocks``^3 blocks: the dirty blocks of one tile are splatted
together on their bounding grid (at most ``(tile_blocks * block_voxels)^3`` voxels), which bounds
the memory of one splat and amortises its fixed cost over neighbouring blocks.

Two phases, so a caller can hold its memory lock only for the first:
:meth:`BlockMap.prepare` drains the dirty set and gathers the primitives each tile needs (a
consistent snapshot, copies); :meth:`BlockMap.apply` splats them and replaces the blocks.
Not thread-safe by itself: one owner calls ``mark`` / ``prepare`` / ``apply``.

Stored per block are the voxels whose most probable class is occupied (``1..11``) and that
class's probability, so a ``min_confidence`` threshold is applied when reading, not when
building (changing it needs no rebuild).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from tgsformer_core.classes import IGNORE_INDEX
from tgsformer_core.errors import ConfigError
from tgsformer_core.geometry.cavf import pack_keys, unpack_keys
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import splat_to_grid
from tgsformer_core.mapping.memory import MemoryChanges

GaussianSource = Callable[[Sequence[float], Sequence[float]], GaussianSet]
"""``source(lo_m, hi_m)``: every primitive whose mean lies in the closed world box (metres)."""

MAX_PAIRS_PER_CHUNK = 2**20
"""(Gaussian, voxel) pairs splatted at once by the block map: ~100 MiB of temporaries at most
(``splat_to_grid``'s default of 2^22 cost ~400 MiB of RSS in the scale benchmark)."""

_SLACK_VOXELS = 1.0
"""Dirty ranges are widened by this many voxels against float rounding (cheap and safe)."""


@dataclass
class Block:
    """Occupied voxels of one block (sorted by local index)."""

    index: np.ndarray  # [M] int16 local flat index (ix * B + iy) * B + iz, 0 <= i* < B
    labels: np.ndarray  # [M] uint16 class 1..11
    confidences: np.ndarray  # [M] float32 probability of that class

    def __len__(self) -> int:
        return int(self.index.shape[0])


@dataclass
class _Tile:
    blocks: np.ndarray  # [T] int64 packed keys of the dirty blocks in this tile
    lo_block: np.ndarray  # [3] int64 first block of the splat grid
    dims_blocks: np.ndarray  # [3] int64 blocks along x, y, z
    gaussians: GaussianSet


@dataclass
class SplatJob:
    """Primitives gathered by :meth:`BlockMap.prepare` for the dirty blocks (one snapshot)."""

    tiles: list[_Tile] = field(default_factory=list)
    gather_s: float = 0.0

    @property
    def n_blocks(self) -> int:
        return sum(len(t.blocks) for t in self.tiles)


class BlockMap:
    """Block-sparse global map; see the module docstring.

    Args:
        voxel_size_m: voxel edge (the node's global map: 0.08 m, Occ-ScanNet's).
        block_voxels: voxels per block edge (16: 1.28 m blocks at 0.08 m); at most 32.
        radius_sigma: Mahalanobis cut-off of the splat (``splat_to_grid``'s, 3).
        tile_blocks: blocks per tile edge, the unit of one splat call.
        max_pairs_per_chunk: splat memory knob (see ``splat_to_grid``).
    """

    def __init__(
        self,
        voxel_size_m: float = 0.08,
        block_voxels: int = 16,
        radius_sigma: float = 3.0,
        tile_blocks: int = 4,
        max_pairs_per_chunk: int = MAX_PAIRS_PER_CHUNK,
    ) -> None:
        v = float(voxel_size_m)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"voxel_size_m: expected a finite number > 0, got {voxel_size_m!r}")
        if isinstance(block_voxels, bool) or not isinstance(block_voxels, int) or not 1 <= block_voxels <= 32:
            raise ConfigError(f"block_voxels: expected an int in [1, 32], got {block_voxels!r}")
        if isinstance(tile_blocks, bool) or not isinstance(tile_blocks, int) or tile_blocks < 1:
            raise ConfigError(f"tile_blocks: expected an int >= 1, got {tile_blocks!r}")
        r = float(radius_sigma)
        if not (math.isfinite(r) and r > 0):
            raise ConfigError(f"radius_sigma: expected a finite number > 0, got {radius_sigma!r}")
        self.voxel_size_m = v
        self.block_voxels = block_voxels
        self.radius_sigma = r
        self.tile_blocks = tile_blocks
        self.max_pairs_per_chunk = max_pairs_per_chunk
        self.blocks: dict[int, Block] = {}
        self.max_scale_m = 0.0
        """Largest scale of any primitive marked so far (bounds every primitive's reach)."""
        self._dirty: set[int] = set()
        self._changed: set[int] = set()
        self._n_voxels = 0

    # -- geometry ----------------------------------------------------------------------------
    @property
    def block_size_m(self) -> float:
        return self.block_voxels * self.voxel_size_m

    @property
    def reach_m(self) -> float:
        """How far (per axis) any marked primitive can reach: ``radius_sigma * max_scale_m``."""
        return self.radius_sigma * self.max_scale_m

    def blocks_reached(self, means: Tensor, max_scale_m: Tensor) -> np.ndarray:
        """Packed keys (``[U] int64``, unique) of the blocks holding a voxel centre within
        ``radius_sigma * max_scale_m`` of one of ``means: [K, 3]`` (world metres) per axis."""
        if means.shape[0] == 0:
            return np.zeros(0, np.int64)
        m = means.detach().double().cpu()
        e = (self.radius_sigma * max_scale_m.detach().double().cpu())[:, None]
        v, B = self.voxel_size_m, self.block_voxels
        lo = torch.ceil((m - e) / v - 0.5 - _SLACK_VOXELS).to(torch.int64)
        hi = torch.floor((m + e) / v - 0.5 + _SLACK_VOXELS).to(torch.int64)
        blo = torch.div(lo, B, rounding_mode="floor")
        bhi = torch.div(hi, B, rounding_mode="floor")
        n = (bhi - blo + 1).clamp_min(1)  # [K, 3] blocks per axis
        per = n.prod(1)
        item = torch.repeat_interleave(torch.arange(per.numel()), per)
        j = torch.arange(int(per.sum())) - (torch.cumsum(per, 0) - per)[item]
        ny, nz = n[item, 1], n[item, 2]
        bx = blo[item, 0] + torch.div(j, ny * nz, rounding_mode="floor")
        by = blo[item, 1] + torch.div(j, nz, rounding_mode="floor") % ny
        bz = blo[item, 2] + j % nz
        return np.unique(pack_keys(torch.stack([bx, by, bz], 1)).numpy())

    # -- state -------------------------------------------------------------------------------
    def __len__(self) -> int:
        """Blocks holding at least one occupied voxel."""
        return len(self.blocks)

    @property
    def n_voxels(self) -> int:
        """Occupied voxels over every block (before any ``min_confidence`` threshold)."""
        return self._n_voxels

    @property
    def n_dirty(self) -> int:
        return len(self._dirty)

    def nbytes(self) -> int:
        """Bytes of the stored voxels (index + label + confidence)."""
        return self._n_voxels * (2 + 2 + 4)

    def clear(self) -> None:
        """Drop every block; they all count as changed (a consumer must clear them)."""
        self._changed.update(self.blocks)
        self.blocks.clear()
        self._dirty.clear()
        self._n_voxels = 0
        self.max_scale_m = 0.0

    def mark(self, changes: MemoryChanges) -> int:
        """Mark dirty the blocks that the changed primitives can reach (a reset clears the map
        first). Returns the number of blocks newly marked."""
        if changes.reset:
            self.clear()
        if len(changes) == 0:
            return 0
        self.max_scale_m = max(self.max_scale_m, float(changes.max_scale_m.max()))
        keys = self.blocks_reached(changes.means, changes.max_scale_m)
        before = len(self._dirty)
        self._dirty.update(keys.tolist())
        return len(self._dirty) - before

    def mark_keys(self, keys: Iterable[int]) -> None:
        """Mark blocks dirty by packed key (keys from :meth:`blocks_reached`)."""
        self._dirty.update(keys)

    def take_changed(self) -> list[int]:
        """Packed keys of the blocks whose content changed (or that were emptied) since the
        previous call, sorted; the caller publishes them."""
        out, self._changed = sorted(self._changed), set()
        return out

    # -- the two phases ----------------------------------------------------------------------
    def prepare(self, source: GaussianSource) -> SplatJob:
        """Drain the dirty set into tiles and gather, per tile, every primitive that can reach
        its voxel centres: ``source(lo, hi)`` over the tile's dirty-block box widened by
        :attr:`reach_m`. Hold the memory's lock around this call only."""
        t0 = time.perf_counter()
        job = SplatJob()
        if not self._dirty:
            return job
        keys = np.array(sorted(self._dirty), dtype=np.int64)
        self._dirty.clear()
        b3 = unpack_keys(torch.from_numpy(keys)).numpy()
        tile = np.floor_divide(b3, self.tile_blocks)
        order = np.lexsort((tile[:, 2], tile[:, 1], tile[:, 0]))
        keys, b3, tile = keys[order], b3[order], tile[order]
        _, starts = np.unique(tile, axis=0, return_index=True)
        starts = np.sort(starts)
        bounds = list(starts[1:]) + [len(keys)]
        bm, reach = self.block_size_m, self.reach_m
        for a, b in zip(starts.tolist(), bounds):
            lo_b = b3[a:b].min(0)
            hi_b = b3[a:b].max(0)
            lo_m = lo_b * bm - reach
            hi_m = (hi_b + 1) * bm + reach
            job.tiles.append(_Tile(keys[a:b], lo_b, hi_b - lo_b + 1, source(lo_m.tolist(), hi_m.tolist())))
        job.gather_s = time.perf_counter() - t0
        return job

    @torch.no_grad()
    def apply(self, job: SplatJob) -> int:
        """Splat each tile and replace its dirty blocks; returns the blocks processed."""
        B, v = self.block_voxels, self.voxel_size_m
        for t in job.tiles:
            fresh: dict[int, Block] = {}
            if len(t.gaussians):
                grid = VoxelGrid((t.lo_block * B * v).tolist(), v, (t.dims_blocks * B).tolist())
                probs = splat_to_grid(t.gaussians, grid, self.radius_sigma, self.max_pairs_per_chunk)
                conf, lab = probs.max(-1)
                occ = (lab > 0) & (lab != IGNORE_INDEX)
                idx = occ.nonzero()  # [M, 3] tile-grid voxel indices, sorted
                if idx.shape[0]:
                    lab_o = lab[occ].cpu().numpy().astype(np.uint16)
                    conf_o = conf[occ].cpu().numpy().astype(np.float32)
                    idx = idx.cpu()
                    blk = torch.div(idx, B, rounding_mode="floor") + torch.from_numpy(t.lo_block)
                    local = idx % B
                    bkey = pack_keys(blk).numpy()
                    flat = ((local[:, 0] * B + local[:, 1]) * B + local[:, 2]).numpy().astype(np.int16)
                    want = np.isin(bkey, t.blocks)
                    bkey, flat, lab_o, conf_o = bkey[want], flat[want], lab_o[want], conf_o[want]
                    order = np.lexsort((flat, bkey))
                    bkey, flat, lab_o, conf_o = bkey[order], flat[order], lab_o[order], conf_o[order]
                    ub, st = np.unique(bkey, return_index=True)
                    en = list(st[1:]) + [len(bkey)]
                    for k, s, e in zip(ub.tolist(), st.tolist(), en):
                        fresh[k] = Block(flat[s:e].copy(), lab_o[s:e].copy(), conf_o[s:e].copy())
            for k in t.blocks.tolist():
                old = self.blocks.pop(k, None)
                new = fresh.get(k)
                if old is not None:
                    self._n_voxels -= len(old)
                if new is not None:
                    self.blocks[k] = new
                    self._n_voxels += len(new)
                if not _same(old, new):
                    self._changed.add(k)
        return job.n_blocks

    def update(self, changes: MemoryChanges | None, source: GaussianSource) -> int:
        """``mark`` + ``prepare`` + ``apply`` in one call (single-threaded users)."""
        if changes is not None:
            self.mark(changes)
        return self.apply(self.prepare(source))

    # -- reading -----------------------------------------------------------------------------
    def block_centers(self, key: int, block: Block) -> np.ndarray:
        """``[M, 3] float32`` world centres of ``block``'s voxels (``key``: its packed index)."""
        B = self.block_voxels
        b3 = unpack_keys(torch.tensor([key], dtype=torch.int64))[0].numpy()
        f = block.index.astype(np.int64)
        local = np.stack([f // (B * B), (f // B) % B, f % B], 1)
        return ((b3 * B + local + 0.5) * self.voxel_size_m).astype(np.float32)

    def occupied(self, min_confidence: float = 0.0, keys: Iterable[int] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(centers [M, 3] float32, labels [M] uint16, confidences [M] float32)`` of the
        occupied voxels of ``keys`` (default: every block, in key order) with confidence >=
        ``min_confidence``."""
        ks = sorted(self.blocks) if keys is None else [k for k in keys if k in self.blocks]
        if not ks:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.uint16), np.zeros(0, np.float32)
        B = self.block_voxels
        blocks = [self.blocks[k] for k in ks]
        counts = np.array([len(b) for b in blocks], np.int64)
        b3 = unpack_keys(torch.tensor(ks, dtype=torch.int64)).numpy()
        f = np.concatenate([b.index for b in blocks]).astype(np.int64)
        local = np.stack([f // (B * B), (f // B) % B, f % B], 1)
        centers = ((np.repeat(b3, counts, axis=0) * B + local + 0.5) * self.voxel_size_m).astype(np.float32)
        labels = np.concatenate([b.labels for b in blocks])
        conf = np.concatenate([b.confidences for b in blocks])
        if min_confidence > 0:
            keep = conf >= min_confidence
            return centers[keep], labels[keep], conf[keep]
        return centers, labels, conf

    def block_origin_m(self, keys: Sequence[int]) -> np.ndarray:
        """``[K, 3] float64`` world corner of each block."""
        if len(keys) == 0:
            return np.zeros((0, 3))
        return unpack_keys(torch.tensor(list(keys), dtype=torch.int64)).numpy() * self.block_size_m


def _same(a: Block | None, b: Block | None) -> bool:
    if a is None or b is None:
        return a is b
    return np.array_equal(a.index, b.index) and np.array_equal(a.labels, b.labels) and np.array_equal(a.confidences, b.confidences)
