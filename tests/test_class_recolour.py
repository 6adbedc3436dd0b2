"""Class-region recolouring (issue 24): pixel labels from depth, pose and the voxel target against
brute-force references and an analytic scene; the recolouring's guarantees (only drawn classes
change, fixed draws, seeded, bounded) and that it breaks the link between a class and its colour."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
import torch

from tgsformer_core.classes import N_CLASSES
from tgsformer_core.data.class_recolour import NO_LABEL, ClassRecolourConfig, _majority, class_recolour, pixel_labels
from tgsformer_core.errors import InputError

VOX = 0.08


def _look_along_x(cam_xyz) -> torch.Tensor:
    """``T_world_cam`` of an optical frame (x right, y down, z forward) looking along world +x, z up."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: cam x, y, z in world
    T[:3, 3] = torch.tensor(cam_xyz, dtype=torch.float64)
    return T


def _reference_labels(depth, K, T, origin, target, offsets):
    """Per pixel, in numpy float64: the first offset whose voxel holds a class (1 .. N-1)."""
    H, W = depth.shape
    Kinv = np.linalg.inv(K.double().numpy())
    R, t = T.double().numpy()[:3, :3], T.double().numpy()[:3, 3]
    out = np.full((H, W), NO_LABEL, dtype=np.int64)
    for v in range(H):
        for u in range(W):
            z = float(depth[v, u])
            if not (math.isfinite(z) and z > 0):
                continue
            ray = Kinv @ np.array([u, v, 1.0])
            for off in offsets:
                p = R @ (ray * (z + off * VOX / np.linalg.norm(ray))) + t
                i = np.floor((p - origin.double().numpy()) / VOX).astype(int)
                if (i < 0).any() or (i >= np.array(target.shape)).any():
                    continue
                lab = int(target[i[0], i[1], i[2]])
                if 0 < lab < N_CLASSES:
                    out[v, u] = lab
                    break
    return out


def _reference_majority(labels, valid, r):
    H, W = labels.shape
    out = np.full((H, W), NO_LABEL, dtype=np.int64)
    for v in range(H):
        for u in range(W):
            if labels[v, u] >= 0:
                out[v, u] = labels[v, u]
                continue
            if not valid[v, u]:
                continue
            c = Counter(
                int(labels[j, i]) for j in range(max(0, v - r), min(H, v + r + 1)) for i in range(max(0, u - r), min(W, u + r + 1)) if labels[j, i] >= 0
            )
            if c:
                top = max(c.values())
                out[v, u] = min(k for k, n in c.items() if n == top)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pixel_labels_match_a_per_pixel_reference_on_random_scenes(seed):
    g = torch.Generator().manual_seed(seed)
    H, W = 12, 16
    K = torch.tensor([[14.0, 0.0, 7.5], [0.0, 14.0, 5.5], [0.0, 0.0, 1.0]])
    T = _look_along_x([0.2, 2.4, 1.3])
    a = 0.3 * (torch.rand(3, generator=g, dtype=torch.float64) - 0.5)  # a small random rotation on top
    Rx = torch.tensor([[1, 0, 0], [0, math.cos(a[0]), -math.sin(a[0])], [0, math.sin(a[0]), math.cos(a[0])]], dtype=torch.float64)
    Rz = torch.tensor([[math.cos(a[2]), -math.sin(a[2]), 0], [math.sin(a[2]), math.cos(a[2]), 0], [0, 0, 1]], dtype=torch.float64)
    T[:3, :3] = Rz @ Rx @ T[:3, :3]
    target = torch.randint(0, N_CLASSES, (60, 60, 36), generator=g)
    target[torch.rand(target.shape, generator=g) < 0.4] = 0
    target[torch.rand(target.shape, generator=g) < 0.1] = 255
    depth = 0.5 + 3.5 * torch.rand(H, W, generator=g)
    depth[0, :3] = 0.0
    depth[1, 0] = float("nan")
    origin = torch.tensor([0.0, 0.0, 0.0])
    offsets = (0.5, 1.5, -0.5)
    got = pixel_labels(depth, K, T.float(), origin, target, offsets_vox=offsets, fill_px=0)
    ref = _reference_labels(depth, K, T.float(), origin, target, offsets)
    assert got.dtype == torch.long and got.shape == (H, W)
    np.testing.assert_array_equal(got.numpy(), ref)
    assert (got[0, :3] == NO_LABEL).all() and got[1, 0] == NO_LABEL  # no depth: no label
    assert (got >= 0).float().mean() > 0.3  # the scene is dense enough that the comparison means something


@pytest.mark.parametrize("seed", [0, 1])
def test_majority_fill_matches_a_window_count_reference(seed):
    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(-1, 4, (9, 11), generator=g)  # few classes: ties happen
    valid = torch.rand(9, 11, generator=g) < 0.8
    for r in (1, 2):
        np.testing.assert_array_equal(_majority(labels, valid, r).numpy(), _reference_majority(labels.numpy(), valid.numpy(), r))


def _wall_and_box_frame():
    """A camera at x = 0.4 m looks along +x at a wall (class 3) filling the voxel column x = 40
    (3.20-3.28 m) and a box (class 5) at x = 20-23 in front of its middle. The depth of every
    pixel is known in closed form (optical axis along x: camera z = world x distance), with 1 cm
    of noise. Returns ``(depth [H, W], K, T_world_cam, origin, target, on_box [H, W] bool)``."""
    H, W = 24, 32
    K = torch.tensor([[20.0, 0.0, 15.5], [0.0, 20.0, 11.5], [0.0, 0.0, 1.0]])
    cam = [0.4, 2.4, 1.44]
    T = _look_along_x(cam)
    target = torch.zeros(60, 60, 36, dtype=torch.long)
    target[40] = 3
    target[20:24, 27:33, 15:21] = 5  # y 2.16-2.64 m, z 1.20-1.68 m
    origin = torch.zeros(3)
    g = torch.Generator().manual_seed(0)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    wall_z = 40 * VOX - cam[0]
    box_z = 20 * VOX - cam[0]
    # world y / z of the box face at camera z = box_z: y = cam_y - x_cam, z = cam_z - y_cam
    y_at_box = cam[1] - (u - K[0, 2]) / K[0, 0] * box_z
    z_at_box = cam[2] - (v - K[1, 2]) / K[1, 1] * box_z
    on_box = (y_at_box > 27 * VOX + 0.02) & (y_at_box < 33 * VOX - 0.02) & (z_at_box > 15 * VOX + 0.02) & (z_at_box < 21 * VOX - 0.02)
    depth = torch.where(on_box, torch.full_like(u, box_z), torch.full_like(u, wall_z)) + 0.01 * torch.randn(H, W, generator=g, dtype=torch.float64)
    return depth.float(), K, T.float(), origin, target, on_box


def test_pixel_labels_on_an_analytic_wall_with_a_box_in_front():
    """Every pixel of :func:`_wall_and_box_frame` gets the class of the surface it sees."""
    depth, K, T, origin, target, on_box = _wall_and_box_frame()
    H, W = depth.shape
    labels = pixel_labels(depth, K, T, origin, target)
    assert on_box.any() and (~on_box).any()
    assert (labels[on_box] == 5).all() and (labels[~on_box] == 3).all()
    # nothing labelled where the voxels are unknown or empty, nor without depth
    assert (pixel_labels(depth, K, T, origin, torch.full_like(target, 255)) == NO_LABEL).all()
    assert (pixel_labels(torch.zeros(H, W), K, T, origin, target) == NO_LABEL).all()
    assert (pixel_labels(depth[None], K, T, origin, target) == labels).all()  # [1, H, W] as the loaders give it


def test_pixel_labels_fill_an_outline_without_depth_only_when_asked():
    """The box's outline loses its depth (both sides of the edge, as a depth camera's do) and the
    wall has a wide hole: by default neither is labelled; with ``fill_missing_depth`` the outline
    takes its neighbours' classes and the hole only within ``fill_px`` of its rim."""
    depth, K, T, origin, target, on_box = _wall_and_box_frame()
    grown = torch.nn.functional.max_pool2d(on_box[None, None].float(), 3, stride=1, padding=1)[0, 0] > 0
    shrunk = -torch.nn.functional.max_pool2d(-on_box[None, None].float(), 3, stride=1, padding=1)[0, 0] > 0
    outline = grown & ~shrunk
    hole = torch.zeros_like(on_box)
    hole[0:9, 0:9] = True  # the wall's top-left corner
    holed = torch.where(outline | hole, torch.zeros_like(depth), depth)
    plain = pixel_labels(holed, K, T, origin, target)
    filled = pixel_labels(holed, K, T, origin, target, fill_missing_depth=True)
    assert outline.sum() > 20 and (plain[outline] == NO_LABEL).all() and (plain[hole] == NO_LABEL).all()
    assert (filled[outline] != NO_LABEL).all() and set(filled[outline].unique().tolist()) == {3, 5}
    assert (filled[~(outline | hole)] == plain[~(outline | hole)]).all()  # labelled pixels keep theirs
    assert (filled[0:7, 0:7] == NO_LABEL).all() and (filled[hole & ~(filled == NO_LABEL)] == 3).all()
    assert (filled[7:9, 0:9] == 3).all()  # within fill_px = 2 of the hole's rim: the wall
    assert torch.equal(filled, torch.from_numpy(_reference_majority(plain.numpy(), np.ones(tuple(on_box.shape), dtype=bool), 2)))


def test_pixel_labels_reject_wrong_shapes():
    K, T, o, tgt = torch.eye(3), torch.eye(4), torch.zeros(3), torch.zeros(4, 4, 4, dtype=torch.long)
    with pytest.raises(InputError, match="depth_m"):
        pixel_labels(torch.ones(2, 3, 4), K, T, o, tgt)
    with pytest.raises(InputError, match="K / T_world_cam"):
        pixel_labels(torch.ones(3, 4), torch.eye(4), T, o, tgt)
    with pytest.raises(InputError, match="target"):
        pixel_labels(torch.ones(3, 4), K, T, o, tgt[0])


def _two_class_image(H=20, W=24):
    g = torch.Generator().manual_seed(0)
    labels = torch.full((H, W), NO_LABEL, dtype=torch.long)
    labels[:, : W // 3] = 5
    labels[:, W // 3 : 2 * W // 3] = 9
    img = 0.2 + 0.6 * torch.rand(3, H, W, generator=g)
    return img, labels


def test_class_recolour_changes_only_the_drawn_classes_and_is_seeded():
    img, labels = _two_class_image()
    every = ClassRecolourConfig(p_class=1.0)
    out = class_recolour(img, labels, torch.Generator().manual_seed(3), every)
    again = class_recolour(img, labels, torch.Generator().manual_seed(3), every)
    assert torch.equal(out, again) and out.dtype == torch.float32 and out.shape == img.shape
    assert out.min() >= 0 and out.max() <= 1
    unlabelled = labels == NO_LABEL
    assert torch.equal(out[:, unlabelled], img[:, unlabelled])  # bit for bit
    for c in (5, 9):
        assert (out[:, labels == c] - img[:, labels == c]).abs().max() > 0.01
    assert torch.equal(class_recolour(img, labels, torch.Generator().manual_seed(3), ClassRecolourConfig(p_class=0.0)), img)
    assert any(not torch.equal(class_recolour(img, labels, torch.Generator().manual_seed(s), every), out) for s in range(4, 8))


def test_class_recolour_draws_the_same_count_whatever_the_labels():
    img, labels = _two_class_image()
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    class_recolour(img, labels, g1)
    class_recolour(img, torch.full_like(labels, NO_LABEL), g2)
    assert torch.equal(torch.rand(4, generator=g1), torch.rand(4, generator=g2))


def _tv_beside_bed() -> tuple[torch.Tensor, torch.Tensor]:
    """``([3, 16, 20] image, [16, 20] labels)``: a flat near-black 'TV' (class 9) on the left half,
    a flat pale 'bed' (class 6) on the right, in their palette colours."""
    H, W = 16, 20
    labels = torch.full((H, W), 9, dtype=torch.long)
    labels[:, W // 2 :] = 6
    img = torch.empty(3, H, W)
    img[:, labels == 9] = torch.tensor([0.06, 0.06, 0.07]).view(3, 1)
    img[:, labels == 6] = torch.tensor([0.85, 0.80, 0.70]).view(3, 1)
    return img, labels


def test_class_recolour_breaks_the_link_between_a_class_and_its_palette():
    """Two classes in fixed palette colours (a near-black 'TV', a pale 'bed'): over many draws, each
    class's mean colour spreads widely, and the TV is no longer always the darker of the two."""
    img, labels = _tv_beside_bed()
    means = {6: [], 9: []}
    tv_darker = 0
    for s in range(200):
        out = class_recolour(img, labels, torch.Generator().manual_seed(s), ClassRecolourConfig(p_class=1.0))
        m6, m9 = out[:, labels == 6].mean(1), out[:, labels == 9].mean(1)
        means[6].append(m6)
        means[9].append(m9)
        tv_darker += int(m9.mean() < m6.mean())
    for c in (6, 9):
        spread = torch.stack(means[c]).std(0)
        assert (spread > 0.05).all(), (c, spread)
    assert tv_darker < 200  # without the blend towards a colour, the near-black TV would stay darkest every time
    with pytest.raises(InputError, match="labels"):
        class_recolour(img, labels[:-1])
    with pytest.raises(InputError, match="image"):
        class_recolour(img[:2], labels)


def test_a_blend_floor_takes_the_palettes_brightness_order_away():
    """The near-black 'TV' beside the pale 'bed': with the default blend (0-0.8) the TV stays the
    darker of the two on nearly every draw (which is how a model can still tell a TV by its darkness);
    with the blend drawn from 0.8-1 the order is close to a coin toss."""
    img, labels = _tv_beside_bed()

    def tv_darker(cfg: ClassRecolourConfig) -> int:
        n = 0
        for s in range(400):
            out = class_recolour(img, labels, torch.Generator().manual_seed(s), cfg)
            n += int(out[:, labels == 9].mean() < out[:, labels == 6].mean())
        return n

    default, floor = tv_darker(ClassRecolourConfig(p_class=1.0)), tv_darker(ClassRecolourConfig(p_class=1.0, min_blend=0.8, max_blend=1.0))
    assert default > 360 and 160 < floor < 290, (default, floor)  # measured: 396 and 241 of 400
    full = class_recolour(img, labels, torch.Generator().manual_seed(0), ClassRecolourConfig(p_class=1.0, min_blend=1.0, max_blend=1.0))
    for c in (6, 9):  # blend 1: a flat region becomes one colour, the palette's gone
        px = full[:, labels == c]
        assert (px - px[:, :1]).abs().max() < 1e-6
    with pytest.raises(InputError, match="min_blend"):
        ClassRecolourConfig(min_blend=0.9, max_blend=0.8)


def test_the_shade_offset_flattens_a_dark_regions_noise_and_keeps_a_bright_ones_texture():
    """At blend 1 the region's texture survives only through its shading: without an offset a
    near-black region's noise (luma 0.02-0.08) keeps its relative contrast (35 %), as bright as any
    other colour now and so a speckle; with 0.1 it shrinks to about a third of that, while a bright
    region's texture (luma 0.5-0.9) keeps most of its contrast."""
    g = torch.Generator().manual_seed(5)
    H, W = 16, 20
    labels = torch.full((H, W), 9, dtype=torch.long)
    labels[:, W // 2 :] = 6
    img = torch.empty(3, H, W)
    n = int((labels == 9).sum())
    img[:, labels == 9] = (0.02 + 0.06 * torch.rand(n, generator=g)).expand(3, n)
    img[:, labels == 6] = (0.5 + 0.4 * torch.rand(n, generator=g)).expand(3, n)

    def rel_contrast(offset: float) -> dict[int, float]:
        cfg = ClassRecolourConfig(p_class=1.0, min_blend=1.0, max_blend=1.0, shade_offset=offset)
        out = class_recolour(img, labels, torch.Generator().manual_seed(0), cfg).mean(0)
        return {c: float(out[labels == c].std() / out[labels == c].mean()) for c in (6, 9)}

    plain, offset = rel_contrast(0.0), rel_contrast(0.1)
    source = {c: float(img[0, labels == c].std() / img[0, labels == c].mean()) for c in (6, 9)}
    assert plain[9] == pytest.approx(source[9], rel=0.05) and plain[6] == pytest.approx(source[6], rel=0.05)
    assert offset[9] < 0.45 * plain[9]  # measured: 0.34
    assert offset[6] > 0.8 * plain[6]
