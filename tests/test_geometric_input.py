"""The lifter's geometric input (issue 24, ``lifter.geometric_input``): height and world normals
of lifted pixels on analytic floors, walls and edges; the zero-initialised branch keeps a
checkpoint's outputs and learns; stage 1 trains on several dataset roots."""

from __future__ import annotations

import math

import pytest
import torch
from _model_fixtures import random_frame, small_tiny_config
from torch.testing import assert_close

from tgsformer_core.errors import InputError
from tgsformer_core.models import TGSFormer
from tgsformer_core.models.checkpoint import rebuild_with_config
from tgsformer_core.models.config import apply_overrides
from tgsformer_core.models.geometric_input import HEIGHT_WAVELENGTHS_M, N_FEATURES, geometric_features

H, W, F = 240, 320, 300.0
K = torch.tensor([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
CAM_Z = 1.2
WALL_X = 6.0
# optical axes in the world (columns): x -> world -y, y -> world -z, z (forward) -> world +x
R_WORLD_CAM = torch.stack([torch.tensor([0.0, -1.0, 0.0]), torch.tensor([0.0, 0.0, -1.0]), torch.tensor([1.0, 0.0, 0.0])], 1)
I_HEIGHT = 0
I_BELOW = 1 + 2 * len(HEIGHT_WAVELENGTHS_M)
I_NORMAL = slice(I_BELOW + 1, I_BELOW + 4)
I_FLAG = I_BELOW + 4


def _pose() -> torch.Tensor:
    T = torch.eye(4)
    T[:3, :3] = R_WORLD_CAM
    T[2, 3] = CAM_Z
    return T


def _room_depth() -> torch.Tensor:
    """``[1, 1, H, W]`` depth of a level camera at 1.2 m facing a wall 6 m ahead over a floor at z = 0."""
    v = torch.arange(H, dtype=torch.float32)[:, None].expand(H, W)
    down = (v - H / 2) / F  # world -z per metre of optical z
    floor = torch.where(down > 1e-6, CAM_Z / down.clamp_min(1e-6), torch.full_like(down, float("inf")))
    return torch.minimum(floor, torch.full_like(floor, WALL_X))[None, None]


def _features(depth_m: torch.Tensor, uv: list[tuple[int, int]]) -> torch.Tensor:
    uvt = torch.tensor([uv], dtype=torch.float32)
    d = depth_m[0, 0, uvt[0, :, 1].long(), uvt[0, :, 0].long()][None]
    return geometric_features(depth_m, uvt, d, K[None], _pose()[None], 0.1, 10.0)[0]


def assert_same_predictions(base: TGSFormer, other: TGSFormer, frame):
    """``other`` (``base`` with a zero-initialised branch) predicts exactly what ``base`` does on
    ``frame``, every stage; returns ``base``'s output."""
    with torch.no_grad():
        a, b = base.forward_mono(frame), other.forward_mono(frame)
    for sa, sb in zip(a.stages, b.stages):
        for k in sa:
            assert_close(sa[k].sem_logits, sb[k].sem_logits, atol=0, rtol=0)
            assert_close(sa[k].means, sb[k].means, atol=0, rtol=0)
    return a


def test_floor_and_wall_heights_and_normals():
    depth = _room_depth()
    floor_px, wall_px = (60, 200), (250, 80)  # below the crease (row 180: v = 120 + 300 * 1.2 / 6) and above it
    f = _features(depth, [floor_px, wall_px])
    assert f.shape == (2, N_FEATURES)
    assert f[0, I_HEIGHT] * 2 == pytest.approx(0.0, abs=1e-5)
    wall_z = CAM_Z - (wall_px[1] - H / 2) / F * WALL_X
    assert f[1, I_HEIGHT] * 2 == pytest.approx(wall_z, abs=1e-5)
    assert f[1, I_BELOW] * 2 == pytest.approx(CAM_Z - wall_z, abs=1e-5)
    for i, lam in enumerate(HEIGHT_WAVELENGTHS_M):
        assert f[1, 1 + 2 * i] == pytest.approx(math.sin(2 * math.pi * wall_z / lam), abs=1e-4)
        assert f[1, 2 + 2 * i] == pytest.approx(math.cos(2 * math.pi * wall_z / lam), abs=1e-4)
    assert_close(f[0, I_NORMAL], torch.tensor([0.0, 0.0, 1.0]), atol=1e-4, rtol=0)  # up, towards the camera
    assert_close(f[1, I_NORMAL], torch.tensor([-1.0, 0.0, 0.0]), atol=1e-4, rtol=0)  # facing back at the camera
    assert f[:, I_FLAG].tolist() == [1.0, 1.0]


def test_holes_and_depth_edges_give_no_normal():
    depth = _room_depth()
    depth[0, 0, 100, 52] = 0.0  # a hole two pixels right of (50, 100)
    depth[0, 0, 150:, 150:] = 1.0  # a box 1 m away: its left edge at column 150
    f = _features(depth, [(50, 100), (149, 160), (200, 160)])
    assert f[0, I_FLAG] == 0 and f[1, I_FLAG] == 0  # hole; across the box's edge
    assert_close(f[:2, I_NORMAL], torch.zeros(2, 3), atol=0, rtol=0)
    assert f[2, I_FLAG] == 1  # inside the box's face: a wall facing the camera
    assert_close(f[2, I_NORMAL], torch.tensor([-1.0, 0.0, 0.0]), atol=1e-4, rtol=0)
    assert torch.isfinite(f).all()


def test_zero_initialised_branch_keeps_the_outputs_then_learns():
    torch.manual_seed(0)
    base = TGSFormer(small_tiny_config()).eval()
    torch.manual_seed(1)
    geo = rebuild_with_config(base, apply_overrides(base.cfg, {"lifter.geometric_input": True}), "cpu")
    assert geo.lifter.geometric is not None and base.lifter.geometric is None
    frame = random_frame(base.cfg, B=2)
    a = assert_same_predictions(base, geo, frame)
    geo.train()
    opt = torch.optim.SGD(geo.lifter.geometric.parameters(), lr=0.1)
    for _ in range(2):  # the first step moves only the last layer (the first one's gradient is 0 through it)
        opt.zero_grad()
        out = geo.forward_mono(frame)
        sum(gs.sem_logits.square().mean() for gs in out.stages[0].values()).backward()
        grads = [p.grad.abs().sum().item() for p in geo.lifter.geometric.parameters()]
        opt.step()
    assert all(g > 0 for g in grads), grads
    with torch.no_grad():
        moved = geo.eval().forward_mono(frame)
    assert not torch.equal(moved.stages[0]["gse1"].sem_logits, a.stages[0]["gse1"].sem_logits)


def test_stage1_trains_on_several_roots(tmp_path):
    from tgsformer_core.data.synthetic import generate_dataset
    from tgsformer_core.training.train import TrainConfig, class_voxel_counts, stage1_dataset, train

    roots = []
    for i, seed in enumerate((3, 4)):
        root = tmp_path / f"world{i}"
        generate_dataset(root, n_train_scenes=1, n_val_scenes=0, frames_per_scene=2, image_hw=(120, 160), seed=seed, workers=1, progress=False)
        roots.append(str(root))
    one = [len(stage1_dataset([r], (120, 160))) for r in roots]
    both = stage1_dataset(roots, (120, 160))
    assert len(both) == sum(one) == 4
    # both generators call their scene scene0000_00: each root still reads its own frames
    assert not torch.equal(both[0]["image"], both[one[0]]["image"])
    assert class_voxel_counts(roots) == [a + b for a, b in zip(class_voxel_counts(roots[0]), class_voxel_counts(roots[1]))]
    cfg = dict(data_root=roots[0], extra_data_roots=(roots[1],), steps=2, batch_size=2, log_every=1, warmup_steps=1, progress=False, threads=1)
    summary = train(TrainConfig(out_dir=str(tmp_path / "run"), class_weights="inverse_log", **cfg))
    assert summary["steps"] == 2
    # stage 2 'scenes': both roots' scene0000_00, each with a fresh memory at its first frame
    s2 = train(TrainConfig(out_dir=str(tmp_path / "run2"), stage=2, init=str(tmp_path / "run" / "checkpoint"), **{**cfg, "steps": 4, "batch_size": 1}))
    assert s2["steps"] == 4
    from tgsformer_core.training.run_log import read_csv

    rows = read_csv(tmp_path / "run2" / "loss.csv")
    assert [(int(r["scene_pos"]), int(r["scene_frame"])) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    with pytest.raises(InputError, match="'scenes' mode only"):
        train(TrainConfig(out_dir=str(tmp_path / "run3"), stage=2, stage2_mode="windows", **cfg))


def test_floor_height_moves_with_the_world_frame():
    """A world frame 1.5 m above the floor (``floor_z_m = -1.5``) gives the embeddings of the
    same view in a frame on the floor: only heights above the floor matter."""
    from tgsformer_core.runtime.pipeline import MappingPipeline

    torch.manual_seed(0)
    model = TGSFormer(small_tiny_config(**{"lifter.geometric_input": True})).eval()
    torch.nn.init.normal_(model.lifter.geometric.mlp[2].weight)  # as if trained: the branch matters
    pipeline = MappingPipeline(model)
    frame = random_frame(model.cfg, B=1)
    F_d = torch.rand(1, model.depth_prior.out_channels, 240, 320)
    on_floor = model.lifter(frame.depth, F_d, frame.K, frame.T_world_cam)[0]
    shifted = frame.T_world_cam.clone()
    shifted[:, 2, 3] -= 1.5
    pipeline.floor_z_m = -1.5
    assert model.cfg.lifter.floor_z_m == -1.5 and model.lifter.cfg.floor_z_m == -1.5
    moved = model.lifter(frame.depth, F_d, frame.K, shifted)[0]
    assert_close(moved.features, on_floor.features, atol=1e-5, rtol=1e-5)  # float32 of z - floor
    pipeline.floor_z_m = 0.0
    wrong = model.lifter(frame.depth, F_d, frame.K, shifted)[0]
    assert (wrong.features - on_floor.features).abs().max() > 1e-2
    with pytest.raises(ValueError, match="finite"):
        pipeline.floor_z_m = float("nan")
