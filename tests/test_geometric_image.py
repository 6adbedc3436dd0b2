"""The image encoder's geometric channels (issue 24, ``image_encoder.geometric_channels``): the
dense per-pixel geometry against the per-sample reference and on an analytic room; a checkpoint
that gains the geometry stem keeps its outputs, then the stem learns at its own lr; what the
config refuses."""

from __future__ import annotations

import pytest
import torch
from _model_fixtures import random_frame, small_tiny_config
from test_geometric_input import CAM_Z, I_BELOW, I_HEIGHT, I_NORMAL, H, K, W, _pose, _room_depth, assert_same_predictions
from torch.testing import assert_close

from tgsformer_core.errors import ConfigError, InputError
from tgsformer_core.models import TGSFormer
from tgsformer_core.models.checkpoint import rebuild_with_config
from tgsformer_core.models.config import apply_overrides
from tgsformer_core.models.geometric_input import GEOMETRIC_IMAGE_CHANNELS, IMAGE_DEPTH_SCALE_M, geometric_features, geometric_image

ON = {"image_encoder.geometric_channels": True}


def test_dense_image_matches_the_per_sample_features_on_random_depth():
    """Every pixel of :func:`geometric_image` against :func:`geometric_features` at that pixel
    (the lifter's reference path), on random depth with holes, random poses and a raised floor."""
    g = torch.Generator().manual_seed(7)
    B, h, w = 2, 24, 32
    vv, uu = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    smooth = 2 + 0.5 * torch.sin(uu / 5) + 0.3 * torch.cos(vv / 4)  # surfaces with normals ...
    depth = (smooth + 0.01 * torch.rand(B, 1, h, w, generator=g)).clone()
    depth[:, :, :, 20:] -= 1.0  # ... a depth edge ...
    depth[torch.rand(B, 1, h, w, generator=g) < 0.1] = 0.0  # ... and holes
    depth[0, 0, 3, 4] = float("nan")
    Ks = torch.tensor([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]]).expand(B, 3, 3)
    T = torch.eye(4).repeat(B, 1, 1)
    q = torch.linalg.qr(torch.randn(B, 3, 3, generator=g))[0]
    T[:, :3, :3] = q * torch.linalg.det(q)[:, None, None].sign()
    T[:, :3, 3] = torch.randn(B, 3, generator=g)
    img = geometric_image(depth, Ks, T, 0.1, 10.0, floor_z_m=0.3)
    assert img.shape == (B, GEOMETRIC_IMAGE_CHANNELS, h, w) and torch.isfinite(img).all()
    uv = torch.stack([uu.reshape(-1), vv.reshape(-1)], -1).float().expand(B, h * w, 2)
    d = torch.nan_to_num(depth.reshape(B, h * w), nan=0.0)
    ref = geometric_features(depth, uv, d, Ks, T, 0.1, 10.0, floor_z_m=0.3)  # [B, P, F]
    valid = (d > 0).float()
    want = torch.stack([valid, d / IMAGE_DEPTH_SCALE_M, ref[..., I_HEIGHT] * valid, ref[..., I_BELOW] * valid, ref[..., I_NORMAL][..., 2] * valid], 1)
    assert_close(img, want.reshape(B, GEOMETRIC_IMAGE_CHANNELS, h, w), atol=1e-6, rtol=1e-5)
    has_normal = img[:, 4].abs() > 0
    assert has_normal.float().mean() > 0.3 and (img[:, 0] == 0).any() and not has_normal[:, :, 19:21].any()


def test_room_pixels_read_floor_wall_and_hole():
    depth = _room_depth()
    depth[0, 0, 10, 10] = 0.0
    img = geometric_image(depth, K[None], _pose()[None], 0.1, 10.0)[0]
    floor, wall = img[:, 200, 60], img[:, 80, 250]  # (row, column): below and above the crease
    assert floor.tolist() == pytest.approx([1.0, depth[0, 0, 200, 60].item() / 5, 0.0, CAM_Z / 2, 1.0], abs=1e-4)
    wall_z = CAM_Z - (80 - H / 2) / 300.0 * 6.0
    assert wall.tolist() == pytest.approx([1.0, 6.0 / 5, wall_z / 2, (CAM_Z - wall_z) / 2, 0.0], abs=1e-4)
    assert img[:, 10, 10].tolist() == [0.0] * GEOMETRIC_IMAGE_CHANNELS  # no return: no evidence
    assert img.shape[1:] == (H, W)


def test_widened_checkpoint_keeps_outputs_then_the_stem_learns_the_geometry():
    torch.manual_seed(0)
    base = TGSFormer(small_tiny_config(**{"lifter.geometric_input": True})).eval()
    torch.manual_seed(1)
    wide = rebuild_with_config(base, apply_overrides(base.cfg, ON), "cpu")
    stem = "image_encoder.backbone.stem.0.weight"
    assert_close(wide.state_dict()[stem], base.state_dict()[stem], atol=0, rtol=0)
    geo_stem = wide.image_encoder.backbone.geometry_stem.weight
    assert geo_stem.shape[1] == GEOMETRIC_IMAGE_CHANNELS and geo_stem.abs().max() == 0
    frame = random_frame(base.cfg, B=2)
    a = assert_same_predictions(base, wide, frame)
    wide.train()
    opt = torch.optim.SGD([geo_stem], lr=1.0)
    opt.zero_grad()
    out = wide.forward_mono(frame)
    sum(gs.sem_logits.square().mean() for gs in out.stages[0].values()).backward()
    assert geo_stem.grad.abs().sum() > 0
    opt.step()
    with torch.no_grad():
        moved = wide.eval().forward_mono(frame)
    assert not torch.equal(moved.stages[0]["gse1"].sem_logits, a.stages[0]["gse1"].sem_logits)
    # a trained geometry stem is not silently dropped
    with pytest.raises(InputError, match="geometry_stem"):
        rebuild_with_config(wide, apply_overrides(wide.cfg, {"image_encoder.geometric_channels": False}), "cpu")
    # its own lr: geometry_lr_mult on top of the backbone's
    groups = {g["name"]: g["lr"] for g in wide.param_groups(1e-3, 0.01, backbone_lr_mult=0.5, geometry_lr_mult=10.0)}
    assert groups["geometry"] == pytest.approx(5e-3) and groups["backbone"] == pytest.approx(5e-4) and groups["rest"] == pytest.approx(1e-3)
    assert "geometry" not in {g["name"] for g in base.param_groups(1e-3, 0.01)}


def test_config_and_encoder_refuse_what_has_no_geometry():
    with pytest.raises(ConfigError, match="simple_cnn"):
        apply_overrides(small_tiny_config(), {**ON, "image_encoder.backbone": "efficientnet"})
    with pytest.raises(ConfigError, match="sensor"):
        apply_overrides(small_tiny_config(), {**ON, "depth_prior.source": "depth_anything"})
    model = TGSFormer(small_tiny_config(**ON)).eval()
    image = torch.rand(1, 3, 240, 320)
    with pytest.raises(InputError, match="geometry"):
        model.image_encoder(image)
    with pytest.raises(InputError, match="geometry"):
        TGSFormer(small_tiny_config()).image_encoder(image, torch.zeros(1, GEOMETRIC_IMAGE_CHANNELS, 240, 320))
    assert model.cfg.uses_floor and not small_tiny_config().uses_floor
