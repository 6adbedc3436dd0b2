"""A 2D occupancy grid for navigation from the 3D semantic map (octomap_server's ``projected_map``).

A cell of the 2D lattice (``resolution_m``, cell ``(ix, iy) = floor(xy / resolution_m)``, world
z up) is

- **occupied** (100) when the semantic map has an occupied voxel whose centre lies in the
  height band ``[min_z_m, max_z_m]`` and whose class is not excluded (floor and ceiling by
  default: the floor is where the robot drives, the ceiling above it);
- **free** (0) when the camera *observed* free space there: a depth ray passed through the cell
  inside the height band before hitting something (ray-cast free evidence, :class:`FreeSpace2D`),
  and it is not occupied;
- **unknown** (-1) everywhere else.

Free evidence comes from the depth images, not from the map's "empty" voxels: the Gaussian
memory stores only occupied primitives, so "no primitive here" means "not seen" as often as
"seen empty". A ray stops ``free_margin_m`` before its hit so the obstacle's own cell is not
cleared by the ray that found it; rays longer than ``max_range_m`` and invalid depth (0 / NaN)
add no evidence. Free evidence only accumulates (it is not cleared by later hits); occupancy comes
fresh from the semantic map each time, and occupied wins over free.

Everything here is numpy, without ROS; ``msg_conversions.occupancy_grid`` turns a
:class:`ProjectedGrid` into a ``nav_msgs/OccupancyGrid``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from tgsformer_core.classes import CLASS_NAMES
from tgsformer_core.errors import InputError

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "FreeSpace2D", "ProjectedGrid", "cells_of", "changed_window", "class_ids", "free_cells_from_depth", "project_map"]

OCCUPIED, FREE, UNKNOWN = 100, 0, -1


def class_ids(names: str | list[str]) -> tuple[int, ...]:
    """``"floor,ceiling"`` (or a list) -> their label ids; unknown names raise ValueError."""
    items = [n.strip() for n in (names.split(",") if isinstance(names, str) else names) if n.strip()]
    bad = [n for n in items if n not in CLASS_NAMES]
    if bad:
        raise InputError(f"unknown class name(s) {bad}; expected names from {list(CLASS_NAMES)}")
    return tuple(CLASS_NAMES.index(n) for n in items)


def cells_of(xy: np.ndarray, resolution_m: float) -> np.ndarray:
    """``xy: [N, 2]`` world metres -> ``[N, 2] int64`` cell indices ``floor(xy / resolution_m)``."""
    return np.floor(np.asarray(xy, dtype=np.float64) / resolution_m).astype(np.int64)


_OFF = np.int64(1 << 30)  # cells within +-2^30 (86,000 km at 0.08 m): keys stay below 2^63


def _keys(c: np.ndarray) -> np.ndarray:
    """``[N, 2] int64`` cells -> ``[N] int64`` keys that sort like ``(ix, iy)`` rows."""
    return ((c[:, 0] + _OFF) << 32) | (c[:, 1] + _OFF)


def _cells(k: np.ndarray) -> np.ndarray:
    return np.stack([(k >> 32) - _OFF, (k & 0xFFFFFFFF) - _OFF], axis=1)


def _unique_rows(c: np.ndarray) -> np.ndarray:
    """Unique ``[N, 2] int64`` rows, sorted (1D keys: much faster than ``np.unique(axis=0)``)."""
    return _cells(np.unique(_keys(c))) if len(c) else np.zeros((0, 2), np.int64)


def free_cells_from_depth(
    depth_m: np.ndarray,  # [H, W] z-depth in metres of the camera's image; 0 / NaN invalid
    K: np.ndarray,  # [3, 3] intrinsics of depth_m
    T_world_cam: np.ndarray,  # [4, 4] camera optical frame -> world (z up)
    resolution_m: float,
    min_z_m: float,
    max_z_m: float,
    stride_px: int | None = None,
    free_margin_m: float | None = None,
    max_range_m: float = 6.0,
    max_rays: int = 4096,
) -> np.ndarray:
    """Cells ``[F, 2] int64`` (unique) that depth rays cross inside the height band before a hit.

    Every ``stride_px``-th pixel in both directions (default: the stride that gives at most
    ``max_rays`` rays) casts a ray from the camera centre to its 3D point; points are
    sampled every ``resolution_m / 2`` along it up to ``free_margin_m`` (default
    ``resolution_m``) before the hit and kept when ``min_z_m <= z <= max_z_m``.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise InputError(f"depth_m: expected [H, W], got shape {list(depth.shape)}")
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise InputError(f"K: expected [3, 3], T_world_cam: expected [4, 4]; got {list(K.shape)}, {list(T.shape)}")
    margin = resolution_m if free_margin_m is None else float(free_margin_m)
    if stride_px is None:
        stride_px = max(1, int(np.ceil(np.sqrt(depth.size / max_rays))))
    v, u = np.mgrid[0 : depth.shape[0] : stride_px, 0 : depth.shape[1] : stride_px]
    z = depth[v, u]
    d_cam = np.stack([(u + 0.0 - K[0, 2]) / K[0, 0] * z, (v + 0.0 - K[1, 2]) / K[1, 1] * z, z], axis=-1).reshape(-1, 3)
    ok = np.isfinite(d_cam).all(1) & (d_cam[:, 2] > 0)
    d_cam = d_cam[ok]
    length = np.linalg.norm(d_cam, axis=1)
    keep = (length <= max_range_m) & (length > margin)
    d_cam, length = d_cam[keep], length[keep]
    if len(d_cam) == 0:
        return np.zeros((0, 2), np.int64)
    d_world = d_cam @ T[:3, :3].T  # [R, 3] ray vectors (camera centre -> hit), world
    origin = T[:3, 3]
    step = resolution_m / 2
    n_max = int(np.ceil(length.max() / step))
    s = (np.arange(n_max, dtype=np.float64) + 0.5) * step  # [S] distance along the ray
    frac = s[None, :] / length[:, None]  # [R, S]
    valid = s[None, :] <= (length - margin)[:, None]
    z = origin[2] + frac * d_world[:, 2:3]  # [R, S] heights of the samples
    band = valid & (z >= min_z_m) & (z <= max_z_m)
    r, k = np.nonzero(band)
    xy = origin[:2] + frac[r, k, None] * d_world[r, :2]
    return _unique_rows(cells_of(xy, resolution_m))


class FreeSpace2D:
    """Accumulated free-evidence cells (a set of ``(ix, iy)``), thread-safe; ``reset`` clears."""

    def __init__(self, resolution_m: float, min_z_m: float, max_z_m: float, stride_px: int | None = None, max_range_m: float = 6.0) -> None:
        if resolution_m <= 0 or max_z_m <= min_z_m:
            raise InputError(f"resolution_m must be > 0 and max_z_m > min_z_m, got {resolution_m}, [{min_z_m}, {max_z_m}]")
        self.resolution_m, self.min_z_m, self.max_z_m = float(resolution_m), float(min_z_m), float(max_z_m)
        self.stride_px, self.max_range_m = stride_px, float(max_range_m)
        self._keys = np.zeros(0, np.int64)
        self._lock = threading.Lock()

    def integrate(self, depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> int:
        """Add one frame's free evidence; returns the number of cells known free now."""
        new = free_cells_from_depth(depth_m, K, T_world_cam, self.resolution_m, self.min_z_m, self.max_z_m, self.stride_px, max_range_m=self.max_range_m)
        with self._lock:
            self._keys = np.union1d(self._keys, _keys(new))
            return len(self._keys)

    def cells(self) -> np.ndarray:
        """``[F, 2] int64`` every cell with free evidence so far."""
        with self._lock:
            return _cells(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def reset(self) -> None:
        with self._lock:
            self._keys = np.zeros(0, np.int64)


@dataclass
class ProjectedGrid:
    """A 2D grid, row-major as ``nav_msgs/OccupancyGrid``: ``data[iy, ix]``."""

    data: np.ndarray
    """``[height, width] int8``: 100 occupied, 0 free, -1 unknown; row ``iy`` is world
    ``y = origin_xy[1] + (iy + 0.5) * resolution_m``."""
    origin_xy: tuple[float, float]
    """World position of the corner of cell ``(0, 0)`` (metres, in the map frame)."""
    resolution_m: float

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])


def project_map(
    centers: np.ndarray,  # [M, 3] world centres of occupied voxels
    labels: np.ndarray,  # [M] class id of each
    free_cells: np.ndarray,  # [F, 2] int64 cells with free evidence
    resolution_m: float,
    min_z_m: float,
    max_z_m: float,
    exclude_classes: tuple[int, ...] = (1, 2),
    margin_cells: int = 1,
) -> ProjectedGrid:
    """The 2D grid spanning every occupied and free cell (plus ``margin_cells`` of unknown).

    An empty map and no free evidence give a 1 x 1 unknown grid at the origin.
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    labels = np.asarray(labels).reshape(-1)
    if len(labels) != len(centers):
        raise InputError(f"labels: expected [{len(centers)}] (one per centre), got {list(labels.shape)}")
    free_cells = np.asarray(free_cells, dtype=np.int64).reshape(-1, 2)
    keep = (
        (centers[:, 2] >= min_z_m) & (centers[:, 2] <= max_z_m) & ~np.isin(labels, np.asarray(exclude_classes, dtype=labels.dtype if labels.size else np.int64))
    )
    occ = _unique_rows(cells_of(centers[keep, :2], resolution_m))
    both = np.concatenate([occ, free_cells])
    if len(both) == 0:
        return ProjectedGrid(np.full((1, 1), UNKNOWN, np.int8), (0.0, 0.0), float(resolution_m))
    lo = both.min(0) - margin_cells
    hi = both.max(0) + margin_cells
    W, H = (hi - lo + 1).tolist()
    data = np.full((H, W), UNKNOWN, np.int8)
    if len(free_cells):
        f = free_cells - lo
        data[f[:, 1], f[:, 0]] = FREE
    if len(occ):
        o = occ - lo
        data[o[:, 1], o[:, 0]] = OCCUPIED
    return ProjectedGrid(data, (float(lo[0] * resolution_m), float(lo[1] * resolution_m)), float(resolution_m))


def changed_window(prev: ProjectedGrid | None, new: ProjectedGrid) -> tuple[int, int, int, int] | None:
    """``(ix0, iy0, width, height)`` of the smallest window of ``new`` that differs from ``prev``.

    The whole grid when there is no ``prev`` or its origin / size / resolution differ; None when
    nothing changed.
    """
    if prev is None or prev.data.shape != new.data.shape or prev.origin_xy != new.origin_xy or prev.resolution_m != new.resolution_m:
        return 0, 0, new.width, new.height
    diff = prev.data != new.data
    if not diff.any():
        return None
    rows, cols = np.nonzero(diff.any(1))[0], np.nonzero(diff.any(0))[0]
    return int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)
