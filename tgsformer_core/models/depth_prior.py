"""Depth prior: metric depth ``I_d`` and depth features ``F_d`` for the Gaussian lifter (paper 3.2).

One interface, two sources:

- ``depth_anything`` (paper): a frozen Depth-Anything-V2 metric model (transformers
  ``DepthAnythingForDepthEstimation``, built from a config with random weights or loaded from a
  local folder). The image is resized to ``input_hw`` (multiples of 14) and ImageNet-standardised;
  ``F_d`` is the last (finest) DPT fusion map (``fusion_hidden_size`` channels, the input of the
  depth head) and ``I_d`` the head's metric depth resized back to ``H x W``. Always eval mode,
  no gradient.
- ``sensor``: the frame's depth image (metres; 0, NaN, Inf are invalid and become 0) and a small
  trainable conv encoder of ``[RGB, depth / scale, valid]`` producing ``F_d`` at stride 4 (it sees
  RGB too, as the Depth-Anything features do).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tgsformer_core.errors import InputError
from tgsformer_core.models.config import DepthPriorConfig
from tgsformer_core.models.image_encoder import IMAGENET_MEAN, IMAGENET_STD


def sanitize_depth(depth: Tensor) -> Tensor:
    """``depth: [B, 1, H, W]`` metres -> same with NaN / Inf / negative values set to 0 (invalid)."""
    return torch.where(torch.isfinite(depth) & (depth > 0), depth, torch.zeros_like(depth))


class RGBDFeatureEncoder(nn.Module):
    """``[B, 5, H, W]`` (RGB, scaled depth, valid) -> ``[B, D, H/4, W/4]``."""

    def __init__(self, out_channels: int) -> None:
        super().__init__()
        mid = max(16, out_channels // 2)
        self.net = nn.Sequential(
            nn.Conv2d(5, mid, 3, 2, 1, bias=False), nn.BatchNorm2d(mid), nn.ReLU(inplace=True),
            nn.Conv2d(mid, out_channels, 3, 2, 1, bias=False), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True),
            nn.Conv2d(out_channels, out_channels, 3, 1, 1),
        )  # fmt: skip

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class DepthPrior(nn.Module):
    """``forward(image [B,3,H,W], depth [B,1,H,W] | None) -> (depth_m [B,1,H,W], F_d [B,D,h,w])``.

    Attributes:
        out_channels: ``D``, channels of ``F_d``.
        trainable: False for the frozen Depth-Anything source.
    """

    def __init__(self, cfg: DepthPriorConfig, image_hw: tuple[int, int], load_pretrained: bool = True) -> None:
        super().__init__()
        self.cfg = cfg
        self.image_hw = tuple(image_hw)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        if cfg.source == "sensor":
            self.encoder = RGBDFeatureEncoder(cfg.sensor_feature_channels)
            self.out_channels = cfg.sensor_feature_channels
            self.trainable = True
        else:
            self.da = build_depth_anything(cfg, load_pretrained)
            self.da.requires_grad_(False)
            self.da.eval()
            self.out_channels = cfg.fusion_hidden_size
            self.trainable = False
            H, W = self.image_hw
            self.da_input_hw = tuple(cfg.input_hw) if cfg.input_hw else (H // 14 * 14, W // 14 * 14)

    def train(self, mode: bool = True) -> DepthPrior:
        super().train(mode)
        if self.cfg.source == "depth_anything":
            self.da.eval()  # frozen: BN / dropout always in inference mode
        return self

    def forward(self, image: Tensor, depth: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``image: [B, 3, H, W] RGB 0..1``, ``depth: [B, 1, H, W] metres or None``."""
        if image.dim() != 4 or image.shape[1] != 3:
            raise InputError(f"image: expected [B, 3, H, W], got {list(image.shape)}")
        B, _, H, W = image.shape
        if self.cfg.source == "sensor":
            if depth is None:
                raise InputError("depth: expected a [B, 1, H, W] metric depth image for DepthPriorConfig.source='sensor', got None")
            if depth.shape != (B, 1, H, W):
                raise InputError(f"depth: expected [{B}, 1, {H}, {W}], got {list(depth.shape)}")
            d = sanitize_depth(depth)
            valid = (d > 0).to(image.dtype)
            x = torch.cat([(image - self.mean) / self.std, d / self.cfg.sensor_depth_scale_m, valid], dim=1)
            return d, self.encoder(x)
        return self._depth_anything(image)

    @torch.no_grad()
    def _depth_anything(self, image: Tensor) -> tuple[Tensor, Tensor]:
        B, _, H, W = image.shape
        h, w = self.da_input_hw
        x = F.interpolate(image, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        x = (x - self.mean) / self.std
        feature_maps = self.da.backbone(x).feature_maps
        ph, pw = h // self.da.config.patch_size, w // self.da.config.patch_size
        fused = self.da.neck(feature_maps, ph, pw)  # list, coarse to fine
        depth = self.da.head(fused, ph, pw)  # [B, h, w] metres
        depth = F.interpolate(depth[:, None], size=(H, W), mode="bilinear", align_corners=False)
        return depth, fused[-1]


def build_depth_anything(cfg: DepthPriorConfig, load_pretrained: bool = True) -> nn.Module:
    """A ``DepthAnythingForDepthEstimation``: from ``cfg.local_path`` (offline) or from the config fields."""
    from transformers import (  # lazily
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
    )

    if cfg.local_path:
        has_cfg = (Path(cfg.local_path) / "config.json").is_file()
        if load_pretrained:
            if not has_cfg:
                raise InputError(f"DepthPriorConfig.local_path: expected a folder with config.json and model.safetensors, got {cfg.local_path!r}")
            return DepthAnythingForDepthEstimation.from_pretrained(cfg.local_path, local_files_only=True)
        if has_cfg:  # architecture of the local model, weights to come from a checkpoint
            return DepthAnythingForDepthEstimation(DepthAnythingConfig.from_pretrained(cfg.local_path, local_files_only=True))
    n = cfg.vit_num_layers
    backbone = Dinov2Config(
        hidden_size=cfg.vit_hidden_size,
        num_attention_heads=cfg.vit_num_heads,
        num_hidden_layers=n,
        image_size=518,
        patch_size=14,
        out_indices=list(cfg.vit_out_indices),
        stage_names=["stem"] + [f"stage{i}" for i in range(1, n + 1)],
        reshape_hidden_states=False,
        apply_layernorm=True,
    )
    dcfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=cfg.vit_hidden_size,
        neck_hidden_sizes=list(cfg.neck_hidden_sizes),
        fusion_hidden_size=cfg.fusion_hidden_size,
        depth_estimation_type="metric",
        max_depth=int(round(cfg.max_depth_m)),  # transformers types it as int
        patch_size=14,
    )
    model = DepthAnythingForDepthEstimation(dcfg)
    model.head.max_depth = float(cfg.max_depth_m)  # the head only multiplies by it
    return model
