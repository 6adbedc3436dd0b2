"""The tiny model overfits one synthetic RGB-D frame (see ``_model_fixtures`` for the scene and
for exactly which voxels are scored: visible-surface voxels and observed free space)."""

import pytest
import torch
from _model_fixtures import synthetic_frame

from tgsformer_core.models import TGSFormer
from tgsformer_core.models.config import load_preset
from tgsformer_core.training.losses import LossConfig, ssc_loss


def _geometry_iou(probs, target, valid) -> float:
    occ, gt = probs.argmax(-1) != 0, target != 0
    tp = (occ & gt & valid).sum()
    fp = (occ & ~gt & valid).sum()
    fn = (~occ & gt & valid).sum()
    return float(tp / (tp + fp + fn))


@pytest.mark.slow
def test_tiny_overfits_one_frame():
    torch.manual_seed(0)
    frame, grid, target = synthetic_frame()
    valid = target != 255
    model = TGSFormer(load_preset("tiny")).train()
    opt = torch.optim.AdamW(model.param_groups(1e-3, 0.0))
    loss_cfg = LossConfig()
    with torch.no_grad():
        start = _geometry_iou(model.splat(model.forward_mono(frame).stages[0]["dte"], grid), target, valid)
    for _ in range(80):
        probs = model.splat(model.forward_mono(frame).stages[0]["dte"], grid)  # supervise the final stage
        loss = ssc_loss(probs, target, valid, loss_cfg)["total"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
        opt.step()
    model.eval()
    with torch.no_grad():
        probs = model.splat(model.forward_mono(frame).stages[0]["dte"], grid)
    iou = _geometry_iou(probs, target, valid)
    assert start < 0.5 and iou > 0.9, (start, iou)
    # semantics too: most scored surface voxels get their class
    surf = valid & (target != 0)
    acc = float((probs.argmax(-1)[surf] == target[surf]).float().mean())
    assert acc > 0.8, acc
