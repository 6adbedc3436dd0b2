"""Geometry layer: Gaussian primitives, voxel grids, the pinhole camera, decoupled splatting,
confidence and confidence-aware voxel fusion (CAVF). Pure tensor functions; no state, no model.

Brute-force references of every fast op live in :mod:`._torch_impl` (tests compare the two)."""

from __future__ import annotations

from tgsformer_core import _lazy_getattr

# resolved on first access (PEP 562): the light ``conventions`` module must not import torch
_PUBLIC = {
    "GaussianSet": "tgsformer_core.geometry.gaussians",
    "VoxelGrid": "tgsformer_core.geometry.grid",
    "primitive_confidence": "tgsformer_core.geometry.confidence",
    "splat_to_grid": "tgsformer_core.geometry.splat",
    "voxel_fusion": "tgsformer_core.geometry.cavf",
}
__all__ = ["GaussianSet", "VoxelGrid", "primitive_confidence", "splat_to_grid", "voxel_fusion"]  # == sorted(_PUBLIC)


__getattr__ = _lazy_getattr(__name__, _PUBLIC, globals())
