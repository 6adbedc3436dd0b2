"""Ground-truth label volumes of a :class:`~._scene.Room` on any world-aligned voxel grid.

Rule: a voxel is unknown (255) unless its centre lies in the room's interior box (then empty, 0)
or inside a labelled box (then that label). Overlaps resolve by :data:`~._scene.PAINT_PRIORITY`.
Boxes thinner than a voxel along an axis are thickened to one voxel along it (so table legs, TV
panels and shelf boards keep at least one voxel, like a surface voxelisation of a real mesh).
Outside the walls nothing is known, as in real ScanNet where no mesh exists there; the same for
the room's ``voids`` (the cut-outs of L / U floor plans): their voxels are unknown except the
WALL boxes that close them off.
"""

from __future__ import annotations

import numpy as np

from tgsformer_core.classes import EMPTY, IGNORE_INDEX
from tgsformer_core.data._scene import PAINT_PRIORITY, WALL, BoxSet, Room


def _paint(labels: np.ndarray, origin: np.ndarray, voxel: float, boxes: BoxSet, order: np.ndarray) -> None:
    dims = np.array(labels.shape)
    for b in order:
        he = np.maximum(boxes.half[b], 0.5 * voxel)
        c, s = np.cos(boxes.yaw[b]), np.sin(boxes.yaw[b])
        ext = np.array([abs(c) * he[0] + abs(s) * he[1], abs(s) * he[0] + abs(c) * he[1], he[2]])
        lo = np.floor((boxes.center[b] - ext - origin) / voxel - 0.5).astype(int)
        hi = np.ceil((boxes.center[b] + ext - origin) / voxel - 0.5).astype(int) + 1
        lo = np.clip(lo, 0, dims)
        hi = np.clip(hi, 0, dims)
        if (hi <= lo).any():
            continue
        axes = [origin[a] + voxel * (np.arange(lo[a], hi[a]) + 0.5) - boxes.center[b, a] for a in range(3)]
        px, py, pz = np.meshgrid(*axes, indexing="ij")
        qx = c * px + s * py
        qy = -s * px + c * py
        tol = 1e-6
        inside = (np.abs(qx) <= he[0] + tol) & (np.abs(qy) <= he[1] + tol) & (np.abs(pz) <= he[2] + tol)
        sub = labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        sub[inside] = boxes.label[b]


def voxelize_room(
    room: Room,
    origin_m: np.ndarray,  # [3] world corner of voxel (0, 0, 0)
    voxel_size_m: float,
    dims: tuple[int, int, int],
) -> np.ndarray:
    """``[X, Y, Z] uint8`` labels indexed ``[x, y, z]`` ('ij'), centres ``origin + v * (idx + 0.5)``."""
    origin = np.asarray(origin_m, dtype=np.float64)
    X, Y, Z = (int(d) for d in dims)
    labels = np.full((X, Y, Z), IGNORE_INDEX, dtype=np.uint8)
    axes = [origin[a] + voxel_size_m * (np.arange(n) + 0.5) for a, n in enumerate((X, Y, Z))]
    ins = [(axes[a] > room.lo[a]) & (axes[a] < room.hi[a]) for a in range(3)]
    labels[np.ix_(ins[0], ins[1], ins[2])] = EMPTY
    both = BoxSet(*(np.concatenate([getattr(room.shell, f), getattr(room.boxes, f)]) for f in BoxSet.__dataclass_fields__))
    prio = np.array([PAINT_PRIORITY[int(v)] for v in both.label])
    order = np.argsort(prio, kind="stable")
    _paint(labels, origin, voxel_size_m, both, order)
    for x0, y0, x1, y1 in getattr(room, "voids", []):
        ix = (axes[0] > x0) & (axes[0] < x1)
        iy = (axes[1] > y0) & (axes[1] < y1)
        sub = labels[np.ix_(ix, iy, np.ones(Z, dtype=bool))]
        sub[sub != WALL] = IGNORE_INDEX
        labels[np.ix_(ix, iy, np.ones(Z, dtype=bool))] = sub
    return labels
