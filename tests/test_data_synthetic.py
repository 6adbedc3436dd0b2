"""Synthetic benchmark: on-disk format, determinism, split disjointness, and fast paths vs references."""

from __future__ import annotations

import itertools
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from tgsformer_core.data import synthetic
from tgsformer_core.data._camera import default_intrinsics, fov_mask, grid_fov_mask, look_rotation, pose_matrix
from tgsformer_core.data._formats import downsample_labels, target_to_xyz
from tgsformer_core.data._render import cast, render_frame
from tgsformer_core.data._scene import PAINT_PRIORITY, WINDOW, build_room
from tgsformer_core.data._trajectory import camera_trajectory
from tgsformer_core.data._voxelize import voxelize_room
from tgsformer_core.data.synthetic import SyntheticConfig, generate_dataset, generate_scene, scene_rng

HW = (60, 80)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic")
    generate_dataset(out, 2, 1, frames_per_scene=4, image_hw=HW, seed=3, workers=1, config=SyntheticConfig(write_labels=True), progress=False)
    return out


def _load(p: Path) -> dict:
    with p.open("rb") as f:
        return pickle.load(f)


def test_occscannet_layout_keys_and_dtypes(dataset_dir):
    occ = dataset_dir / "occscannet"
    lines = (occ / "train_subscenes.txt").read_text().split()
    assert lines == [f"gathered_data/scene000{s}_00/{f:05d}.pkl" for s in (0, 1) for f in (0, 10, 20, 30)]
    assert (occ / "val_subscenes.txt").read_text().split()[0] == "gathered_data/scene9000_00/00000.pkl"
    assert set((occ / "train_final.txt").read_text().split()) <= set(lines)
    assert (occ / "test_final.txt").is_file()
    d = _load(occ / lines[1])
    assert set(d) == {"img", "depth_gt", "cam_pose", "intrinsic", "voxel_origin", "target_1_4", "target_1_16"}
    assert d["cam_pose"].shape == (4, 4) and d["cam_pose"].dtype == np.float64
    assert d["intrinsic"].shape == (4, 4) and np.allclose(d["intrinsic"][3], [0, 0, 0, 1])
    assert d["intrinsic"][0, 0] == pytest.approx(577.87 * HW[1] / 640, rel=0.011)
    assert d["voxel_origin"].shape == (3,)
    assert d["target_1_4"].shape == (60, 60, 36) and d["target_1_4"].dtype == np.uint8
    assert d["target_1_16"].shape == (15, 15, 9) and d["target_1_16"].dtype == np.uint8
    # the coarse target is the SSC-rule downsampling of the fine one, in the same stored order
    fine = target_to_xyz(d["target_1_4"])
    assert np.array_equal(target_to_xyz(d["target_1_16"]), downsample_labels(fine))
    rgb = np.asarray(Image.open(occ / d["img"]))
    depth = np.asarray(Image.open(occ / d["depth_gt"]))
    assert rgb.shape == (*HW, 3) and rgb.dtype == np.uint8
    assert depth.shape == HW and depth.dtype == np.uint16
    assert 0 < (depth > 0).mean() < 1 and depth.max() <= 8000
    # the floor is layer 0 of the local box (walls stand on it at the room's edges)
    assert d["voxel_origin"][2] == pytest.approx(-0.08)
    assert set(np.unique(fine[:, :, 0]).tolist()) <= {2, 3, 255} and (fine[:, :, 0] == 2).any()
    assert not (fine[:, :, 1:] == 2).any()


def test_embodied_layout_keys(dataset_dir):
    emb = dataset_dir / "scene_occ"
    assert (emb / "train_online.txt").read_text().split() == ["scene0000_00", "scene0001_00"]
    assert (emb / "test_online.txt").read_text().split() == ["scene9000_00"]
    g = _load(emb / "global_occ_package" / "scene0001_00.pkl")
    assert set(g) == {"scene_dim", "global_labels", "global_pts", "global_mask", "valid_img_paths"}
    X, Y, Z = (int(v) for v in g["scene_dim"])
    assert g["global_labels"].shape == (X, Y, Z) and g["global_labels"].dtype == np.uint8
    assert g["global_pts"].shape == (X, Y, Z, 3) and g["global_pts"].dtype == np.float32
    assert np.allclose(g["global_pts"][1, 0, 0] - g["global_pts"][0, 0, 0], [0.08, 0, 0], atol=1e-5)
    assert g["global_mask"].dtype == bool and g["global_mask"].shape == (X, Y, Z)
    assert [p.split("/")[-1] for p in g["valid_img_paths"]] == ["00000.jpg", "00010.jpg", "00020.jpg", "00030.jpg"]
    union = np.zeros((X, Y, Z), dtype=bool)
    for f in ("00000", "00010", "00020", "00030"):
        s = _load(emb / "streme_occ_new_package" / "train" / f"scene0001_00_{f}_new.pkl")
        assert set(s) == {"local_label", "mask_in_global"}
        assert s["local_label"].shape == (60, 60, 36) and s["mask_in_global"].shape == (X, Y, Z)
        union |= s["mask_in_global"]
        # our local box is snapped to the global lattice, so local_label == target_1_4
        t = _load(dataset_dir / "occscannet" / "gathered_data" / "scene0001_00" / f"{f}.pkl")["target_1_4"]
        assert np.array_equal(s["local_label"], t)
    assert np.array_equal(union, g["global_mask"]) and union.any()
    assert (emb / "streme_occ_new_package" / "test" / "scene9000_00_00000_new.pkl").is_file()


def test_window_panes_return_no_depth():
    room = build_room(scene_rng(0, "train", 2))
    w = room.windows[0]  # every room has >= 1 window
    centre = (room.lo + room.hi) / 2
    a, zc = (w.a0 + w.a1) / 2, (w.z0 + w.z1) / 2
    target = {0: (room.lo[0], a), 1: (room.hi[0], a), 2: (a, room.lo[1]), 3: (a, room.hi[1])}[w.wall]
    yaw = np.arctan2(target[1] - centre[1], target[0] - centre[0])
    T = pose_matrix(look_rotation(yaw, 0.0), np.array([centre[0], centre[1], zc]))
    r = render_frame(room, T, default_intrinsics((48, 64)), (48, 64), np.random.default_rng(0))
    win = r.label == WINDOW
    assert win.sum() > 20
    assert (r.depth_m[win] == 0).all()
    assert (r.depth_m[~win] > 0).mean() > 0.8


def test_deterministic_by_seed(tmp_path):
    cfg = SyntheticConfig(frames_per_scene=2, image_hw=(30, 40))
    for name in ("a", "b"):
        generate_scene(tmp_path / name, "train", 5, seed=11, cfg=cfg)
    generate_scene(tmp_path / "c", "train", 5, seed=12, cfg=cfg)
    rels = ["occscannet/gathered_data/scene0005_00/00010.pkl", "occscannet/posed_images/scene0005_00/00010.jpg",
            "occscannet/posed_images/scene0005_00/00010.png", "scene_occ/global_occ_package/scene0005_00.pkl"]  # fmt: skip
    for rel in rels:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    assert (tmp_path / "a" / rels[0]).read_bytes() != (tmp_path / "c" / rels[0]).read_bytes()


def test_train_and_val_streams_are_disjoint():
    assert synthetic.scene_name("train", 0) != synthetic.scene_name("val", 0)
    train = [scene_rng(0, "train", i).random(4) for i in range(20)]
    val = [scene_rng(0, "val", i).random(4) for i in range(20)]
    for a, b in itertools.product(train, val):
        assert not np.allclose(a, b)
    ra, rb = build_room(scene_rng(0, "train", 0)), build_room(scene_rng(0, "val", 0))
    assert not (np.allclose(ra.hi - ra.lo, rb.hi - rb.lo) and len(ra.boxes) == len(rb.boxes))


def test_rooms_exercise_every_class():
    seen = set()
    for i in range(25):
        r = build_room(scene_rng(1, "train", i))
        seen |= set(r.boxes.label.tolist()) | set(r.shell.label.tolist())
    assert seen == set(range(1, 12))


def _downsample_reference(labels: np.ndarray, f: int) -> np.ndarray:
    out = np.zeros(tuple(s // f for s in labels.shape), dtype=np.uint8)
    for x, y, z in itertools.product(*(range(s) for s in out.shape)):
        b = labels[x * f : (x + 1) * f, y * f : (y + 1) * f, z * f : (z + 1) * f].reshape(-1).astype(int)
        n0, n255 = int((b == 0).sum()), int((b == 255).sum())
        if n0 + n255 > 0.95 * f**3:
            out[x, y, z] = 0 if n0 > n255 else 255
        else:
            out[x, y, z] = np.argmax(np.bincount(b[(b > 0) & (b < 255)]))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_downsample_matches_loop_reference(seed):
    rng = np.random.default_rng(seed)
    lab = rng.choice(np.array([0, 0, 0, 255, 255, 1, 3, 5, 11], dtype=np.uint8), size=(8, 12, 16))
    lab[:4, :4, :4] = 0  # an all-empty block
    lab[4:8, :4, :4] = 255  # an all-unknown block
    lab[:4, 4:8, :4] = 0
    lab[0, 4, 0] = 7  # 63 empty + 1 occupied: > 95 % free -> empty
    assert np.array_equal(downsample_labels(lab, 4), _downsample_reference(lab, 4))


def test_grid_fov_mask_matches_projection():
    rng = np.random.default_rng(0)
    K = default_intrinsics((48, 64))
    dims = (20, 18, 9)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1)
    for _ in range(4):
        T = pose_matrix(look_rotation(rng.uniform(-3, 3), rng.uniform(0, 0.5), rng.normal(0, 0.05)), rng.normal(size=3))
        origin = T[:3, 3] + rng.normal(size=3) - 0.8
        ref = fov_mask(torch.from_numpy(origin + 0.08 * (idx + 0.5)), torch.from_numpy(K), torch.from_numpy(T), (48, 64)).numpy()
        assert np.array_equal(grid_fov_mask(origin, 0.08, dims, K, T, (48, 64)), ref)


def _voxelize_reference(room, origin, voxel, dims) -> np.ndarray:
    """Every voxel centre tested against every box (no bounding-box windowing)."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1)
    c = origin + voxel * (idx + 0.5)
    out = np.full(dims, 255, dtype=np.uint8)
    inside_room = ((c > room.lo) & (c < room.hi)).all(-1)
    out[inside_room] = 0
    sets = [room.shell, room.boxes]
    boxes = [(s, b) for s in sets for b in range(len(s))]
    boxes.sort(key=lambda sb: PAINT_PRIORITY[int(sb[0].label[sb[1]])])  # stable, like the fast path
    for s, b in boxes:
        he = np.maximum(s.half[b], voxel / 2)
        p = c - s.center[b]
        cy, sy = np.cos(s.yaw[b]), np.sin(s.yaw[b])
        q = np.stack([cy * p[..., 0] + sy * p[..., 1], -sy * p[..., 0] + cy * p[..., 1], p[..., 2]], -1)
        out[(np.abs(q) <= he + 1e-6).all(-1)] = s.label[b]
    return out


@pytest.mark.parametrize("seed", [0, 4])
def test_voxelize_matches_brute_force(seed):
    room = build_room(scene_rng(seed, "train", 0))
    origin = room.grid_lo + np.array([0.8, 0.4, 0.0])  # a grid not covering the whole room
    dims = (40, 50, 36)
    assert np.array_equal(voxelize_room(room, origin, 0.08, dims), _voxelize_reference(room, origin, 0.08, dims))


def _cast_reference(room, T, K, hw):
    """Per-pixel first hit over the shell and *all* boxes (no rectangles, no z-buffer order)."""
    H, W = hw
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], -1) @ T[:3, :3].T
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where(d > 0, (room.hi - o) / d, (room.lo - o) / d)
    best = np.nanmin(np.where(ts > 0, ts, np.inf), axis=-1)
    shell_t = best.copy()
    bid = np.full((H, W), -1)
    bx = room.boxes
    t_all = np.full((len(bx), H, W), np.inf)
    for b in range(len(bx)):
        c, s = np.cos(bx.yaw[b]), np.sin(bx.yaw[b])
        Rl = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        ol = Rl @ (o - bx.center[b])
        dl = d @ Rl.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-bx.half[b] - ol) / dl
            t2 = (bx.half[b] - ol) / dl
        tn = np.nanmax(np.minimum(t1, t2), -1)
        tf = np.nanmin(np.maximum(t1, t2), -1)
        ok = (tn <= tf) & (tn > 0.05)
        t_all[b][ok] = tn[ok]
        hit = ok & (tn < best)
        best[hit] = tn[hit]
        bid[hit] = b
    return best, bid, t_all, shell_t


def test_ray_casting_matches_brute_force():
    room = build_room(scene_rng(2, "train", 3))
    rng = np.random.default_rng(0)
    hw = (30, 40)
    K = default_intrinsics(hw)
    n_box_pixels = 0
    for T in camera_trajectory(room, 6, rng):
        t, box_id, *_ = cast(room, T, K, hw)
        t_ref, id_ref, t_all, shell_t = _cast_reference(room, T, K, hw)
        np.testing.assert_allclose(t, t_ref, rtol=1e-4, atol=1e-4)  # float32 fast path vs float64
        # where the winning box differs it must be a tie (coplanar faces): same hit distance
        for v, u in zip(*np.nonzero(box_id != id_ref)):
            t_fast = shell_t[v, u] if box_id[v, u] < 0 else t_all[box_id[v, u], v, u]
            assert abs(t_fast - t_ref[v, u]) < 1e-4 * max(1.0, t_ref[v, u])
        assert (box_id == id_ref).mean() > 0.95
        n_box_pixels += int((id_ref >= 0).sum())
    assert n_box_pixels > 0


def test_render_outputs_and_depth_artifacts():
    room = build_room(scene_rng(0, "train", 1))
    rng = np.random.default_rng(1)
    hw = (48, 64)
    K = default_intrinsics(hw)
    T = camera_trajectory(room, 3, rng)[1]
    r = render_frame(room, T, K, hw, rng)
    assert r.rgb.shape == (*hw, 3) and r.rgb.dtype == np.uint8 and r.rgb.std() > 5
    valid = r.depth_m > 0
    assert 0.5 < valid.mean() < 1.0
    assert np.allclose(r.depth_m * 1000, np.round(r.depth_m * 1000), atol=1e-3)  # millimetres
    err = np.abs(r.depth_m[valid] - r.depth_clean_m[valid])
    from tgsformer_core.data._render import DepthModel

    bound = 6 * DepthModel().noise_std_m(r.depth_clean_m[valid]) + 0.0006  # noise + mm rounding
    assert np.median(err) < 0.02 and (err <= bound).all()
    assert set(np.unique(r.label)) <= set(range(1, 12))


def test_trajectory_stays_inside_and_off_furniture():
    for i in range(6):
        room = build_room(scene_rng(5, "train", i))
        poses = camera_trajectory(room, 30, np.random.default_rng(i))
        fp = room.footprints()
        xyz = np.array([T[:3, 3] for T in poses])
        assert ((xyz[:, :2] > room.lo[:2] + 0.1) & (xyz[:, :2] < room.hi[:2] - 0.1)).all()
        assert ((xyz[:, 2] > 1.1) & (xyz[:, 2] < 1.7)).all()
        inside = (xyz[:, None, 0] > fp[None, :, 0]) & (xyz[:, None, 0] < fp[None, :, 2]) & (xyz[:, None, 1] > fp[None, :, 1]) & (xyz[:, None, 1] < fp[None, :, 3])
        assert not inside.any()
        assert np.linalg.norm(np.diff(xyz, axis=0), axis=1).max() < 0.5  # smooth
        for T in poses:
            R = T[:3, :3]
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
            assert np.linalg.det(R) == pytest.approx(1.0)
            assert R[2, 1] < 0 and R[2, 2] < 0  # image y points down-ish, looks slightly down


def test_cli_main_writes_dataset(tmp_path):
    rc = synthetic.main(["--out", str(tmp_path), "--train", "1", "--val", "1", "--frames", "2", "--height", "24",
                         "--width", "32", "--workers", "1", "--no-progress"])  # fmt: skip
    assert rc == 0
    assert (tmp_path / "synthetic_config.json").is_file()
    assert len((tmp_path / "occscannet" / "train_subscenes.txt").read_text().split()) == 2


def test_generate_dataset_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="frames_per_scene"):
        generate_dataset(tmp_path, 1, 0, frames_per_scene=0, progress=False)
    with pytest.raises(ValueError, match="n_train_scenes"):
        generate_dataset(tmp_path, -1, 0, progress=False)


# ----------------------------------------------------------------------------- the richer world


def test_every_room_shape_is_walled_voided_and_walkable():
    from tgsformer_core.data._scene import ROOM_SHAPES, WALL

    for k, shape in enumerate(ROOM_SHAPES):
        room = build_room(scene_rng(11, "train", k), shape=shape)
        assert room.shape == shape
        dims = tuple(int(v) for v in np.round((room.grid_hi - room.grid_lo) / 0.08))
        lab = voxelize_room(room, room.grid_lo, 0.08, dims)
        if shape in ("L", "U"):
            assert len(room.voids) == 1
            x0, y0, x1, y1 = room.voids[0]
            cx = room.grid_lo[0] + 0.08 * (np.arange(dims[0]) + 0.5)
            cy = room.grid_lo[1] + 0.08 * (np.arange(dims[1]) + 0.5)
            ix = (cx > x0 + 0.1) & (cx < x1 - 0.1)
            iy = (cy > y0 + 0.1) & (cy < y1 - 0.1)
            inside = lab[np.ix_(ix, iy, np.arange(dims[2]))]
            assert (inside == 255).all()  # unknown behind the walls, not empty
            assert (lab == WALL).sum() > 0
        else:
            assert room.voids == []
        if shape == "two_rooms":  # a partition wall with a door: wall boxes of room height
            walls = [b for b in range(len(room.boxes)) if room.boxes.label[b] == WALL]
            assert len(walls) >= 2
        poses = camera_trajectory(room, 12, np.random.default_rng(k), (0.9, 1.7), ("down", "level", "up"))
        xy = np.array([T[:2, 3] for T in poses])
        for x0, y0, x1, y1 in room.voids:
            assert not ((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)).any()
        if shape == "corridor":
            assert min(room.hi[0] - room.lo[0], room.hi[1] - room.lo[1]) <= 2.4 + 1e-6


def test_pitch_modes_look_up_and_level_and_see_the_ceiling():
    from tgsformer_core.data._scene import CEILING

    hw = (24, 32)
    K = default_intrinsics(hw)
    seen = {}
    for mode in ("down", "level", "up"):
        ceiling_frames, forward_z = 0, []
        for i in range(3):
            room = build_room(scene_rng(21, "train", i))
            poses = camera_trajectory(room, 6, np.random.default_rng(i), (1.2, 1.6), (mode,))
            for T in poses:
                forward_z.append(T[2, 2])  # world z of the optical axis: > 0 looking up
                t, box_id, normal, point, label, *_ = cast(room, T, K, hw)
                ceiling_frames += bool((label == CEILING).any())
        seen[mode] = (ceiling_frames, float(np.mean(forward_z)))
    assert seen["down"][1] < -0.1 and abs(seen["level"][1]) < 0.2 and seen["up"][1] > 0.1, seen
    assert seen["up"][0] == 18 and seen["up"][0] > seen["down"][0], seen  # looking up sees the ceiling


def test_worlds_unseen_split_uses_settings_never_used_in_training():
    from tgsformer_core.data.synthetic import world_config

    tr, un = world_config("train"), world_config("unseen")
    assert not set(tr.room_shapes) & set(un.room_shapes)
    assert un.camera_height_m[1] < tr.camera_height_m[0]  # a disjoint, lower height band
    with pytest.raises(ValueError, match="world"):
        world_config("nowhere")


def test_depth_noise_std_grows_with_z_squared():
    from tgsformer_core.data._render import DepthModel, _depth_artifacts

    model = DepthModel(speckle_prob=0.0, edge_drop_prob=0.0, ir_shadow=False)
    hw = (100, 100)
    D = np.zeros((*hw, 3), np.float32)
    D[..., 2] = 1.0
    normal = np.zeros((*hw, 3), np.float32)
    normal[..., 2] = -1.0  # a wall facing the camera
    label = np.full(hw, 3, np.uint8)
    stds = []
    for z in (1.0, 2.0, 4.0):
        t = np.full(hw, z, np.float32)
        out = _depth_artifacts(t, normal, D, label, model, np.random.default_rng(0))
        assert (out > 0).all()
        stds.append(float((out - z).std()))
        assert stds[-1] == pytest.approx(float(model.noise_std_m(z)), rel=0.1)
    # quadratic: doubling the distance multiplies the std by ~4 (the base term aside)
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.25) and stds[2] / stds[1] == pytest.approx(4.0, rel=0.15)
    assert float(model.noise_std_m(2.0)) == pytest.approx(0.001 + 0.08 * 4 / (380 * 0.05))


def test_ir_shadow_is_a_band_left_of_foreground_objects():
    from tgsformer_core.data._render import ir_shadow_mask

    z = np.full((4, 80), 3.0, np.float32)
    z[:, 40:60] = 1.0  # a near object in front of a far wall
    fx, b = 200.0, 0.05
    m = ir_shadow_mask(z, fx, b)
    width = fx * b * (1 / 1.0 - 1 / 3.0)  # disparity difference in pixels: 6.67
    cols = np.nonzero(m[0])[0]
    assert cols.min() == 40 - int(np.floor(width)) and cols.max() == 39  # left of the object only
    assert not m[:, 40:].any()
    assert not ir_shadow_mask(np.full((4, 80), 2.0, np.float32), fx, b).any()  # flat: no shadow
