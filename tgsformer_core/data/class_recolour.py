"""Class-region recolouring of training images (issue 24): each semantic class's pixels get their
own random colour transform, so a class can no longer be told by its colour.

The global :func:`~tgsformer_core.data.augment.appearance_augment` permutes or greys the whole
image, which keeps every class's colour *relative* to the others (a palette's near-black TV stays
the darkest thing in the frame). This one works per class: the pixels are labelled from the
frame's own ground truth (:func:`pixel_labels`: sensor depth back-projected through the pose into
the frame's labelled voxel grid), and every class present is, with probability ``p_class``,
given its own channel permutation, channel gains and a blend towards a random colour that keeps
the pixels' shading. Pixels without a label (no depth, outside the grid, empty or unknown voxels)
and classes not drawn are left bit for bit as they were.

Training only, off by default (``tgsformer train --class-recolour``; not in the paper's recipe).
It needs the frame's depth, pose, intrinsics and local target: stage-1 batches carry them.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from tgsformer_core.classes import N_CLASSES
from tgsformer_core.data._formats import VOXEL_SIZE_M
from tgsformer_core.data.augment import CHANNEL_PERMUTATIONS, LUMA_WEIGHTS
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.camera import backproject

NO_LABEL = -1
""":func:`pixel_labels` of a pixel that has none (no depth, outside the grid, empty or unknown)."""

_ALL_PERMS = ((0, 1, 2), *CHANNEL_PERMUTATIONS)  # the identity included
_DRAWS_PER_CLASS = 9  # selection, permutation, 3 gains, blend, 3 colour channels


@dataclass
class ClassRecolourConfig:
    """Probabilities and strengths of :func:`class_recolour`."""

    p_class: float = 0.6
    """Probability that a class present in the frame is recoloured (each class on its own)."""
    gain_log: float = 0.5
    """Channel gains ``exp(e)`` with ``e`` drawn per channel from ``[-gain_log, gain_log]``."""
    max_blend: float = 0.8
    """Blend towards a random colour (brightness included) by a weight drawn from ``[min_blend, max_blend]``;
    the colour is scaled by each pixel's luma relative to the region's mean, so shading and texture
    survive the blend while the region's brightness does not (a near-black TV can turn pale)."""
    min_blend: float = 0.0
    """The blend's weight is drawn from ``[min_blend, max_blend]``."""
    shade_offset: float = 0.0
    """The blend's shading is ``(luma + shade_offset) / (mean luma + shade_offset)``: at 0 a region's
    relative texture is kept whatever its brightness, so a near-black region's sensor noise comes out
    as a strong speckle (a cue of its own); an offset of about 0.1 keeps the texture of bright
    regions and flattens that noise."""
    fill_px: int = 2
    """The labelling's hole fill radius (:func:`pixel_labels`'s ``fill_px``, through
    :func:`recolour_labels`)."""
    fill_missing_depth: bool = False
    """Label the pixels where depth is missing too (:func:`pixel_labels`'s ``fill_missing_depth``,
    through :func:`recolour_labels`), so an object's outline is recoloured with it."""

    def __post_init__(self) -> None:
        for name in ("p_class", "max_blend", "min_blend"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise InputError(f"ClassRecolourConfig.{name}: expected a value in [0, 1], got {v}")
        if self.shade_offset < 0:
            raise InputError(f"ClassRecolourConfig.shade_offset: expected >= 0, got {self.shade_offset}")
        if self.min_blend > self.max_blend:
            raise InputError(f"ClassRecolourConfig.min_blend: expected <= max_blend {self.max_blend}, got {self.min_blend}")
        if self.fill_px < 0:
            raise InputError(f"ClassRecolourConfig.fill_px: expected >= 0, got {self.fill_px}")
        if self.gain_log < 0:
            raise InputError(f"ClassRecolourConfig.gain_log: expected >= 0, got {self.gain_log}")


_FLAGS: tuple[tuple[str, str, str], ...] = (
    # (ClassRecolourConfig field, flag suffix, help); gain_log has no flag
    ("p_class", "p", "probability that each class in a frame is recoloured"),
    ("max_blend", "max-blend", "largest blend weight towards a random colour"),
    ("min_blend", "min-blend", "smallest blend weight"),
    ("shade_offset", "shade-offset", "shading offset (0.1 flattens dark regions' noise)"),
    ("fill_px", "fill-px", "the labelling's hole fill radius, pixels"),
    ("fill_missing_depth", "fill-missing-depth", "also recolour the pixels without depth along outlines (else they keep their colour)"),
)
FLAG_DEST_PREFIX = "recolour_"
"""The parsed flags' names: ``recolour_<field>`` (``recolour_p_class``, ...)."""


def add_recolour_arguments(
    parser: argparse.ArgumentParser,
    prefix: str,
    defaults: ClassRecolourConfig | None = None,
    rename: dict[str, str] | None = None,
    help_prefix: str = "",
) -> None:
    """Add one flag per strength of :class:`ClassRecolourConfig` to ``parser``: ``prefix`` + the
    field's suffix (``rename`` maps a field to another suffix), parsed into ``recolour_<field>``
    with ``defaults``' value (or the class's). :func:`recolour_config_from_args` reads them back.
    ``tgsformer train`` adds them as ``--class-recolour-p`` etc., ``recoloured_set`` as ``--p-class``
    etc.: one list of flags, so the two cannot drift apart."""
    d = defaults or ClassRecolourConfig()
    for name, suffix, text in _FLAGS:
        flag = prefix + (rename or {}).get(name, suffix)
        value = getattr(d, name)
        if isinstance(value, bool):
            parser.add_argument(flag, dest=FLAG_DEST_PREFIX + name, action=argparse.BooleanOptionalAction, default=value, help=help_prefix + text)
        else:
            parser.add_argument(flag, dest=FLAG_DEST_PREFIX + name, type=type(value), default=value, metavar=name.upper(), help=help_prefix + text)


def recolour_config_from_args(args: argparse.Namespace, base: ClassRecolourConfig | None = None) -> ClassRecolourConfig:
    """The :class:`ClassRecolourConfig` of flags added by :func:`add_recolour_arguments`
    (``base``'s values, or the class defaults, for the fields without a flag); out-of-range
    values raise :class:`~tgsformer_core.errors.InputError`."""
    kw = {f.name: getattr(base, f.name) for f in fields(ClassRecolourConfig)} if base is not None else {}
    kw.update({name: getattr(args, FLAG_DEST_PREFIX + name) for name, _, _ in _FLAGS})
    return ClassRecolourConfig(**kw)


def pixel_labels(
    depth_m: Tensor,  # [H, W] or [1, H, W] metres, camera z (0 / NaN / inf: no depth)
    K: Tensor,  # [3, 3] intrinsics of the H x W image
    T_world_cam: Tensor,  # [4, 4] camera optical frame -> world
    voxel_origin: Tensor,  # [3] world corner of voxel (0, 0, 0), metres
    target: Tensor,  # [X, Y, Z] int labels (0 empty, 255 unknown), x-major world-aligned grid
    voxel_size_m: float = VOXEL_SIZE_M,
    offsets_vox: tuple[float, ...] = (0.5, 1.5, -0.5),
    fill_px: int = 2,
    fill_missing_depth: bool = False,
) -> Tensor:
    """``[H, W]`` int64 class of the surface each pixel's depth lands on, :data:`NO_LABEL` where
    there is none (no depth, outside the grid, only empty or unknown voxels there).

    A surface lies on the face of its occupied voxel and sensor depth is noisy, so the point is
    looked up at each of ``offsets_vox`` (voxels further along the ray; negative: nearer) in
    turn and the first labelled voxel wins. Then each pixel with depth still without a label takes
    the most frequent label of the ``(2 fill_px + 1)^2`` window around it (ties: the lower class),
    which fills the speckle that depth noise leaves at voxel faces (0: off). Labelled pixels keep
    theirs, so small objects' edges are not eroded. With ``fill_missing_depth`` the fill also
    reaches pixels without depth: a depth camera loses the returns along an object's outline, and
    left unlabelled that outline keeps its original colour through the recolouring (a near-black
    TV keeps a black border); wide holes (window glass) stay unlabelled beyond ``fill_px``.
    """
    if depth_m.dim() == 3 and depth_m.shape[0] == 1:
        depth_m = depth_m[0]
    if depth_m.dim() != 2:
        raise InputError(f"depth_m: expected [H, W] or [1, H, W], got {list(depth_m.shape)}")
    if K.shape != (3, 3) or T_world_cam.shape != (4, 4) or voxel_origin.numel() != 3:
        raise InputError(
            f"K / T_world_cam / voxel_origin: expected [3, 3] / [4, 4] / [3], got {list(K.shape)} / {list(T_world_cam.shape)} / {list(voxel_origin.shape)}"
        )
    if target.dim() != 3:
        raise InputError(f"target: expected [X, Y, Z] labels, got {list(target.shape)}")
    H, W = depth_m.shape
    z = depth_m.double()
    valid = torch.isfinite(z) & (z > 0)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    uv = torch.stack([u, v], -1).view(1, H * W, 2)
    Kd, T = K.double()[None], T_world_cam.double()[None]
    z0 = torch.where(valid, z, torch.zeros_like(z)).view(1, H * W)
    surface = backproject(uv, z0, Kd, T).view(H, W, 3)  # world points at the sensor depth
    ray = backproject(uv, torch.ones_like(z0), Kd, T).view(H, W, 3) - T[0, :3, 3]  # world direction, camera z = 1
    ray_unit = ray / ray.norm(dim=-1, keepdim=True)
    origin = voxel_origin.double().view(1, 1, 3)
    dims = torch.tensor(target.shape)
    labels = target.long()
    out = torch.full((H, W), NO_LABEL, dtype=torch.long)
    for off in offsets_vox:
        p_world = surface + (off * voxel_size_m) * ray_unit
        idx = torch.floor((p_world - origin) / voxel_size_m).long()  # [H, W, 3]
        inside = valid & ((idx >= 0) & (idx < dims)).all(-1)
        idx = torch.where(inside[..., None], idx, torch.zeros_like(idx))
        lab = labels[idx[..., 0], idx[..., 1], idx[..., 2]]
        take = (out == NO_LABEL) & inside & (lab > 0) & (lab < N_CLASSES)
        out = torch.where(take, lab, out)
    if fill_px > 0:
        out = _majority(out, torch.ones_like(valid) if fill_missing_depth else valid, fill_px)
    return out


def recolour_labels(
    depth_m: Tensor,  # [H, W] or [1, H, W] metres, camera z
    K: Tensor,  # [3, 3] intrinsics of the H x W image
    T_world_cam: Tensor,  # [4, 4] camera optical frame -> world
    voxel_origin: Tensor,  # [3] world corner of voxel (0, 0, 0), metres
    target: Tensor,  # [X, Y, Z] int labels, x-major world-aligned grid
    config: ClassRecolourConfig | None = None,
) -> Tensor:
    """``[H, W]`` :func:`pixel_labels` with ``config``'s labelling options (``fill_px``,
    ``fill_missing_depth``): the labels :func:`class_recolour` is given under that config."""
    cfg = config or ClassRecolourConfig()
    return pixel_labels(depth_m, K, T_world_cam, voxel_origin, target, fill_px=cfg.fill_px, fill_missing_depth=cfg.fill_missing_depth)


def _majority(labels: Tensor, valid: Tensor, r: int) -> Tensor:
    """``labels`` ``[H, W]`` with each ``valid`` pixel that has none (:data:`NO_LABEL`) given the
    most frequent label in its ``(2r+1)^2`` window (ties: the lower class; none there: none)."""
    has = labels >= 0
    onehot = torch.zeros(N_CLASSES, *labels.shape)
    rows, cols = torch.nonzero(has, as_tuple=True)
    onehot[labels[rows, cols], rows, cols] = 1.0
    counts = torch.nn.functional.avg_pool2d(onehot[None], 2 * r + 1, stride=1, padding=r)[0]
    best = counts.argmax(0)  # the first maximum: the lower class on ties
    found = counts.amax(0) > 0
    return torch.where(has, labels, torch.where(valid & found, best, torch.full_like(labels, NO_LABEL)))


def class_recolour(
    image: Tensor,  # [3, H, W] RGB in [0, 1]
    labels: Tensor,  # [H, W] int class per pixel, NO_LABEL where none (pixel_labels)
    generator: torch.Generator | None = None,
    config: ClassRecolourConfig | None = None,
) -> Tensor:
    """Copy of ``image`` (float32, in ``[0, 1]``) with each drawn class's pixels recoloured; one
    draw of ``N_CLASSES x 9`` uniforms per image whatever the labels, so one image's content never
    shifts another's draws."""
    cfg = config or ClassRecolourConfig()
    if image.dim() != 3 or image.shape[0] != 3:
        raise InputError(f"image: expected [3, H, W], got {list(image.shape)}")
    if labels.shape != image.shape[1:]:
        raise InputError(f"labels: expected {list(image.shape[1:])}, got {list(labels.shape)}")
    draws = torch.rand(N_CLASSES, _DRAWS_PER_CLASS, generator=generator).double()
    x = image.float()
    out = x.clone()
    w = torch.tensor(LUMA_WEIGHTS, dtype=torch.float32).view(3, 1)
    for c in range(1, N_CLASSES):
        d = draws[c]
        if float(d[0]) >= cfg.p_class:
            continue
        mask = labels == c
        if not bool(mask.any()):
            continue
        px = x[:, mask]  # [3, n]
        perm = list(_ALL_PERMS[min(int(float(d[1]) * len(_ALL_PERMS)), len(_ALL_PERMS) - 1)])
        gains = torch.exp((2 * d[2:5] - 1) * cfg.gain_log).float().view(3, 1)
        blend = cfg.min_blend + float(d[5]) * (cfg.max_blend - cfg.min_blend)
        colour = d[6:9].float().view(3, 1)
        luma = (px * w).sum(0, keepdim=True)
        shade = ((luma + cfg.shade_offset) / (luma.mean() + cfg.shade_offset + 1e-3)).clamp(max=3.0)
        out[:, mask] = ((1 - blend) * px[perm] * gains + blend * colour * shade).clamp(0.0, 1.0)
    return out.contiguous()
