"""Bounded RAM for the Gaussian memory: spill far regions to disk, page them back on return.

Past ``max_primitives`` or ``max_memory_mb`` of live primitives (``GaussianMemory.nbytes``), the
regions farthest from the camera are written to safetensors *shards* (one file per region and
spill, exact tensors + voxel keys) and removed from RAM until the memory is under
``low_water`` of the cap; a region whose box comes within ``page_in_radius_m`` of the camera is
read back before the frame is processed. With ``page_in_radius_m`` above the model's ``far_m``
no frustum query ever misses a spilled primitive, and ``keep_radius_m >= page_in_radius_m`` keeps
a region from bouncing between RAM and disk.

``mode="forget"`` drops those regions instead (as nvblox's ``map_clearing_radius_m``): they are
journaled as removals, so the global map clears them too. ``clearing_radius_m > 0`` forgets
every region whose box lies entirely beyond that distance, every frame, cap or not.

A region is a cube of ``cells_per_region`` spatial-hash cells of the memory, so a region's
primitives are found through the memory's hash (cost proportional to cells, not primitives) and
every mean of a shard lies inside its region's box.

Save / load: :meth:`SpillStore.save_to` copies the shards next to a saved map
(``<map>.spill/``, with a ``manifest.json`` listing every shard and its count) and
:meth:`SpillStore.load_from` registers them again; nothing on disk is lost by a save / load.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from safetensors import safe_open
from safetensors.torch import save as safetensors_save
from torch import Tensor

from tgsformer_core.errors import ConfigError, MapFileError
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.mapping.memory import GaussianMemory, MemoryChanges

SHARD_FORMAT = "tgsformer.spill_shard"
SHARD_VERSION = 1
MANIFEST = "manifest.json"
_NAMES = ("means", "scales", "rotations", "opacities", "sem_logits")


class SpillError(MapFileError):
    """A shard or spill directory that cannot be read / does not match the memory."""


@dataclass
class SpillConfig:
    """Bounded-RAM policy of the memory (0 = unbounded)."""

    max_primitives: int = 0
    """Most live primitives kept in RAM; 0: no bound."""
    max_memory_mb: float = 0.0
    """Most MiB of live primitives (``GaussianMemory.nbytes``) kept in RAM; 0: no bound."""
    mode: Literal["spill", "forget"] = "spill"
    """Past the cap: ``spill`` far regions to disk (paged back on return) or ``forget`` them."""
    low_water: float = 0.75
    """After enforcing the cap the memory holds at most this fraction of it (hysteresis)."""
    cells_per_region: int = 8
    """Region edge in memory hash cells (8 x 0.96 m = 7.7 m with the default cells)."""
    page_in_radius_m: float = 14.0
    """A spilled region whose box is this close to the camera is read back before the frame."""
    keep_radius_m: float = 18.0
    """A region whose box is this close to the camera is never spilled / forgotten by the cap."""
    clearing_radius_m: float = 0.0
    """> 0: forget every region whose box is farther than this from the camera (nvblox's
    ``map_clearing_radius_m``), independent of the cap."""
    spill_dir: str = ""
    """Folder of the shards; empty: a fresh temporary folder (removed by ``close``)."""

    def validate(self) -> None:
        if isinstance(self.max_primitives, bool) or not isinstance(self.max_primitives, int) or self.max_primitives < 0:
            raise ConfigError(f"max_primitives: expected an int >= 0, got {self.max_primitives!r}")
        for name in ("max_memory_mb", "clearing_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(float(v)) and float(v) >= 0):
                raise ConfigError(f"{name}: expected a finite number >= 0, got {v!r}")
        if self.mode not in ("spill", "forget"):
            raise ConfigError(f"mode: expected 'spill' or 'forget', got {self.mode!r}")
        if not 0 < float(self.low_water) <= 1:
            raise ConfigError(f"low_water: expected in (0, 1], got {self.low_water!r}")
        if isinstance(self.cells_per_region, bool) or not isinstance(self.cells_per_region, int) or self.cells_per_region < 1:
            raise ConfigError(f"cells_per_region: expected an int >= 1, got {self.cells_per_region!r}")
        if not (float(self.page_in_radius_m) > 0 and float(self.keep_radius_m) >= float(self.page_in_radius_m)):
            raise ConfigError(f"page_in_radius_m / keep_radius_m: expected 0 < page_in <= keep, got {self.page_in_radius_m!r}, {self.keep_radius_m!r}")

    @property
    def bounded(self) -> bool:
        return self.max_primitives > 0 or self.max_memory_mb > 0 or self.clearing_radius_m > 0


@dataclass
class _Shard:
    path: Path
    count: int
    max_scale_m: float


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class SpillStore:
    """Shards of the regions of one :class:`GaussianMemory` that are not in RAM.

    Args:
        config: the policy.
        memory: the memory whose config every shard must match (replace with :meth:`attach`).
    """

    def __init__(self, config: SpillConfig, memory: GaussianMemory) -> None:
        config.validate()
        self.cfg = config
        self._tmp: tempfile.TemporaryDirectory | None = None
        if config.spill_dir:
            self.dir = Path(config.spill_dir)
            self.dir.mkdir(parents=True, exist_ok=True)
        else:
            self._tmp = tempfile.TemporaryDirectory(prefix="tgsformer_spill_")
            self.dir = Path(self._tmp.name)
        self.shards: dict[tuple[int, int, int], list[_Shard]] = {}
        self.stats = {
            "spilled_regions": 0,
            "spilled_primitives": 0,
            "paged_in_regions": 0,
            "paged_in_primitives": 0,
            "forgotten_primitives": 0,
            "cap_unreachable": 0,
        }
        self._seq = 0
        self.attach(memory)

    # -- geometry ----------------------------------------------------------------------------
    def attach(self, memory: GaussianMemory) -> None:
        """Use ``memory`` from now on (after a load); shards must match its config."""
        self.memory = memory
        self.region_m = self.cfg.cells_per_region * memory.cell_size_m

    def region_box(self, region: Sequence[int]) -> tuple[list[float], list[float]]:
        """World ``(lo, hi)`` corners of ``region`` (metres)."""
        lo = [r * self.region_m for r in region]
        return lo, [x + self.region_m for x in lo]

    def _distance(self, regions: Tensor, cam: Tensor) -> Tensor:
        """``regions: [R, 3] int64`` -> ``[R]`` distance (m) from ``cam: [3]`` to each box."""
        lo = regions.double() * self.region_m
        d = torch.maximum(lo - cam, cam - (lo + self.region_m)).clamp_min(0)
        return d.norm(dim=1)

    @property
    def n_spilled(self) -> int:
        return sum(s.count for shards in self.shards.values() for s in shards)

    @property
    def max_scale_m(self) -> float:
        return max((s.max_scale_m for shards in self.shards.values() for s in shards), default=0.0)

    def over_cap(self, fraction: float = 1.0) -> bool:
        m, c = self.memory, self.cfg
        return (c.max_primitives > 0 and len(m) > fraction * c.max_primitives) or (c.max_memory_mb > 0 and m.nbytes() > fraction * c.max_memory_mb * 2**20)

    # -- the policy --------------------------------------------------------------------------
    def before_frame(self, cam_xyz: Sequence[float]) -> int:
        """Page in every spilled region near the camera; returns the primitives read back."""
        if not self.shards:
            return 0
        cam = torch.tensor([float(x) for x in cam_xyz], dtype=torch.float64)
        regions = list(self.shards)
        near = self._distance(torch.tensor(regions, dtype=torch.int64), cam) <= self.cfg.page_in_radius_m
        n = 0
        for region, hit in zip(regions, near.tolist()):
            if hit:
                n += self.page_in(region)
        return n

    def after_frame(self, cam_xyz: Sequence[float]) -> int:
        """Apply the clearing radius and the cap; returns the primitives spilled or forgotten."""
        cam = torch.tensor([float(x) for x in cam_xyz], dtype=torch.float64)
        n = 0
        if self.cfg.clearing_radius_m > 0:
            regions, _ = self._resident_regions()
            if regions.numel():
                far = self._distance(regions, cam) > self.cfg.clearing_radius_m
                for region in regions[far].tolist():
                    n += self._evict(tuple(region), forget=True)
        if not self.over_cap():
            return n
        regions, counts = self._resident_regions()
        dist = self._distance(regions, cam)
        order = torch.argsort(dist, descending=True).tolist()
        for i in order:
            if not self.over_cap(self.cfg.low_water):
                break
            if float(dist[i]) <= self.cfg.keep_radius_m:
                break
            n += self._evict(tuple(regions[i].tolist()), forget=self.cfg.mode == "forget")
        if self.over_cap():
            self.stats["cap_unreachable"] += 1
        return n

    def _resident_regions(self) -> tuple[Tensor, Tensor]:
        cells, counts = self.memory.cell_counts()
        if cells.numel() == 0:
            return cells, counts
        reg = torch.div(cells, self.cfg.cells_per_region, rounding_mode="floor")
        uniq, inv = torch.unique(reg, dim=0, return_inverse=True)
        per = torch.zeros(uniq.shape[0], dtype=torch.int64).index_add_(0, inv, counts)
        return uniq, per

    def _region_slots(self, region: tuple[int, int, int]) -> Tensor:
        r = self.cfg.cells_per_region
        axes = [torch.arange(c * r, (c + 1) * r, dtype=torch.int64) for c in region]
        cells = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
        return self.memory.slots_in_cells(cells)

    def _evict(self, region: tuple[int, int, int], forget: bool) -> int:
        slots = self._region_slots(region)
        if slots.numel() == 0:
            return 0
        gs, keys = self.memory.take(slots, record=forget)
        if forget:
            self.stats["forgotten_primitives"] += len(gs)
            return len(gs)
        self._write_shard(region, gs, keys)
        self.stats["spilled_regions"] += 1
        self.stats["spilled_primitives"] += len(gs)
        return len(gs)

    # -- shards ------------------------------------------------------------------------------
    def _write_shard(self, region: tuple[int, int, int], gs: GaussianSet, keys: Tensor) -> _Shard:
        gs = gs.to("cpu")
        tensors = {n: getattr(gs, n).contiguous() for n in _NAMES}
        if gs.features is not None:
            tensors["features"] = gs.features.contiguous()
        tensors["keys"] = keys.cpu().contiguous()
        meta = {
            "format": SHARD_FORMAT,
            "format_version": str(SHARD_VERSION),
            "region": json.dumps(list(region)),
            "count": str(len(gs)),
            "config": json.dumps(self.memory.config()),
            "cells_per_region": str(self.cfg.cells_per_region),
        }
        self._seq += 1
        path = self.dir / f"region_{region[0]}_{region[1]}_{region[2]}.{self._seq:06d}.safetensors"
        _atomic_write(path, safetensors_save(tensors, metadata=meta))
        shard = _Shard(path, len(gs), float(gs.scales.max()) if len(gs) else 0.0)
        self.shards.setdefault(region, []).append(shard)
        return shard

    def read_shard(self, path: Path) -> tuple[tuple[int, int, int], GaussianSet, Tensor]:
        """``(region, primitives, [K, 3] int64 voxel keys)`` of one shard, validated."""
        try:
            with safe_open(str(path), framework="pt", device="cpu") as f:
                meta = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:  # safetensors raises its own error types for corrupt files
            raise SpillError(f"{path}: not a readable shard (corrupted or truncated?): {e}") from e
        if meta.get("format") != SHARD_FORMAT or meta.get("format_version") != str(SHARD_VERSION):
            raise SpillError(f"{path}: format: expected {SHARD_FORMAT} v{SHARD_VERSION}, got {meta.get('format')!r} v{meta.get('format_version')!r}")
        cfg = json.loads(meta.get("config", "{}"))
        if cfg != self.memory.config() or meta.get("cells_per_region") != str(self.cfg.cells_per_region):
            raise SpillError(
                f"{path}: written for memory config {cfg} / cells_per_region {meta.get('cells_per_region')}, this store has {self.memory.config()} / {self.cfg.cells_per_region}"
            )
        region = tuple(int(x) for x in json.loads(meta["region"]))
        try:
            gs = GaussianSet(**{n: tensors[n] for n in _NAMES}, features=tensors.get("features"))
        except (KeyError, ValueError) as e:
            raise SpillError(f"{path}: invalid primitives: {e!r}") from e
        if len(gs) != int(meta["count"]) or tensors["keys"].shape != (len(gs), 3):
            raise SpillError(f"{path}: count: metadata says {meta['count']}, the file holds {len(gs)} / keys {list(tensors['keys'].shape)}")
        return region, gs, tensors["keys"]

    def page_in(self, region: tuple[int, int, int]) -> int:
        """Read every shard of ``region`` back into the memory (exact tensors) and delete them."""
        n = 0
        for shard in self.shards.pop(region, []):
            _, gs, _ = self.read_shard(shard.path)
            self.memory.restore(gs, record=False)
            shard.path.unlink(missing_ok=True)
            n += len(gs)
        if n:
            self.stats["paged_in_regions"] += 1
            self.stats["paged_in_primitives"] += n
        return n

    def page_in_all(self) -> int:
        return sum(self.page_in(r) for r in list(self.shards))

    def gaussians_in_box(self, lo_m: Sequence[float], hi_m: Sequence[float], cache: dict | None = None) -> GaussianSet | None:
        """Spilled primitives whose mean lies in the closed box (read from the shards of the
        regions it meets; ``cache``: path -> primitives, shared by the calls of one job)."""
        parts = []
        for region, shards in self.shards.items():
            rlo, rhi = self.region_box(region)
            if any(a > hh or b < ll for a, b, ll, hh in zip(rlo, rhi, lo_m, hi_m)):
                continue
            for shard in shards:
                gs = None if cache is None else cache.get(shard.path)
                if gs is None:
                    gs = self.read_shard(shard.path)[1]
                    if cache is not None:
                        cache[shard.path] = gs
                m = gs.means
                lo = torch.tensor([float(x) for x in lo_m], dtype=m.dtype)
                hi = torch.tensor([float(x) for x in hi_m], dtype=m.dtype)
                inside = ((m >= lo) & (m <= hi)).all(1)
                if bool(inside.any()):
                    parts.append(gs[inside])
        return GaussianSet.cat(parts) if parts else None

    def all_spilled(self) -> GaussianSet | None:
        parts = [self.read_shard(s.path)[1] for shards in self.shards.values() for s in shards]
        return GaussianSet.cat(parts) if parts else None

    def spilled_changes(self) -> MemoryChanges:
        """Every spilled primitive as written rows (to rebuild a derived map after a load)."""
        parts = []
        for shards in self.shards.values():
            for s in shards:
                gs = self.read_shard(s.path)[1]
                parts.append(MemoryChanges(gs.means, gs.scales.max(-1).values, 0, len(gs)))
        return MemoryChanges.cat(parts) if parts else MemoryChanges.empty()

    def clear(self) -> None:
        """Delete every shard (a map reset)."""
        for shards in self.shards.values():
            for s in shards:
                s.path.unlink(missing_ok=True)
        self.shards.clear()

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # -- save / load next to a map file ------------------------------------------------------
    @staticmethod
    def spill_dir_of(map_path: str | os.PathLike) -> Path:
        p = Path(map_path)
        return p.with_name(p.name + ".spill")

    def save_to(self, map_path: str | os.PathLike) -> int:
        """Copy every shard into ``<map_path>.spill/`` (replacing what a previous save left
        there; removed when nothing is spilled); returns the primitives saved there."""
        final = self.spill_dir_of(map_path)
        if not self.shards:
            if final.exists():
                shutil.rmtree(final)
            return 0
        tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}."))
        try:
            entries = []
            for shards in self.shards.values():
                for s in shards:
                    dst = tmp / s.path.name
                    try:
                        os.link(s.path, dst)
                    except OSError:
                        shutil.copy2(s.path, dst)
                    entries.append({"file": s.path.name, "count": s.count})
            manifest = {"format": SHARD_FORMAT + ".manifest", "count": sum(e["count"] for e in entries), "shards": entries}
            _atomic_write(tmp / MANIFEST, json.dumps(manifest, indent=1).encode())
            old = None
            if final.exists():
                old = final.with_name(final.name + f".old{os.getpid()}")
                os.replace(final, old)
            os.replace(tmp, final)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return manifest["count"]

    def load_from(self, map_path: str | os.PathLike) -> int:
        """Register the shards saved by :meth:`save_to` next to ``map_path`` (copied into this
        store's folder, so paging in never deletes the saved files); returns their primitives."""
        src = self.spill_dir_of(map_path)
        if not (src / MANIFEST).is_file():
            return 0
        try:
            manifest = json.loads((src / MANIFEST).read_text())
            entries = manifest["shards"]
        except (OSError, ValueError, KeyError) as e:
            raise SpillError(f"{src / MANIFEST}: unreadable manifest: {e!r}") from e
        total = 0
        for e in entries:
            path = src / e["file"]
            region, gs, keys = self.read_shard(path)
            if len(gs) != int(e["count"]):
                raise SpillError(f"{path}: manifest says {e['count']} primitives, the shard holds {len(gs)}")
            if len(gs) and not torch.equal(
                torch.div(torch.div(keys, self.memory.cell_voxels, rounding_mode="floor"), self.cfg.cells_per_region, rounding_mode="floor").unique(dim=0),
                torch.tensor([region]),
            ):
                raise SpillError(f"{path}: primitives outside region {region}")
            self._write_shard(region, gs, keys)
            total += len(gs)
        if total != int(manifest.get("count", total)):
            raise SpillError(f"{src / MANIFEST}: count {manifest.get('count')} but the shards hold {total}")
        return total
