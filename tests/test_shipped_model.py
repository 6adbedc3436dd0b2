"""The checkpoint shipped in the package loads and maps a freshly generated room well enough.

A broken, stale or mis-aligned checkpoint fails here: on a room the model never saw (seed 424242
of the synthetic benchmark's training world, 12 frames), scored like the paper does, it must
reach what the shipped model measured minus a small margin. Measured on this room (2026-12-17,
1 thread, runs/fresh_room8.py of the training worktree): shipped model local frustum IoU 42.6,
embodied IoU 53.9 / mIoU 23.1; the previous release's checkpoint (e6e3367) 40.7, 54.0 / 21.3
and the one before it (9d98537) 32.5, 50.2 / 16.2. The local IoU and embodied mIoU bounds tell
the new one apart from both; the embodied IoU bound (the new model is 0.1 behind the previous
one there) only from the older one.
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
    assert local["fov"]["iou"] >= 0.415, local["fov"]  # measured 0.426 (previous model 0.407)
    assert embodied["global"]["iou"] >= 0.52, embodied["global"]  # measured 0.539 (previous model 0.540, the one before 0.502)
    assert embodied["global"]["miou"] >= 0.22, embodied["global"]  # measured 0.231 (previous model 0.213)
