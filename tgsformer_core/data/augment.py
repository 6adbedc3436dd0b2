"""Photometric training augmentation of RGB images (geometry, depth and labels untouched).

Two families, each a pure function of an image and a ``torch.Generator`` (a seeded generator
reproduces the same augmentation), with a config dataclass and a thin module:

* :func:`photometric_augment` (on by default in training, ``--no-augment``): brightness, contrast
  and saturation jitter as in torchvision's ``ColorJitter`` (ISO trains with
  ``ColorJitter(0.4, 0.4, 0.4)``), a hue rotation of the chroma plane in YIQ space, and additive
  Gaussian noise.
* :func:`appearance_augment` (issue 24, **off** by default, ``--appearance-augment``; not part of
  the paper's recipe, so the ``paper`` preset stays faithful unless asked): exposure (EV stops and
  a gamma), a random permutation of the colour channels, conversion to grey, and a Gaussian blur.
  Channel shuffle and grey break the link between a class and its hue that a synthetic palette
  teaches; exposure and blur stand in for real cameras' auto-exposure and focus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from tgsformer_core.errors import InputError

LUMA_WEIGHTS = (0.299, 0.587, 0.114)
"""BT.601 luma weights of R, G, B."""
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
    w = torch.tensor(LUMA_WEIGHTS, dtype=x.dtype, device=x.device).view(3, 1, 1)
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
    return _per_image(image, lambda im: _augment_one(im, generator, cfg))


def _per_image(image: Tensor, one) -> Tensor:
    """``one`` on the float copy of a ``[3, H, W]`` image or of each image of ``[B, 3, H, W]``."""
    if image.dim() == 3:
        if image.shape[0] != 3:
            raise InputError(f"image: expected [3, H, W], got {list(image.shape)}")
        return one(image.float())
    if image.dim() == 4 and image.shape[1] == 3:
        return torch.stack([one(im.float()) for im in image])
    raise InputError(f"image: expected [3, H, W] or [B, 3, H, W], got {list(image.shape)}")


class PhotometricAugment(torch.nn.Module):
    """Module form of :func:`photometric_augment` with a fixed config."""

    def __init__(self, config: PhotometricConfig | None = None) -> None:
        super().__init__()
        self.config = config or PhotometricConfig()

    def forward(self, image: Tensor, generator: torch.Generator | None = None) -> Tensor:
        return photometric_augment(image, generator, self.config)


@dataclass
class AppearanceAugmentConfig:
    """Probabilities and strengths of :func:`appearance_augment` (0 disables a step)."""

    exposure_ev: float = 0.7
    """Multiply by ``2 ** e`` with ``e`` drawn from ``[-exposure_ev, exposure_ev]`` (stops)."""
    gamma: float = 1.4
    """Raise to a power drawn log-uniformly from ``[1 / gamma, gamma]`` (1 disables it)."""
    p_channel_shuffle: float = 0.3
    """Probability of permuting the R, G, B channels (one of the 5 non-identity orders)."""
    p_grey: float = 0.15
    """Probability of replacing the image by its luma (BT.601 weights), on all three channels."""
    p_blur: float = 0.3
    """Probability of a Gaussian blur."""
    blur_sigma_px: tuple[float, float] = (0.4, 1.6)
    """Range of the blur's standard deviation, pixels."""


CHANNEL_PERMUTATIONS = ((0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))
"""The five non-identity orders of the R, G, B channels."""


def gaussian_blur(
    x: Tensor,  # [3, H, W] float
    sigma_px: float,
) -> Tensor:
    """Separable Gaussian blur (radius ``ceil(3 sigma)``, reflect padding); same shape and dtype."""
    if sigma_px <= 0:
        return x
    r = max(1, math.ceil(3 * sigma_px))
    if r >= min(x.shape[-2:]):
        r = min(x.shape[-2:]) - 1
    if r < 1:
        return x
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t / sigma_px) ** 2)
    k = k / k.sum()
    y = torch.nn.functional.pad(x[None], (r, r, 0, 0), mode="reflect")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, 1, -1).expand(3, 1, 1, -1), groups=3)
    y = torch.nn.functional.pad(y, (0, 0, r, r), mode="reflect")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, -1, 1).expand(3, 1, -1, 1), groups=3)
    return y[0]


def _appearance_one(x: Tensor, g: torch.Generator | None, cfg: AppearanceAugmentConfig) -> Tensor:
    # a fixed number of draws per image, whatever the config, so one image's draws never shift another's
    u = torch.rand(7, generator=g).tolist()
    if cfg.exposure_ev > 0:
        x = x * float(2.0 ** ((2 * u[0] - 1) * cfg.exposure_ev))
    if cfg.gamma > 1:
        x = x.clamp(0.0, 1.0) ** float(math.exp((2 * u[1] - 1) * math.log(cfg.gamma)))
    if u[2] < cfg.p_channel_shuffle:
        x = x[list(CHANNEL_PERMUTATIONS[min(int(u[3] * len(CHANNEL_PERMUTATIONS)), len(CHANNEL_PERMUTATIONS) - 1)])]
    if u[4] < cfg.p_grey:
        x = _grey(x).expand(3, -1, -1)
    if u[5] < cfg.p_blur:
        lo, hi = cfg.blur_sigma_px
        x = gaussian_blur(x, lo + (hi - lo) * u[6])
    return x.clamp(0.0, 1.0).contiguous()


def appearance_augment(
    image: Tensor,  # [3, H, W] or [B, 3, H, W] RGB in [0, 1]
    generator: torch.Generator | None = None,
    config: AppearanceAugmentConfig | None = None,
) -> Tensor:
    """Exposure / channel shuffle / grey / blur copy of ``image`` (same shape, float32, in
    ``[0, 1]``); one draw of 7 uniforms per image from ``generator``."""
    cfg = config or AppearanceAugmentConfig()
    return _per_image(image, lambda im: _appearance_one(im, generator, cfg))


class AppearanceAugment(torch.nn.Module):
    """Module form of :func:`appearance_augment` with a fixed config."""

    def __init__(self, config: AppearanceAugmentConfig | None = None) -> None:
        super().__init__()
        self.config = config or AppearanceAugmentConfig()

    def forward(self, image: Tensor, generator: torch.Generator | None = None) -> Tensor:
        return appearance_augment(image, generator, self.config)
