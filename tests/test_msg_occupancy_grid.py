"""nav_msgs/OccupancyGrid conversions, read back the way Nav2's static_layer reads a map."""

from __future__ import annotations

import numpy as np
import pytest

from msg_conversions.errors import ConversionError
from msg_conversions.occupancy_grid import grid_from_msg, msg_from_grid
from tgsformer_core.runtime.projection import ProjectedGrid, changed_window


def nav2_static_layer_cells(msg):
    """What nav2_costmap_2d::StaticLayer::processMap does: index = my * width + mx, world
    centre of cell (mx, my) = origin + (m + 0.5) * resolution; values kept as 0 / 100 / -1."""
    out = {}
    for my in range(msg.info.height):
        for mx in range(msg.info.width):
            v = msg.data[my * msg.info.width + mx]
            wx = msg.info.origin.position.x + (mx + 0.5) * msg.info.resolution
            wy = msg.info.origin.position.y + (my + 0.5) * msg.info.resolution
            out[(round(wx, 6), round(wy, 6))] = v
    return out


def test_round_trip_and_nav2_reading():
    rng = np.random.default_rng(0)
    data = rng.choice(np.array([-1, 0, 100], np.int8), size=(7, 5))
    msg = msg_from_grid(data, (-1.2, 3.4), 0.08, 5_000_000_123, "map")
    assert msg.header.frame_id == "map" and (msg.info.width, msg.info.height) == (5, 7) and msg.info.origin.orientation.w == 1.0
    back, origin, res = grid_from_msg(msg)
    np.testing.assert_array_equal(back, data)
    assert origin == pytest.approx((-1.2, 3.4)) and res == pytest.approx(0.08)
    cells = nav2_static_layer_cells(msg)
    for iy in range(7):
        for ix in range(5):
            assert cells[(round(-1.2 + (ix + 0.5) * 0.08, 6), round(3.4 + (iy + 0.5) * 0.08, 6))] == data[iy, ix]
    one = msg_from_grid(np.array([[-1]], np.int8), (0.0, 0.0), 0.1, 0, "map")
    assert list(one.data) == [-1]


def test_bad_grids_are_rejected():
    with pytest.raises(ConversionError, match="values"):
        msg_from_grid(np.array([[101]]), (0, 0), 0.1, 0, "map")
    with pytest.raises(ConversionError, match="resolution"):
        msg_from_grid(np.zeros((2, 2), np.int8), (0, 0), 0.0, 0, "map")
    with pytest.raises(ConversionError, match="height, width"):
        msg_from_grid(np.zeros((0, 2), np.int8), (0, 0), 0.1, 0, "map")
    msg = msg_from_grid(np.zeros((2, 2), np.int8), (0, 0), 0.1, 0, "map")
    msg.info.width = 3
    with pytest.raises(ConversionError, match="width"):
        grid_from_msg(msg)


def test_changed_window():
    a = ProjectedGrid(np.full((4, 6), -1, np.int8), (0.0, 0.0), 0.1)
    assert changed_window(None, a) == (0, 0, 6, 4)
    b = ProjectedGrid(a.data.copy(), a.origin_xy, 0.1)
    assert changed_window(a, b) is None
    b.data[1, 2] = 0
    b.data[2, 4] = 100
    assert changed_window(a, b) == (2, 1, 3, 2)
    c = ProjectedGrid(np.full((5, 6), -1, np.int8), (0.0, -0.1), 0.1)  # the extent grew: everything
    assert changed_window(a, c) == (0, 0, 6, 5)
