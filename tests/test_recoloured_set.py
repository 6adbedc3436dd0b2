"""The class-recoloured copy of a dataset (issue 24's palette-independence choosing set): only the
images change, only on labelled pixels, by the training rule, seeded per frame; everything else is
the source's, so both protocols load the same scenes, labels and cameras."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from tgsformer_core.data._io import load_frame
from tgsformer_core.data.class_recolour import NO_LABEL, ClassRecolourConfig, pixel_labels
from tgsformer_core.data.recoloured_set import MANIFEST, frame_seed, main, recolour_dataset, recolour_frame
from tgsformer_core.data.synthetic import generate_dataset
from tgsformer_core.errors import InputError

HW = (60, 80)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rc_src")
    generate_dataset(out, 0, 2, frames_per_scene=3, image_hw=HW, seed=5, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def copy(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rc_out") / "rc"
    recolour_dataset(source, out, seed=1, progress=False)
    return out


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _frames(root: Path) -> list[tuple[str, str]]:
    return sorted((p.parent.name, p.stem) for p in (root / "occscannet" / "gathered_data").glob("*/*.pkl"))


def test_every_file_but_the_images_is_the_sources(source, copy):
    src_files = {p.relative_to(source) for p in source.rglob("*") if p.is_file()}
    out_files = {p.relative_to(copy) for p in copy.rglob("*") if p.is_file()}
    assert out_files == src_files | {Path(MANIFEST)}
    images = {f for f in src_files if f.suffix == ".jpg"}
    assert len(images) == len(_frames(source)) == 6
    for f in src_files - images:
        assert _digest(source / f) == _digest(copy / f), f
    assert not (copy.parent / "rc.partial").exists()


def test_labelled_pixels_are_recoloured_and_the_rest_only_re_encoded(source, copy):
    occ_src, occ_out = source / "occscannet", copy / "occscannet"
    changed, kept = [], []
    for scene, frame in _frames(source):
        a, b = load_frame(occ_src, scene, frame, HW), load_frame(occ_out, scene, frame, HW)
        assert torch.equal(a["depth"], b["depth"]) and torch.equal(a["target"], b["target"]) and torch.equal(a["T_world_cam"], b["T_world_cam"])
        labels = pixel_labels(a["depth"], a["K"], a["T_world_cam"], a["voxel_origin"], a["target"])
        diff = (a["image"] - b["image"]).abs().mean(0)  # [H, W]
        changed.append(diff[labels != NO_LABEL])
        kept.append(diff[labels == NO_LABEL])
        # the copy's image is the recolouring of the source's, up to the JPEG encoding
        img_path, rgb = recolour_frame(occ_src, scene, frame, 1, ClassRecolourConfig(p_class=1.0))
        assert img_path == occ_src / f"posed_images/{scene}/{frame}.jpg" and rgb.shape == (*HW, 3)
        stored = load_frame(occ_src, scene, frame, None)  # None: the stored size
        assert stored["image_path"] == str(img_path) and torch.equal(stored["image"], a["image"])
        written = np.asarray(Image.open(occ_out / f"posed_images/{scene}/{frame}.jpg"), dtype=float)
        assert np.abs(written - rgb).mean() < 10.0  # 4:2:0 chroma at 80 x 60 blurs the recoloured edges
    changed, kept = torch.cat(changed), torch.cat(kept)
    assert changed.numel() > 1000 and kept.numel() > 100  # window glass and far walls return no depth: no label
    assert float(changed.mean()) > 0.08  # p = 1: every class present is recoloured
    assert float(kept.mean()) < 0.02  # unlabelled pixels: only the second JPEG encoding


def test_seeded_per_frame_and_refuses_to_overwrite(source, copy, tmp_path):
    again = tmp_path / "again"
    other = tmp_path / "other"
    recolour_dataset(source, again, seed=1, progress=False)
    recolour_dataset(source, other, seed=2, progress=False)
    jpgs = sorted(p.relative_to(copy) for p in copy.rglob("*.jpg"))
    assert all(_digest(copy / j) == _digest(again / j) for j in jpgs)
    assert any(_digest(copy / j) != _digest(other / j) for j in jpgs)
    assert frame_seed(1, "scene9000_00", "00000") != frame_seed(1, "scene9000_00", "00010") != frame_seed(2, "scene9000_00", "00010")
    with pytest.raises(InputError, match="exists"):
        recolour_dataset(source, copy, seed=1, progress=False)
    with pytest.raises(InputError, match="gathered_data"):
        recolour_dataset(tmp_path, tmp_path / "x", seed=1, progress=False)
    assert main(["--src", str(tmp_path / "missing"), "--out", str(tmp_path / "y"), "--no-progress"]) == 2
    flags = ["--p-class", "0.5", "--min-blend", "0.2", "--max-blend", "0.9", "--shade-offset", "0.1", "--fill-px", "3", "--fill-missing-depth"]
    assert main(["--src", str(source), "--out", str(tmp_path / "cli"), "--seed", "2", "--no-progress", *flags]) == 0
    want = ClassRecolourConfig(p_class=0.5, min_blend=0.2, max_blend=0.9, shade_offset=0.1, fill_px=3, fill_missing_depth=True)
    assert json.loads((tmp_path / "cli" / MANIFEST).read_text())["class_recolour"] == asdict(want)
    assert main(["--src", str(source), "--out", str(tmp_path / "bad"), "--min-blend", "0.95", "--no-progress"]) == 2  # above max_blend


def test_the_copy_evaluates_through_the_embodied_loader(copy, source):
    from tgsformer_core.data.embodied import EmbodiedScanNetDataset

    a = EmbodiedScanNetDataset(source / "scene_occ", split="val", image_hw=HW)
    b = EmbodiedScanNetDataset(copy / "scene_occ", split="val", image_hw=HW)
    assert len(a) == len(b) > 0
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        assert len(sa["frames"]) == len(sb["frames"]) > 0
        for fa, fb in zip(sa["frames"], sb["frames"]):
            assert torch.equal(fa["target"], fb["target"]) and torch.equal(fa["depth"], fb["depth"])
            assert not torch.equal(fa["image"], fb["image"])
