"""SSCMetrics: hand-computed counts, ignore / mask handling, accumulation, merging; fov_mask."""

from __future__ import annotations

import math

import pytest
import torch

from tgsformer_core.classes import CLASS_NAMES
from tgsformer_core.evaluation.metrics import SSCMetrics, format_table, fov_mask
from tgsformer_core.geometry.grid import VoxelGrid


def test_hand_computed_small_case():
    # labels:       0  1  1  2  2  0  3  255
    target = torch.tensor([0, 1, 1, 2, 2, 0, 3, 255])
    pred = torch.tensor([0, 1, 2, 2, 0, 1, 3, 5])
    m = SSCMetrics(n_classes=4)
    m.update(pred, target)
    r = m.compute()
    # geometry (occupied = label > 0), 255 dropped: TP = 4 (idx 1,2,3,6), FP = 1 (idx 5), FN = 1 (idx 4)
    assert (r["counts"]["geo_tp"], r["counts"]["geo_fp"], r["counts"]["geo_fn"]) == (4, 1, 1)
    assert r["iou"] == pytest.approx(4 / 6)
    assert r["precision"] == pytest.approx(4 / 5) and r["recall"] == pytest.approx(4 / 5)
    # class 1: TP 1 (idx1), FP 1 (idx5), FN 1 (idx2) -> 1/3; class 2: TP 1, FP 1 (idx2), FN 1 (idx4)
    # -> 1/3; class 3: TP 1 -> 1
    assert r["per_class"] == pytest.approx({"class_1": 1 / 3, "class_2": 1 / 3, "class_3": 1.0})
    assert r["miou"] == pytest.approx((1 / 3 + 1 / 3 + 1) / 3)
    assert r["counts"]["n_voxels"] == 7
    assert r["counts"]["tp"] == [1, 1, 1, 1] and r["counts"]["fp"] == [1, 1, 1, 0] and r["counts"]["fn"] == [1, 1, 1, 0]
    # rows: target, columns: prediction (idx 0, 5 | 1 | 2 | 3 | 4)
    assert r["counts"]["confusion"] == [[1, 1, 0, 0], [0, 1, 1, 0], [1, 0, 1, 0], [0, 0, 0, 1]]


def test_ignore_index_excluded_whatever_the_prediction():
    target = torch.full((10,), 255)
    target[:3] = torch.tensor([1, 2, 0])
    a, b = SSCMetrics(), SSCMetrics()
    a.update(torch.tensor([1, 2, 0] + [0] * 7), target)
    b.update(torch.tensor([1, 2, 0] + [11] * 7), target)
    assert torch.equal(a.counts_tensor(), b.counts_tensor())
    assert a.compute()["counts"]["n_voxels"] == 3 and a.compute()["iou"] == 1.0


def test_mask_selects_voxels():
    g = torch.Generator().manual_seed(0)
    pred = torch.randint(0, 12, (4, 5, 6), generator=g)
    target = torch.randint(0, 12, (4, 5, 6), generator=g)
    mask = torch.rand(4, 5, 6, generator=g) > 0.5
    a, b = SSCMetrics(), SSCMetrics()
    a.update(pred, target, mask)
    b.update(pred[mask], target[mask])
    assert torch.equal(a.counts_tensor(), b.counts_tensor())
    assert a.compute()["counts"]["n_voxels"] == int(mask.sum())


def test_against_naive_loop_reference():
    g = torch.Generator().manual_seed(1)
    pred = torch.randint(0, 12, (500,), generator=g)
    target = torch.randint(0, 12, (500,), generator=g)
    target[torch.rand(500, generator=g) < 0.2] = 255
    m = SSCMetrics()
    m.update(pred, target)
    r = m.compute()
    ious = []
    for c in range(1, 12):
        tp = sum(1 for p, t in zip(pred.tolist(), target.tolist()) if t != 255 and p == c and t == c)
        fp = sum(1 for p, t in zip(pred.tolist(), target.tolist()) if t != 255 and p == c and t != c)
        fn = sum(1 for p, t in zip(pred.tolist(), target.tolist()) if t != 255 and p != c and t == c)
        ious.append(tp / (tp + fp + fn))
        assert r["per_class"][CLASS_NAMES[c]] == pytest.approx(ious[-1])
    assert r["miou"] == pytest.approx(sum(ious) / 11)
    occ = [(p > 0, t > 0) for p, t in zip(pred.tolist(), target.tolist()) if t != 255]
    tp = sum(1 for p, t in occ if p and t)
    fp = sum(1 for p, t in occ if p and not t)
    fn = sum(1 for p, t in occ if not p and t)
    assert r["iou"] == pytest.approx(tp / (tp + fp + fn))


def make_split(seed: int, n_frames: int = 6):
    g = torch.Generator().manual_seed(seed)
    frames = []
    for _ in range(n_frames):
        t = torch.randint(0, 12, (3, 4, 5), generator=g)
        t[torch.rand(3, 4, 5, generator=g) < 0.1] = 255
        p = torch.where(torch.rand(3, 4, 5, generator=g) < 0.6, t.clamp_max(11), torch.randint(0, 12, (3, 4, 5), generator=g))
        frames.append((p, t, torch.rand(3, 4, 5, generator=g) < 0.8))
    return frames


def test_accumulation_equals_one_big_update_and_merge_equals_whole():
    frames = make_split(2)
    acc, big, h1, h2 = SSCMetrics(), SSCMetrics(), SSCMetrics(), SSCMetrics()
    for i, (p, t, m) in enumerate(frames):
        acc.update(p, t, m)
        (h1 if i < 3 else h2).update(p, t, m)
    big.update(torch.stack([f[0] for f in frames]), torch.stack([f[1] for f in frames]), torch.stack([f[2] for f in frames]))
    assert torch.equal(acc.counts_tensor(), big.counts_tensor())
    assert h1.merge(h2) is h1
    assert torch.equal(h1.counts_tensor(), big.counts_tensor())
    assert acc.compute() == big.compute()
    # counts round trip (what an all-reduce would feed back) and the no-op reduce
    other = SSCMetrics()
    other.load_counts(acc.counts_tensor())
    assert other.compute() == acc.compute()
    assert other.all_reduce_() is other and torch.equal(other.counts_tensor(), acc.counts_tensor())
    # split scores are not the mean of per-frame scores
    per_frame = []
    for p, t, m in frames:
        f = SSCMetrics()
        f.update(p, t, m)
        per_frame.append(f.compute()["iou"])
    assert acc.compute()["iou"] != pytest.approx(sum(per_frame) / len(per_frame), abs=1e-12)


def test_all_reduce_single_process_gloo(tmp_path):
    import torch.distributed as dist

    if not dist.is_available():
        pytest.skip("torch.distributed unavailable")
    m = SSCMetrics()
    p, t, mask = make_split(3, 1)[0]
    m.update(p, t, mask)
    before = m.counts_tensor()
    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'store'}", rank=0, world_size=1)
    try:
        m.all_reduce_()
    finally:
        dist.destroy_process_group()
    assert torch.equal(m.counts_tensor(), before)  # world of one: the sum is itself


def test_empty_inputs_and_absent_classes():
    m = SSCMetrics()
    m.update(torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long))
    m.update(torch.zeros(2, 3, 0, dtype=torch.long), torch.zeros(2, 3, 0, dtype=torch.long))
    r = m.compute()
    assert r["counts"]["n_voxels"] == 0 and math.isnan(r["iou"]) and math.isnan(r["precision"])
    assert len(r["absent_classes"]) == 11 and r["miou"] == 0.0  # prior-art policy: absent = 0
    rn = SSCMetrics(absent_class_iou="nan").compute()
    assert math.isnan(rn["miou"])
    # classes 1 and 2 present only: "zero" averages over 11, "nan" over the 2 present
    zero, nan = SSCMetrics(), SSCMetrics(absent_class_iou="nan")
    for m in (zero, nan):
        m.update(torch.tensor([1, 2, 2, 0]), torch.tensor([1, 2, 0, 0]))
    assert zero.compute()["miou"] == pytest.approx((1 + 0.5) / 11)
    assert nan.compute()["miou"] == pytest.approx((1 + 0.5) / 2)
    assert math.isnan(nan.compute()["per_class"]["chair"]) and zero.compute()["per_class"]["chair"] == 0.0
    assert "chair" in zero.compute()["absent_classes"]


def test_reset():
    m = SSCMetrics()
    m.update(torch.tensor([1, 2]), torch.tensor([1, 1]))
    m.reset()
    assert int(m.counts_tensor().sum()) == 0


def test_validation():
    m = SSCMetrics()
    with pytest.raises(ValueError, match="pred: expected the shape"):
        m.update(torch.zeros(3, dtype=torch.long), torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="pred: expected integer"):
        m.update(torch.zeros(3), torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match=r"pred: expected labels in 0..11"):
        m.update(torch.tensor([12]), torch.tensor([1]))
    with pytest.raises(ValueError, match=r"target: expected labels in 0..11 or 255"):
        m.update(torch.tensor([1]), torch.tensor([200]))
    with pytest.raises(ValueError, match="mask: expected a bool"):
        m.update(torch.tensor([1]), torch.tensor([1]), torch.tensor([1]))
    with pytest.raises(ValueError, match="mask: expected the shape"):
        m.update(torch.tensor([1]), torch.tensor([1]), torch.tensor([True, False]))
    with pytest.raises(ValueError, match="counts"):
        m.load_counts(torch.zeros(3, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="other"):
        m.merge(SSCMetrics(n_classes=5))
    with pytest.raises(ValueError, match="ignore_index"):
        SSCMetrics(ignore_index=3)
    assert int(m.counts_tensor().sum()) == 0  # failed updates added nothing


def test_format_table():
    m = SSCMetrics()
    m.update(torch.tensor([1, 2, 2, 0, 3]), torch.tensor([1, 2, 0, 0, 3]))
    r = m.compute()
    text = format_table(r, "TGSFormer")
    lines = text.splitlines()
    assert lines[0] == "**TGSFormer**"
    head = [c.strip() for c in lines[2].strip("|").split("|")]
    row = [c.strip() for c in lines[4].strip("|").split("|")]
    assert head == ["Method", "IoU", *CLASS_NAMES[1:], "mIoU"]
    assert row[0] == "TGSFormer" and row[1] == f"{100 * r['iou']:.2f}" == "75.00"
    assert row[2] == "100.00" and row[3] == "50.00" and row[-1] == f"{100 * r['miou']:.2f}" == "22.73"
    with pytest.raises(ValueError, match="results"):
        format_table({"iou": 0.5}, "x")


def test_fov_mask_matches_per_voxel_loop():
    grid = VoxelGrid((-1.0, -1.0, 0.0), 0.2, (10, 9, 8))
    K = torch.tensor([[30.0, 0.0, 20.0], [0.0, 30.0, 15.0], [0.0, 0.0, 1.0]])
    g = torch.Generator().manual_seed(4)
    from tgsformer_core.geometry.gaussians import normalize_quat, quat_to_rotmat

    for _ in range(3):
        T = torch.eye(4)
        T[:3, :3] = quat_to_rotmat(normalize_quat(torch.randn(4, generator=g)))
        T[:3, 3] = torch.randn(3, generator=g)
        mask = fov_mask(grid, K, T, (30, 40))
        assert mask.shape == (10, 9, 8) and mask.dtype == torch.bool
        centres = grid.centers(dtype=torch.float64)
        Rt, t = T[:3, :3].double().T, T[:3, 3].double()
        expect = torch.zeros(10, 9, 8, dtype=torch.bool)
        for i in range(10):
            for j in range(9):
                for k in range(8):
                    pc = Rt @ (centres[i, j, k] - t)
                    if pc[2] <= 0:
                        continue
                    u, v = float(30 * pc[0] / pc[2] + 20), float(30 * pc[1] / pc[2] + 15)
                    expect[i, j, k] = 0 <= u < 40 and 0 <= v < 30
        assert torch.equal(mask, expect)
    # camera at the grid corner looking along +z through its middle: the near part is visible
    T = torch.eye(4)
    T[:3, 3] = torch.tensor([0.0, -0.1, -0.5])
    mask = fov_mask(grid, K, T, (30, 40))
    assert 0 < int(mask.sum()) < mask.numel()
    with pytest.raises(ValueError, match="K: expected"):
        fov_mask(grid, K[:2], T, (30, 40))
