"""Geometry layer: Gaussian primitives, voxel grids, the pinhole camera, decoupled splatting,
confidence and confidence-aware voxel fusion (CAVF). Pure tensor functions; no state, no model.

Brute-force references of every fast op live in :mod:`._torch_impl` (tests compare the two)."""

from tgsformer_core.geometry.cavf import voxel_fusion
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.geometry.splat import splat_to_grid

__all__ = ["GaussianSet", "VoxelGrid", "primitive_confidence", "splat_to_grid", "voxel_fusion"]
