"""Object layer (tgsformer_core.mapping.objects): components, boxes, ids, incremental == full."""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np
import pytest
import torch

from tgsformer_core.classes import CLASS_NAMES
from tgsformer_core.errors import ConfigError, InputError
from tgsformer_core.geometry.cavf import pack_keys
from tgsformer_core.mapping.block_map import Block, BlockMap
from tgsformer_core.mapping.objects import (
    OBJECT_LABELS,
    ObjectConfig,
    ObjectLayer,
    connected_components,
    extract_objects,
    key_indices,
    oriented_box,
    voxel_keys,
)

V = 0.08
B = 4  # small blocks: many block boundaries inside each object


def _bm() -> BlockMap:
    return BlockMap(V, block_voxels=B)


def _set_voxels(bm: BlockMap, vox: dict[tuple[int, int, int], tuple[int, float]], blocks: set[tuple[int, int, int]]) -> list[int]:
    """Replace the content of ``blocks`` (block coords) with ``vox``'s voxels there; returns their packed keys."""
    keys = []
    for b3 in blocks:
        k = int(pack_keys(torch.tensor([b3]))[0])
        keys.append(k)
        items = sorted((((i - b3[0] * B) * B + (j - b3[1] * B)) * B + (z - b3[2] * B), lab, c) for (i, j, z), (lab, c) in vox.items() if (i // B, j // B, z // B) == b3)
        bm.blocks.pop(k, None)
        if items:
            bm.blocks[k] = Block(np.array([x[0] for x in items], np.int16), np.array([x[1] for x in items], np.uint16), np.array([x[2] for x in items], np.float32))
    return keys


def _random_voxels(rng, n_blobs: int, extent: int) -> dict:
    vox = {}
    for _ in range(n_blobs):
        lab = int(rng.choice([2, 3, *OBJECT_LABELS]))  # structure classes too: they must be ignored
        c = rng.integers(0, extent, 3)
        size = rng.integers(1, 5, 3)
        for d in itertools.product(*[range(int(s)) for s in size]):
            if rng.random() < 0.8:
                vox[tuple(int(x) for x in c + np.array(d))] = (lab, float(rng.uniform(0.2, 1.0)))
    return vox


def _bfs(pts: set, same) -> list[list]:
    """Connected components (26-neighbourhood) of ``pts`` where ``same(a, b)`` links neighbours."""
    seen, out = set(), []
    offs = [d for d in itertools.product((-1, 0, 1), repeat=3) if d != (0, 0, 0)]
    for p in sorted(pts):
        if p in seen:
            continue
        comp, q = [], deque([p])
        seen.add(p)
        while q:
            a = q.popleft()
            comp.append(a)
            for d in offs:
                n = (a[0] + d[0], a[1] + d[1], a[2] + d[2])
                if n in pts and n not in seen and same(a, n):
                    seen.add(n)
                    q.append(n)
        out.append(comp)
    return out


def _reference_components(vox: dict, min_conf: float) -> list[tuple[int, tuple[int, ...]]]:
    """Naive BFS over a dict of voxels: the class-consistent components (min_part_voxels 1)."""
    pts = {p: v for p, v in vox.items() if v[0] in OBJECT_LABELS and v[1] >= min_conf}
    comps = _bfs(set(pts), lambda a, b: pts[a][0] == pts[b][0])
    return sorted((pts[c[0]][0], tuple(sorted(voxel_keys(np.array(c, np.int64)).tolist()))) for c in comps)


def _reference_objects(vox: dict, min_conf: float, min_part: int) -> list[tuple[int, tuple[int, ...]]]:
    """Brute force of the absorption rule: clusters of any object class, class parts, parts below
    ``min_part`` voxels join the cluster's largest kept part (ties: smallest key), a cluster with
    none is one object of its largest probability sum (ties: lower label)."""
    pts = {p: v for p, v in vox.items() if v[0] in OBJECT_LABELS and v[1] >= min_conf}
    key = {p: int(voxel_keys(np.array([p], np.int64))[0]) for p in pts}
    out = []
    for cluster in _bfs(set(pts), lambda a, b: True):
        cset = set(cluster)
        parts = _bfs(cset, lambda a, b: pts[a][0] == pts[b][0])
        kept = [pt for pt in parts if len(pt) >= min_part]
        if not kept:
            w: dict[int, float] = {}
            for p in cluster:
                w[pts[p][0]] = w.get(pts[p][0], 0.0) + pts[p][1]
            lab = min(w, key=lambda lab_: (-w[lab_], lab_))
            out.append((lab, tuple(sorted(key[p] for p in cluster))))
            continue
        big = min(kept, key=lambda pt: (-len(pt), min(key[p] for p in pt)))
        rest = [p for pt in parts if len(pt) < min_part for p in pt]
        for pt in kept:
            members = pt + rest if pt is big else pt
            out.append((pts[pt[0]][0], tuple(sorted(key[p] for p in members))))
    return sorted(out)


def test_extract_objects_matches_brute_force():
    for seed, min_part in itertools.product(range(4), (1, 3, 8, 40)):
        rng = np.random.default_rng(seed)
        vox = _random_voxels(rng, 14, 12)
        pts = [p for p, v in vox.items() if v[0] in OBJECT_LABELS]
        keys = voxel_keys(np.array(pts, np.int64).reshape(-1, 3))
        labels = np.array([vox[p][0] for p in pts], np.uint16)
        conf = np.array([vox[p][1] for p in pts], np.float32)
        perm = rng.permutation(len(keys))
        obj, lab, cl = extract_objects(keys[perm], labels[perm], conf[perm], min_part)
        got = sorted((int(lab[k]), tuple(sorted(keys[perm][obj == k].tolist()))) for k in range(len(lab)))
        assert got == _reference_objects(vox, 0.0, min_part), (seed, min_part)
        clusters = connected_components(keys[perm], np.zeros(len(keys), np.int64))
        assert all(len(set(clusters[obj == k].tolist())) == 1 and clusters[obj == k][0] == cl[k] for k in range(len(lab)))
    assert _reference_objects(vox, 0.3, 1) == _reference_components(vox, 0.3)  # min_part 1: the old definition
    e = extract_objects(np.zeros(0, np.int64), np.zeros(0, np.uint16), np.zeros(0, np.float32), 5)
    assert [x.shape for x in e] == [(0,), (0,), (0,)]
    one = extract_objects(voxel_keys(np.array([[1, 2, 3]])), np.array([7], np.uint16), np.array([0.5], np.float32), 5)
    assert [x.tolist() for x in one] == [[0], [7], [0]]
    with pytest.raises(InputError, match="confidences"):
        extract_objects(np.zeros(2, np.int64), np.zeros(2, np.uint16), np.zeros(3, np.float32))


def test_small_part_absorbed_into_the_large_one():
    bed, sofa, objects = (CLASS_NAMES.index(c) for c in ("bed", "sofa", "objects"))
    vox = {(i, j, 0): (bed, 0.8) for i in range(6) for j in range(4)}  # 24 bed voxels
    vox |= {(6, j, 0): (sofa, 0.6) for j in range(3)}  # a 3-voxel sofa fragment on its side
    vox |= {(20 + i, 0, 0): (sofa, 0.3) for i in range(3)} | {(23 + i, 0, 0): (objects, 0.5) for i in range(2)}  # no kept part
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxels=1, min_mean_confidence=0.0, min_part_voxels=5))
    layer.update(bm, _set_voxels(bm, vox, _all_blocks(vox)), 1)
    got = sorted((o.class_name, o.n_voxels) for o in layer.objects())
    # the second cluster: objects 2 x 0.5 = 1.0 outweighs sofa 3 x 0.3 = 0.9 (a plain vote says sofa)
    assert got == [("bed", 27), ("objects", 5)]


def _all_blocks(vox: dict) -> set:
    return {(i // B, j // B, k // B) for i, j, k in vox}


def test_connected_components_matches_bfs_on_random_voxels():
    for seed in range(5):
        rng = np.random.default_rng(seed)
        vox = _random_voxels(rng, 12, 14)
        ref = _reference_components(vox, 0.0)
        pts = [p for p, v in vox.items() if v[0] in OBJECT_LABELS]
        keys = voxel_keys(np.array(pts, np.int64).reshape(-1, 3))
        labels = np.array([vox[p][0] for p in pts], np.uint16)
        perm = rng.permutation(len(keys))  # input order must not matter
        comp = connected_components(keys[perm], labels[perm])
        got = sorted((int(labels[perm][comp == k][0]), tuple(sorted(keys[perm][comp == k].tolist()))) for k in range(comp.max() + 1))
        assert got == ref


def test_connected_components_empty_and_single():
    assert connected_components(np.zeros(0, np.int64), np.zeros(0, np.uint16)).shape == (0,)
    assert connected_components(voxel_keys(np.array([[3, -2, 5]])), np.array([5], np.uint16)).tolist() == [0]
    with pytest.raises(InputError, match=r"keys, labels"):
        connected_components(np.zeros(3, np.int64), np.zeros(2, np.uint16))


def test_diagonal_neighbours_connect_and_classes_do_not_mix():
    keys = voxel_keys(np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 2, 2]]))
    assert connected_components(keys, np.array([5, 5, 5, 6], np.uint16)).tolist() == [0, 0, 0, 1]


@pytest.mark.parametrize(("seed", "min_part"), [(0, 1), (1, 1), (2, 1), (3, 1), (0, 6), (1, 12), (2, 30), (3, 6)])
def test_incremental_equals_full_recomputation(seed, min_part):
    """Random maps, random block edits: the incremental partition equals a fresh full pass and the brute-force reference."""
    rng = np.random.default_rng(seed)
    cfg = ObjectConfig(min_voxel_confidence=0.3, min_voxels=3, min_mean_confidence=0.0, min_part_voxels=min_part)
    vox = _random_voxels(rng, 15, 16)
    bm = _bm()
    layer = ObjectLayer(cfg)
    layer.update(bm, _set_voxels(bm, vox, _all_blocks(vox)), stamp_ns=1)
    for step in range(8):
        # edit: remove some voxels, add a few blobs, in a handful of blocks
        edit = _random_voxels(rng, int(rng.integers(1, 4)), 16)
        for p in list(vox):
            if rng.random() < 0.05:
                del vox[p]
        vox.update(edit)
        touched = {(i // B, j // B, k // B) for i, j, k in edit} | set(list(_all_blocks(vox))[: int(rng.integers(0, 4))])
        # blocks emptied by the deletions must be re-sent too: take every block that differs
        before = {k: (b.index.tobytes(), b.labels.tobytes(), b.confidences.tobytes()) for k, b in bm.blocks.items()}
        occupied_now = _all_blocks(vox)
        gone = {tuple(int(x) for x in key_indices(np.array([k]))[0]) for k in bm.blocks}
        keys = _set_voxels(bm, vox, touched | occupied_now | gone)
        now = {k: (b.index.tobytes(), b.labels.tobytes(), b.confidences.tobytes()) for k, b in bm.blocks.items()}
        changed = [k for k in keys if before.get(k) != now.get(k)]
        stats = layer.update(bm, changed, stamp_ns=2 + step)
        full = ObjectLayer(cfg)
        full.rebuild(bm, stamp_ns=2 + step)
        assert layer.partition() == full.partition() == _reference_objects(vox, cfg.min_voxel_confidence, min_part)
        a = [(o.label, o.n_voxels, round(o.mean_probability, 6), tuple(np.round(o.center_m, 6)), tuple(np.round(o.size_m, 6))) for o in layer.objects()]
        b = [(o.label, o.n_voxels, round(o.mean_probability, 6), tuple(np.round(o.center_m, 6)), tuple(np.round(o.size_m, 6))) for o in full.objects()]
        assert sorted(a) == sorted(b)
        assert stats.changed_blocks == len(changed)


def test_empty_map_and_single_voxel():
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxels=1, min_mean_confidence=0.0))
    assert layer.update(bm, [], 0).changed_blocks == 0
    assert layer.rebuild(bm).relabelled_voxels == 0
    assert layer.objects() == []
    keys = _set_voxels(bm, {(5, -3, 2): (CLASS_NAMES.index("sofa"), 0.9)}, {(1, -1, 0)})
    layer.update(bm, keys, 7)
    (o,) = layer.objects()
    assert (o.class_name, o.n_voxels, o.first_seen_ns, o.last_seen_ns) == ("sofa", 1, 7, 7)
    np.testing.assert_allclose(o.centroid_m, [5.5 * V, -2.5 * V, 2.5 * V])
    np.testing.assert_allclose(o.size_m, [V, V, V])  # one voxel: the box is the voxel
    assert math.isclose(o.volume_m3, V**3)
    _set_voxels(bm, {}, {(1, -1, 0)})
    st = layer.update(bm, keys, 8)
    assert layer.objects() == [] and st.removed == 1 and st.reported_changed


def test_thresholds_size_and_confidence():
    sofa, wall = CLASS_NAMES.index("sofa"), CLASS_NAMES.index("wall")
    vox = {(i, 0, 0): (sofa, 0.9) for i in range(5)}
    vox |= {(i, 5, 0): (sofa, 0.2) for i in range(5)}  # below min_voxel_confidence
    vox |= {(i, 9, 0): (wall, 0.9) for i in range(20)}  # structure
    vox |= {(0, 12, 0): (sofa, 0.9)}  # too small
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxel_confidence=0.3, min_voxels=3, min_mean_confidence=0.5))
    layer.update(bm, _set_voxels(bm, vox, _all_blocks(vox)), 1)
    assert [(o.class_name, o.n_voxels) for o in layer.objects()] == [("sofa", 5)]
    assert layer.n_components == 2  # the single voxel is tracked, not reported
    layer.configure(ObjectConfig(min_voxel_confidence=0.1, min_voxels=3, min_mean_confidence=0.0))
    layer.update(bm, [], 2)
    assert sorted(o.n_voxels for o in layer.objects()) == [5, 5]
    with pytest.raises(ConfigError, match="min_voxels"):
        ObjectConfig(min_voxels=0)
    with pytest.raises(ConfigError, match="min_voxel_confidence"):
        ObjectConfig(min_voxel_confidence=1.5)


def test_ids_are_stable_and_merges_splits_counted():
    table = CLASS_NAMES.index("table")
    a = {(i, 0, 0): (table, 0.9) for i in range(0, 6)}
    b = {(i, 0, 0): (table, 0.9) for i in range(8, 14)}
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxels=2, min_mean_confidence=0.0))
    blocks = _all_blocks(a | b) | {(1, 0, 0), (2, 0, 0)}
    layer.update(bm, _set_voxels(bm, a | b, blocks), 1)
    ids = [o.id for o in layer.objects()]
    assert len(ids) == 2
    # a static scene: the same blocks re-sent with the same content keep every id and stamp
    st = layer.update(bm, _set_voxels(bm, a | b, blocks), 2)
    assert [o.id for o in layer.objects()] == ids and not st.reported_changed
    # bridge the gap: one merge, the older / larger id survives
    bridge = {(6, 0, 0): (table, 0.9), (7, 0, 0): (table, 0.9)}
    st = layer.update(bm, _set_voxels(bm, a | b | bridge, blocks), 3)
    (merged,) = layer.objects()
    assert st.merges == 1 and merged.id in ids and merged.n_voxels == 14 and merged.first_seen_ns == 1
    # cut it again: one split, the larger part keeps the id
    cut = a | b | {(6, 0, 0): (table, 0.9)}
    st = layer.update(bm, _set_voxels(bm, cut, blocks), 4)
    objs = layer.objects()
    assert st.splits == 1 and len(objs) == 2
    keeper = next(o for o in objs if o.id == merged.id)
    assert keeper.n_voxels == 7 and layer.counters.merges == 1 and layer.counters.splits == 1


def test_oriented_box_recovers_a_rotated_rectangle():
    rng = np.random.default_rng(3)
    for yaw in (0.0, 0.3, -0.5, 0.7):
        # a 1.6 x 0.8 x 0.4 m slab rotated by yaw, voxelised at V
        g = np.stack(np.meshgrid(np.arange(-20, 21), np.arange(-20, 21), np.arange(0, 5), indexing="ij"), -1).reshape(-1, 3)
        c = (g + 0.5) * V
        c_, s_ = math.cos(yaw), math.sin(yaw)
        u = c[:, 0] * c_ + c[:, 1] * s_
        w = -c[:, 0] * s_ + c[:, 1] * c_
        pts = c[(np.abs(u - 0.04) <= 0.8) & (np.abs(w - 0.04) <= 0.4)]
        center, size, got = oriented_box(pts[rng.permutation(len(pts))], V)
        want = (yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
        assert abs(got - want) < 0.08, (yaw, got)
        long_, short = max(size[:2]), min(size[:2])
        assert abs(long_ - 1.6) < 0.2 and abs(short - 0.8) < 0.2  # within ~2 voxels of staircase
        np.testing.assert_allclose(size[2], 0.4, atol=1e-9)


def test_find_sorted_by_distance():
    sofa, chair = CLASS_NAMES.index("sofa"), CLASS_NAMES.index("chair")
    vox = {(i, 0, 0): (sofa, 0.9) for i in range(4)} | {(i, 20, 0): (sofa, 0.6) for i in range(4)} | {(i, 10, 0): (chair, 0.9) for i in range(4)}
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxels=2, min_mean_confidence=0.0))
    layer.update(bm, _set_voxels(bm, vox, _all_blocks(vox)), 1)
    near = layer.find("sofa", (0.0, 20 * V, 0.0))
    assert [round(o.centroid_m[1] / V - 0.5) for o, _ in near] == [20, 0]
    assert near[0][1] < near[1][1]
    assert len(layer.find("sofa", (0.0, 20 * V, 0.0), radius_m=0.5)) == 1
    assert len(layer.find("", max_results=2)) == 2
    assert [o.mean_probability for o, _ in layer.find("sofa")] == pytest.approx([0.9, 0.6])
    with pytest.raises(InputError, match="class_name"):
        layer.find("floor")


def _flicker(layer, bm, obj, blocks, n_gone, start=1):
    """``obj`` in the map, then below the voxel-confidence threshold for ``n_gone`` updates, then back.
    Returns (id before, id after, stamp of the return)."""
    layer.update(bm, _set_voxels(bm, obj, blocks), start)
    (before,) = layer.objects()
    faint = {p: (lab, 0.1) for p, (lab, _c) in obj.items()}
    for t in range(n_gone):
        layer.update(bm, _set_voxels(bm, faint, blocks), start + 1 + t)
        assert layer.objects() == []
    back = start + 1 + n_gone
    shifted = {(i + 1, j, k): v for (i, j, k), v in obj.items()}  # the map re-splats it one voxel over
    layer.update(bm, _set_voxels(bm, shifted, blocks), back)
    (after,) = layer.objects()
    return before, after, back


def test_an_object_that_flickers_out_keeps_its_id():
    table = CLASS_NAMES.index("table")
    obj = {(i, j, 0): (table, 0.9) for i in range(2, 8) for j in range(3)}
    blocks = _all_blocks(obj) | _all_blocks({(i + 1, j, k): v for (i, j, k), v in obj.items()})
    cfg = ObjectConfig(min_voxels=4, min_mean_confidence=0.0, reid_updates=3)
    layer = ObjectLayer(cfg)
    before, after, _ = _flicker(layer, _bm(), obj, blocks, n_gone=3)
    assert after.id == before.id and after.first_seen_ns == before.first_seen_ns
    assert layer.counters.reidentified == 1 and layer.counters.created == 1 and layer.counters.removed == 1
    # held one update too long: a new id, and the old one is never handed out again
    layer = ObjectLayer(cfg)
    before, after, back = _flicker(layer, _bm(), obj, blocks, n_gone=4)
    assert after.id != before.id and after.first_seen_ns == back and layer.counters.reidentified == 0
    # off: every vanished id retires
    layer = ObjectLayer(ObjectConfig(min_voxels=4, min_mean_confidence=0.0, reid_updates=0))
    before, after, _ = _flicker(layer, _bm(), obj, blocks, n_gone=1)
    assert after.id != before.id
    with pytest.raises(ConfigError, match="reid_updates"):
        ObjectConfig(reid_updates=-1)


def test_reidentification_needs_overlap_and_gives_each_id_once():
    """Two objects vanish; what comes back elsewhere is new, and of two parts on one vanished
    object the larger overlap takes the id."""
    chair, sofa = CLASS_NAMES.index("chair"), CLASS_NAMES.index("sofa")
    a = {(i, 0, 0): (chair, 0.9) for i in range(0, 6)}
    b = {(i, 10, 0): (sofa, 0.9) for i in range(0, 6)}
    bm = _bm()
    layer = ObjectLayer(ObjectConfig(min_voxels=2, min_mean_confidence=0.0, reid_updates=5))
    blocks = _all_blocks(a | b) | _all_blocks({(i, 20, 0): 0 for i in range(6)})
    layer.update(bm, _set_voxels(bm, a | b, blocks), 1)
    ids = {o.class_name: o.id for o in layer.objects()}
    layer.update(bm, _set_voxels(bm, {}, blocks), 2)
    assert layer.objects() == []
    # back: a's voxels split into a 4-voxel and a 1-voxel part (a gap), and something new far from b
    elsewhere = {(i, 20, 0): (sofa, 0.9) for i in range(0, 6)}
    parts = {(i, 0, 0): (chair, 0.9) for i in (0, 1, 2, 3, 5)}
    st = layer.update(bm, _set_voxels(bm, parts | elsewhere, blocks), 3)
    objs = sorted(layer.objects(), key=lambda o: (o.class_name, -o.n_voxels))
    got = [(o.class_name, o.n_voxels, o.id == ids.get(o.class_name)) for o in objs]
    assert got == [("chair", 4, True), ("sofa", 6, False)], got  # the 1-voxel part is below min_voxels
    assert st.reidentified == 1 and st.created == 2
    live = [c for c in layer._comps]
    assert len(live) == len(set(live)) and ids["sofa"] not in live
