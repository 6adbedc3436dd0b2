"""Photometric training augmentation of RGB images (geometry, depth and labels untouched).

Brightness, contrast and saturation jitter as in torchvision's ``ColorJitter`` (ISO trains with
``ColorJitter(0.4, 0.4, 0.4)``), a hue rotation of the chroma plane in YIQ space, and additive
Gaussian noise. Every random draw comes from the given ``torch.Generator``, so a seeded generator
reproduces the same augmentation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from tgsformer_core.errors import InputError

_LUMA = (0.299, 0.587, 0.114)
_RGB2YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


@dataclass
class PhotometricConfig:
    """Strength of each jitter (0 disables it)."""

    brightness: float = 0.4
    """Multiply by a factor drawn from ``[1 - b, 1 + b]``."""
    contrast: float = 0.4
    """Scale deviations from the mean grey level by ``[1 - c, 1 + c]``."""
    saturation: float = 0.4
    """Blend with the grey image by ``[1 - s, 1 + s]``."""
    hue: float = 0.05
    """Rotate the chroma by up to ``+- hue`` turns."""
    noise_std: float = 0.02
    """Additive Gaussian noise with a std drawn from ``[0, noise_std]``."""


def _uniform(g: torch.Generator | None, lo: float, hi: float) -> float:
    return float(lo + (hi - lo) * torch.rand((), generator=g))


def _grey(x: Tensor) -> Tensor:
    w = torch.tensor(_LUMA, dtype=x.dtype, device=x.device).view(3, 1, 1)
    return (x * w).sum(0, keepdim=True)


def _augment_one(x: Tensor, g: torch.Generator | None, cfg: PhotometricConfig) -> Tensor:
    if cfg.brightness > 0:
        x = x * _uniform(g, 1 - cfg.brightness, 1 + cfg.brightness)
    if cfg.contrast > 0:
        m = _grey(x).mean()
        x = (x - m) * _uniform(g, 1 - cfg.contrast, 1 + cfg.contrast) + m
    if cfg.saturation > 0:
        gr = _grey(x)
        x = gr + (x - gr) * _uniform(g, 1 - cfg.saturation, 1 + cfg.saturation)
    if cfg.hue > 0:
        a = 2 * math.pi * _uniform(g, -cfg.hue, cfg.hue)
        M = _RGB2YIQ.to(x)
        rot = torch.tensor([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]], dtype=x.dtype, device=x.device)
        T = torch.linalg.inv(M) @ rot @ M
        x = torch.einsum("ij,jhw->ihw", T, x)
    if cfg.noise_std > 0:
        s = _uniform(g, 0.0, cfg.noise_std)
        noise = torch.randn(x.shape, generator=g, dtype=x.dtype, device="cpu").to(x.device)
        x = x + s * noise
    return x.clamp(0.0, 1.0)


def photometric_augment(
    image: Tensor,  # [3, H, W] or [B, 3, H, W] RGB in [0, 1]
    generator: torch.Generator | None = None,
    config: PhotometricConfig | None = None,
) -> Tensor:
    """Jittered copy of ``image`` (same shape, float, clamped to ``[0, 1]``); one draw per image."""
    cfg = config or PhotometricConfig()
    if image.dim() == 3:
        if image.shape[0] != 3:
            raise InputError(f"image: expected [3, H, W], got {list(image.shape)}")
        return _augment_one(image.float(), generator, cfg)
    if image.dim() == 4 and image.shape[1] == 3:
        return torch.stack([_augment_one(im.float(), generator, cfg) for im in image])
    raise InputError(f"image: expected [3, H, W] or [B, 3, H, W], got {list(image.shape)}")


class PhotometricAugment(torch.nn.Module):
    """Module form of :func:`photometric_augment` with a fixed config."""

    def __init__(self, config: PhotometricConfig | None = None) -> None:
        super().__init__()
        self.config = config or PhotometricConfig()

    def forward(self, image: Tensor, generator: torch.Generator | None = None) -> Tensor:
        return photometric_augment(image, generator, self.config)
