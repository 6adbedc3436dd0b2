"""Array checks shared by the Rerun sink: numpy views of numpy / torch inputs, shape and label
validation, deterministic subsampling, and occupied-voxel extraction from a grid."""

from __future__ import annotations

from typing import Any

import numpy as np

from tgsformer_core.classes import EMPTY, IGNORE_INDEX, N_CLASSES
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.conventions import xyzw_from_wxyz
from tgsformer_core.geometry.grid import VoxelGrid


def _np(name: str, x: Any) -> np.ndarray:
    """numpy view of ``x`` (torch tensors are detached and moved to CPU; numpy is not copied)."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as e:  # pragma: no cover - exotic inputs
        raise TypeError(f"{name}: expected an array, got {type(x).__name__}") from e


def _shape_str(shape: tuple) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


def _check_shape(name: str, a: np.ndarray, shape: tuple) -> None:
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise InputError(f"{name}: expected shape {_shape_str(shape)}, got {list(a.shape)}")


def _float_array(name: str, x: Any, shape: tuple, finite: bool = True) -> np.ndarray:
    a = _np(name, x)
    _check_shape(name, a, shape)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise InputError(f"{name}: expected a real dtype, got {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if finite and a.size and not np.isfinite(a).all():
        raise InputError(f"{name}: expected finite values, got NaN/inf")
    return a


def _label_array(name: str, x: Any, n: int, allowed_max: int = N_CLASSES - 1) -> np.ndarray:
    """``[n]`` int labels in ``0..allowed_max`` -> uint16 (rerun's ClassId dtype)."""
    a = _np(name, x)
    _check_shape(name, a, (n,))
    if not (np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_):
        raise InputError(f"{name}: expected an integer dtype, got {a.dtype}")
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < 0 or hi > allowed_max:
            raise InputError(f"{name}: expected labels in 0..{allowed_max}, got min {lo} max {hi}")
    return np.ascontiguousarray(a, dtype=np.uint16)


def _xyzw_from_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """``[N, 4]`` wxyz (our convention) -> ``[N, 4]`` xyzw (rerun's)."""
    return xyzw_from_wxyz(q_wxyz)


def subsample_indices(n: int, cap: int, seed: int = 0) -> np.ndarray | None:
    """Sorted indices of a deterministic random subset of ``cap`` of ``n`` items, or ``None`` when
    ``n <= cap`` (keep everything). The same ``(n, cap, seed)`` always gives the same subset."""
    if cap < 0:
        raise InputError(f"cap: expected >= 0, got {cap}")
    if n <= cap:
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=cap, replace=False))


def occupied_voxels(probs_or_labels: Any, grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
    """Occupied voxels of a grid, as world centres and labels.

    Args:
        probs_or_labels: either ``[X, Y, Z, C]`` class probabilities / logits (C = 12, index 0 =
            empty; the label is the argmax) or ``[X, Y, Z]`` integer labels (0..11, 255 unknown).
            numpy or torch.
        grid: the grid the array lives on (``dims == (X, Y, Z)``).

    Returns:
        ``centers: [M, 3] float32`` world metres (``origin + voxel * (idx + 0.5)``) and
        ``labels: [M] int64`` in 1..11, in row-major (x, y, z) voxel order. Empty (0) and unknown
        (255) voxels are dropped.
    """
    if not isinstance(grid, VoxelGrid):
        raise TypeError(f"grid: expected a VoxelGrid, got {type(grid).__name__}")
    x = probs_or_labels
    dims = tuple(grid.dims)
    if hasattr(x, "detach") and x.dim() == 4:  # torch probabilities: argmax on their device
        if tuple(x.shape) != (*dims, N_CLASSES):
            raise InputError(f"probs_or_labels: expected [X, Y, Z, C] = {[*dims, N_CLASSES]}, got {list(x.shape)}")
        if not x.is_floating_point():
            raise InputError(f"probs_or_labels: expected floating probabilities, got {x.dtype}")
        labels = x.argmax(dim=-1).cpu().numpy()
    else:
        a = _np("probs_or_labels", x)
        if a.ndim == 4:
            if a.shape != (*dims, N_CLASSES):
                raise InputError(f"probs_or_labels: expected [X, Y, Z, C] = {[*dims, N_CLASSES]}, got {list(a.shape)}")
            if not np.issubdtype(a.dtype, np.floating):
                raise InputError(f"probs_or_labels: expected floating probabilities, got {a.dtype}")
            labels = a.argmax(axis=-1)
        elif a.ndim == 3:
            if a.shape != dims:
                raise InputError(f"probs_or_labels: expected [X, Y, Z] = {list(dims)}, got {list(a.shape)}")
            if not np.issubdtype(a.dtype, np.integer):
                raise InputError(f"probs_or_labels: expected integer labels, got {a.dtype}")
            labels = a
            bad = (labels < 0) | ((labels >= N_CLASSES) & (labels != IGNORE_INDEX))
            if bad.any():
                v = int(labels[bad].flat[0])
                raise InputError(f"probs_or_labels: expected labels in 0..{N_CLASSES - 1} or {IGNORE_INDEX}, got {v}")
        else:
            raise InputError(f"probs_or_labels: expected [X, Y, Z] labels or [X, Y, Z, {N_CLASSES}] probabilities, got shape {list(a.shape)}")
    occ = (labels != EMPTY) & (labels != IGNORE_INDEX)
    idx = np.nonzero(occ)  # tuple of 3 [M] arrays, row-major order
    origin = np.asarray(grid.origin_m, dtype=np.float32)
    centers = np.stack(idx, axis=-1).astype(np.float32)
    centers += 0.5
    centers *= np.float32(grid.voxel_size_m)
    centers += origin
    return centers, labels[idx].astype(np.int64)
