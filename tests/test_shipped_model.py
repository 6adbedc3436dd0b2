"""The checkpoint shipped in the package loads and maps a freshly generated room well enough.

A broken, stale or mis-aligned checkpoint fails here: on a room the model never saw (seed 424242
of the synthetic benchmark's training world, 12 frames), scored like the paper does, it must
reach what the shipped model measured minus a small margin. Measured on this room (2026-12-17,
1 thread, runs/fresh_room9b.py of the training worktree): shipped model local frustum IoU 43.3,
embodied IoU 52.8 / mIoU 21.5; the previous release's checkpoint (d68df51) 42.6, 53.9 / 23.1,
e6e3367's 40.7, 54.0 / 21.3 and 9d98537's 32.5, 50.2 / 16.2. On this one room the previous
release maps better on the embodied protocol (on the 10-room unseen split the two are within
0.5 IoU / 0.1 mIoU), so these bounds tell the shipped model apart from 9d98537's and from a broken
or mis-aligned checkpoint, not from the previous release.

Across CPUs (issue 23) the same model and room give other numbers, because the network's
voxel-key decisions flip where float rounding puts a coordinate on a voxel face
(bags/golden_numerics.py): on an AMD EPYC (AVX2) this room measures 43.2 / 53.1 / 21.6 against the
Xeon's (AVX-512) 43.3 / 52.8 / 21.5, and 43.2 / 53.1 / 21.6 again under ATEN_CPU_CAPABILITY=default,
NPY_DISABLE_CPU_FEATURES=X86_V3 and MKL_CBWR=COMPATIBLE + ONEDNN_MAX_CPU_ISA=SSE41 (2026-12-18). The
margins below (1.0-1.3 points) are at least 4x that spread.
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
    assert local["fov"]["iou"] >= 0.42, local["fov"]  # measured 0.433 (previous model 0.426, 9d98537's 0.325)
    assert embodied["global"]["iou"] >= 0.515, embodied["global"]  # measured 0.528 (previous model 0.539, 9d98537's 0.502)
    assert embodied["global"]["miou"] >= 0.205, embodied["global"]  # measured 0.215 (previous model 0.231, 9d98537's 0.162)
