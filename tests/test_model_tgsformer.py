"""The TGSFormer model: shapes, gradients, stage-2 freezing, mono/embodied equivalence, pose
equivariance, ablation switches and variants (tiny preset, reduced lifter grid)."""

import pytest
import torch
from _model_fixtures import camera_pose, random_frame, scene_grid, small_tiny_config, synthetic_frame
from torch.testing import assert_close

from tgsformer_core.geometry.gaussians import GaussianSet
from tgsformer_core.geometry.grid import VoxelGrid
from tgsformer_core.mapping.frame import Frame
from tgsformer_core.models import TGSFormer

FIELDS = ("means", "scales", "rotations", "opacities", "sem_logits", "features")
SMALL_GRID = VoxelGrid((-1.2, 0.6, -0.2), 0.12, (20, 20, 14))


def _model(seed: int = 0, **overrides) -> TGSFormer:
    torch.manual_seed(seed)
    return TGSFormer(small_tiny_config(**overrides))


def _assert_sets_close(a: GaussianSet, b: GaussianSet, **tol) -> None:
    assert len(a) == len(b)
    for f in FIELDS:
        assert_close(getattr(a, f), getattr(b, f), **tol)


def test_forward_mono_shapes_and_dtypes():
    model = _model().eval()
    frame = random_frame(model.cfg, B=2)
    grids = [SMALL_GRID, VoxelGrid((-1.0, 0.5, 0.0), 0.1, (8, 9, 10))]
    with torch.no_grad():
        out = model.forward_mono(frame, grids)
    assert len(out.stages) == 2 and len(out.stage_probs) == 2
    assert out.depth_m.shape == (2, 1, 240, 320)
    for b in range(2):
        assert list(out.stages[b]) == ["gse1", "gse2", "dte"] == model.stage_names
        n = len(out.stages[b]["gse1"])
        assert 250 <= n <= 300  # 15 x 20 cells, the ones inside the depth hole dropped
        for k, gs in out.stages[b].items():
            assert gs.features.shape == (len(gs), 48) and gs.means.dtype == torch.float32
            probs = out.stage_probs[b][k]
            assert probs.shape == (*grids[b].dims, 12) and probs.dtype == torch.float32
            assert_close(probs.sum(-1), torch.ones(grids[b].dims), atol=1e-5, rtol=0)
        assert len(out.stages[b]["dte"]) <= n  # CAVF merges
    assert set(out.timings_ms) >= {"encoder", "depth", "lifter", "gse", "dte", "cavf", "splat", "total"}
    with pytest.raises(ValueError, match=r"frame\.image: expected H x W = \(240, 320\)"):
        model.forward_mono(Frame(torch.rand(1, 3, 64, 64), frame.K[:1], frame.T_world_cam[:1], torch.ones(1, 1, 64, 64)))
    with pytest.raises(ValueError, match="source='sensor'"):
        model.forward_mono(random_frame(model.cfg, with_depth=False))


@pytest.mark.parametrize("dte_images", [False, True])
def test_gradients_reach_every_trainable_parameter(dte_images):
    model = _model(**{"temporal.image_aggregation": dte_images}).train()
    frame, grid, target = synthetic_frame()
    out = model.forward_mono(frame, grid)
    valid = target != 255
    loss = sum(-(p.clamp_min(1e-6).log().gather(-1, target.clamp_max(11)[..., None])[..., 0][valid]).mean() for p in out.stage_probs[0].values())
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not bool(p.grad.abs().sum() > 0))]
    assert not missing, missing
    assert all(bool(torch.isfinite(p.grad).all()) for p in model.parameters() if p.grad is not None)


def test_stage2_trains_only_the_dte():
    model = _model().set_stage(2)
    model.train()
    assert model.dte.training and not model.image_encoder.training and not model.gse.training
    frozen = {n: p.detach().clone() for n, p in model.named_parameters() if not n.startswith("dte.")}
    buffers = {n: b.clone() for n, b in model.named_buffers()}
    assert not any(p.requires_grad for n, p in model.named_parameters() if not n.startswith("dte."))
    groups = model.param_groups(1e-3, 0.01)
    assert {g["name"] for g in groups} == {"dte", "dte_no_decay"}
    opt = torch.optim.AdamW(groups)
    frame, grid, target = synthetic_frame()
    memory = model.new_memory()
    for _ in range(2):  # second step has history
        out = model.step(frame, memory, grid)
        loss = -out.probs.clamp_min(1e-6).log().gather(-1, target.clamp_max(11)[..., None])[(target != 255)[..., None]].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert set(out.stage_probs) == {"gse1", "gse2", "dte"}  # training mode: every stage splatted
    for n, p in model.named_parameters():
        if n.startswith("dte."):
            continue
        assert torch.equal(p, frozen[n]), n
    for n, b in model.named_buffers():
        assert torch.equal(b, buffers[n]), n  # BatchNorm statistics frozen (eval mode)
    changed = [n for n, p in model.named_parameters() if n.startswith("dte.") and p.grad is not None]
    assert changed
    model.set_stage(1)
    assert all(p.requires_grad for p in model.parameters())
    with pytest.raises(ValueError, match="trains only the DTE"):
        _model(**{"temporal.mode": "none"}).set_stage(2)


def test_first_embodied_step_equals_monocular_path():
    model = _model().eval()
    frame = random_frame(model.cfg, seed=4)
    with torch.no_grad():
        mono = model.forward_mono(frame, SMALL_GRID)
        memory = model.new_memory()
        step = model.step(frame, memory, SMALL_GRID)
    assert step.n_retrieved == 0 and step.n_fused == len(memory) == len(mono.stages[0]["dte"])
    for k in mono.stages[0]:
        _assert_sets_close(step.stages[k], mono.stages[0][k], atol=1e-6, rtol=1e-6)
    assert_close(step.probs, mono.stage_probs[0]["dte"], atol=1e-6, rtol=1e-6)
    assert set(step.stage_probs) == {"dte"}  # eval mode: only the final set is splatted
    assert set(step.timings_ms) >= {"encoder", "depth", "lifter", "gse", "memory_query", "dte", "cavf", "memory_update", "splat", "total"}


def test_outputs_move_rigidly_with_the_camera_pose():
    """Lifter and GSE run in the camera frame: moving the camera moves every GSE stage rigidly."""
    model = _model().eval()
    frame = random_frame(model.cfg, seed=5)
    G = torch.from_numpy(camera_pose((0.7, -0.4, 0.2), yaw_deg=40.0, pitch_deg=-15.0)).float()
    moved = Frame(frame.image, frame.K, (G @ frame.T_world_cam[0])[None], frame.depth)
    with torch.no_grad():
        a = model.forward_mono(frame).stages[0]
        b = model.forward_mono(moved).stages[0]
    for k in ("gse1", "gse2"):
        assert_close(b[k].means, a[k].means @ G[:3, :3].T + G[:3, 3], atol=2e-4, rtol=0)
        assert_close(b[k].features, a[k].features, atol=2e-4, rtol=1e-4)
        assert_close(b[k].sem_logits, a[k].sem_logits, atol=2e-4, rtol=1e-4)


@pytest.mark.parametrize(
    "overrides",
    [
        {"temporal.modulation": "none"},
        {"temporal.modulation": "q"},
        {"temporal.modulation": "v"},
        {"temporal.confidence_transform": "sharp_sigmoid"},
        {"fusion.confidence_transform": "sharp_sigmoid"},
        {"fusion.temperature": 5.0},
    ],
)
def test_confidence_switches_change_the_output(overrides):
    frame, _, _ = synthetic_frame()
    outs = []
    for ov in ({}, overrides):
        model = _model(seed=1, **{"lifter.init_sem_std": 0.0, **ov}).eval()
        with torch.no_grad():
            memory = model.new_memory()
            model.step(frame, memory)
            outs.append(model.step(frame, memory).fused)  # second step: dual-stream with history
    same_len = len(outs[0]) == len(outs[1])
    assert not same_len or not torch.allclose(outs[0].features, outs[1].features, atol=1e-5)


def test_variants_and_memory_growth():
    frame, _, _ = synthetic_frame()
    sizes = {}
    for variant in ("tgsformer", "tgsformer_c", "no_cavf", "no_temporal"):
        model = _model(variant=variant).eval()
        memory = model.new_memory()
        assert (not memory.fuse) == (variant in ("tgsformer_c", "no_cavf"))
        with torch.no_grad():
            outs = [model.step(frame, memory, SMALL_GRID) for _ in range(3)]
        sizes[variant] = [o.n_memory for o in outs]
        n_local = outs[0].n_local
        assert outs[2].probs.shape == (*SMALL_GRID.dims, 12)
        if variant == "tgsformer_c":
            assert sizes[variant] == [n_local, 2 * n_local, 3 * n_local]
            assert model.dte is None and outs[2].n_fused == n_local + outs[2].n_retrieved
        elif variant == "no_cavf":
            assert sizes[variant][0] == n_local and sizes[variant][2] > sizes[variant][1] > n_local
        else:  # fused memory: one primitive per 0.12 m voxel
            keys = torch.floor(memory.all().means / 0.12).long()
            assert torch.unique(keys, dim=0).shape[0] == sizes[variant][2] < 3 * n_local
    assert sizes["tgsformer"][2] < sizes["no_cavf"][2] and sizes["no_temporal"][2] < sizes["tgsformer_c"][2]
    with pytest.raises(ValueError, match="expected an accumulating GaussianMemory"):
        model = _model(variant="no_cavf").eval()
        model.step(frame, _model().new_memory())


def test_single_mode_and_no_temporal_mode_run():
    frame, _, _ = synthetic_frame()
    for ov in ({"temporal.mode": "single"}, {"temporal.mode": "none"}):
        model = _model(**ov).eval()
        memory = model.new_memory()
        with torch.no_grad():
            model.step(frame, memory)
            out = model.step(frame, memory)
        assert out.n_retrieved > 0 and out.n_fused > 0
        assert (model.dte is None) == (ov["temporal.mode"] == "none")


def test_param_groups_cover_trainable_parameters_once():
    model = _model()
    groups = model.param_groups(1e-3, 0.01)
    names = {g["name"]: g for g in groups}
    assert names["backbone"]["lr"] == pytest.approx(1e-4) and names["rest"]["lr"] == 1e-3
    assert names["rest_no_decay"]["weight_decay"] == 0.0 and names["rest"]["weight_decay"] == 0.01
    assert all(p.ndim <= 1 for g in groups if g["name"].endswith("no_decay") for p in g["params"])
    ids = [id(p) for g in groups for p in g["params"]]
    assert len(ids) == len(set(ids)) == sum(1 for p in model.parameters() if p.requires_grad)
    assert model.param_groups(1e-3, 0.01, backbone_lr_mult=0.5, dte_lr_mult=0.1)[0]["lr"] == pytest.approx(5e-4)
    assert {g["name"]: g["lr"] for g in model.param_groups(1e-3, 0.0, dte_lr_mult=0.1)}["dte"] == pytest.approx(1e-4)


def test_step_requires_batch_of_one():
    model = _model().eval()
    with pytest.raises(ValueError, match="batch of 1"):
        model.step(random_frame(model.cfg, B=2), model.new_memory())


def test_scene_grid_fixture_is_consistent():
    frame, grid, target = synthetic_frame()
    assert grid == scene_grid() and target.shape == grid.dims
    assert set(torch.unique(target).tolist()) == {0, 2, 3, 10, 255}


def test_frame_without_valid_depth_gives_empty_sets():
    model = _model().eval()
    frame = random_frame(model.cfg)
    frame.depth.zero_()
    with torch.no_grad():
        out = model.forward_mono(frame, SMALL_GRID)
        step = model.step(frame, model.new_memory(), SMALL_GRID)
    assert all(len(gs) == 0 for gs in out.stages[0].values()) and step.n_fused == 0
    assert bool((out.stage_probs[0]["dte"][..., 0] == 1).all()) and bool((step.probs[..., 0] == 1).all())
