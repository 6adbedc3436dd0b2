"""The persistent global Gaussian memory ``M_t`` (TGSFormer section 3.3).

Unlike EmbodiedOcc's fixed pool over a predefined box, the memory has no scene bounds and holds
at most one primitive per world-anchored CAVF voxel, so it grows with the explored volume and never
with the number of frames. Each frame:

1. ``gs_hist, handles = memory.query_fov(K, T_world_cam, (H, W), near_m, far_m)`` retrieves the
   stored primitives inside the camera frustum;
2. the network fuses them with the local prediction, CAVF merges both (``cavf.voxel_fusion``);
3. ``memory.update(handles, fused)`` replaces the retrieved primitives by the fused ones.

Storage is a set of preallocated per-primitive tensors (grown by doubling, with a free-slot stack)
that are always written together. A spatial hash maps coarse cells (a whole number of voxels,
about ``cell_size_m`` wide) to the slots inside them, so a frustum query and an update cost time
proportional to what lies near the frustum, not to the size of the map.

Files: ``save`` writes the live primitives as safetensors with JSON metadata (incl. a sha256 of the
content), atomically (temp file in the same folder, fsync, ``os.replace``, fsync of the folder);
``GaussianMemory.load`` verifies the checksum, validates and rebuilds.
Not thread-safe: one owner mutates the memory.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import logging
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from safetensors import safe_open
from safetensors.torch import save as safetensors_save
from torch import Tensor

from tgsformer_core.checks import check_positive
from tgsformer_core.classes import N_OCCUPIED_CLASSES
from tgsformer_core.errors import InputError, MapFileError
from tgsformer_core.geometry.camera import check_image_hw, in_frustum, project_to_image
from tgsformer_core.geometry.cavf import (
    keys_in_packing_range,
    pack_keys,
    unpack_keys,
    voxel_fusion,
    voxel_keys,
)
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet

FORMAT_NAME = "tgsformer.gaussian_memory"
FORMAT_VERSION = 1
"""Version of the on-disk layout written by :meth:`GaussianMemory.save`."""

_SLOT_BITS = 32
_SLOT_MASK = (1 << _SLOT_BITS) - 1
_EPOCH_MOD = 1 << 30
_TENSOR_NAMES = ("means", "scales", "rotations", "opacities", "sem_logits")
CHECKSUM_KEY = "payload_sha256"
"""Metadata entry holding :func:`payload_checksum` of the file (absent in files saved before it)."""
_log = logging.getLogger(__name__)


@dataclass
class MemoryChanges:
    """Primitives written or removed by the memory, for consumers that cache derived data
    (the block-sparse global map re-splats only the blocks these primitives can reach).

    One row per primitive removed (its values before removal) or written (its new values);
    a primitive replaced by a merge appears as both. Rows carry only what bounds a primitive's
    reach: a Gaussian's ``radius_sigma`` ellipsoid lies inside ``mean +- radius_sigma *
    max_scale_m`` on every axis (the covariance's diagonal is at most the largest scale squared).
    """

    means: Tensor  # [K, 3] world metres
    max_scale_m: Tensor  # [K] largest of the three scales, metres
    n_removed: int
    n_written: int
    reset: bool = False
    """True: the memory was reset (or replaced) before these rows; every derived cache is stale."""

    @staticmethod
    def empty(device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32, reset: bool = False) -> MemoryChanges:
        return MemoryChanges(torch.zeros(0, 3, device=device, dtype=dtype), torch.zeros(0, device=device, dtype=dtype), 0, 0, reset)

    @staticmethod
    def cat(parts: Sequence[MemoryChanges]) -> MemoryChanges:
        """Concatenate in order; a reset in part ``i`` drops the rows of parts before it."""
        start = 0
        for i, c in enumerate(parts):
            if c.reset:
                start = i
        kept = list(parts[start:])
        if not kept:
            return MemoryChanges.empty()
        return MemoryChanges(
            torch.cat([c.means for c in kept]),
            torch.cat([c.max_scale_m for c in kept]),
            sum(c.n_removed for c in kept),
            sum(c.n_written for c in kept),
            any(c.reset for c in parts),
        )

    def __len__(self) -> int:
        return int(self.means.shape[0])


def _positive(name: str, value: float) -> float:
    # memory sizes arrive from ROS parameters and YAML as any number type: a wrong type is a
    # value error here, as it always was
    try:
        return check_positive(name, value)
    except TypeError as err:
        raise InputError(str(err)) from err


def _check_camera(K: Tensor, T_world_cam: Tensor, image_hw: Sequence[int], near_m: float, far_m: float) -> tuple[int, int]:
    if not isinstance(K, Tensor) or K.shape != (3, 3):
        raise InputError(f"K: expected a [3, 3] tensor, got {getattr(K, 'shape', type(K).__name__)}")
    if not isinstance(T_world_cam, Tensor) or T_world_cam.shape != (4, 4):
        raise InputError(f"T_world_cam: expected a [4, 4] tensor, got {getattr(T_world_cam, 'shape', type(T_world_cam).__name__)}")
    if not bool(torch.isfinite(K).all()) or not bool(torch.isfinite(T_world_cam).all()):
        raise InputError("K / T_world_cam: contain NaN or Inf")
    last = K[2].detach().cpu().double()
    if not torch.allclose(last, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-6):
        raise InputError(f"K: expected last row (0, 0, 1) of a pinhole camera, got {last.tolist()}")
    if float(K[0, 0]) <= 0 or float(K[1, 1]) <= 0:
        raise InputError(f"K: expected fx, fy > 0, got fx={float(K[0, 0]):g}, fy={float(K[1, 1]):g}")
    H, W = check_image_hw(image_hw)
    near_m, far_m = float(near_m), float(far_m)
    if not (math.isfinite(near_m) and math.isfinite(far_m) and 0 <= near_m < far_m):
        raise InputError(f"near_m, far_m: expected 0 <= near_m < far_m (finite), got {near_m!r}, {far_m!r}")
    return H, W


class GaussianMemory:
    """Persistent, unbounded, one-primitive-per-voxel map of semantic Gaussians.

    Args:
        voxel_size_m: CAVF voxel edge in metres (paper: 0.12); keys are ``floor(mean / voxel)``.
        temperature: softmax temperature of the CAVF weights when stored primitives merge.
        confidence_p: sharpness ``p`` of :func:`primitive_confidence` (paper: 3).
        confidence_h_max: entropy ``H_max`` (nats) of :func:`primitive_confidence` (paper: 3).
        feature_dim: ``D`` feature channels per primitive (0: no features).
        cell_size_m: edge of the coarse spatial-hash cells; rounded to a whole number of voxels
            (``self.cell_size_m`` is the value used).
        device, dtype: where and how the primitives are stored.
        initial_capacity: slots preallocated; the storage doubles when full.
        fuse: True (TGSFormer): at most one primitive per voxel, collisions merged by CAVF.
            False: an accumulating memory that stores every primitive it is given, as the
            paper's "no CAVF" and TGSFormer-C baselines do (its size grows with every frame).
    """

    def __init__(
        self,
        voxel_size_m: float = 0.12,
        temperature: float = 0.2,
        confidence_p: float = 3.0,
        confidence_h_max: float = 3.0,
        feature_dim: int = 0,
        cell_size_m: float = 1.0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        initial_capacity: int = 1024,
        fuse: bool = True,
    ) -> None:
        self.fuse = bool(fuse)
        self.voxel_size_m = _positive("voxel_size_m", voxel_size_m)
        self.temperature = _positive("temperature", temperature)
        self.confidence_p = _positive("confidence_p", confidence_p)
        self.confidence_h_max = _positive("confidence_h_max", confidence_h_max)
        if isinstance(feature_dim, bool) or not isinstance(feature_dim, int) or feature_dim < 0:
            raise InputError(f"feature_dim: expected an int >= 0, got {feature_dim!r}")
        self.feature_dim = feature_dim
        self._cell_voxels = max(1, round(_positive("cell_size_m", cell_size_m) / self.voxel_size_m))
        self.cell_size_m = self._cell_voxels * self.voxel_size_m
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise InputError(f"dtype: expected a floating torch.dtype, got {dtype!r}")
        self.device = torch.device(device)
        self.dtype = dtype
        if not isinstance(initial_capacity, int) or initial_capacity < 1:
            raise InputError(f"initial_capacity: expected an int >= 1, got {initial_capacity!r}")
        self._initial_capacity = initial_capacity
        self._epoch = 0
        self._journal: list[MemoryChanges] | None = None  # None: not tracking (see track_changes)
        self._last_update: MemoryChanges | None = None
        self._alloc_storage(initial_capacity)

    # -- storage ---------------------------------------------------------------------------
    # Storage is allocated outside inference mode even when a step runs inside it
    # (MappingPipeline.process): inference tensors could not be written in place afterwards
    # (load, spill page-in, reset) outside inference mode, and writing into ordinary tensors
    # from inside it is allowed.
    @torch.inference_mode(False)
    def _alloc_storage(self, capacity: int) -> None:
        z = lambda *s: torch.zeros(*s, device=self.device, dtype=self.dtype)  # noqa: E731
        self._cap = capacity
        self._high = 0  # slots >= _high were never used
        self._n_live = 0
        self._means = z(capacity, 3)
        self._scales = z(capacity, 3)
        self._rotations = z(capacity, 4)
        self._opacities = z(capacity)
        self._sem_logits = z(capacity, N_OCCUPIED_CLASSES)
        self._features = z(capacity, self.feature_dim) if self.feature_dim else None
        self._keys = torch.zeros(capacity, dtype=torch.int64, device=self.device)  # packed voxel keys
        self._cells = torch.zeros(capacity, dtype=torch.int64, device=self.device)  # packed cell keys
        self._alive = torch.zeros(capacity, dtype=torch.bool, device=self.device)
        self._free = torch.zeros(capacity, dtype=torch.int64, device=self.device)  # free-slot stack
        self._n_free = 0
        self._cell_slots: dict[int, set[int]] = {}

    def _per_slot(self) -> list[str]:
        names = ["_means", "_scales", "_rotations", "_opacities", "_sem_logits", "_keys", "_cells", "_alive", "_free"]
        return names + (["_features"] if self._features is not None else [])

    @torch.inference_mode(False)
    def _ensure_capacity(self, needed: int) -> None:
        if needed <= self._cap:
            return
        new_cap = max(needed, 2 * self._cap)
        for name in self._per_slot():
            old = getattr(self, name)
            new = torch.zeros((new_cap,) + tuple(old.shape[1:]), dtype=old.dtype, device=old.device)
            new[: self._cap] = old
            setattr(self, name, new)
        self._cap = new_cap

    def _alloc(self, k: int) -> Tensor:  # -> [k] int64 slots
        reuse = min(k, self._n_free)
        reused = self._free[self._n_free - reuse : self._n_free].clone()
        self._n_free -= reuse
        rest = k - reuse
        self._ensure_capacity(self._high + rest)
        fresh = torch.arange(self._high, self._high + rest, device=self.device)
        self._high += rest
        return torch.cat([reused, fresh])

    def _cell_of(self, packed_keys: Tensor) -> Tensor:  # [N] packed voxel keys -> [N] packed cells
        if packed_keys.numel() == 0:
            return packed_keys.clone()
        return pack_keys(torch.div(unpack_keys(packed_keys), self._cell_voxels, rounding_mode="floor"))

    def _index_groups(self, slots: Tensor, cells: Tensor):
        """Yield ``(cell, [slot, ...])`` per distinct cell (Python ints)."""
        if slots.numel() == 0:
            return
        order = torch.argsort(cells)
        uc, counts = torch.unique_consecutive(cells[order], return_counts=True)
        s = slots[order].tolist()
        i = 0
        for cell, n in zip(uc.tolist(), counts.tolist()):
            yield cell, s[i : i + n]
            i += n

    def _record(self, means: Tensor, scales: Tensor, removed: bool) -> None:
        if self._journal is None and self._last_update is None:
            return
        c = MemoryChanges(means.clone(), scales.max(-1).values, int(removed) * means.shape[0], int(not removed) * means.shape[0])
        if self._journal is not None:
            self._journal.append(c)
        if self._last_update is not None:
            self._last_update = MemoryChanges.cat([self._last_update, c])

    def _write(self, gs: GaussianSet, packed: Tensor, record: bool = True) -> Tensor:
        """Insert ``gs`` (validated, one per voxel, no collision with stored) at fresh slots;
        returns them (``[k] int64``)."""
        k = len(gs)
        if k == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        if record:
            self._record(gs.means, gs.scales, removed=False)
        slots = self._alloc(k)
        cells = self._cell_of(packed)
        self._means[slots] = gs.means
        self._scales[slots] = gs.scales
        self._rotations[slots] = gs.rotations
        self._opacities[slots] = gs.opacities
        self._sem_logits[slots] = gs.sem_logits
        if self._features is not None:
            self._features[slots] = gs.features
        self._keys[slots] = packed
        self._cells[slots] = cells
        self._alive[slots] = True
        self._n_live += k
        for cell, group in self._index_groups(slots, cells):
            bucket = self._cell_slots.get(cell)
            if bucket is None:
                self._cell_slots[cell] = set(group)
            else:
                bucket.update(group)
        return slots

    def _remove(self, slots: Tensor, record: bool = True) -> None:
        """Free live ``slots: [k] int64`` (unique)."""
        k = slots.numel()
        if k == 0:
            return
        if record:
            self._record(self._means[slots], self._scales[slots], removed=True)
        self._alive[slots] = False
        self._free[self._n_free : self._n_free + k] = slots
        self._n_free += k
        self._n_live -= k
        for cell, group in self._index_groups(slots, self._cells[slots]):
            bucket = self._cell_slots[cell]
            bucket.difference_update(group)
            if not bucket:
                del self._cell_slots[cell]

    def _gather(self, slots: Tensor) -> GaussianSet:
        return GaussianSet(
            means=self._means[slots],
            scales=self._scales[slots],
            rotations=self._rotations[slots],
            opacities=self._opacities[slots],
            sem_logits=self._sem_logits[slots],
            features=None if self._features is None else self._features[slots],
        )

    def _slots_in_cells(self, cells: Sequence[int]) -> Tensor:
        table = self._cell_slots
        flat = list(itertools.chain.from_iterable(table[c] for c in cells if c in table))
        return torch.tensor(flat, dtype=torch.int64, device=self.device)

    def _live_slots(self) -> Tensor:
        return self._alive[: self._high].nonzero().squeeze(1)

    def _lookup(self, packed: Tensor) -> Tensor:
        """``[N]`` slot of the stored primitive holding each packed voxel key, or -1."""
        out = torch.full_like(packed, -1)
        if self._n_live == 0 or packed.numel() == 0:
            return out
        cand = self._slots_in_cells(torch.unique(self._cell_of(packed)).tolist())
        if cand.numel() == 0:
            return out
        ck, order = torch.sort(self._keys[cand])
        pos = torch.searchsorted(ck, packed).clamp_max(ck.numel() - 1)
        hit = ck[pos] == packed
        return torch.where(hit, cand[order][pos], out)

    # -- validation --------------------------------------------------------------------------
    def _check_set(self, gs: GaussianSet, name: str) -> tuple[GaussianSet, Tensor]:
        if not isinstance(gs, GaussianSet):
            raise TypeError(f"{name}: expected a GaussianSet, got {type(gs).__name__}")
        if gs.feature_dim != self.feature_dim:
            raise InputError(f"{name}.features: expected feature_dim {self.feature_dim} (memory), got {gs.feature_dim}")
        gs = gs.detach().to(device=self.device, dtype=self.dtype)
        keys = voxel_keys(gs.means, self.voxel_size_m, site="memory")
        if not keys_in_packing_range(keys):
            far = float(gs.means.abs().max())
            raise InputError(f"{name}.means: expected within ~{(1 << 20) * self.voxel_size_m:.0f} m of the origin, got |x| up to {far:.0f} m")
        return gs, pack_keys(keys)

    def _resolve_handles(self, handles: Tensor) -> Tensor:
        if not isinstance(handles, Tensor):
            raise TypeError(f"handles: expected a [K] int64 tensor from query_fov, got {type(handles).__name__}")
        if handles.dim() != 1 or handles.dtype != torch.int64:
            raise InputError(f"handles: expected a [K] int64 tensor from query_fov, got {list(handles.shape)} {handles.dtype}")
        h = handles.to(self.device)
        if h.numel() == 0:
            return h
        epochs = h >> _SLOT_BITS
        if bool((epochs != self._epoch).any()):
            raise InputError("handles: stale or unknown (handles are valid only until the next update/insert/reset/load)")
        slots = h & _SLOT_MASK
        if bool((slots >= self._high).any()) or not bool(self._alive[slots].all()):
            raise InputError("handles: unknown slot ids (not returned by query_fov on this memory)")
        if torch.unique(slots).numel() != slots.numel():
            raise InputError("handles: expected each handle at most once, got duplicates")
        return slots

    # -- public API --------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n_live

    def __repr__(self) -> str:
        return (
            f"GaussianMemory(n={self._n_live}, capacity={self._cap}, voxel_size_m={self.voxel_size_m}, "
            f"cell_size_m={self.cell_size_m:g}, feature_dim={self.feature_dim}, device={self.device})"
        )

    @property
    def capacity(self) -> int:
        """Preallocated slots (live + free + never used)."""
        return self._cap

    def config(self) -> dict:
        """Constructor arguments that define the memory (stored in saved files)."""
        return {
            "voxel_size_m": self.voxel_size_m,
            "temperature": self.temperature,
            "confidence_p": self.confidence_p,
            "confidence_h_max": self.confidence_h_max,
            "feature_dim": self.feature_dim,
            "cell_size_m": self.cell_size_m,
            "fuse": self.fuse,
        }

    def query_fov(
        self,
        K: Tensor,  # [3, 3] pinhole intrinsics (pixels)
        T_world_cam: Tensor,  # [4, 4] camera optical frame (z forward) -> world
        image_hw: tuple[int, int],
        near_m: float,
        far_m: float,
        method: Literal["index", "brute_force"] = "index",
        pixel_valid: Tensor | None = None,  # [H, W] bool: pixels that observed something
    ) -> tuple[GaussianSet, Tensor]:
        """Stored primitives whose means lie in the camera frustum, and their handles.

        A mean is inside when it projects to ``0 <= u < W``, ``0 <= v < H`` with optical-frame
        depth ``near_m <= z <= far_m``. ``method="index"`` tests only the slots of the hash cells
        overlapping the frustum's world bounding box; ``"brute_force"`` projects every stored
        primitive (the reference, and the benchmark baseline). Both return the same set.

        ``pixel_valid`` (optional) keeps only the primitives whose mean projects onto a True
        pixel (nearest pixel centre): a pixel without a depth return is no evidence about what
        lies along its ray, so what is stored behind it must not be retrieved (and rewritten).

        Returns:
            ``(gs, handles)``: ``K`` primitives (detached copies) and ``[K] int64`` opaque handles,
            valid for :meth:`update` until the next update / insert / reset / load.
        """
        H, W = _check_camera(K, T_world_cam, image_hw, near_m, far_m)
        if method not in ("index", "brute_force"):
            raise InputError(f"method: expected 'index' or 'brute_force', got {method!r}")
        K = K.detach().to(self.device, self.dtype)
        T = T_world_cam.detach().to(self.device, self.dtype)
        if method == "brute_force" or self._n_live == 0:
            cand = self._live_slots()
        else:
            cand = self._frustum_candidates(K, T, H, W, float(near_m), float(far_m))
        inside = in_frustum(self._means[cand], K, T, (H, W), float(near_m), float(far_m))
        cand = cand[inside]
        if pixel_valid is not None:
            if not isinstance(pixel_valid, Tensor) or pixel_valid.shape != (H, W) or pixel_valid.dtype != torch.bool:
                raise InputError(
                    f"pixel_valid: expected a [{H}, {W}] bool tensor, got {getattr(pixel_valid, 'shape', type(pixel_valid).__name__)} {getattr(pixel_valid, 'dtype', '')}"
                )
            u, v, _ = project_to_image(self._means[cand], K, T)
            col = torch.floor(u + 0.5).long().clamp_(0, W - 1)
            row = torch.floor(v + 0.5).long().clamp_(0, H - 1)
            cand = cand[pixel_valid.to(self.device)[row, col]]
        slots = torch.sort(cand).values
        return self._gather(slots), slots | (self._epoch << _SLOT_BITS)

    def _frustum_candidates(self, K: Tensor, T: Tensor, H: int, W: int, near_m: float, far_m: float) -> Tensor:
        Kd, Td = K.double().cpu(), T.double().cpu()
        uv1 = torch.tensor([[0, 0, 1], [W, 0, 1], [0, H, 1], [W, H, 1]], dtype=torch.float64)
        rays = uv1 @ torch.linalg.inv(Kd).T  # [4, 3] at z = 1
        corners_cam = torch.cat([rays * near_m, rays * far_m])  # [8, 3]
        corners = corners_cam @ Td[:3, :3].T + Td[:3, 3]
        pad = 1e-6 * (1.0 + float(corners.abs().max()))  # float rounding at the faces
        v, r = self.voxel_size_m, self._cell_voxels
        lim = (1 << 20) - 1  # clamp to the packable range; nothing is stored beyond it
        lo = [max(-lim, math.floor(math.floor((x - pad) / v) / r)) for x in corners.min(0).values.tolist()]
        hi = [min(lim, math.floor(math.floor((x + pad) / v) / r)) for x in corners.max(0).values.tolist()]
        n_box = math.prod(max(0, h - lo_k + 1) for lo_k, h in zip(lo, hi))
        if n_box == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        if n_box > len(self._cell_slots):
            # A huge box (far_m >> map): scan the occupied cells instead of the box's cells.
            occupied = torch.tensor(list(self._cell_slots), dtype=torch.int64)
            c3 = unpack_keys(occupied)
            inside = ((c3 >= torch.tensor(lo)) & (c3 <= torch.tensor(hi))).all(1)
            cells = occupied[inside].tolist()
        else:
            axes = [torch.arange(lo_k, h + 1, dtype=torch.int64) for lo_k, h in zip(lo, hi)]
            grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
            cells = pack_keys(grid).tolist()
        return self._slots_in_cells(cells)

    def update(self, handles: Tensor, fused: GaussianSet) -> MemoryChanges:
        """Replace the primitives ``handles`` (``[K] int64`` from :meth:`query_fov`) by ``fused``.

        ``fused`` is typically the CAVF output over the local and retrieved primitives. Any fused
        primitive whose voxel is still held by a stored primitive (one outside the handles), and
        any voxel holding several fused primitives, is merged with CAVF (confidence from
        :func:`primitive_confidence` with this memory's ``p`` / ``H_max``), so the memory always
        holds at most one primitive per voxel. Inputs are detached and moved to the memory's
        device / dtype; every handle becomes invalid afterwards.

        Returns:
            what changed: every primitive removed (the handles' and any stored one merged into a
            fused primitive) and every primitive written, as :class:`MemoryChanges` rows.

        Raises:
            ValueError: stale / unknown / duplicate handles, wrong feature dim, or means beyond the
                key range; the memory is unchanged then.
        """
        slots = self._resolve_handles(handles)
        gs, packed = self._check_set(fused, "fused")
        self._last_update = MemoryChanges.empty(self.device, self.dtype)
        self._remove(slots)
        # Merge until no voxel holds two primitives; each pass strictly lowers the count, and a
        # second pass only happens when a merged mean rounds across a voxel face.
        while self.fuse and len(gs):
            _, inv, counts = torch.unique(packed, return_inverse=True, return_counts=True)
            hit = self._lookup(packed)
            need = (counts[inv] > 1) | (hit >= 0)
            if not bool(need.any()):
                break
            stored_slots = torch.unique(hit[hit >= 0])
            group = GaussianSet.cat([gs[need], self._gather(stored_slots)])
            self._remove(stored_slots)
            conf = primitive_confidence(group.sem_logits, group.opacities, self.confidence_p, self.confidence_h_max)
            merged, _ = voxel_fusion(group, conf, self.voxel_size_m, self.temperature)
            gs = GaussianSet.cat([gs[~need], merged])
            packed = pack_keys(voxel_keys(gs.means, self.voxel_size_m, site="memory"))
        self._write(gs, packed)
        self._epoch = (self._epoch + 1) % _EPOCH_MOD
        changes, self._last_update = self._last_update, None
        return changes

    def insert(self, gs: GaussianSet) -> MemoryChanges:
        """Add primitives (merged into any stored primitive of the same voxel): ``update`` with no handles."""
        return self.update(torch.zeros(0, dtype=torch.int64, device=self.device), gs)

    # -- change tracking, region queries, exact paging ---------------------------------------
    def track_changes(self, enabled: bool = True) -> None:
        """Start (or stop) keeping a journal of every primitive written or removed, drained by
        :meth:`drain_changes`. Starting records the current content as written rows, so the
        consumer's first drain covers the whole memory."""
        if not enabled:
            self._journal = None
            return
        self._journal = [MemoryChanges.empty(self.device, self.dtype, reset=True)]
        live = self._live_slots()
        if live.numel():
            self._journal.append(MemoryChanges(self._means[live].clone(), self._scales[live].max(-1).values, 0, int(live.numel())))

    @property
    def tracking_changes(self) -> bool:
        return self._journal is not None

    def drain_changes(self) -> MemoryChanges:
        """Everything written / removed since the previous drain (or since :meth:`track_changes`);
        ``reset=True`` when a :meth:`reset` happened in between."""
        if self._journal is None:
            raise RuntimeError("drain_changes: call track_changes() first")
        out, self._journal = MemoryChanges.cat(self._journal), []
        return out

    def slots_in_box(self, lo_m: Sequence[float], hi_m: Sequence[float]) -> Tensor:
        """``[K] int64`` sorted slots of the stored primitives whose mean lies in the closed box
        ``lo_m <= mean <= hi_m`` (world metres); cost proportional to the hash cells it meets."""
        if self._n_live == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        v, r = self.voxel_size_m, self._cell_voxels
        lim = (1 << 20) - 1
        lo = [max(-lim, math.floor(math.floor(float(x) / v) / r)) for x in lo_m]
        hi = [min(lim, math.floor(math.floor(float(x) / v) / r)) for x in hi_m]
        n_box = math.prod(max(0, h - lo_k + 1) for lo_k, h in zip(lo, hi))
        if n_box == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        if n_box > len(self._cell_slots):
            occupied = torch.tensor(list(self._cell_slots), dtype=torch.int64)
            c3 = unpack_keys(occupied)
            cells = occupied[((c3 >= torch.tensor(lo)) & (c3 <= torch.tensor(hi))).all(1)].tolist()
        else:
            axes = [torch.arange(lo_k, h + 1, dtype=torch.int64) for lo_k, h in zip(lo, hi)]
            cells = pack_keys(torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)).tolist()
        cand = self._slots_in_cells(cells)
        if cand.numel() == 0:
            return cand
        m = self._means[cand]
        lo_t = torch.tensor([float(x) for x in lo_m], dtype=m.dtype, device=m.device)
        hi_t = torch.tensor([float(x) for x in hi_m], dtype=m.dtype, device=m.device)
        inside = ((m >= lo_t) & (m <= hi_t)).all(1)
        return torch.sort(cand[inside]).values

    def query_box(self, lo_m: Sequence[float], hi_m: Sequence[float]) -> GaussianSet:
        """Stored primitives whose mean lies in ``lo_m <= mean <= hi_m`` (detached copies)."""
        return self._gather(self.slots_in_box(lo_m, hi_m))

    def take(self, slots: Tensor, record: bool = False) -> tuple[GaussianSet, Tensor]:
        """Remove the live ``slots: [K] int64`` (from :meth:`slots_in_box`) and return their
        primitives and ``[K, 3] int64`` voxel keys, bit-exact, for paging to disk.

        ``record=False`` (paging): the journal does not see it, as the map's content is unchanged;
        ``True`` (forgetting): it is journaled as a removal. Handles become invalid.
        """
        slots = torch.as_tensor(slots, dtype=torch.int64, device=self.device)
        if slots.numel() and (bool((slots >= self._high).any()) or not bool(self._alive[slots].all()) or torch.unique(slots).numel() != slots.numel()):
            raise InputError("slots: expected unique live slots (from slots_in_box)")
        gs = self._gather(slots)
        keys = unpack_keys(self._keys[slots])
        self._remove(slots, record=record)
        self._epoch = (self._epoch + 1) % _EPOCH_MOD
        return gs, keys

    def restore(self, gs: GaussianSet, record: bool = False) -> None:
        """Put back primitives returned by :meth:`take` (bit-exact when none of their voxels was
        filled meanwhile; otherwise those are merged with CAVF like :meth:`insert`, journaled)."""
        gs, packed = self._check_set(gs, "restored")
        if len(gs) == 0:
            return
        collide = self._lookup(packed) >= 0
        if self.fuse and (bool(collide.any()) or torch.unique(packed).numel() != packed.numel()):
            ok = ~collide
            self._write(gs[ok], packed[ok], record=record)
            self._epoch = (self._epoch + 1) % _EPOCH_MOD
            self.insert(gs[~ok])
            return
        self._write(gs, packed, record=record)
        self._epoch = (self._epoch + 1) % _EPOCH_MOD

    @property
    def cell_voxels(self) -> int:
        """Voxels per edge of a spatial-hash cell (``cell_size_m / voxel_size_m``)."""
        return self._cell_voxels

    def cell_counts(self) -> tuple[Tensor, Tensor]:
        """``(cells [C, 3] int64, counts [C] int64)``: the occupied hash cells (cell ``c`` holds the
        primitives with ``floor(floor(mean / voxel_size_m) / cell_voxels) == c``) and how many
        primitives each holds; cost proportional to the cells, not the primitives."""
        if not self._cell_slots:
            return torch.zeros(0, 3, dtype=torch.int64), torch.zeros(0, dtype=torch.int64)
        keys = torch.tensor(list(self._cell_slots), dtype=torch.int64)
        counts = torch.tensor([len(v) for v in self._cell_slots.values()], dtype=torch.int64)
        return unpack_keys(keys), counts

    def slots_in_cells(self, cells: Tensor) -> Tensor:
        """``[K] int64`` sorted live slots of the primitives in ``cells: [C, 3] int64`` (cell indices)."""
        if cells.numel() == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        return torch.sort(self._slots_in_cells(pack_keys(cells.to(torch.int64).cpu()).tolist())).values

    def all(self) -> GaussianSet:
        """Every stored primitive (detached copies, in slot order, the order of :meth:`keys`)."""
        return self._gather(self._live_slots())

    def keys(self) -> Tensor:
        """``[M, 3] int64`` voxel keys ``floor(mean / voxel_size_m)`` in the order of :meth:`all`."""
        return unpack_keys(self._keys[self._live_slots()])

    def nbytes(self) -> int:
        """Bytes of the live primitives' attribute, feature and voxel-key tensors.

        Spare capacity and the spatial hash are not counted.
        """
        elem = torch.empty(0, dtype=self.dtype).element_size()
        per_prim = elem * (3 + 3 + 4 + 1 + N_OCCUPIED_CLASSES + self.feature_dim) + 8
        return self._n_live * per_prim

    def reset(self) -> None:
        """Forget every primitive (capacity back to ``initial_capacity``); handles become invalid."""
        self._alloc_storage(self._initial_capacity)
        self._epoch = (self._epoch + 1) % _EPOCH_MOD
        if self._journal is not None:
            self._journal.append(MemoryChanges.empty(self.device, self.dtype, reset=True))

    # -- files -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the live primitives and config to ``path`` (safetensors), atomically.

        The bytes go to a temporary file in the same folder, are fsynced, then replace ``path``
        with ``os.replace``, and the folder is fsynced so the rename itself survives a power
        cut: a crash mid-save leaves any previous file intact. Temporary files of this map left
        by an earlier crashed save (``.<name>.*.tmp``) are removed first. The metadata carries
        ``payload_sha256`` (:func:`payload_checksum`), checked by :meth:`load`.
        """
        path = Path(path)
        gs = self.all().to("cpu")
        tensors = {name: getattr(gs, name).contiguous() for name in _TENSOR_NAMES}
        if gs.features is not None:
            tensors["features"] = gs.features.contiguous()
        tensors["keys"] = self.keys().cpu().contiguous()
        metadata = {
            "format": FORMAT_NAME,
            "format_version": str(FORMAT_VERSION),
            "config": json.dumps(self.config()),
            "count": str(len(gs)),
        }
        # the checksum covers the header as written (offsets are relative to the data), so
        # serialise once without it, hash, and serialise again with it (same tensor bytes)
        metadata[CHECKSUM_KEY] = payload_checksum(safetensors_save(tensors, metadata=metadata))
        data = safetensors_save(tensors, metadata=metadata)
        remove_orphan_temp_files(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        try:
            _write_file(tmp, data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        _fsync_dir(path.parent)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        device: torch.device | str = "cpu",
        dtype: torch.dtype | None = None,
        feature_dim: int | None = None,
    ) -> GaussianMemory:
        """Rebuild a memory written by :meth:`save`.

        Args:
            path: the safetensors file.
            device, dtype: where / how to store (dtype None: the file's).
            feature_dim: if given, the ``D`` the caller expects; a file with another fails.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a readable safetensors file, not a memory file, a payload checksum
                that does not match (bytes changed or appended), a newer format, a feature_dim
                other than ``feature_dim``, or inconsistent contents. A file written before
                checksums existed (no ``payload_sha256``) still loads, with a logged warning.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"GaussianMemory.load: no such file: {path}")
        try:
            with safe_open(str(path), framework="pt", device="cpu") as f:
                metadata = f.metadata() or {}
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except Exception as e:  # safetensors raises its own error types for corrupt headers / data
            raise MapFileError(f"{path}: not a readable safetensors file (corrupted or truncated?): {e}") from e
        if metadata.get("format") != FORMAT_NAME:
            raise MapFileError(f"{path}: metadata 'format': expected {FORMAT_NAME!r}, got {metadata.get('format')!r}")
        _verify_checksum(path, metadata)
        try:
            version = int(metadata.get("format_version", ""))
            config = json.loads(metadata["config"])
            count = int(metadata["count"])
        except (KeyError, ValueError, TypeError) as e:
            raise MapFileError(f"{path}: corrupted metadata ({e!r})") from e
        if version > FORMAT_VERSION or version < 1:
            raise MapFileError(f"{path}: format_version: expected 1..{FORMAT_VERSION}, got {version}")
        want_cfg = {"voxel_size_m", "temperature", "confidence_p", "confidence_h_max", "feature_dim", "cell_size_m"}
        if isinstance(config, dict):
            config.setdefault("fuse", True)
        if not isinstance(config, dict) or set(config) != want_cfg | {"fuse"}:
            raise MapFileError(f"{path}: metadata 'config': expected keys {sorted(want_cfg)}, got {config!r}")
        D = config["feature_dim"]
        if feature_dim is not None and D != feature_dim:
            raise MapFileError(f"{path}: feature_dim: expected {feature_dim}, the file holds {D}")
        want_t = set(_TENSOR_NAMES) | {"keys"} | ({"features"} if D else set())
        if set(tensors) != want_t:
            raise MapFileError(f"{path}: tensors: expected {sorted(want_t)}, got {sorted(tensors)}")
        if tensors["means"].shape[0] != count:
            raise MapFileError(f"{path}: count: metadata says {count}, means hold {tensors['means'].shape[0]}")
        try:
            gs = GaussianSet(**{k: tensors[k] for k in _TENSOR_NAMES}, features=tensors.get("features"))
        except ValueError as e:
            raise MapFileError(f"{path}: invalid primitives: {e}") from e
        try:
            mem = cls(**config, device=device, dtype=dtype or gs.dtype)
        except ValueError as e:
            raise MapFileError(f"{path}: invalid config: {e}") from e
        stored = tensors["keys"]
        file_keys = voxel_keys(gs.means, mem.voxel_size_m)  # in the file's dtype
        if stored.dtype != torch.int64 or stored.shape != (count, 3) or not torch.equal(file_keys, stored):
            raise MapFileError(f"{path}: corrupted: stored voxel keys do not match floor(means / voxel_size_m)")
        if mem.fuse and count and torch.unique(stored, dim=0).shape[0] != count:
            raise MapFileError(f"{path}: corrupted: several primitives share a voxel")
        gs, packed = mem._check_set(gs, str(path))
        mem._ensure_capacity(count)
        if not mem.fuse or torch.unique(packed).numel() == packed.numel():
            mem._write(gs, packed)
        else:  # a dtype change moved a mean across a voxel face: merge as any insert would
            mem.insert(gs)
        return mem


def _header_and_payload(data: bytes) -> tuple[dict, bytes]:
    """``(header dict, tensor bytes)`` of a safetensors byte string (ValueError if malformed)."""
    if len(data) < 8:
        raise MapFileError(f"{len(data)} bytes: shorter than the 8-byte header length")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8:
        raise MapFileError(f"header length {n} exceeds the file ({len(data)} bytes)")
    header = json.loads(data[8 : 8 + n])
    if not isinstance(header, dict):
        raise MapFileError("header is not a JSON object")
    return header, data[8 + n :]


def payload_checksum(data: bytes) -> str:
    """sha256 (hex) of a safetensors file's content, independent of how its header is spelled.

    Hashes the header as canonical JSON (sorted keys, without ``__metadata__.payload_sha256``:
    tensor names, dtypes, shapes, offsets and every other metadata entry) followed by all bytes
    after the header, so a changed byte anywhere or bytes appended at the end change it.
    """
    header, payload = _header_and_payload(data)
    header = dict(header)
    meta = dict(header.get("__metadata__") or {})
    meta.pop(CHECKSUM_KEY, None)
    header["__metadata__"] = meta
    h = hashlib.sha256(json.dumps(header, sort_keys=True, separators=(",", ":")).encode())
    h.update(payload)
    return h.hexdigest()


def _verify_checksum(path: Path, metadata: dict) -> None:
    want = metadata.get(CHECKSUM_KEY)
    if want is None:
        _log.warning("%s: no %s in the metadata (written before map checksums): loading it unverified; save it again to add one", path, CHECKSUM_KEY)
        return
    try:
        got = payload_checksum(path.read_bytes())
    except (OSError, ValueError) as e:
        raise MapFileError(f"{path}: corrupted: cannot compute the payload checksum ({e})") from e
    if got != want:
        raise MapFileError(
            f"{path}: corrupted: payload checksum mismatch (sha256 {got[:16]}..., the metadata says {str(want)[:16]}...): bytes were changed or appended after it was saved"
        )


def remove_orphan_temp_files(path: str | os.PathLike) -> list[Path]:
    """Delete ``.<name>.*.tmp`` files beside ``path`` left by saves that crashed (kill -9,
    power cut) before their rename; returns what was removed. Only this map's temp files."""
    path = Path(path)
    removed = []
    for p in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        try:
            if p.is_file() and not p.is_symlink():
                p.unlink()
                removed.append(p)
        except OSError as e:
            _log.warning("could not remove the orphan temp file %s: %s", p, e)
    if removed:
        _log.info("removed %d orphan temp file(s) of an interrupted save: %s", len(removed), ", ".join(p.name for p in removed))
    return removed


def _fsync_dir(folder: Path) -> None:
    """fsync a folder so a rename inside it is durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the file itself was fsynced
    finally:
        os.close(fd)


def _write_file(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it (module-level so tests can simulate a crash)."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
