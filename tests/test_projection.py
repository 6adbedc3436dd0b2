"""tgsformer_core.runtime.projection: the 2D navigation grid against hand-computed rays and the
ground truth of a synthetic room (its voxelised labels and its ray-cast depth)."""

from __future__ import annotations

import numpy as np
import pytest

from tgsformer_core.classes import CLASS_NAMES, IGNORE_INDEX
from tgsformer_core.runtime.projection import FREE, OCCUPIED, UNKNOWN, FreeSpace2D, class_ids, free_cells_from_depth, project_map

RES = 0.08
# optical frame looking along world +x, camera 1 m above the floor: z_cam = x, x_cam = -y, y_cam = -z
T_LOOK_X = np.array([[0, 0, 1, 0.0], [-1, 0, 0, 0.0], [0, -1, 0, 1.0], [0, 0, 0, 1]], dtype=float)
K = np.array([[100.0, 0, 2.0], [0, 100.0, 2.0], [0, 0, 1]])


def test_single_ray_hand_computed():
    depth = np.zeros((5, 5), np.float32)
    depth[2, 2] = 2.0  # the principal ray: a hit 2 m ahead at (2, 0, 1)
    cells = free_cells_from_depth(depth, K, T_LOOK_X, RES, 0.1, 2.0, stride_px=1)
    # samples every 0.04 m up to 2 - 0.08 = 1.92 m: cells x = 0 .. 23, y = 0
    np.testing.assert_array_equal(cells, np.stack([np.arange(24), np.zeros(24, int)], 1))
    assert len(free_cells_from_depth(depth, K, T_LOOK_X, RES, 1.2, 2.0, stride_px=1)) == 0  # ray below the band
    assert len(free_cells_from_depth(np.zeros((5, 5), np.float32), K, T_LOOK_X, RES, 0.1, 2.0)) == 0  # no valid depth
    depth[2, 2] = np.nan
    assert len(free_cells_from_depth(depth, K, T_LOOK_X, RES, 0.1, 2.0, stride_px=1)) == 0
    depth[2, 2] = 9.0  # beyond max_range_m: no evidence
    assert len(free_cells_from_depth(depth, K, T_LOOK_X, RES, 0.1, 2.0, stride_px=1, max_range_m=6.0)) == 0


def test_project_map_layout_and_priorities():
    centers = np.array([[0.5 * RES, 0.5 * RES, 1.0], [2.5 * RES, 1.5 * RES, 0.5], [3.5 * RES, 0.5 * RES, 0.0], [1.5 * RES, 1.5 * RES, 2.6]])
    labels = np.array([3, 5, 2, 3], np.uint16)  # wall, chair, floor (excluded), wall above the band
    free = np.array([[0, 0], [1, 0], [1, 1], [2, 1]])  # (0, 0) and (2, 1) are also occupied: occupied wins
    g = project_map(centers, labels, free, RES, 0.1, 2.0, exclude_classes=class_ids("floor,ceiling"), margin_cells=0)
    assert g.origin_xy == (0.0, 0.0) and g.resolution_m == RES
    expected = np.array([[OCCUPIED, FREE, UNKNOWN], [UNKNOWN, FREE, OCCUPIED]], np.int8)  # data[iy, ix]
    np.testing.assert_array_equal(g.data, expected)
    empty = project_map(np.zeros((0, 3)), np.zeros(0, np.uint16), np.zeros((0, 2), np.int64), RES, 0.1, 2.0)
    assert empty.data.shape == (1, 1) and empty.data[0, 0] == UNKNOWN
    with pytest.raises(ValueError, match="unknown class"):
        class_ids("floor,lava")
    with pytest.raises(ValueError, match="labels"):
        project_map(centers, labels[:2], free, RES, 0.1, 2.0)


@pytest.fixture(scope="module")
def room_case():
    from tgsformer_core.data._camera import default_intrinsics
    from tgsformer_core.data._render import cast
    from tgsformer_core.data._scene import build_room
    from tgsformer_core.data._trajectory import camera_trajectory
    from tgsformer_core.data._voxelize import voxelize_room

    rng = np.random.default_rng(11)
    room = build_room(rng)
    origin = room.grid_lo.copy()
    dims = tuple(int(v) for v in np.round((room.grid_hi - room.grid_lo) / RES))
    labels = voxelize_room(room, origin, RES, dims)
    hw = (120, 160)
    Kr = default_intrinsics(hw)
    free = FreeSpace2D(RES, 0.1, 2.0, stride_px=2)
    for T in camera_trajectory(room, 25, rng):
        t = cast(room, T, Kr, hw)[0]
        free.integrate(np.where(np.isfinite(t), t, 0.0).astype(np.float32), Kr, T)
    return room, origin, labels, free


def test_synthetic_room_against_ground_truth(room_case):
    room, origin, labels, free = room_case
    idx = np.argwhere((labels != 0) & (labels != IGNORE_INDEX))
    centers = origin + RES * (idx + 0.5)
    g = project_map(centers, labels[tuple(idx.T)], free.cells(), RES, 0.1, 2.0)

    # ground truth per column of the voxel grid, over the voxels whose centre is in the band
    zc = origin[2] + RES * (np.arange(labels.shape[2]) + 0.5)
    band = labels[:, :, (zc >= 0.1) & (zc <= 2.0)]
    excluded = np.isin(band, [0, IGNORE_INDEX, CLASS_NAMES.index("floor"), CLASS_NAMES.index("ceiling")])
    gt_occ = (~excluded).any(-1)  # [X, Y]
    gt_free = (band == 0).all(-1)
    # the projected grid, resampled onto the voxel grid's columns
    ox, oy = np.round((origin[:2] - np.array(g.origin_xy)) / RES).astype(int)
    X, Y = gt_occ.shape
    sub = np.full((Y, X), UNKNOWN, np.int8)
    ys, xs = slice(max(0, oy), min(g.height, oy + Y)), slice(max(0, ox), min(g.width, ox + X))
    sub[ys.start - oy : ys.stop - oy, xs.start - ox : xs.stop - ox] = g.data[ys, xs]
    pred = sub.T  # [X, Y] like the voxel grid

    np.testing.assert_array_equal(pred == OCCUPIED, gt_occ)  # occupancy is exactly the map's, in the band, minus floor/ceiling
    said_free = pred == FREE
    precision = (said_free & gt_free).sum() / said_free.sum()
    recall = (said_free & gt_free).sum() / gt_free.sum()
    # free evidence never lands on an obstacle column except where a ray grazes past it inside one
    # cell (0.08 m discretisation of rays sampled every 0.04 m): measured 1.0 here; allow 2 %
    assert precision >= 0.98, precision
    # coverage, not correctness (precision above is that): 25 frames of a handheld walk see a good
    # part of the room's free floor. Measured 0.83 in the first synthetic world's box room; 0.51 in
    # the richer world's room for this seed (its floor plans and up / level / down camera pitches),
    # and still 0.51 with 50 frames, so the walk, not the ray casting, bounds it
    assert recall >= 0.45, recall
    # nothing outside the room is free; the grid outside is unknown
    outside = np.ones((g.height, g.width), bool)
    xc = g.origin_xy[0] + RES * (np.arange(g.width) + 0.5)
    yc = g.origin_xy[1] + RES * (np.arange(g.height) + 0.5)
    inside = (xc[None, :] > room.lo[0]) & (xc[None, :] < room.hi[0]) & (yc[:, None] > room.lo[1]) & (yc[:, None] < room.hi[1])
    outside &= ~inside
    assert not (g.data[outside] == FREE).any()
