"""The checkpoint shipped in the package loads and maps a freshly generated room well enough.

A broken, stale or mis-aligned checkpoint fails here: on a room the model never saw (seed 424242
of the synthetic benchmark's training world, 12 frames), scored like the paper does, it must
reach what the shipped model measured minus a small margin. Measured on this room (2026-12-23,
and 2026-12-24, 2 threads, 2-core AMD EPYC, AVX2; 2026-12-25 for the first): the shipped model (issue 24's fifteenth
session: r18_a0.25, 0.75 r1213_a0.25 + 0.25 r18_s2) local frustum IoU 52.6 / mIoU 28.7, embodied IoU
59.0 / mIoU 34.0; r1213_a0.25 (tenth session, 0.75 r1112_a0.75 + 0.25 r13_s2) local frustum IoU 51.7 /
mIoU 28.0, embodied IoU 58.7 / mIoU 33.2; r1112_a0.75 (ninth session) 51.6, 59.3 / 33.7; r911_a0.25 (eighth) 51.1, 59.4 / 33.5;
r89_a0.75 (seventh session:
r89_a0.75, 0.25 r78_a0.5 + 0.75 r9_s2) local frustum IoU 50.8 / mIoU 27.5, embodied IoU 57.6 / mIoU
32.5; r78_a0.5 (the same session, replaced before release) 50.1 / 26.8, 58.5 / 34.2; r67_a0.75 (sixth session) 50.7, 58.7 / 32.7; r6_s2 (fifth session, two more sets of 400 fresh
rooms after r4_s2) 49.7 / 25.8, 58.1 / 33.1; r5_s2 (one set after r4_s2, not released on its own) 50.6 / 25.3, 57.1 / 29.6;
r4_s2 (the release before, fourth session) 46.9 / 23.5, 56.3 / 29.5; on 2026-12-18
(1 thread, runs/fresh_room.py, the same machine type): r3a_s2 (the release before) 47.3 / 21.0,
53.0 / 26.1; mixgeo_s2 (world v3 + v2, geometric input) 45.8 / 20.7, 53.4 / 26.2; c7e2692's
tiny9b_s2 43.2, 53.1 / 21.6 (43.3, 52.8 / 21.5 on an AVX-512 Xeon); d68df51's 42.6, 53.9 / 23.1,
e6e3367's 40.7, 54.0 / 21.3 and 9d98537's 32.5, 50.2 / 16.2. The embodied mIoU bound tells the
shipped model apart from every checkpoint before r6_s2; the local IoU bound catches a broken or
mis-aligned checkpoint frame by frame.

Across CPUs (issue 23) the same model and room give other numbers, because the network's
voxel-key decisions flip where float rounding puts a coordinate on a voxel face
(bags/golden_numerics.py): for the previous release an AMD EPYC (AVX2) measured 43.2 / 53.1 / 21.6
against the Xeon's (AVX-512) 43.3 / 52.8 / 21.5. The margins below (1.4-1.6 points) are at least
4x that spread; this release was measured on the EPYC only.
"""

from __future__ import annotations

import pytest
import torch

from tgsformer_core.models.checkpoint import load_checkpoint, load_metadata, shipped_checkpoint

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fresh_room(tmp_path_factory):
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("fresh_room")
    generate_dataset(root, n_train_scenes=0, n_val_scenes=1, frames_per_scene=12, image_hw=(240, 320), seed=424242, workers=1, progress=False)
    return root


def test_shipped_checkpoint_loads_with_its_config():
    path = shipped_checkpoint("tiny")
    model, cfg = load_checkpoint(path)
    assert cfg.depth_prior.source == "sensor" and tuple(cfg.image_hw) == (240, 320)
    assert (path / "model.safetensors").stat().st_size < 50 * 2**20
    meta = load_metadata(path)
    assert meta.get("stage") == 2, meta
    assert sum(p.numel() for p in model.parameters()) > 0


def test_shipped_checkpoint_maps_a_fresh_room_as_measured(fresh_room):
    from tgsformer_core.data.embodied import EmbodiedScanNetDataset
    from tgsformer_core.data.occscannet import OccScanNetDataset
    from tgsformer_core.evaluation.evaluate import evaluate_embodied, evaluate_local

    torch.set_num_threads(2)
    model, cfg = load_checkpoint(shipped_checkpoint("tiny"))
    local = evaluate_local(model, OccScanNetDataset(fresh_room, "val", image_hw=tuple(cfg.image_hw)), progress=False)
    embodied = evaluate_embodied(model, EmbodiedScanNetDataset(fresh_room, "val", image_hw=tuple(cfg.image_hw)), progress=False)
    print("local fov", local["fov"]["iou"], local["fov"]["miou"], "embodied", embodied["global"]["iou"], embodied["global"]["miou"])
    assert local["fov"]["iou"] >= 0.511, local["fov"]  # measured 0.526 (r1213 0.517, r1112 0.516, 9d98537's 0.325)
    assert embodied["global"]["iou"] >= 0.575, embodied["global"]  # measured 0.590 (r1213 0.587, r1112 0.593, c7e2692 0.531)
    assert embodied["global"]["miou"] >= 0.325, embodied["global"]  # measured 0.340 (r1213 0.332, r1112 0.337, c7e2692 0.216)
