"""Image encoder: a multi-scale backbone plus an FPN neck (paper 3.2, "image encoder").

The backbone returns 4 maps at strides 4, 8, 16, 32 (features-only style); the neck maps them
to ``embed_dim`` channels with 1x1 laterals, a top-down upsample-and-add pathway and a 3x3
output conv per level (FPN, Lin et al. 2017; the prior art uses a U-Net/FPN decoder to 96
channels at 4 scales). Two backbones:

- ``efficientnet``: transformers' ``EfficientNetModel`` built offline from an
  ``EfficientNetConfig`` (B7: width 2.0, depth 3.1); only its stem and MBConv blocks are kept
  (the 1x1 "top" conv and the pooler are unused by a features-only encoder). Weights from a
  local ``*.safetensors`` only.
- ``simple_cnn``: conv-BN-ReLU pairs, for CPU latency (tiny preset). With
  ``geometric_channels`` its stem also reads the per-pixel geometry of the depth image
  (:func:`~tgsformer_core.models.geometric_input.geometric_image`) through a second convolution
  (``geometry_stem``, zero-initialised) added to the RGB one before the stem's BatchNorm: one
  convolution over the concatenated channels, kept apart so that it can train at its own lr.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from tgsformer_core.errors import InputError
from tgsformer_core.models.config import ImageEncoderConfig
from tgsformer_core.models.geometric_input import GEOMETRIC_IMAGE_CHANNELS

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

GEOMETRY_STEM_PREFIX = "image_encoder.backbone.geometry_stem."
"""State-dict prefix of the ``simple_cnn`` geometry stem (``geometric_channels``) in a TGSFormer."""

FEATURE_STRIDES = (4, 8, 16, 32)
"""Strides of the 4 encoder levels relative to the input image."""


def _cbr(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class SimpleCNNBackbone(nn.Module):
    """Stem (stride 2) and 4 stages of two conv-BN-ReLU (the first strided): strides 4..32."""

    def __init__(self, channels: tuple[int, ...], geometry_in: int = 0) -> None:
        super().__init__()
        c0, *cs = channels
        self.stem = _cbr(3, c0, 2)
        self.geometry_stem = None
        if geometry_in:  # starts without effect: a checkpoint that gains it keeps its outputs
            self.geometry_stem = nn.Conv2d(geometry_in, c0, 3, 2, 1, bias=False)
            nn.init.zeros_(self.geometry_stem.weight)
        stages, cin = [], c0
        for c in cs:
            stages.append(nn.Sequential(_cbr(cin, c, 2), _cbr(c, c, 1)))
            cin = c
        self.stages = nn.ModuleList(stages)
        self.out_channels = tuple(cs)

    def forward(self, x: Tensor, geometry: Tensor | None = None) -> list[Tensor]:
        """``x: [B, 3, H, W]`` normalised RGB; ``geometry: [B, geometry_in, H, W]`` with a ``geometry_stem``."""
        conv, bn, relu = self.stem
        h = conv(x)
        if self.geometry_stem is not None:
            h = h + self.geometry_stem(geometry)
        h = relu(bn(h))
        outs = []
        for s in self.stages:
            h = s(h)
            outs.append(h)
        return outs


class EfficientNetBackbone(nn.Module):
    """transformers EfficientNet stem + blocks; returns the last block of the stride-4/8/16/32 stages."""

    def __init__(self, cfg: ImageEncoderConfig) -> None:
        super().__init__()
        from transformers import (  # heavy import, lazily
            EfficientNetConfig,
            EfficientNetModel,
        )

        ecfg = EfficientNetConfig(
            width_coefficient=cfg.width_coefficient,
            depth_coefficient=cfg.depth_coefficient,
            drop_connect_rate=cfg.drop_connect_rate,
        )
        model = EfficientNetModel(ecfg)
        self.stem = model.embeddings
        self.blocks = model.encoder.blocks
        # Cumulative stride after each base stage (stem is stride 2) -> keep the last block of
        # the last stage at each of the strides 4, 8, 16, 32.
        repeats = [int(math.ceil(ecfg.depth_coefficient * n)) for n in ecfg.num_block_repeats]
        ends, stride, last_at = [], 2, {}
        total = 0
        for r, s in zip(repeats, ecfg.strides):
            stride *= s
            total += r
            last_at[stride] = total - 1
        missing = [s for s in FEATURE_STRIDES if s not in last_at]
        if missing:
            raise InputError(f"EfficientNetConfig.strides: no stage at strides {missing}")
        ends = [last_at[s] for s in FEATURE_STRIDES]
        self.level_block = tuple(ends)
        self.out_channels = tuple(self.blocks[i].projection.project_conv.out_channels for i in ends)
        if cfg.pretrained_path:
            self.load_local(cfg.pretrained_path)

    def load_local(self, path: str) -> None:
        """Load transformers ``EfficientNetModel`` weights from a local ``*.safetensors``."""
        from safetensors.torch import load_file

        if not Path(path).is_file():
            raise InputError(f"ImageEncoderConfig.pretrained_path: expected an existing file, got {path!r}")
        sd = load_file(path)
        mapped = {}
        for k, v in sd.items():
            k = k.removeprefix("efficientnet.")
            if k.startswith("embeddings."):
                mapped["stem." + k[len("embeddings.") :]] = v
            elif k.startswith("encoder.blocks."):
                mapped["blocks." + k[len("encoder.blocks.") :]] = v
        own = self.state_dict()
        missing = [k for k in own if k not in mapped]
        if missing:
            raise InputError(f"ImageEncoderConfig.pretrained_path: {path} lacks {len(missing)} backbone tensors, first {missing[0]!r}")
        for k in own:
            if own[k].shape != mapped[k].shape:
                raise InputError(f"ImageEncoderConfig.pretrained_path: tensor {k!r} has shape {list(mapped[k].shape)}, model expects {list(own[k].shape)}")
        self.load_state_dict({k: mapped[k] for k in own}, strict=True)

    def forward(self, x: Tensor) -> list[Tensor]:  # x: [B, 3, H, W] normalised
        h = self.stem(x)
        outs, want = [], set(self.level_block)
        for i, b in enumerate(self.blocks):
            h = b(h)
            if i in want:
                outs.append(h)
            if i == self.level_block[-1]:
                break
        return outs


class FPNNeck(nn.Module):
    """Lateral 1x1 convs, top-down nearest upsampling + add, 3x3 output conv per level."""

    def __init__(self, in_channels: tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels)
        self.output = nn.ModuleList(nn.Conv2d(out_channels, out_channels, 3, padding=1) for _ in in_channels)

    def forward(self, feats: list[Tensor]) -> list[Tensor]:  # feats: fine to coarse, [B, C_l, h_l, w_l]
        lat = [conv(f) for conv, f in zip(self.lateral, feats)]
        for i in range(len(lat) - 2, -1, -1):
            lat[i] = lat[i] + F.interpolate(lat[i + 1], size=lat[i].shape[-2:], mode="nearest")
        return [o(x) for o, x in zip(self.output, lat)]


class ImageEncoder(nn.Module):
    """``image [B, 3, H, W] RGB 0..1`` -> 4 maps ``[B, embed_dim, ~H/s, ~W/s]``, s = 4, 8, 16, 32 (sizes rounded up)."""

    def __init__(self, cfg: ImageEncoderConfig, embed_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        if cfg.backbone == "efficientnet":
            self.backbone: nn.Module = EfficientNetBackbone(cfg)
        else:
            self.backbone = SimpleCNNBackbone(cfg.cnn_channels, GEOMETRIC_IMAGE_CHANNELS if cfg.geometric_channels else 0)
        self.neck = FPNNeck(self.backbone.out_channels, embed_dim)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: Tensor, geometry: Tensor | None = None) -> list[Tensor]:
        """``image: [B, 3, H, W]`` RGB in [0, 1]; ``geometry: [B, GEOMETRIC_IMAGE_CHANNELS, H, W]``
        (:func:`~tgsformer_core.models.geometric_input.geometric_image`), required with
        ``geometric_channels`` and refused without."""
        if image.dim() != 4 or image.shape[1] != 3:
            raise InputError(f"image: expected [B, 3, H, W], got {list(image.shape)}")
        x = (image - self.mean) / self.std if self.cfg.normalize_imagenet else image
        if self.cfg.geometric_channels:
            want = (image.shape[0], GEOMETRIC_IMAGE_CHANNELS, *image.shape[2:])
            if geometry is None or tuple(geometry.shape) != want:
                raise InputError(f"geometry: expected {list(want)} (image_encoder.geometric_channels), got {None if geometry is None else list(geometry.shape)}")
            return self.neck(self.backbone(x, geometry.to(x.dtype)))
        if geometry is not None:
            raise InputError("geometry: given, but image_encoder.geometric_channels is off")
        return self.neck(self.backbone(x))
