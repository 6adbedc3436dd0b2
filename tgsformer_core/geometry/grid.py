"""World-aligned voxel grids.

Voxel ``(i, j, k)`` spans ``origin + voxel * [idx, idx + 1)`` along world x, y, z and its centre
is ``origin + voxel * (idx + 0.5)``; arrays over the grid are indexed ``[X, Y, Z]`` ('ij' order,
as Occ-ScanNet's ``target_1_4`` after our loader's axis check).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from tgsformer_core.errors import InputError


@dataclass(frozen=True)
class VoxelGrid:
    """A box of ``dims = (X, Y, Z)`` voxels of edge ``voxel_size_m`` whose corner is ``origin_m``.

    Args:
        origin_m: world xyz (metres) of the outer corner of voxel ``(0, 0, 0)``.
        voxel_size_m: voxel edge, metres, ``> 0``.
        dims: number of voxels along world x, y, z.
    """

    origin_m: tuple[float, float, float]
    voxel_size_m: float
    dims: tuple[int, int, int]

    def __init__(self, origin_m, voxel_size_m: float, dims) -> None:
        origin = tuple(float(v) for v in (origin_m.tolist() if hasattr(origin_m, "tolist") else origin_m))
        dims_t = tuple(int(v) for v in (dims.tolist() if hasattr(dims, "tolist") else dims))
        if len(origin) != 3 or not all(map(torch.isfinite, torch.tensor(origin))):
            raise InputError(f"VoxelGrid.origin_m: expected 3 finite metres, got {origin_m!r}")
        if not (float(voxel_size_m) > 0) or voxel_size_m != voxel_size_m:
            raise InputError(f"VoxelGrid.voxel_size_m: expected > 0, got {voxel_size_m!r}")
        if len(dims_t) != 3 or min(dims_t) <= 0:
            raise InputError(f"VoxelGrid.dims: expected 3 positive ints, got {dims!r}")
        object.__setattr__(self, "origin_m", origin)
        object.__setattr__(self, "voxel_size_m", float(voxel_size_m))
        object.__setattr__(self, "dims", dims_t)

    @property
    def num_voxels(self) -> int:
        X, Y, Z = self.dims
        return X * Y * Z

    @property
    def size_m(self) -> tuple[float, float, float]:
        return tuple(d * self.voxel_size_m for d in self.dims)

    def origin(self, device=None, dtype=torch.float32) -> Tensor:
        """``[3]`` origin as a tensor."""
        return torch.tensor(self.origin_m, device=device, dtype=dtype)

    def centers(self, device=None, dtype=torch.float32) -> Tensor:
        """``[X, Y, Z, 3]`` world centres of every voxel."""
        axes = [torch.arange(d, device=device, dtype=dtype) for d in self.dims]
        idx = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)
        return self.origin(device, dtype) + self.voxel_size_m * (idx + 0.5)

    def world_to_index(self, points: Tensor) -> Tensor:
        """``points: [..., 3]`` world metres -> ``[..., 3] int64`` voxel indices (may lie outside)."""
        o = self.origin(points.device, points.dtype)
        return torch.floor((points - o) / self.voxel_size_m).to(torch.int64)

    def index_to_world(self, index: Tensor, dtype=torch.float32) -> Tensor:
        """``index: [..., 3] int`` -> ``[..., 3]`` world centres of those voxels."""
        return self.origin(index.device, dtype) + self.voxel_size_m * (index.to(dtype) + 0.5)

    def contains_index(self, index: Tensor) -> Tensor:
        """``index: [..., 3] int`` -> ``[...] bool``, True where inside the grid."""
        d = torch.tensor(self.dims, device=index.device)
        return ((index >= 0) & (index < d)).all(-1)

    def flat_index(self, index: Tensor) -> Tensor:
        """``index: [..., 3]`` in-grid voxel indices -> ``[...] int64`` row-major flat indices."""
        _, Y, Z = self.dims
        return (index[..., 0] * Y + index[..., 1]) * Z + index[..., 2]
