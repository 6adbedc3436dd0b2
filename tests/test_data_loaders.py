"""Occ-ScanNet / EmbodiedOcc-ScanNet loaders on generated fixtures, GT-to-image alignment,
bad-sample skipping, real-format variants, collation and photometric / appearance augmentation."""

from __future__ import annotations

import logging
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from tgsformer_core.data import (
    AppearanceAugmentConfig,
    DataError,
    EmbodiedScanNetDataset,
    OccScanNetDataset,
    PhotometricConfig,
    appearance_augment,
    collate_frames,
    frame_from_batch,
    global_grid,
    photometric_augment,
)
from tgsformer_core.data._camera import fov_mask, pixel_index, project_points
from tgsformer_core.data.synthetic import SyntheticConfig, generate_dataset
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.mapping.frame import Frame

HW = (60, 80)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic_loaders")
    generate_dataset(out, 2, 1, frames_per_scene=5, image_hw=HW, seed=7, workers=1, config=SyntheticConfig(write_labels=True), progress=False)
    return out


def _pkl(p: Path) -> dict:
    with p.open("rb") as f:
        return pickle.load(f)


def _dump(p: Path, d: dict) -> None:
    with p.open("wb") as f:
        pickle.dump(d, f)


def test_item_shapes_dtypes_and_values(data_dir):
    ds = OccScanNetDataset(data_dir, "train", image_hw=HW)
    assert len(ds) == 10 and ds.scene_of_index() == ["scene0000_00"] * 5 + ["scene0001_00"] * 5
    it = ds[3]
    assert it["image"].shape == (3, *HW) and it["image"].dtype == torch.float32
    assert 0 <= it["image"].min() and it["image"].max() <= 1
    assert it["depth"].shape == (1, *HW) and it["depth"].dtype == torch.float32
    assert it["K"].shape == (3, 3) and it["T_world_cam"].shape == (4, 4) and it["voxel_origin"].shape == (3,)
    assert it["target"].shape == (60, 60, 36) and it["target"].dtype == torch.int64
    assert it["fov_mask"].shape == (60, 60, 36) and it["fov_mask"].dtype == torch.bool
    assert (it["scene"], it["frame"]) == ("scene0000_00", "00030")
    raw = _pkl(Path(it["path"]))
    torch.testing.assert_close(it["T_world_cam"], torch.from_numpy(raw["cam_pose"]).float())
    torch.testing.assert_close(it["target"], torch.from_numpy(raw["target_1_4"].transpose(1, 0, 2).astype(np.int64)))
    depth_png = np.asarray(Image.open(data_dir / "occscannet" / "posed_images" / "scene0000_00" / "00030.png"))
    torch.testing.assert_close(it["depth"][0], torch.from_numpy(depth_png.astype(np.float32) / 1000))
    # fov_mask: brute-force projection of every voxel centre
    centers = VoxelGrid(it["voxel_origin"], 0.08, (60, 60, 36)).centers(dtype=torch.float64)
    ref = fov_mask(centers, it["K"].double(), it["T_world_cam"].double(), HW)
    assert (ref == it["fov_mask"]).float().mean() > 0.999  # float32 pose/K vs float64: boundary pixels
    assert ds.list_file.name == "train_final.txt"
    assert len(OccScanNetDataset(data_dir / "occscannet", "val", image_hw=HW)) == 5


def test_resize_scales_intrinsics_and_depth_nearest(data_dir):
    a = OccScanNetDataset(data_dir, "train", image_hw=HW)[0]
    b = OccScanNetDataset(data_dir, "train", image_hw=(120, 160))[0]
    assert b["image"].shape == (3, 120, 160) and b["depth"].shape == (1, 120, 160)
    torch.testing.assert_close(b["K"][:2], a["K"][:2] * 2)
    assert set(b["depth"].unique().tolist()) <= set(a["depth"].unique().tolist())  # nearest: no new values
    torch.testing.assert_close(b["depth"][0, ::2, ::2], a["depth"][0])


def _label_agreement(items: list[dict], labels_root: Path, swap_xy: bool) -> tuple[int, int]:
    """(surface voxels whose pixel shows the same label, surface voxels) over the items."""
    agree = total = 0
    for it in items:
        lab = torch.from_numpy(np.asarray(Image.open(labels_root / it["scene"] / f"{it['frame']}.png")).astype(np.int64))
        tgt = it["target"].permute(1, 0, 2) if swap_xy else it["target"]
        occ = (tgt > 0) & (tgt < 255)
        centers = VoxelGrid(it["voxel_origin"], 0.08, (60, 60, 36)).centers()[occ]
        uv, z = project_points(centers, it["K"], it["T_world_cam"])
        ij = pixel_index(uv)
        ok = (z > 0) & (ij[:, 0] >= 0) & (ij[:, 0] < HW[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < HW[0])
        ij, z, lv = ij[ok], z[ok], tgt[occ][ok]
        d = it["depth"][0][ij[:, 1], ij[:, 0]]
        surface = (d > 0) & ((z - d).abs() < 0.06)  # the voxel is (about) the surface seen there
        agree += int((lab[ij[surface, 1], ij[surface, 0]] == lv[surface]).sum())
        total += int(surface.sum())
    return agree, total


def test_target_aligns_with_rendered_labels(data_dir):
    ds = OccScanNetDataset(data_dir, "train", image_hw=HW)
    items = [ds[i] for i in range(len(ds))]
    labels = data_dir / "occscannet" / "synthetic_labels"
    agree, total = _label_agreement(items, labels, swap_xy=False)
    assert total > 500 and agree / total > 0.95
    # the other axis reading (ISO's, or forgetting the transpose) does not line up
    agree_sw, _ = _label_agreement(items, labels, swap_xy=True)
    assert agree_sw < 0.5 * agree
    iso = OccScanNetDataset(data_dir, "train", image_hw=HW, target_axes="xyz")
    assert torch.equal(iso[3]["target"], items[3]["target"].permute(1, 0, 2))


@pytest.fixture()
def corrupt_copy(data_dir, tmp_path) -> Path:
    root = tmp_path / "occscannet"
    shutil.copytree(data_dir / "occscannet", root, ignore=shutil.ignore_patterns("synthetic_labels"))
    jpg = root / "posed_images" / "scene0000_00" / "00010.jpg"
    jpg.write_bytes(jpg.read_bytes()[:200])  # truncated jpeg
    p = root / "gathered_data" / "scene0000_00" / "00020.pkl"
    d = _pkl(p)
    d["target_1_4"] = np.full((60, 60, 36), 255, np.uint8)  # all unknown
    _dump(p, d)
    p = root / "gathered_data" / "scene0001_00" / "00000.pkl"
    d = _pkl(p)
    d["cam_pose"] = np.full((4, 4), -np.inf)  # ScanNet's invalid poses
    _dump(p, d)
    (root / "gathered_data" / "scene0001_00" / "00040.pkl").write_bytes(b"\x80\x04truncated")
    return root


def test_bad_samples_are_reported_once_and_skipped(corrupt_copy, caplog):
    ds = OccScanNetDataset(corrupt_copy, "train", image_hw=HW)
    assert len(ds) == 10
    with caplog.at_level(logging.WARNING, logger="tgsformer.data"):
        items = [ds[i] for i in range(len(ds))]
        items += [ds[i] for i in range(len(ds))]  # a second epoch warns nothing new
    got = [(it["scene"], it["frame"]) for it in items[:10]]
    assert got[1] == ("scene0000_00", "00030") and got[2] == ("scene0000_00", "00030")  # next good one
    assert got[5] == ("scene0001_00", "00010")
    assert got[9] == ("scene0001_00", "00030")  # last frame bad: the previous frame of the same scene
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 4
    for name, why in [("scene0000_00/00010.pkl", "unreadable image"), ("scene0000_00/00020.pkl", "occupied voxels"),
                      ("scene0001_00/00000.pkl", "non-finite"), ("scene0001_00/00040.pkl", "unreadable pickle")]:  # fmt: skip
        assert sum(name in w and why in w for w in warned) == 1, (name, warned)
    assert ds.bad_indices == {1, 2, 5, 9}
    for it in items:
        assert torch.isfinite(it["T_world_cam"]).all() and ((it["target"] > 0) & (it["target"] < 255)).any()
    pre = OccScanNetDataset(corrupt_copy, "train", image_hw=HW, prefilter=True)
    assert len(pre) == 6 and [pre[i]["frame"] for i in range(2)] == ["00000", "00030"]


def test_bad_scene_falls_through_to_the_next_scene(corrupt_copy):
    (corrupt_copy / "two.txt").write_text("gathered_data/scene0001_00/00040.pkl\ngathered_data/scene0001_00/00000.pkl\n"
                                          "gathered_data/scene0000_00/00030.pkl\n")  # fmt: skip
    ds = OccScanNetDataset(corrupt_copy, "train", image_hw=HW, list_file=corrupt_copy / "two.txt")
    assert ds.scene_of_index() == ["scene0000_00", "scene0001_00", "scene0001_00"]
    assert [ds[i]["frame"] for i in range(3)] == ["00030"] * 3  # wraps to the only good scene


def test_all_bad_raises_data_error(corrupt_copy):
    (corrupt_copy / "only_bad.txt").write_text("gathered_data/scene0001_00/00040.pkl\n")
    ds = OccScanNetDataset(corrupt_copy, "train", image_hw=HW, list_file=corrupt_copy / "only_bad.txt")
    with pytest.raises(DataError, match="no good sample"):
        ds[0]


def test_real_format_variant(data_dir, tmp_path):
    """ISO-style folder: only *_subscenes.txt with absolute-prefixed lines, a colour image larger
    than the depth map (ScanNet: 1296x968 vs 640x480) and intrinsics for the colour size."""
    src = data_dir / "occscannet"
    root = tmp_path / "OccScanNet"
    (root / "gathered_data" / "scene0001_00").mkdir(parents=True)
    (root / "posed_images" / "scene0001_00").mkdir(parents=True)
    d = _pkl(src / "gathered_data" / "scene0001_00" / "00010.pkl")
    rgb = Image.open(src / "posed_images" / "scene0001_00" / "00010.jpg").resize((160, 120), Image.BILINEAR)
    rgb.save(root / "posed_images" / "scene0001_00" / "00010.jpg")
    shutil.copy(src / "posed_images" / "scene0001_00" / "00010.png", root / "posed_images" / "scene0001_00" / "00010.png")
    K4 = d["intrinsic"].copy()
    K4[:2] *= 2.0  # intrinsics of the 2x colour image
    d.update(intrinsic=K4, img="/data1/somewhere/posed_images/scene0001_00/00010.jpg", depth_gt="/data1/x.png")
    _dump(root / "gathered_data" / "scene0001_00" / "00010.pkl", d)
    (root / "train_subscenes.txt").write_text("/home/user/occscannet/gathered_data/scene0001_00/00010.pkl\n")
    it = OccScanNetDataset(root, "train", image_hw=HW)[0]
    ref = OccScanNetDataset(data_dir, "train", image_hw=HW)[6]
    assert ref["frame"] == "00010" and ref["scene"] == "scene0001_00"
    torch.testing.assert_close(it["K"], ref["K"])
    torch.testing.assert_close(it["depth"], ref["depth"])
    assert torch.equal(it["target"], ref["target"]) and torch.equal(it["fov_mask"], ref["fov_mask"])
    assert (it["image"] - ref["image"]).abs().mean() < 0.05


def test_loader_rejects_bad_arguments(data_dir, tmp_path):
    with pytest.raises(ValueError, match="target_axes"):
        OccScanNetDataset(data_dir, "train", target_axes="zyx")
    with pytest.raises(ValueError, match="image_hw"):
        OccScanNetDataset(data_dir, "train", image_hw=(0, 10))
    with pytest.raises(FileNotFoundError, match="gathered_data"):
        OccScanNetDataset(tmp_path, "train")
    with pytest.raises(FileNotFoundError, match="split list"):
        OccScanNetDataset(data_dir, "train", variant="mini")


def test_collate_and_frame_from_batch(data_dir):
    ds = OccScanNetDataset(data_dir, "train", image_hw=HW)
    b = collate_frames([ds[0], ds[7]])
    assert b["image"].shape == (2, 3, *HW) and b["target"].shape == (2, 60, 60, 36)
    assert b["scene"] == ["scene0000_00", "scene0001_00"]
    f = frame_from_batch(b)
    assert isinstance(f, Frame) and f.batch_size == 2 and f.depth.shape == (2, 1, *HW)
    torch.testing.assert_close(f.T_world_cam[1], ds[7]["T_world_cam"])
    assert frame_from_batch(ds[2]).batch_size == 1
    with pytest.raises(ValueError, match="at least one"):
        collate_frames([])


def test_photometric_augment_is_deterministic_and_bounded():
    img = torch.rand(3, 16, 20, generator=torch.Generator().manual_seed(0))
    a = photometric_augment(img, generator=torch.Generator().manual_seed(5))
    b = photometric_augment(img, generator=torch.Generator().manual_seed(5))
    c = photometric_augment(img, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == img.shape and a.min() >= 0 and a.max() <= 1 and (a - img).abs().mean() > 1e-3
    off = PhotometricConfig(brightness=0, contrast=0, saturation=0, hue=0, noise_std=0)
    torch.testing.assert_close(photometric_augment(img, config=off), img)
    # the hue rotation alone keeps the luma (Y of YIQ) of unclipped pixels
    hue = PhotometricConfig(brightness=0, contrast=0, saturation=0, hue=0.2, noise_std=0)
    mid = 0.3 + 0.4 * img
    h = photometric_augment(mid, generator=torch.Generator().manual_seed(1), config=hue)
    luma = torch.tensor([0.299, 0.587, 0.114]).view(3, 1, 1)
    inside = ((h > 0) & (h < 1)).all(0)
    torch.testing.assert_close((h * luma).sum(0)[inside], (mid * luma).sum(0)[inside], atol=1e-5, rtol=0)
    batch = photometric_augment(torch.stack([img, img]), generator=torch.Generator().manual_seed(5))
    assert torch.equal(batch[0], a) and not torch.equal(batch[1], a)  # one draw per image
    with pytest.raises(ValueError, match="image"):
        photometric_augment(torch.rand(4, 5, 5))


def test_appearance_augment_is_deterministic_bounded_and_each_step_does_its_job():
    img = torch.rand(3, 24, 32, generator=torch.Generator().manual_seed(0))
    a = appearance_augment(img, generator=torch.Generator().manual_seed(3))
    b = appearance_augment(img, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and a.shape == img.shape and a.dtype == torch.float32
    assert a.min() >= 0 and a.max() <= 1
    assert any(not torch.equal(appearance_augment(img, generator=torch.Generator().manual_seed(s)), a) for s in range(4, 8))
    off = AppearanceAugmentConfig(exposure_ev=0, gamma=1, p_channel_shuffle=0, p_grey=0, p_blur=0)
    torch.testing.assert_close(appearance_augment(img, config=off), img)  # every step off: the identity
    only = dict(exposure_ev=0, gamma=1, p_channel_shuffle=0, p_grey=0, p_blur=0)
    shuf = appearance_augment(img, torch.Generator().manual_seed(1), AppearanceAugmentConfig(**only | {"p_channel_shuffle": 1}))
    assert not torch.equal(shuf, img) and torch.equal(shuf.sort(0).values, img.sort(0).values)  # a permutation of channels
    grey = appearance_augment(img, torch.Generator().manual_seed(1), AppearanceAugmentConfig(**only | {"p_grey": 1}))
    assert torch.equal(grey[0], grey[1]) and torch.equal(grey[1], grey[2])
    luma = (img * torch.tensor([0.299, 0.587, 0.114]).view(3, 1, 1)).sum(0)
    torch.testing.assert_close(grey[0], luma)
    blur = appearance_augment(img, torch.Generator().manual_seed(1), AppearanceAugmentConfig(**only | {"p_blur": 1}))
    assert blur.std() < img.std() * 0.8  # noise is smoothed
    torch.testing.assert_close(blur.mean(), img.mean(), atol=0.02, rtol=0)  # normalised kernel keeps the mean
    flat = torch.full((3, 8, 8), 0.4)
    torch.testing.assert_close(appearance_augment(flat, torch.Generator().manual_seed(1), AppearanceAugmentConfig(**only | {"p_blur": 1})), flat)
    ev = appearance_augment(flat, torch.Generator().manual_seed(2), AppearanceAugmentConfig(**only | {"exposure_ev": 1.0}))
    ratio = float(ev[0, 0, 0] / 0.4)
    assert 0.5 - 1e-6 <= ratio <= 2.0 + 1e-6 and torch.equal(ev, ev[0, 0, 0].expand_as(ev))  # one gain for the image
    batch = appearance_augment(torch.stack([img, img]), generator=torch.Generator().manual_seed(3))
    assert torch.equal(batch[0], a)  # one fixed draw of 7 uniforms per image
    assert appearance_augment(torch.rand(3, 2, 2), generator=torch.Generator().manual_seed(0)).shape == (3, 2, 2)  # tiny images
    with pytest.raises(ValueError, match="image"):
        appearance_augment(torch.rand(2, 5, 5))


def test_dataset_augment_is_reproducible(data_dir):
    a = OccScanNetDataset(data_dir, "train", image_hw=HW, augment=True, seed=1)
    b = OccScanNetDataset(data_dir, "train", image_hw=HW, augment=True, seed=1)
    plain = OccScanNetDataset(data_dir, "train", image_hw=HW)
    assert torch.equal(a[4]["image"], b[4]["image"]) and not torch.equal(a[4]["image"], plain[4]["image"])
    assert torch.equal(a[4]["target"], plain[4]["target"]) and torch.equal(a[4]["depth"], plain[4]["depth"])
    b.set_epoch(1)
    assert not torch.equal(a[4]["image"], b[4]["image"])


def test_embodied_scene_item(data_dir):
    ds = EmbodiedScanNetDataset(data_dir, "train", image_hw=HW)
    assert len(ds) == 2
    s = ds[1]
    assert s["scene"] == "scene0001_00" and [f["frame"] for f in s["frames"]] == ["00000", "00010", "00020", "00030", "00040"]
    X, Y, Z = s["global_labels"].shape
    assert s["global_pts"].shape == (X, Y, Z, 3) and s["global_mask"].shape == (X, Y, Z)
    assert s["global_labels"].dtype == torch.int64
    g = global_grid(s)
    torch.testing.assert_close(g.centers(), s["global_pts"], atol=1e-5, rtol=0)
    mono = OccScanNetDataset(data_dir, "train", image_hw=HW)
    union = torch.zeros(X, Y, Z, dtype=torch.bool)
    for k, f in enumerate(s["frames"]):
        m = mono[5 + k]
        assert torch.equal(f["target"], m["target"])  # local_label == target_1_4 on our lattice-snapped boxes
        torch.testing.assert_close(f["T_world_cam"], m["T_world_cam"])
        mig = f["mask_in_global"]
        assert mig.shape == (X, Y, Z) and mig.dtype == torch.bool
        # mask_in_global = the in-view voxels of the frame's box, at the same world positions
        off = torch.round((f["voxel_origin"] - s["global_origin"]) / 0.08).long()
        idx = torch.nonzero(f["fov_mask"]) + off
        keep = ((idx >= 0) & (idx < torch.tensor([X, Y, Z]))).all(1)
        ref = torch.zeros(X, Y, Z, dtype=torch.bool)
        ref[tuple(idx[keep].T)] = True
        assert torch.equal(mig, ref)
        gl = s["global_labels"][tuple(idx[keep].T)]
        assert torch.equal(gl, f["target"][f["fov_mask"]][keep])
        union |= mig
    assert torch.equal(union, s["global_mask"])
    assert len(EmbodiedScanNetDataset(data_dir / "scene_occ", "val", image_hw=HW)) == 1


def test_embodied_reads_global_axis_order_from_global_pts(data_dir, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(data_dir / "scene_occ", root / "scene_occ")
    (root / "occscannet").symlink_to(data_dir / "occscannet")
    p = root / "scene_occ" / "global_occ_package" / "scene0000_00.pkl"
    g = _pkl(p)
    perm = (1, 2, 0)  # store every global array as [y, z, x]
    for k in ("global_labels", "global_mask"):
        g[k] = np.ascontiguousarray(g[k].transpose(perm))
    g["global_pts"] = np.ascontiguousarray(g["global_pts"].transpose(perm + (3,)))
    g["scene_dim"] = np.array(g["global_labels"].shape)
    _dump(p, g)
    for sp in (root / "scene_occ" / "streme_occ_new_package" / "train").glob("scene0000_00_*"):
        d = _pkl(sp)
        d["mask_in_global"] = np.ascontiguousarray(d["mask_in_global"].transpose(perm))
        _dump(sp, d)
    a = EmbodiedScanNetDataset(root, "train", image_hw=HW)[0]
    b = EmbodiedScanNetDataset(data_dir, "train", image_hw=HW)[0]
    for k in ("global_labels", "global_pts", "global_mask", "global_origin"):
        assert torch.equal(a[k], b[k]), k
    for fa, fb in zip(a["frames"], b["frames"]):
        assert torch.equal(fa["mask_in_global"], fb["mask_in_global"])


def test_embodied_skips_bad_frames_and_scenes(data_dir, tmp_path, caplog):
    root = tmp_path / "data"
    shutil.copytree(data_dir / "scene_occ", root / "scene_occ")
    (root / "occscannet").symlink_to(data_dir / "occscannet")
    (root / "scene_occ" / "streme_occ_new_package" / "train" / "scene0000_00_00020_new.pkl").unlink()
    (root / "scene_occ" / "global_occ_package" / "scene0001_00.pkl").write_bytes(b"")
    ds = EmbodiedScanNetDataset(root, "train", image_hw=HW)
    with caplog.at_level(logging.WARNING, logger="tgsformer.data"):
        s0 = ds[0]
        s1 = ds[1]  # bad scene -> the next (wrapping) good one
    assert [f["frame"] for f in s0["frames"]] == ["00000", "00010", "00030", "00040"]
    assert s1["scene"] == "scene0000_00"
    msgs = [r.getMessage() for r in caplog.records]
    assert any("scene0000_00_00020_new.pkl" in m for m in msgs) and any("bad scene scene0001_00" in m for m in msgs)
