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
from tgsformer_core.mapping.frame import Frame
from tgsformer_core.geometry.grid import VoxelGrid

LOCAL_DIMS = (60, 60, 36)
"""Occ-ScanNet's local box: 4.8 x 4.8 x 2.88 m at 0.08 m."""
LOCAL_VOXEL_M = 0.08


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


def occupied_from_probs(probs: Tensor, grid: VoxelGrid, min_confidence: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occupied voxels of ``probs: [X, Y, Z, C]``: ``(centers [M,3], labels [M], confidence [M])``."""
    conf, lab = probs.max(-1)
    occ = (lab > 0) & (lab != IGNORE_INDEX) & (conf >= min_confidence)
    idx = occ.nonzero()
    centers = grid.index_to_world(idx).cpu().numpy().astype(np.float32)
    return centers, lab[occ].cpu().numpy().astype(np.uint16), conf[occ].cpu().numpy().astype(np.float32)


class MappingPipeline:
    """Model + persistent Gaussian memory; frame in, local occupancy out.

    Args:
        model: a ``TGSFormer`` in eval mode.
        device: where the model runs.
        min_confidence: occupied voxels with a lower class probability are not reported.
    """

    def __init__(self, model, device: torch.device | str = "cpu", min_confidence: float = 0.0, keep_gaussians: bool = False) -> None:
        self.model = model.eval()
        self.device = torch.device(device)
        self.cfg = model.cfg
        self.memory = model.new_memory()
        self.min_confidence = float(min_confidence)
        self.keep_gaussians = keep_gaussians
        self.frames_processed = 0

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path | None = None, device: str = "cpu", preset: str = "tiny", **kw) -> "MappingPipeline":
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

    def reset(self) -> None:
        self.memory.reset()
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
            raise ValueError(f"rgb: expected [H, W, 3] uint8, got shape {rgb.shape}")
        # the same resizing as the dataset loaders, so the node sees what the model was trained on
        img = resize_rgb(rgb, (H, W))[None]
        Ks = scale_intrinsics(torch.as_tensor(np.asarray(K, dtype=np.float64)), rgb.shape[:2], (H, W))
        depth = None
        if depth_m is not None:
            d = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            depth = resize_depth_nearest(d, (H, W))[None]
        elif self.needs_depth:
            raise ValueError("depth_m: the model's depth prior is 'sensor' and needs a depth image")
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
        (``value_checks_deferred``); ``step`` validates the set it writes to the memory."""
        from tgsformer_core.geometry.gaussians import value_checks_deferred

        t0 = time.perf_counter()
        T = frame.T_world_cam[0].cpu().numpy()
        grid = grid or local_grid_for_pose(T)
        with value_checks_deferred():
            out = self.model.step(frame, self.memory, grid)
        centers, labels, conf = occupied_from_probs(out.probs, grid, self.min_confidence)
        timings = dict(getattr(out, "timings_ms", {}) or {})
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
            gaussians=out.fused.detach().to("cpu") if self.keep_gaussians else None,
        )

    @torch.no_grad()
    def global_map(self, voxel_size_m: float = LOCAL_VOXEL_M, margin_m: float = 0.24, max_voxels: int = 30_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray, VoxelGrid | None]:
        """Occupied voxels of the whole memory splatted on a world-aligned grid around it.

        Returns ``(centers [M,3], labels [M], confidences [M], grid)``; empty arrays and ``None``
        when the memory is empty.
        """
        from tgsformer_core.geometry.splat import splat_to_grid

        gs = self.memory.all()
        if len(gs) == 0:
            z = np.zeros((0, 3), np.float32)
            return z, np.zeros(0, np.uint16), np.zeros(0, np.float32), None
        lo = (gs.means.min(0).values - margin_m).cpu().numpy()
        hi = (gs.means.max(0).values + margin_m).cpu().numpy()
        lo = np.floor(lo / voxel_size_m) * voxel_size_m
        dims = np.maximum(1, np.ceil((hi - lo) / voxel_size_m).astype(int))
        if int(np.prod(dims)) > max_voxels:
            raise ValueError(f"global map: {int(np.prod(dims))} voxels exceed max_voxels={max_voxels}; raise it or use a larger voxel")
        grid = VoxelGrid(lo.tolist(), voxel_size_m, tuple(int(d) for d in dims))
        probs = splat_to_grid(gs, grid)
        c, lab, conf = occupied_from_probs(probs, grid, self.min_confidence)
        return c, lab, conf, grid

    def save_map(self, path: str | Path) -> None:
        self.memory.save(path)

    def load_map(self, path: str | Path) -> None:
        from tgsformer_core.mapping.memory import GaussianMemory

        loaded = GaussianMemory.load(path, device=self.device)
        if loaded.feature_dim != self.memory.feature_dim:
            raise ValueError(f"map {path}: feature_dim {loaded.feature_dim}, model expects {self.memory.feature_dim}")
        self.memory = loaded


def finite_pose(T: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(T))) and math.isclose(float(T[3, 3]), 1.0, abs_tol=1e-6)
