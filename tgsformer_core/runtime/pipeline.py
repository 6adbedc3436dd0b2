"""The online mapping pipeline shared by the ROS node, ``tgsformer run`` and the demo.

One :class:`MappingPipeline` owns the model and the persistent :class:`GaussianMemory`; each
posed frame goes image -> Gaussians (lift + GSE) -> memory query -> DTE -> CAVF -> memory update
-> local voxel probabilities. The node and the offline runner both call :meth:`process`, so what
the node publishes for a frame equals what ``tgsformer run`` computes for it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from tgsformer_core.classes import IGNORE_INDEX
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.mapping.frame import Frame

LOCAL_DIMS = (60, 60, 36)
"""Occ-ScanNet's local box: 4.8 x 4.8 x 2.88 m at 0.08 m."""
LOCAL_VOXEL_M = 0.08
PRIMITIVE_MIN_OPACITY = 0.5
"""A stored Gaussian counts as occupied in ``map_voxels(mode="primitives")`` from this opacity."""
MAP_MODES = ("splat", "primitives")


def local_grid_for_pose(T_world_cam: np.ndarray, dims=LOCAL_DIMS, voxel_size_m: float = LOCAL_VOXEL_M, floor_z_m: float | None = None) -> VoxelGrid:
    """World-aligned local box in front of a camera, as Occ-ScanNet places its 60x60x36 target.

    The box's x/y centre sits ``half the box`` ahead of the camera along its viewing direction
    projected on the ground plane; its bottom is ``floor_z_m`` (default: 1.5 m below the camera,
    a typical handheld height). Its corner is snapped to the voxel lattice so boxes of nearby
    frames share voxel boundaries.

    Args:
        T_world_cam: ``[4, 4]`` camera optical frame -> world (z up).
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    cam = T[:3, 3]
    fwd = T[:3, 2].copy()
    fwd[2] = 0.0
    n = float(np.linalg.norm(fwd))
    fwd = fwd / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    size = np.array(dims, dtype=np.float64) * voxel_size_m
    centre_xy = cam[:2] + fwd[:2] * (size[0] / 2)
    bottom = cam[2] - 1.5 if floor_z_m is None else floor_z_m
    origin = np.array([centre_xy[0] - size[0] / 2, centre_xy[1] - size[1] / 2, bottom])
    origin = np.floor(origin / voxel_size_m) * voxel_size_m
    return VoxelGrid(origin.tolist(), voxel_size_m, dims)


@dataclass
class FrameResult:
    """What one processed frame produced (numpy, ready for messages / logging)."""

    frame_index: int
    stamp_ns: int
    grid: VoxelGrid
    """The local grid the occupancy refers to."""
    centers: np.ndarray
    """``[M, 3] float32`` world centres of the occupied local voxels."""
    labels: np.ndarray
    """``[M] uint16`` class 1..11 of each occupied voxel."""
    confidences: np.ndarray
    """``[M] float32`` probability of the chosen class."""
    n_local: int
    n_retrieved: int
    n_fused: int
    memory_primitives: int
    memory_bytes: int
    timings_ms: dict[str, float] = field(default_factory=dict)
    gaussians: object | None = None
    """The fused :class:`GaussianSet` of the frame (CPU, detached), for visualisation."""


@dataclass
class MapVoxels:
    """Occupied voxels of the global map (numpy, ready for messages)."""

    centers: np.ndarray
    """``[M, 3] float32`` world centres."""
    labels: np.ndarray
    """``[M] uint16`` class 1..11."""
    confidences: np.ndarray
    """``[M] float32`` probability of the chosen class."""
    voxel_size_m: float
    """Edge of one voxel (for cube markers)."""

    def __len__(self) -> int:
        return len(self.labels)


def occupied_from_probs(probs: Tensor, grid: VoxelGrid, min_confidence: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupied voxels of ``probs: [X, Y, Z, C]``: ``(centers [M,3], labels [M], confidence [M])``."""
    from tgsformer_core.geometry.native import max_last_dim

    conf, lab = max_last_dim(probs) or probs.max(-1)
    occ = (lab > 0) & (lab != IGNORE_INDEX) & (conf >= min_confidence)
    idx = occ.nonzero()
    centers = grid.index_to_world(idx).cpu().numpy().astype(np.float32)
    return centers, lab[occ].cpu().numpy().astype(np.uint16), conf[occ].cpu().numpy().astype(np.float32)


class MappingPipeline:
    """Model + persistent Gaussian memory; frame in, local occupancy out.

    The global map (:meth:`global_map`) is a :class:`~tgsformer_core.mapping.block_map.BlockMap`
    kept up to date from the memory's change journal: each frame only marks the blocks its
    changed primitives reach; :meth:`map_prepare` / :meth:`map_apply` re-splat them (the node runs
    them on its publisher thread, holding the model lock only for ``map_prepare``).

    Args:
        model: a ``TGSFormer`` in eval mode.
        device: where the model runs.
        min_confidence: occupied voxels with a lower class probability are not reported.
        spill: bounded-RAM policy of the memory (None: unbounded); see
            :mod:`tgsformer_core.mapping.spill`.
        map_block_voxels: voxels per block edge of the global map.
        estimate_floor: see :meth:`configure_floor_estimation` (on by default, as in the node's
            ``estimate_floor`` and ``tgsformer run``).
    """

    def __init__(
        self,
        model,
        device: torch.device | str = "cpu",
        min_confidence: float = 0.0,
        keep_gaussians: bool = False,
        spill=None,
        map_block_voxels: int = 16,
        estimate_floor: bool = True,
    ) -> None:
        from tgsformer_core.mapping.block_map import BlockMap

        self.model = model.eval()
        self.device = torch.device(device)
        if self.device.type == "cpu":  # oneDNN's convolutions run faster on NHWC (same values up to float rounding)
            for part in (model.image_encoder, model.depth_prior):
                part.to(memory_format=torch.channels_last)
        self.cfg = model.cfg
        self.memory = model.new_memory()
        self.memory.track_changes()
        self.min_confidence = float(min_confidence)
        self.keep_gaussians = keep_gaussians
        self.frames_processed = 0
        self.block_map = BlockMap(LOCAL_VOXEL_M, map_block_voxels)
        self._pending_dirty: set[int] = set()
        self._pending_reset = False
        self._pending_max_scale_m = 0.0
        self.spill = None
        self.configure_spill(spill)
        self._floor_configured_m = float(self.cfg.lifter.floor_z_m)
        self.floor_estimator = None
        self.configure_floor_estimation(estimate_floor)

    @property
    def floor_z_m(self) -> float:
        """World z of the floor the lifter uses now, the height reference of a model with
        ``lifter.geometric_input`` or ``image_encoder.geometric_channels``: the estimate
        (:meth:`configure_floor_estimation`) once there is one, else the configured value."""
        return self.cfg.lifter.floor_z_m

    @floor_z_m.setter
    def floor_z_m(self, z: float) -> None:
        """The configured floor: used as long as no estimate exists (always without estimation)."""
        from tgsformer_core.checks import check_number

        self._floor_configured_m = check_number("floor_z_m", z)
        estimate = None if self.floor_estimator is None else self.floor_estimator.z_m
        self.cfg.lifter.floor_z_m = self._floor_configured_m if estimate is None else estimate  # the lifter reads it at every frame (the same config object)

    @property
    def floor_source(self) -> str:
        """'estimated' when the lifter uses the floor estimate, 'configured' otherwise."""
        return "estimated" if self.floor_estimator is not None and self.floor_estimator.z_m is not None else "configured"

    def configure_floor_estimation(self, enabled: bool) -> None:
        """Estimate the floor from the frames' depth (:class:`~tgsformer_core.geometry.floor.FloorEstimator`)
        and use the estimate instead of the configured ``floor_z_m`` once there is one. Only a
        model with ``lifter.geometric_input`` or ``image_encoder.geometric_channels`` reads the floor;
        for any other this is a no-op."""
        from tgsformer_core.geometry.floor import FloorEstimator

        if enabled and self.cfg.uses_floor and self.needs_depth:
            if self.floor_estimator is None:
                self.floor_estimator = FloorEstimator(self.cfg.lifter.min_depth_m, self.cfg.lifter.max_depth_m)
        else:
            self.floor_estimator = None
            self.cfg.lifter.floor_z_m = self._floor_configured_m

    def configure_spill(self, spill) -> None:
        """Set the bounded-RAM policy (``SpillConfig`` or None: unbounded); keeps what is spilled."""
        from tgsformer_core.mapping.spill import SpillStore

        if spill is None or not spill.bounded:
            if self.spill is not None:
                self.spill.page_in_all()
                self.spill.close()
            self.spill = None
            return
        old = self.spill
        self.spill = SpillStore(spill, self.memory)
        if old is not None:
            old.page_in_all()
            old.close()

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path | None = None, device: str = "cpu", preset: str = "tiny", **kw) -> MappingPipeline:
        """Load ``checkpoint`` (default: the model shipped in the package)."""
        from tgsformer_core.models.checkpoint import load_checkpoint, shipped_checkpoint

        path = checkpoint or shipped_checkpoint(preset)
        model, _ = load_checkpoint(path, device=device)
        return cls(model, device=device, **kw)

    @property
    def image_hw(self) -> tuple[int, int]:
        return tuple(self.cfg.image_hw)

    @property
    def needs_depth(self) -> bool:
        return self.cfg.depth_prior.source == "sensor"

    def valid_depth_fraction(self, depth_m: np.ndarray) -> float:
        """Share of ``depth_m: [H, W]`` (metres) pixels with a return the lifter can use
        (finite, in ``[lifter.min_depth_m, lifter.max_depth_m]``)."""
        from tgsformer_core.runtime.pose_gate import valid_depth_fraction

        return valid_depth_fraction(depth_m, self.cfg.lifter.min_depth_m, self.cfg.lifter.max_depth_m)

    def reset(self) -> None:
        self.memory.reset()
        if self.floor_estimator is not None:
            self.floor_estimator.reset()
            self.cfg.lifter.floor_z_m = self._floor_configured_m
        if self.spill is not None:
            self.spill.clear()
        self._absorb_changes()
        self.frames_processed = 0

    def make_frame(self, rgb: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, depth_m: np.ndarray | None = None, stamp_ns: int = 0) -> Frame:
        """A model-sized :class:`Frame` from raw arrays (any size; K refers to ``rgb``'s size).

        Args:
            rgb: ``[H, W, 3] uint8`` RGB.
            K: ``[3, 3]`` intrinsics of ``rgb``.
            T_world_cam: ``[4, 4]`` camera optical frame -> world.
            depth_m: ``[Hd, Wd] float32`` metres (0 / NaN invalid), registered to ``rgb`` (same
                field of view); resized with nearest neighbour.
        """
        from tgsformer_core.data._camera import scale_intrinsics
        from tgsformer_core.data._io import resize_depth_nearest, resize_rgb

        H, W = self.image_hw
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"rgb: expected [H, W, 3] uint8, got shape {rgb.shape}")
        # the same resizing as the dataset loaders, so the node sees what the model was trained on
        img = resize_rgb(rgb, (H, W))[None]
        Ks = scale_intrinsics(torch.as_tensor(np.asarray(K, dtype=np.float64)), rgb.shape[:2], (H, W))
        depth = None
        if depth_m is not None:
            d = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            depth = resize_depth_nearest(d, (H, W))[None]
        elif self.needs_depth:
            raise InputError("depth_m: the model's depth prior is 'sensor' and needs a depth image")
        return Frame(
            image=img.to(self.device),
            K=Ks.float()[None].to(self.device),
            T_world_cam=torch.from_numpy(np.asarray(T_world_cam, dtype=np.float64)).float()[None].to(self.device),
            depth=None if depth is None else depth.to(self.device),
            stamp_ns=[int(stamp_ns)],
        )

    @torch.no_grad()
    def process(self, frame: Frame, grid: VoxelGrid | None = None) -> FrameResult:
        """One embodied step; ``grid`` defaults to :func:`local_grid_for_pose` of the frame.

        The network's intermediate Gaussian sets skip the per-construction value checks
        (``value_checks_deferred``); ``step`` validates the set it writes to the memory.

        The step runs under ``torch.inference_mode`` (no autograd bookkeeping at all: about 17%
        less CPU per step than ``no_grad`` on the demo room, 1 thread). What outlives the call
        is made of ordinary tensors: the memory allocates its storage outside inference mode
        (writing into it from inside is allowed) and ``gaussians`` is cloned outside it, so
        callers may modify both in place afterwards."""
        from tgsformer_core.geometry.gaussians import value_checks_deferred

        t0 = time.perf_counter()
        T = frame.T_world_cam[0].cpu().numpy()
        grid = grid or local_grid_for_pose(T)
        if self.spill is not None:
            self.spill.before_frame(T[:3, 3])
        floor_ms = None
        if self.floor_estimator is not None and frame.depth is not None:
            t_floor = time.perf_counter()
            z = self.floor_estimator.add(frame.depth[0, 0].cpu(), frame.K[0].cpu(), frame.T_world_cam[0].cpu())
            self.cfg.lifter.floor_z_m = self._floor_configured_m if z is None else z
            floor_ms = (time.perf_counter() - t_floor) * 1e3
        with value_checks_deferred(), torch.inference_mode():
            out = self.model.step(frame, self.memory, grid)
        if self.spill is not None:
            self.spill.after_frame(T[:3, 3])
        self._absorb_changes()
        centers, labels, conf = occupied_from_probs(out.probs, grid, self.min_confidence)
        timings = dict(getattr(out, "timings_ms", {}) or {})
        if floor_ms is not None:
            timings["floor"] = floor_ms
        timings["total"] = (time.perf_counter() - t0) * 1e3
        self.frames_processed += 1
        return FrameResult(
            frame_index=self.frames_processed - 1,
            stamp_ns=frame.stamp_ns[0] if frame.stamp_ns else 0,
            grid=grid,
            centers=centers,
            labels=labels,
            confidences=conf,
            n_local=int(out.n_local),
            n_retrieved=int(out.n_retrieved),
            n_fused=int(out.n_fused),
            memory_primitives=len(self.memory),
            memory_bytes=int(self.memory.nbytes()),
            timings_ms=timings,
            gaussians=out.fused.detach().to("cpu").clone() if self.keep_gaussians else None,  # an ordinary tensor (see above)
        )

    # -- the global map (block-sparse) -------------------------------------------------------
    def _absorb_changes(self) -> None:
        """Turn the memory's journal into dirty block keys (bounded by the map's blocks)."""
        ch = self.memory.drain_changes()
        if ch.reset:
            self._pending_reset = True
            self._pending_dirty.clear()
        if len(ch):
            self._pending_dirty.update(self.block_map.blocks_reached(ch.means, ch.max_scale_m).tolist())
            self._pending_max_scale_m = max(self._pending_max_scale_m, float(ch.max_scale_m.max()))

    def gaussians_in_box(self, lo_m, hi_m, cache: dict | None = None):
        """Every primitive (in RAM or spilled) whose mean lies in the closed world box."""
        gs = self.memory.query_box(lo_m, hi_m)
        if self.spill is not None and self.spill.shards:
            from tgsformer_core.geometry.gaussians import GaussianSet

            more = self.spill.gaussians_in_box(lo_m, hi_m, cache)
            if more is not None:
                gs = GaussianSet.cat([gs, more.to(gs.device, gs.dtype)])
        return gs

    @property
    def map_dirty(self) -> bool:
        """True when the global map has blocks to re-splat."""
        return bool(self._pending_dirty) or self._pending_reset or self.block_map.n_dirty > 0

    def map_prepare(self):
        """Phase 1 of a map update (hold the model lock): hand the pending dirty blocks to the
        block map and gather the primitives they need (a consistent snapshot, copied)."""
        self._absorb_changes()
        bm = self.block_map
        if self._pending_reset:
            bm.clear()
            self._pending_reset = False
        bm.max_scale_m = max(bm.max_scale_m, self._pending_max_scale_m)
        if self.spill is not None:
            bm.max_scale_m = max(bm.max_scale_m, self.spill.max_scale_m)
        bm.mark_keys(self._pending_dirty)
        self._pending_dirty = set()
        cache: dict = {}
        return bm.prepare(lambda lo, hi: self.gaussians_in_box(lo, hi, cache))

    def map_apply(self, job) -> int:
        """Phase 2 (no lock needed; one caller at a time): splat the job's blocks."""
        return self.block_map.apply(job)

    @torch.no_grad()
    def global_map(self, voxel_size_m: float = LOCAL_VOXEL_M) -> tuple[np.ndarray, np.ndarray, np.ndarray, None]:
        """Occupied voxels of the whole memory on the world-aligned ``voxel_size_m`` lattice.

        Returns ``(centers [M,3], labels [M], confidences [M], None)``: the block-sparse map
        brought up to date (only changed blocks are re-splatted); there is no dense grid any
        more, so the fourth element (formerly that grid) is always ``None``.
        """
        if abs(voxel_size_m - self.block_map.voxel_size_m) > 1e-12:
            raise InputError(f"voxel_size_m: the global map is kept at {self.block_map.voxel_size_m} m, got {voxel_size_m}")
        self.map_apply(self.map_prepare())
        c, lab, conf = self.block_map.occupied(self.min_confidence)
        return c, lab, conf, None

    def map_objects(self, cfg=None, stamp_ns: int = 0) -> list:
        """The objects of the whole global map (:class:`~tgsformer_core.mapping.objects.MapObject`
        list by id; thresholds ``cfg``: an ``ObjectConfig``, default its defaults): the block map
        brought up to date, then one full pass of a fresh object layer."""
        from tgsformer_core.mapping.objects import ObjectLayer

        self.map_apply(self.map_prepare())
        layer = ObjectLayer(cfg)
        layer.rebuild(self.block_map, stamp_ns)
        return layer.objects()

    def map_voxels(self, mode: str = "splat") -> MapVoxels:
        """The global map as occupied voxels: ``splat`` = the memory splatted on the local
        voxel lattice (:meth:`global_map`); ``primitives`` = one voxel per stored Gaussian with
        opacity >= :data:`PRIMITIVE_MIN_OPACITY` (label = most likely class)."""
        if mode == "splat":
            c, lab, conf, _ = self.global_map()
            return MapVoxels(c, lab, conf, LOCAL_VOXEL_M)
        if mode != "primitives":
            raise InputError(f"mode: expected one of {MAP_MODES}, got {mode!r}")
        gs = self.all_gaussians()
        if len(gs) == 0:
            return self.empty_map(self.memory.voxel_size_m)
        conf, lab = gs.sem_logits.softmax(-1).max(-1)
        keep = gs.opacities >= PRIMITIVE_MIN_OPACITY
        return MapVoxels(
            gs.means[keep].cpu().numpy().astype(np.float32),
            (lab[keep] + 1).cpu().numpy().astype(np.uint16),
            conf[keep].cpu().numpy().astype(np.float32),
            self.memory.voxel_size_m,
        )

    @staticmethod
    def empty_map(voxel_size_m: float = LOCAL_VOXEL_M) -> MapVoxels:
        return MapVoxels(np.zeros((0, 3), np.float32), np.zeros(0, np.uint16), np.zeros(0, np.float32), voxel_size_m)

    @staticmethod
    def gaussian_arrays(gs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(means [N, 3], scales [N, 3], rotations [N, 4] wxyz, labels [N] 1..11)`` of a
        :class:`GaussianSet` (e.g. :attr:`FrameResult.gaussians`), numpy."""
        return gs.means.cpu().numpy(), gs.scales.cpu().numpy(), gs.rotations.cpu().numpy(), (gs.sem_logits.argmax(-1) + 1).cpu().numpy()

    def all_gaussians(self):
        """Every primitive of the map: the memory's and the spilled ones (read from disk)."""
        gs = self.memory.all()
        if self.spill is not None and self.spill.shards:
            from tgsformer_core.geometry.gaussians import GaussianSet

            gs = GaussianSet.cat([gs, self.spill.all_spilled().to(gs.device, gs.dtype)])
        return gs

    @property
    def num_primitives(self) -> int:
        """Primitives of the map, in RAM and spilled."""
        return len(self.memory) + (self.spill.n_spilled if self.spill is not None else 0)

    @property
    def memory_bytes(self) -> int:
        return int(self.memory.nbytes())

    def save_map(self, path: str | Path) -> None:
        """Write the memory to ``path`` and the spilled shards to ``<path>.spill/`` (removed when
        nothing is spilled), so a load restores every primitive."""
        if self.spill is not None:
            self.spill.save_to(path)
        else:
            from tgsformer_core.mapping.spill import SpillStore

            stale = SpillStore.spill_dir_of(path)
            if stale.exists():
                import shutil

                shutil.rmtree(stale)
        self.memory.save(path)

    def load_map(self, path: str | Path) -> None:
        from tgsformer_core.mapping.memory import GaussianMemory
        from tgsformer_core.mapping.spill import SpillStore

        loaded = GaussianMemory.load(path, device=self.device)
        if loaded.feature_dim != self.memory.feature_dim:
            raise InputError(f"map {path}: feature_dim {loaded.feature_dim}, model expects {self.memory.feature_dim}")
        if self.spill is None and (SpillStore.spill_dir_of(path) / "manifest.json").exists():
            from tgsformer_core.mapping.spill import SpillConfig

            self.spill = SpillStore(SpillConfig(max_primitives=1 << 62), loaded)  # hold the saved shards; no new cap
        loaded.track_changes()  # journals a reset + every loaded primitive as written
        self.memory = loaded
        self._absorb_changes()
        if self.spill is not None:
            self.spill.clear()
            self.spill.attach(loaded)
            self.spill.load_from(path)
            ch = self.spill.spilled_changes()
            if len(ch):
                self._pending_dirty.update(self.block_map.blocks_reached(ch.means, ch.max_scale_m).tolist())
                self._pending_max_scale_m = max(self._pending_max_scale_m, float(ch.max_scale_m.max()))


def finite_pose(T: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(T))) and math.isclose(float(T[3, 3]), 1.0, abs_tol=1e-6)
