"""The `paper` preset (EfficientNet-B7 + Depth-Anything-V2 ViT-B, 480x640, random weights) builds
and runs one frame on CPU. About 30 s on 2 loaded CPU cores (build ~5 s, forward ~25 s)."""

import torch
from _model_fixtures import random_frame

from tgsformer_core.models import TGSFormer
from tgsformer_core.models.config import apply_overrides, load_preset


def test_paper_preset_runs_one_frame():
    torch.manual_seed(0)
    # random Depth-Anything weights predict ~10 m everywhere: widen the lifter's depth range so
    # that the GSE / DTE see a realistic number of Gaussians
    cfg = apply_overrides(load_preset("paper"), {"lifter.max_depth_m": 20.0, "allow_random_weights": True})
    model = TGSFormer(cfg).eval()
    counts = model.parameter_counts()
    assert 55e6 < counts["image_encoder"] < 70e6  # EfficientNet-B7 features (~64M) + FPN
    assert 90e6 < counts["depth_prior"] < 105e6  # Depth-Anything-V2 ViT-B (~97.5M)
    assert not any(p.requires_grad for p in model.depth_prior.parameters())
    frame = random_frame(cfg, with_depth=False)
    seen = []
    model.image_encoder.register_forward_hook(lambda mod, inp, out: seen.append([tuple(f.shape) for f in out]))
    with torch.no_grad():
        out = model.forward_mono(frame)
    assert seen == [[(1, 96, 120, 160), (1, 96, 60, 80), (1, 96, 30, 40), (1, 96, 15, 20)]]
    assert out.depth_m.shape == (1, 1, 480, 640)
    stages = out.stages[0]
    assert list(stages) == ["gse1", "gse2", "dte"]  # Table 3: GSE outputs 0, 1 and the DTE
    n = len(stages["gse1"])
    assert 0 < n <= 1200 and stages["gse2"].features.shape == (n, 96)
    assert 0 < len(stages["dte"]) <= n
