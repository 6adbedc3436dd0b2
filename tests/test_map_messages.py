"""The block map's messages: ~/map_updates replayed by a consumer equals ~/map; markers per
(block, class) with stable ids, one colour, DELETE for what vanished, and the decimation cap."""

from __future__ import annotations

import numpy as np
from _gaussian_fixtures import one_thread, random_gaussians  # noqa: F401  (one_thread: autouse)
from visualization_msgs.msg import Marker

from msg_conversions.pointcloud import occupancy_from_msg
from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.mapping.block_map import BlockMap
from tgsformer_core.mapping.memory import GaussianMemory
from tgsformer_ros.map_publisher import MapMessages

V = 0.08


def _set(rng, n, lo, hi) -> GaussianSet:
    return random_gaussians(rng, n, lo, hi, scale=(0.03, 0.12), opacity=(0.5, 1.0))


def _voxels(d: dict) -> dict:
    return {tuple(np.floor(p.astype(np.float64) / V).astype(int)): int(lab) for p, lab in zip(d["xyz"], d["label"])}


class Consumer:
    """A remote viewer applying ~/map_updates as the module docstring says."""

    def __init__(self) -> None:
        self.voxels: dict[tuple, int] = {}

    def apply(self, msg) -> None:
        d = occupancy_from_msg(msg)
        clear = d["label"] == 0
        for p, edge in zip(d["xyz"][clear].astype(np.float64), d["confidence"][clear]):
            b = tuple(np.floor(p / edge).astype(int))
            blocks_per = round(float(edge) / V)
            self.voxels = {k: v for k, v in self.voxels.items() if tuple(np.floor_divide(k, blocks_per)) != b}
        for p, lab in zip(d["xyz"][~clear].astype(np.float64), d["label"][~clear]):
            self.voxels[tuple(np.floor(p / V).astype(int))] = int(lab)


def test_updates_replay_to_the_full_map_and_markers_track_changes():
    rng = np.random.default_rng(0)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    bm = BlockMap(voxel_size_m=V, block_voxels=8, tile_blocks=4)
    msgs = MapMessages("map", max_marker_voxels=0)
    viewer = Consumer()
    live_markers: dict[int, Marker] = {}  # what RViz holds, by id
    for step in range(4):
        if step == 0:
            mem.insert(_set(rng, 300, (0, 0, 0), (3, 2, 1.5)))
        elif step == 1:  # new area
            mem.insert(_set(rng, 150, (6, 0, 0), (7.5, 1, 1)))
        elif step == 2:  # forget the first area: its blocks must be cleared by the consumer
            mem.take(mem.slots_in_box([0, 0, 0], [3, 2, 1.5]), record=True)
        else:  # a reset
            mem.reset()
        bm.update(mem.drain_changes(), mem.query_box)
        changed = bm.take_changed()
        assert changed
        viewer.apply(msgs.updates(bm, changed, 0.0, 0))
        full = _voxels(occupancy_from_msg(msgs.full_map(bm, 0.0, 0)))
        assert viewer.voxels == full, step
        arr, cubes = msgs.markers(bm, changed, 0.0, 0, full=(step == 3))
        for m in arr.markers:
            if m.action == Marker.DELETEALL:
                live_markers.clear()
            elif m.action == Marker.DELETE:
                assert m.id in live_markers
                del live_markers[m.id]
            else:
                assert m.type == Marker.CUBE_LIST and len(m.colors) == 0 and m.color.a == 1.0
                live_markers[m.id] = m
        drawn = {}
        for m in live_markers.values():
            for p in m.points:
                k = tuple(np.floor(np.array([p.x, p.y, p.z]) / V).astype(int))
                assert k not in drawn
                drawn[k] = m
        assert set(drawn) == set(full), step
        # one colour per class: every marker of one class has the same colour
        by_colour = {}
        for k, m in drawn.items():
            by_colour.setdefault(full[k], set()).add((m.color.r, m.color.g, m.color.b))
        assert all(len(c) == 1 for c in by_colour.values())
        if step == 0:
            first_ids = {m.id for m in live_markers.values()}
        if step == 1:  # the first area did not change: its markers were not resent
            assert arr.markers and not ({m.id for m in arr.markers} & first_ids)
    assert not live_markers and not viewer.voxels


def test_marker_ids_stable_and_only_changed_blocks_resent():
    rng = np.random.default_rng(1)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    bm = BlockMap(voxel_size_m=V, block_voxels=8)
    msgs = MapMessages("map")
    mem.insert(_set(rng, 200, (0, 0, 0), (2, 2, 1)))
    bm.update(mem.drain_changes(), mem.query_box)
    a1, _ = msgs.markers(bm, bm.take_changed(), 0.0, 0)
    ids_a = {m.id for m in a1.markers}
    mem.insert(_set(rng, 100, (20, 0, 0), (21, 1, 1)))  # far away: area A untouched
    bm.update(mem.drain_changes(), mem.query_box)
    a2, _ = msgs.markers(bm, bm.take_changed(), 0.0, 0)
    assert a2.markers and not ({m.id for m in a2.markers} & ids_a)
    assert all(m.points[0].x > 15 for m in a2.markers)
    # a full resend reuses the same ids
    a3, _ = msgs.markers(bm, [], 0.0, 0, full=True)
    assert {m.id for m in a3.markers} == ids_a | {m.id for m in a2.markers}


def test_marker_decimation_cap():
    rng = np.random.default_rng(2)
    mem = GaussianMemory(voxel_size_m=0.12)
    mem.track_changes()
    bm = BlockMap(voxel_size_m=V, block_voxels=8)
    mem.insert(_set(rng, 400, (0, 0, 0), (3, 3, 1)))
    bm.update(mem.drain_changes(), mem.query_box)
    cap = bm.n_voxels // 4
    msgs = MapMessages("map", max_marker_voxels=cap)
    k = msgs.decimation_for(bm.n_voxels)
    assert k >= 4
    msgs.decimation = k
    _, cubes = msgs.markers(bm, bm.take_changed(), 0.0, 0, full=True)
    assert 0 < cubes <= cap + len(bm) * 11  # at most one extra cube per (block, class) from rounding
    assert MapMessages("map", max_marker_voxels=0).decimation_for(10**9) == 1
