"""The object-level metric (tgsformer_core/evaluation/objects.py), the numbers docs/objects.md and
issue 25's goal are stated in, against brute-force references and hand-made cases: the 3-D box IoU
against point sampling, the ground-truth objects against a voxel-by-voxel scan of generated rooms,
the greedy one-to-one matching and the TP / FP / FN / ignored / unknown-space bookkeeping."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from tgsformer_core.classes import CLASS_NAMES
from tgsformer_core.evaluation.objects import Counts, _dist, _match, box_iou, gt_objects
from tgsformer_core.mapping.objects import OBJECT_LABELS


def _inside(points: np.ndarray, center, size, yaw: float) -> np.ndarray:
    """``[N]`` whether each of ``points: [N, 3]`` lies in the gravity-aligned box."""
    p = points - np.asarray(center)
    c, s = math.cos(yaw), math.sin(yaw)
    u, w = p[:, 0] * c + p[:, 1] * s, -p[:, 0] * s + p[:, 1] * c
    h = np.asarray(size) / 2
    return (np.abs(u) <= h[0]) & (np.abs(w) <= h[1]) & (np.abs(p[:, 2]) <= h[2])


def test_box_iou_matches_point_sampling():
    rng = np.random.default_rng(0)
    n_pts = 400_000
    for _ in range(25):
        c1 = rng.uniform(-0.5, 0.5, 3)
        s1 = rng.uniform(0.2, 1.5, 3)
        c2 = c1 + rng.uniform(-0.6, 0.6, 3)
        s2 = rng.uniform(0.2, 1.5, 3)
        y1, y2 = rng.uniform(-math.pi, math.pi, 2)
        got = box_iou(c1, s1, float(y1), c2, s2, float(y2))
        # uniform points in the first box: IoU = I / (V1 + V2 - I) with I = V1 * (fraction also in box 2)
        local = rng.uniform(-0.5, 0.5, (n_pts, 3)) * s1
        c, s = math.cos(y1), math.sin(y1)
        pts = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1) + c1
        v1, v2 = float(np.prod(s1)), float(np.prod(s2))
        inter = v1 * float(_inside(pts, c2, s2, float(y2)).mean())
        want = inter / (v1 + v2 - inter) if inter > 0 else 0.0
        assert got == pytest.approx(want, abs=0.005), (c1, s1, y1, c2, s2, y2)


def test_box_iou_exact_cases():
    c, s = np.array([1.0, 2.0, 0.5]), np.array([0.8, 0.4, 1.0])
    assert box_iou(c, s, 0.3, c, s, 0.3) == pytest.approx(1.0)
    # a box turned by 180 degrees is the same box; a square footprint turned by 90 degrees too
    assert box_iou(c, s, 0.3, c, s, 0.3 + math.pi) == pytest.approx(1.0)
    sq = np.array([0.6, 0.6, 0.5])
    assert box_iou(c, sq, 0.0, c, sq, math.pi / 2) == pytest.approx(1.0)
    # half the height overlapping: 1/2 / (1 + 1 - 1/2) = 1/3
    assert box_iou(c, s, 0.0, c + [0, 0, 0.5], s, 0.0) == pytest.approx(1 / 3)
    # apart in xy or in z: 0
    assert box_iou(c, s, 0.0, c + [2.0, 0, 0], s, 0.0) == 0.0
    assert box_iou(c, s, 0.0, c + [0, 0, 1.5], s, 0.0) == 0.0


@pytest.mark.parametrize("world,index", [("v2", 0), ("v2", 3), ("v3", 1)])
def test_gt_objects_equal_a_voxel_by_voxel_scan(world, index):
    """Every GT object is exactly the voxels of its class whose centre lies in one of its item's
    boxes of that class, each box thickened to one voxel where thinner (the voxeliser's rule)."""
    from tgsformer_core.data._voxelize import voxelize_room
    from tgsformer_core.data.synthetic import VOXEL_SIZE_M, scene_room, world_config

    room, _ = scene_room("val", index, 0, world_config(world))
    v = VOXEL_SIZE_M
    origin = room.grid_lo.copy()
    dims = tuple(int(d) for d in np.round((room.grid_hi - room.grid_lo) / v))
    labels = voxelize_room(room, origin, v, dims)
    got = {(g.instance, g.label): g for g in gt_objects(room, labels, origin, v)}

    idx = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
    centers = origin + (idx + 0.5) * v
    flat = labels.reshape(-1)
    b = room.boxes

    def scan(thicken: bool) -> dict:
        out = {}
        for inst in set(b.instance.tolist()) - {-1}:
            for lab in set(b.label[b.instance == inst].tolist()) & set(OBJECT_LABELS):
                hit = np.zeros(len(idx), bool)
                for k in np.nonzero((b.instance == inst) & (b.label == lab))[0]:
                    half = np.maximum(b.half[k], 0.5 * v) if thicken else b.half[k]
                    hit |= _inside(centers, b.center[k], 2 * half + 2e-6, float(b.yaw[k]))
                hit &= flat == lab
                if hit.any():
                    out[(inst, lab)] = idx[hit]
        return out

    want = scan(thicken=True)
    assert len(want) >= 5, f"room {world} {index} has too few objects to test"
    assert set(got) == set(want)
    for key, vox in want.items():
        g = got[key]
        assert g.n_voxels == len(vox)
        assert {tuple(r) for r in g.voxel_index.tolist()} == {tuple(r) for r in vox.tolist()}, key
        np.testing.assert_allclose(g.centroid_m, (origin + (vox + 0.5) * v).mean(0), atol=1e-9)
    # the room exercises the thickening: without it (the old bug: a 4 cm table top had no voxel) some objects differ
    thin = scan(thicken=False)
    assert any(len(thin.get(k, ())) != len(vox) for k, vox in want.items())


def _obj(label: str, xyz, size=(0.5, 0.5, 0.5), yaw=0.0):
    c = np.asarray(xyz, float)
    return SimpleNamespace(label=CLASS_NAMES.index(label), class_name=label, centroid_m=c, center_m=c, size_m=np.asarray(size, float), yaw_rad=yaw)


def test_match_is_greedy_one_to_one_and_same_class():
    gts = [_obj("chair", [0, 0, 0]), _obj("chair", [1, 0, 0]), _obj("table", [0, 0, 0])]
    preds = [_obj("chair", [0.05, 0, 0]), _obj("chair", [0.1, 0, 0]), _obj("sofa", [1, 0, 0]), _obj("chair", [0.9, 0, 0])]
    m = sorted(_match(preds, gts, _dist))
    # the closest chair pair first; the second chair prediction cannot reuse GT 0 and is 0.9 m from GT 1;
    # the sofa never matches a chair; the table has no prediction of its class
    assert m == [(0, 0), (3, 1)]
    # beyond the 0.3 m tolerance nothing matches
    assert _match([_obj("bed", [0.31, 0, 0])], [_obj("bed", [0, 0, 0])], _dist) == []
    assert _match([_obj("bed", [0.29, 0, 0])], [_obj("bed", [0, 0, 0])], _dist) == [(0, 0)]


def test_counts_tp_fp_fn_ignored_and_unknown_space():
    valid = [_obj("sofa", [0, 0, 0]), _obj("table", [3, 0, 0]), _obj("bed", [6, 0, 0])]
    invalid = [_obj("chair", [9, 0, 0])]  # a GT object that does not count (too little of it observed)
    preds = [
        _obj("sofa", [0.1, 0, 0]),  # TP
        _obj("sofa", [0.2, 0, 0]),  # FP: a second sofa on the same GT sofa
        _obj("chair", [9.1, 0, 0]),  # on the non-counted chair: ignored
        _obj("chair", [12, 0, 0]),  # in unknown space: counted apart
        _obj("table", [3.5, 0, 0]),  # 0.5 m off: FP, and the table is a FN
    ]
    unknown = [False, False, False, True, False]
    c = Counts()
    c.add(preds, valid, invalid, _dist, unknown)
    t = c.table()
    assert (t["sofa"]["tp"], t["sofa"]["fp"], t["sofa"]["fn"]) == (1, 1, 0)
    assert t["sofa"]["precision"] == 0.5 and t["sofa"]["recall"] == 1.0
    assert (t["chair"]["tp"], t["chair"]["fp"], t["chair"]["fn"], t["chair"]["unknown_space"]) == (0, 0, 0, 1)
    assert t["chair"]["precision"] is None and t["chair"]["precision_strict"] == 0.0
    assert (t["table"]["tp"], t["table"]["fp"], t["table"]["fn"]) == (0, 1, 1)
    assert (t["bed"]["tp"], t["bed"]["fp"], t["bed"]["fn"]) == (0, 0, 1) and t["bed"]["precision"] is None
    # counts accumulate over scenes
    c.add([_obj("bed", [6, 0.1, 0])], valid[2:], [], _dist, [False])
    assert (c.table()["bed"]["tp"], c.table()["bed"]["fn"]) == (1, 1)


def test_coverage_summary_splits_misses_into_the_models_and_the_extractions():
    from tgsformer_core.evaluation.objects import coverage_summary

    rows = [
        {"class": "bed", "map_coverage": 0.0, "matched": False},  # the model never mapped it
        {"class": "bed", "map_coverage": 0.6, "matched": True},
        {"class": "sofa", "map_coverage": 0.4, "matched": False},  # mapped, but split or off-centre
        {"class": "table", "map_coverage": 0.19, "matched": True},  # found from a few voxels: still low coverage
        {"class": "chair", "map_coverage": 0.0, "matched": False},  # not a focus class
    ]
    s = coverage_summary({"gt": rows, "fp": []})
    assert set(s) == {"bed", "sofa", "table"}
    assert s["bed"] == {"counted": 2, "matched": 1, "low_coverage": 1, "mapped_unmatched": 0}
    assert s["sofa"] == {"counted": 1, "matched": 0, "low_coverage": 0, "mapped_unmatched": 1}
    assert s["table"] == {"counted": 1, "matched": 1, "low_coverage": 1, "mapped_unmatched": 0}
