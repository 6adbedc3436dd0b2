"""World v3 and the ``unseen_appearance`` split (issue 24): class cannot be read from colour, shapes
vary within a class, windows are thick, cameras and rooms span wider ranges; v2 is unchanged.

Every test draws rooms with fixed seeds through :func:`synthetic.scene_room_and_poses` (no rendering except
the one frame of the render test), so they are fast CPU tests."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tgsformer_core.data._appearance import SWAPPED_PALETTE, style_groups
from tgsformer_core.data._formats import VOXEL_SIZE_M
from tgsformer_core.data._scene import BED, CHAIR, FURNITURE, OBJECTS, SOFA, TABLE, TVS, WINDOW
from tgsformer_core.data._voxelize import voxelize_room
from tgsformer_core.data.synthetic import generate_dataset, scene_room_and_poses, world_config
from tgsformer_core.errors import InputError

OBJECT_CLASSES = (BED, SOFA, TABLE, CHAIR, TVS, FURNITURE, OBJECTS)
CHANCE = 1.0 / len(OBJECT_CLASSES)


def _rooms(world: str, split: str, n: int, seed: int = 0, frames: int = 2):
    """``n`` scenes as ``(room, poses, shape, rng)``."""
    cfg = world_config(world, frames_per_scene=frames)
    out = []
    for i in range(n):
        rng, room, poses, shape = scene_room_and_poses(split, i, seed, cfg)
        out.append((room, poses, shape, rng))
    return out


def _instance_colours(rooms) -> tuple[np.ndarray, np.ndarray]:
    """``[I, 3]`` colour (``color_a``) and ``[I]`` label of every object-class style group."""
    X, Y = [], []
    for room, *_ in rooms:
        for g in style_groups(room.boxes):
            label = int(room.boxes.label[g[0]])
            if label in OBJECT_CLASSES:
                X.append(room.boxes.color_a[g[0]])
                Y.append(label)
    return np.array(X), np.array(Y)


def _knn_balanced_accuracy(Xf, Yf, Xt, Yt, k: int = 5) -> float:
    """Mean per-class recall of a k-nearest-colour classifier fitted on ``(Xf, Yf)``."""
    d = ((Xt[:, None] - Xf[None]) ** 2).sum(-1)
    nn = np.argsort(d, axis=1)[:, :k]
    pred = np.array([np.bincount(Yf[r], minlength=12).argmax() for r in nn])
    return float(np.mean([np.mean(pred[Yt == c] == c) for c in OBJECT_CLASSES if (Yt == c).any()]))


def test_v2_world_fingerprint_is_unchanged():
    # values printed by the code before world v3 (commit 0ee517d, same call): v2 stays draw for draw
    room, poses, shape, _ = _rooms("v2", "val", 1)[0]
    assert shape == "two_rooms"
    assert len(room.boxes) == 67 and len(room.windows) == 0
    np.testing.assert_allclose(room.hi, [8.08, 4.56, 2.88], atol=1e-9)
    np.testing.assert_allclose(poses[0][:3, 3], [3.07429537, 2.14801894, 1.05085731], atol=1e-6)
    assert (room.boxes.specular == 0).all()


def test_colour_predicts_class_in_v2_but_not_in_v3():
    accs = {}
    for world in ("v2", "v3"):
        Xf, Yf = _instance_colours(_rooms(world, "train", 30))
        Xt, Yt = _instance_colours(_rooms(world, "val", 30))
        accs[world] = _knn_balanced_accuracy(Xf, Yf, Xt, Yt)
    # measured 0.56 (v2) and 0.16 (v3) with 40 + 40 rooms; chance 1/7 = 0.14
    assert accs["v2"] > 3 * CHANCE, accs
    assert accs["v3"] < CHANCE + 0.07, accs


def test_unseen_appearance_keeps_val_layouts_and_swaps_palettes():
    base = _rooms("v2", "val", 3, frames=4)
    swap = _rooms("unseen_appearance", "val", 3, frames=4)
    for (r0, p0, *_), (r1, p1, *_) in zip(base, swap):
        np.testing.assert_array_equal(r0.boxes.label, r1.boxes.label)
        np.testing.assert_array_equal(r0.boxes.center, r1.boxes.center)
        for a, b in zip(p0, p1):
            np.testing.assert_array_equal(a, b)
        dims = tuple(int(v) for v in np.round((r0.grid_hi - r0.grid_lo) / VOXEL_SIZE_M))
        np.testing.assert_array_equal(voxelize_room(r0, r0.grid_lo, VOXEL_SIZE_M, dims), voxelize_room(r1, r1.grid_lo, VOXEL_SIZE_M, dims))
        assert not np.allclose(r0.boxes.color_a, r1.boxes.color_a)
    assert all(SWAPPED_PALETTE[c] != c for c in SWAPPED_PALETTE) and set(SWAPPED_PALETTE) == set(OBJECT_CLASSES)
    # a colour classifier fitted on v2's training rooms falls to chance or below on the swapped colours
    Xf, Yf = _instance_colours(_rooms("v2", "train", 30))
    Xt, Yt = _instance_colours(_rooms("unseen_appearance", "val", 30))
    assert _knn_balanced_accuracy(Xf, Yf, Xt, Yt) < CHANCE + 0.03


def test_v2_independent_keeps_v2_layouts_and_cameras_and_draws_colour_apart_from_class(tmp_path):
    base = _rooms("v2", "train", 3, frames=4)
    indep = _rooms("v2_independent", "train", 3, frames=4)
    for (r0, p0, s0, g0), (r1, p1, s1, g1) in zip(base, indep):
        assert s0 == s1
        np.testing.assert_array_equal(r0.boxes.label, r1.boxes.label)
        np.testing.assert_array_equal(r0.boxes.center, r1.boxes.center)
        for a, b in zip(p0, p1):
            np.testing.assert_array_equal(a, b)
        assert g0.random() == g1.random()  # the scene's own stream is where v2 leaves it: the renders draw alike
        dims = tuple(int(v) for v in np.round((r0.grid_hi - r0.grid_lo) / VOXEL_SIZE_M))
        np.testing.assert_array_equal(voxelize_room(r0, r0.grid_lo, VOXEL_SIZE_M, dims), voxelize_room(r1, r1.grid_lo, VOXEL_SIZE_M, dims))
        assert not np.allclose(r0.boxes.color_a, r1.boxes.color_a)
    # colour no longer tells the class: measured 0.18 with 30 + 30 rooms (v2 0.55, v3 0.16, chance 0.14)
    Xf, Yf = _instance_colours(_rooms("v2_independent", "train", 30))
    Xt, Yt = _instance_colours(_rooms("v2_independent", "val", 30))
    assert _knn_balanced_accuracy(Xf, Yf, Xt, Yt) < CHANCE + 0.1
    # its own stream: not unseen_appearance's, which no training world may draw from
    swap = _rooms("unseen_appearance", "val", 3)
    for (r0, *_), (r1, *_) in zip(_rooms("v2_independent", "val", 3), swap):
        assert not np.allclose(r0.boxes.color_a, r1.boxes.color_a)
    generate_dataset(tmp_path, 1, 0, frames_per_scene=1, image_hw=(48, 64), config=world_config("v2_independent"), workers=1, progress=False)
    assert len(list((tmp_path / "occscannet" / "gathered_data").glob("*/*.pkl"))) == 1


def test_unseen_appearance_is_never_a_training_split(tmp_path):
    with pytest.raises(InputError, match="never used in training"):
        generate_dataset(tmp_path, 1, 1, frames_per_scene=1, config=world_config("unseen_appearance"), progress=False)


@pytest.mark.parametrize(
    ("world", "appearance", "message"),
    [("v2", "plaid", "v2 takes one of 'class', 'independent', 'swapped', got 'plaid'"), ("v3", "class", "v3 takes 'independent', got 'class'")],
)
def test_an_appearance_rule_the_geometry_cannot_take_is_refused(world, appearance, message):
    cfg = dataclasses.replace(world_config(world, frames_per_scene=1), appearance=appearance)
    with pytest.raises(InputError, match=message):
        scene_room_and_poses("val", 0, 0, cfg)


def _shape_stats(rooms) -> dict[str, dict[int, int]]:
    legs, round_, n_parts = dict.fromkeys((BED, SOFA, TABLE), 0), dict.fromkeys((BED, SOFA, TABLE), 0), {c: set() for c in (BED, SOFA, TABLE, CHAIR)}
    for room, *_ in rooms:
        b = room.boxes
        for g in style_groups(b):
            label = int(b.label[g[0]])
            if label not in n_parts:
                continue
            n_parts[label].add(len(g))
            if label in legs:
                bottom = b.center[g, 2] - b.half[g, 2]
                thin = (np.minimum(b.half[g, 0], b.half[g, 1]) < 0.045) & (bottom < 0.01) & (b.half[g, 2] > 0.04)
                legs[label] += int(thin.sum() >= 3)
                yaws = np.round(np.mod(b.yaw[g] - b.yaw[g[0]], np.pi / 2), 3)
                round_[label] += int(len(np.unique(yaws)) > 1)
    return {"legs": legs, "round": round_, "n_parts": {c: len(v) for c, v in n_parts.items()}}


def test_v3_shapes_vary_within_classes():
    v2, v3 = _shape_stats(_rooms("v2", "train", 30)), _shape_stats(_rooms("v3", "train", 30))
    # v2: beds and sofas never stand on legs, tables are never round, one or two part counts per class
    assert v2["legs"][BED] == v2["legs"][SOFA] == 0 and v2["round"][TABLE] == 0
    assert v3["legs"][BED] > 0 and v3["legs"][SOFA] > 0 and v3["round"][TABLE] > 0
    for c in (BED, SOFA, TABLE, CHAIR):
        assert v3["n_parts"][c] >= 4 and v3["n_parts"][c] > v2["n_parts"][c], (c, v2, v3)
    # free-standing furniture at any yaw: many tables far from a right angle
    yaw_off = [
        abs((y + np.pi / 4) % (np.pi / 2) - np.pi / 4)
        for room, *_ in _rooms("v3", "train", 15)
        for y, lab in zip(room.boxes.yaw, room.boxes.label)
        if lab == TABLE
    ]
    assert np.mean(np.array(yaw_off) > 0.3) > 0.2


def _window_thickness(rooms) -> list[int]:
    """Voxels along the wall normal spanned by each window's WINDOW voxels (pane plus frame)."""
    out = []
    for room, *_ in rooms:
        if not room.windows:
            continue
        dims = tuple(int(v) for v in np.round((room.grid_hi - room.grid_lo) / VOXEL_SIZE_M))
        idx = np.argwhere(voxelize_room(room, room.grid_lo, VOXEL_SIZE_M, dims) == WINDOW)
        cen = room.grid_lo + VOXEL_SIZE_M * (idx + 0.5)
        for w in room.windows:
            ax = 0 if w.wall in (0, 1) else 1
            wall_at = {0: room.lo[0], 1: room.hi[0], 2: room.lo[1], 3: room.hi[1]}[w.wall]
            m = (cen[:, 1 - ax] > w.a0 + 0.1) & (cen[:, 1 - ax] < w.a1 - 0.1) & (np.abs(cen[:, 2] - w.z0) < 0.5) & (np.abs(cen[:, ax] - wall_at) < 0.5)
            out.append(len(np.unique(idx[m, ax])))
    return out


def test_v3_windows_are_thicker_than_one_voxel():
    assert set(_window_thickness(_rooms("v2", "train", 6))) == {1}
    t3 = _window_thickness(_rooms("v3", "train", 6))
    assert t3 and min(t3) >= 2


def test_v3_cameras_and_rooms_span_wider_ranges():
    def ranges(world):
        h, pitch, roll, ceil = [], [], [], []
        for room, poses, *_ in _rooms(world, "train", 30, frames=30):
            ceil.append(room.hi[2])
            for T in poses:
                h.append(T[2, 3])
                pitch.append(np.arcsin(-T[2, 2]))  # optical axis below the horizon: > 0
                roll.append(abs(np.arcsin(T[2, 0])))  # image x axis out of the horizontal plane
        return np.array(h), np.array(pitch), np.array(roll), np.array(ceil)

    h2, p2, r2, c2 = ranges("v2")
    h3, p3, r3, c3 = ranges("v3")
    assert r2.max() <= 0.021 and r3.max() > 0.12
    assert p3.max() > p2.max() + 0.1 and p3.min() < p2.min() - 0.1
    assert h3.max() > 1.8 > h2.max() and h3.min() >= 0.75  # the unseen split's 0.35-0.75 m band stays unseen
    assert c3.max() > 3.0 > c2.max() and c3.min() < 2.3 <= c2.min()
    cfg = world_config("v3")
    assert not {"U", "corridor"} & set(cfg.room_shapes)


def test_v3_is_deterministic_and_renders(tmp_path):
    from tgsformer_core.data._camera import default_intrinsics
    from tgsformer_core.data._render import render_frame

    a, b = _rooms("v3", "val", 2, frames=3), _rooms("v3", "val", 2, frames=3)
    for (ra, pa, *_), (rb, pb, *_) in zip(a, b):
        np.testing.assert_array_equal(ra.boxes.color_a, rb.boxes.color_a)
        np.testing.assert_array_equal(ra.boxes.center, rb.boxes.center)
        np.testing.assert_array_equal(pa[0], pb[0])
    room, poses, _, rng = a[0]
    assert (room.boxes.specular > 0).any()
    K = default_intrinsics((60, 80), 577.87)
    r = render_frame(room, poses[0], K, (60, 80), rng)
    assert r.rgb.shape == (60, 80, 3) and r.rgb.dtype == np.uint8 and r.depth_m.shape == (60, 80)
    # a generated v3 dataset writes the same formats (one tiny scene)
    generate_dataset(tmp_path, 1, 0, frames_per_scene=2, image_hw=(48, 64), workers=1, config=world_config("v3"), progress=False)
    assert (tmp_path / "synthetic_config.json").exists()
