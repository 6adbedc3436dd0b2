"""Synthetic indoor benchmark written in the exact on-disk formats of Occ-ScanNet and EmbodiedOcc-ScanNet.

Each scene is a procedural furnished room (:mod:`._scene`: floor, ceiling, walls with windows,
beds, sofas, tables, desks with monitors, chairs, office chairs, stools, TVs, cabinets/shelves,
kitchen counters with wall cupboards, lamps, plants, pictures, pendants, clutter; floor plans
from :data:`._scene.ROOM_SHAPES` (rectangle, L, U, corridor, open plan, two rooms and a door),
colours, procedural textures, 1-3 lights, white balance) seen along a smooth ~30-frame camera
path (:mod:`._trajectory`) whose height band and pitch modes (down, level, up) are part of the
config. Frames are ray cast (:mod:`._render`) and the ground truth is voxelised
from the same boxes (:mod:`._voxelize`), so labels, depth and images agree exactly.

Layout under ``out_dir`` (the folders EmbodiedOcc calls ``data/occscannet`` and ``data/scene_occ``)::

    occscannet/posed_images/<scene>/<NNNNN>.jpg, <NNNNN>.png (16-bit mm)
    occscannet/gathered_data/<scene>/<NNNNN>.pkl
    occscannet/{train,val}_subscenes.txt          every frame (ISO's list names)
    occscannet/{train,test}_final.txt             frames with >= 1 occupied voxel (EmbodiedOcc's)
    occscannet/synthetic_labels/<scene>/<NNNNN>.png   per-pixel labels (only with write_labels)
    scene_occ/global_occ_package/<scene>.pkl
    scene_occ/streme_occ_new_package/{train,test}/<scene>_<NNNNN>_new.pkl
    scene_occ/{train,test}_online.txt
    synthetic_config.json                         the generation config, seed, counts, seconds

Choices where the real format leaves freedom (documented, all checked by the tests):

* Images are rendered and written at ``image_hw`` (default 240 x 320, half the 640 x 480 the
  models use; the loaders resize). ``intrinsic`` is 4 x 4 for that size, ``fx = fy = 577.87 *
  W / 640`` (ScanNet's colour focal at 640 px) with a +-1 % per-scene jitter.
* ``cam_pose`` is ``T_world_cam`` in the OpenCV optical frame, float64; world z is up, the floor
  is ``z = 0``.
* The local 60 x 60 x 36 box (4.8 x 4.8 x 2.88 m, world-aligned) is centred 2.4 m ahead of the
  camera along its optical axis projected on the floor plane, its bottom one voxel below the floor
  surface (so the floor is layer 0), and its origin snapped to the scene's global 0.08 m lattice.
  Hence ``local_label`` (sampled from the global volume) equals ``target_1_4`` here.
* ``target_1_4`` / ``target_1_16`` / ``local_label`` are stored ``[y, x, z]`` (see
  :mod:`._formats` for why that is the real files' order); global volumes are ``[x, y, z]``
  like ``global_pts``. ``target_1_16`` is ``target_1_4`` downsampled 4x with the SSC block rule.
* ``mask_in_global`` marks the global voxels of this frame's local box whose centre projects
  inside the image with positive depth (what the frame observes); ``global_mask`` is their union
  over the scene. ``global_pts`` are voxel centres (float32).
* ``img``, ``depth_gt`` and ``valid_img_paths`` hold paths relative to ``occscannet/`` and
  ``out_dir`` respectively (the real files hold absolute paths of their authors' machines, so
  loaders rebuild paths from scene and frame names and so do ours).
* Scenes are named ``scene%04d_00``: train ``0..n_train-1``, val ``9000 + i``. Frame files are
  numbered with a stride of 10 (``00000, 00010, ...``) like ScanNet's subsampled frames.
* Every scene draws from its own ``numpy`` generator seeded by ``(seed, split, index)``, so the
  output is deterministic, train and val come from disjoint streams and adding scenes does not
  change existing ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import pickle
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from tgsformer_core.classes import IGNORE_INDEX
from tgsformer_core.data._appearance import APPEARANCE_RULES, repaint_independent, repaint_swapped
from tgsformer_core.data._camera import default_intrinsics, grid_fov_mask
from tgsformer_core.data._formats import (
    LOCAL_DIMS,
    STORED_TARGET_AXES,
    VOXEL_SIZE_M,
    downsample_labels,
    embodied_list_name,
    embodied_phase,
    frame_pkl_relpath,
    stream_pkl_relpath,
    target_from_xyz,
)
from tgsformer_core.data._render import DepthModel, render_frame
from tgsformer_core.data._scene import Room, build_room
from tgsformer_core.data._trajectory import camera_trajectory
from tgsformer_core.data._voxelize import voxelize_room
from tgsformer_core.errors import InputError

SPLIT_IDS: dict[str, int] = {"train": 0, "val": 1}
VAL_SCENE_OFFSET: int = 9000


@dataclass
class SyntheticConfig:
    """How the synthetic benchmark is drawn and written."""

    image_hw: tuple[int, int] = (240, 320)
    """Rendered and written image size (H, W)."""
    frames_per_scene: int = 30
    """Posed frames per scene (EmbodiedOcc-ScanNet: about 30)."""
    frame_stride: int = 10
    """Frame file numbers step by this (``00000, 00010, ...``)."""
    fx_640: float = 577.87
    """Focal length in pixels at 640 px width; scaled to ``image_hw``."""
    focal_jitter: float = 0.01
    """Relative per-scene jitter of the focal length."""
    jpeg_quality: int = 92
    room_size_xy_m: tuple[float, float] = (3.0, 7.0)
    """Range of the room's interior length along x and y (rectangular rooms; other shapes have
    their own ranges, see :func:`._scene.build_room`)."""
    room_height_m: tuple[float, float] = (2.3, 2.9)
    """Ceiling height range. Up to 2.72 m the ceiling slab lies inside the 2.88 m local box."""
    room_shapes: tuple[str, ...] = ("box", "L", "open_plan", "two_rooms")
    """Floor plans drawn (uniformly, or by ``room_shape_weights``). The training world; 'U' and
    'corridor' are kept out of it for the generalisation split (``--world unseen``)."""
    room_shape_weights: tuple[float, ...] | None = (0.4, 0.2, 0.15, 0.25)
    camera_height_m: tuple[float, float] = (0.9, 1.7)
    """Camera height band (a robot's to a hand-held camera's)."""
    pitch_modes: tuple[str, ...] = ("down", "level", "up")
    """Per-scene pitch modes (see :data:`._trajectory.PITCH_MODES`)."""
    pitch_mode_weights: tuple[float, ...] | None = (0.45, 0.33, 0.22)
    box_ahead_m: float = 2.4
    """Horizontal distance from the camera to the local box centre along the view direction."""
    depth: DepthModel = field(default_factory=DepthModel)
    """Depth-sensor artefacts."""
    write_labels: bool = False
    """Also write per-pixel labels to ``occscannet/synthetic_labels`` (not part of the real format)."""
    geometry: str = "v2"
    """Room geometry variant (:data:`._scene.ROOM_VARIANTS`): ``v2`` the shipped model's world,
    ``v3`` shape variety within classes, any-yaw furniture, thick window frames, more clutter."""
    appearance: str = "class"
    """Appearance rule (:data:`._appearance.APPEARANCE_RULES`): ``class`` (v2: class palettes),
    ``independent`` (v3 and ``v2_independent``: ``independent_share`` of the instances drawn
    independently of class),
    ``swapped`` (``unseen_appearance``: every class in another's palette, from a generator the
    training streams never use)."""
    independent_share: float = 0.75
    """Appearance ``independent``: share of instances (and of floors / walls) whose appearance ignores the class."""
    camera_roll_rad: float = 0.0
    """Per-scene camera roll offset range (v3: 0.15 rad); 0: v2's 0.02 rad sway only."""


WORLDS: dict[str, dict] = {
    "v2": {},
    "train": {},
    "v3": {
        "geometry": "v3",
        "appearance": "independent",
        "room_size_xy_m": (2.6, 8.5),
        "room_height_m": (2.2, 3.4),
        "camera_height_m": (0.8, 2.0),
        "pitch_modes": ("down", "level", "up", "steep_down", "steep_up"),
        "pitch_mode_weights": (0.35, 0.25, 0.15, 0.15, 0.1),
        "camera_roll_rad": 0.15,
    },
    "unseen_appearance": {"appearance": "swapped"},
    "v2_independent": {"appearance": "independent"},
    "unseen": {
        "room_shapes": ("U", "corridor"),
        "room_shape_weights": (0.5, 0.5),
        "camera_height_m": (0.35, 0.75),
    },
    "v1": {
        "room_shapes": ("box",),
        "room_shape_weights": None,
        "camera_height_m": (1.2, 1.6),
        "room_height_m": (2.4, 3.0),
        "pitch_modes": ("down",),
        "pitch_mode_weights": None,
    },
}
"""Named generator settings (``--world``): ``v2`` (alias ``train``) the shipped model's training
world (the defaults); ``v3`` the world that cannot be solved by colour (appearance independent
of class for 75 % of the instances, shape variants within every class, any-yaw furniture, thick
window frames, rooms 2.6-8.5 m, ceilings 2.2-3.4 m, cameras at 0.8-2.0 m with steeper pitches
and up to 0.15 rad roll; U rooms, corridors and cameras below 0.75 m stay out of it so ``unseen``
stays unseen); ``unseen_appearance`` exactly v2's layouts, labels and camera paths (use the val
split of seed 0: the same scenes as v2's val) painted by the ``swapped`` rule from a generator
no training stream uses; ``v2_independent`` exactly v2's layouts, labels and camera paths painted
by v3's ``independent`` rule (``independent_share`` of the instances, floors and walls drawn
apart from their class) from a stream of its own (:data:`INDEPENDENT_STREAM`), a training
world: v2's rooms without v2's palette;
``unseen`` settings never used in training (U-shaped rooms and corridors seen from a low robot
camera at 0.35-0.75 m), the honest generalisation split; ``v1`` the floor plans and camera band
of the first world (rectangular rooms, 1.2-1.6 m, looking down; the rest of the world is new)."""


def world_config(name: str, **kw) -> SyntheticConfig:
    """The :class:`SyntheticConfig` of world ``name`` (see :data:`WORLDS`), with ``kw`` on top."""
    if name not in WORLDS:
        raise InputError(f"world: expected one of {sorted(WORLDS)}, got {name!r}")
    return SyntheticConfig(**{**WORLDS[name], **kw})


def scene_name(split: str, index: int) -> str:
    if split not in SPLIT_IDS:
        raise InputError(f"split: expected 'train' or 'val', got {split!r}")
    if index < 0 or (split == "train" and index >= VAL_SCENE_OFFSET):
        raise InputError(f"index: expected 0..{VAL_SCENE_OFFSET - 1} for train, got {index}")
    return f"scene{(VAL_SCENE_OFFSET if split == 'val' else 0) + index:04d}_00"


def scene_rng(seed: int, split: str, index: int, stream: int | None = None) -> np.random.Generator:
    """The generator of one scene: an independent stream per ``(seed, split, index)``. With
    ``stream`` (a fourth seed-sequence entry: :data:`APPEARANCE_STREAM`, :data:`INDEPENDENT_STREAM`),
    another stream of the same scene, which the three-entry training streams never draw from and
    which leaves the scene's own stream untouched."""
    entropy = [int(seed), SPLIT_IDS[split], int(index)]
    return np.random.default_rng(np.random.SeedSequence(entropy if stream is None else [*entropy, int(stream)]))


APPEARANCE_STREAM: int = 0xA11CE
"""``stream`` of the ``swapped`` appearance of a scene (``unseen_appearance``; never a training stream)."""

INDEPENDENT_STREAM: int = 0x1DE9
"""``stream`` of the ``independent`` appearance of a v2 scene (``v2_independent``). Not the
``swapped`` stream, so training on it leaves ``unseen_appearance`` unseen; the scene's own stream
is left where v2 leaves it, so its layout and camera path are v2's."""


def local_box_origin(T_world_cam: np.ndarray, grid_origin: np.ndarray, ahead_m: float, voxel: float = VOXEL_SIZE_M) -> np.ndarray:
    """``[3]`` world origin of the 60 x 60 x 36 box in front of the camera (see module docstring)."""
    f = T_world_cam[:3, 2]
    if np.linalg.norm(f[:2]) < 1e-3:  # looking straight down: use the image's up direction
        f = -T_world_cam[:3, 1]
    fxy = f[:2] / float(np.linalg.norm(f[:2]))
    half = 0.5 * voxel * np.array(LOCAL_DIMS[:2])
    o_xy = T_world_cam[:2, 3] + ahead_m * fxy - half
    o_xy = grid_origin[:2] + voxel * np.round((o_xy - grid_origin[:2]) / voxel)
    return np.array([o_xy[0], o_xy[1], grid_origin[2]])


def _sample_global(global_labels: np.ndarray, offset: np.ndarray, dims=LOCAL_DIMS) -> np.ndarray:
    """Local ``[X, Y, Z]`` labels at global voxel ``offset + idx`` (255 outside the global grid)."""
    out = np.full(dims, IGNORE_INDEX, dtype=np.uint8)
    G = np.array(global_labels.shape)
    lo = np.maximum(offset, 0)
    hi = np.minimum(offset + np.array(dims), G)
    if (hi > lo).all():
        sl_g = tuple(slice(lo[a], hi[a]) for a in range(3))
        sl_l = tuple(slice(lo[a] - offset[a], hi[a] - offset[a]) for a in range(3))
        out[sl_l] = global_labels[sl_g]
    return out


def _dump(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)


def scene_room(split: str, index: int, seed: int, cfg: SyntheticConfig) -> tuple[Room, np.random.Generator]:
    """The room of scene ``(seed, split, index)`` and its generator, positioned where
    :func:`generate_scene` goes on drawing from it (camera path, renders). The room's boxes carry
    their instance numbers (``room.boxes.instance``): the ground-truth objects. The world's
    appearance rule is applied (``cfg.appearance``)."""
    rng = scene_rng(seed, split, index)
    shapes = tuple(cfg.room_shapes)
    if len(shapes) == 1:
        shape = shapes[0]
    else:
        w = np.ones(len(shapes)) if cfg.room_shape_weights is None else np.asarray(cfg.room_shape_weights, dtype=np.float64)
        if w.shape != (len(shapes),):
            raise InputError(f"room_shape_weights: expected {len(shapes)} weights, got {cfg.room_shape_weights}")
        shape = shapes[int(rng.choice(len(shapes), p=w / w.sum()))]
    if cfg.geometry == "v2" and cfg.appearance not in APPEARANCE_RULES:
        raise InputError(f"appearance: world geometry v2 takes one of {', '.join(map(repr, APPEARANCE_RULES))}, got {cfg.appearance!r}")
    if cfg.geometry == "v3" and cfg.appearance != "independent":
        raise InputError(f"appearance: world geometry v3 takes 'independent', got {cfg.appearance!r}")
    room: Room = build_room(rng, cfg.room_size_xy_m, cfg.room_height_m, shape=shape, variant=cfg.geometry, independent_share=cfg.independent_share)
    if cfg.appearance == "swapped":
        repaint_swapped(room, scene_rng(seed, split, index, APPEARANCE_STREAM))
    elif cfg.appearance == "independent" and cfg.geometry == "v2":  # v3 repaints inside build_room
        repaint_independent(room, scene_rng(seed, split, index, INDEPENDENT_STREAM), cfg.independent_share)
    return room, rng


def scene_room_and_poses(split: str, index: int, seed: int, cfg: SyntheticConfig) -> tuple[np.random.Generator, Room, list[np.ndarray], str]:
    """``(rng, room, poses, shape)`` of one scene as :func:`generate_scene` draws them (the rng
    left where rendering continues): render the same room from other cameras (tests do)."""
    room, rng = scene_room(split, index, seed, cfg)
    poses = camera_trajectory(
        room, cfg.frames_per_scene, rng, cfg.camera_height_m, tuple(cfg.pitch_modes), cfg.pitch_mode_weights, roll_rad=cfg.camera_roll_rad
    )
    return rng, room, poses, room.shape


def generate_scene(out_dir: Path, split: str, index: int, seed: int, cfg: SyntheticConfig) -> dict:
    """Draw, render and write one scene. Returns ``{"scene", "frames", "occupied"}`` (per frame
    count of occupied target voxels) for the split lists."""
    out_dir = Path(out_dir)
    occ_root = out_dir / "occscannet"
    emb_root = out_dir / "scene_occ"
    name = scene_name(split, index)
    phase = embodied_phase(split)
    rng, room, poses, shape = scene_room_and_poses(split, index, seed, cfg)
    hw = tuple(int(v) for v in cfg.image_hw)
    K = default_intrinsics(hw, cfg.fx_640)
    K[0, 0] *= 1 + rng.uniform(-cfg.focal_jitter, cfg.focal_jitter)
    K[1, 1] = K[0, 0]
    K4 = np.eye(4)
    K4[:3, :3] = K

    g_origin = room.grid_lo.copy()
    g_dims = tuple(int(v) for v in np.round((room.grid_hi - room.grid_lo) / VOXEL_SIZE_M))
    global_labels = voxelize_room(room, g_origin, VOXEL_SIZE_M, g_dims)
    gi = [np.arange(n) for n in g_dims]
    gidx = np.stack(np.meshgrid(*gi, indexing="ij"), axis=-1)
    global_pts = (g_origin + VOXEL_SIZE_M * (gidx + 0.5)).astype(np.float32)
    global_mask = np.zeros(g_dims, dtype=bool)
    local_idx = np.stack(np.meshgrid(*[np.arange(n) for n in LOCAL_DIMS], indexing="ij"), axis=-1)

    frames, occupied, img_paths = [], [], []
    for i, T in enumerate(poses):
        fname = f"{i * cfg.frame_stride:05d}"
        r = render_frame(room, T, K, hw, rng, cfg.depth)
        origin = local_box_origin(T, g_origin, cfg.box_ahead_m)
        offset = np.round((origin - g_origin) / VOXEL_SIZE_M).astype(int)
        target = _sample_global(global_labels, offset)
        fov = grid_fov_mask(origin, VOXEL_SIZE_M, LOCAL_DIMS, K, T, hw)
        g = local_idx + offset
        inside = (g >= 0).all(-1) & (g < np.array(g_dims)).all(-1) & fov
        mask_in_global = np.zeros(g_dims, dtype=bool)
        gg = g[inside]
        mask_in_global[gg[:, 0], gg[:, 1], gg[:, 2]] = True
        global_mask |= mask_in_global

        img_rel = f"posed_images/{name}/{fname}.jpg"
        depth_rel = f"posed_images/{name}/{fname}.png"
        (occ_root / img_rel).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(r.rgb).save(occ_root / img_rel, quality=cfg.jpeg_quality)
        Image.fromarray(np.round(r.depth_m * 1000.0).astype(np.uint16)).save(occ_root / depth_rel)
        if cfg.write_labels:
            lab_path = occ_root / "synthetic_labels" / name / f"{fname}.png"
            lab_path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(r.label).save(lab_path)
        _dump(
            occ_root / frame_pkl_relpath(name, fname),
            {
                "img": img_rel,
                "depth_gt": depth_rel,
                "cam_pose": T.astype(np.float64),
                "intrinsic": K4.astype(np.float64),
                "voxel_origin": origin.astype(np.float64),
                "target_1_4": target_from_xyz(target, STORED_TARGET_AXES),
                "target_1_16": target_from_xyz(downsample_labels(target), STORED_TARGET_AXES),
            },
        )
        _dump(
            emb_root / stream_pkl_relpath(phase, name, fname),
            {"local_label": target_from_xyz(target, STORED_TARGET_AXES), "mask_in_global": mask_in_global},
        )
        frames.append(fname)
        occupied.append(int(((target > 0) & (target < IGNORE_INDEX)).sum()))
        img_paths.append(f"occscannet/{img_rel}")

    _dump(
        emb_root / "global_occ_package" / f"{name}.pkl",
        {
            "scene_dim": np.array(g_dims, dtype=np.int64),
            "global_labels": global_labels,
            "global_pts": global_pts,
            "global_mask": global_mask,
            "valid_img_paths": img_paths,
        },
    )
    return {"scene": name, "split": split, "frames": frames, "occupied": occupied, "shape": shape}


def _worker_init() -> None:
    torch.set_num_threads(1)


def _task(args) -> dict:
    out_dir, split, index, seed, cfg = args
    return generate_scene(out_dir, split, index, seed, cfg)


def _write_lists(out_dir: Path, results: list[dict]) -> None:
    occ_root = out_dir / "occscannet"
    emb_root = out_dir / "scene_occ"
    for split in ("train", "val"):
        rs = sorted((r for r in results if r["split"] == split), key=lambda r: r["scene"])
        all_lines = [frame_pkl_relpath(r["scene"], f) for r in rs for f in r["frames"]]
        kept = [frame_pkl_relpath(r["scene"], f) for r in rs for f, n in zip(r["frames"], r["occupied"]) if n > 0]
        phase = embodied_phase(split)
        (occ_root / f"{split}_subscenes.txt").write_text("".join(line + "\n" for line in all_lines))
        (occ_root / f"{phase}_final.txt").write_text("".join(line + "\n" for line in kept))
        emb_root.mkdir(parents=True, exist_ok=True)
        (emb_root / embodied_list_name(split)).write_text("".join(r["scene"] + "\n" for r in rs))


def generate_dataset(
    out_dir: Path,
    n_train_scenes: int,
    n_val_scenes: int,
    frames_per_scene: int = 30,
    image_hw: tuple[int, int] = (240, 320),
    seed: int = 0,
    workers: int = 2,
    config: SyntheticConfig | None = None,
    progress: bool = True,
) -> None:
    """Write the whole benchmark under ``out_dir`` (see the module docstring); scenes in parallel."""
    if n_train_scenes < 0 or n_val_scenes < 0:
        raise InputError(f"n_train_scenes, n_val_scenes: expected >= 0, got {n_train_scenes}, {n_val_scenes}")
    if n_train_scenes > VAL_SCENE_OFFSET:
        raise InputError(f"n_train_scenes: expected <= {VAL_SCENE_OFFSET}, got {n_train_scenes}")
    if frames_per_scene < 1:
        raise InputError(f"frames_per_scene: expected >= 1, got {frames_per_scene}")
    cfg = dataclasses.replace(config or SyntheticConfig(), frames_per_scene=int(frames_per_scene), image_hw=tuple(image_hw))
    if cfg.appearance == "swapped" and n_train_scenes > 0:
        raise InputError(f"n_train_scenes: the 'swapped' appearance (unseen_appearance) is never used in training, expected 0, got {n_train_scenes}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = [(out_dir, "train", i, seed, cfg) for i in range(n_train_scenes)]
    tasks += [(out_dir, "val", i, seed, cfg) for i in range(n_val_scenes)]
    t0 = time.perf_counter()
    results: list[dict] = []
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="synthetic scenes", unit="scene", disable=not progress)
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            results.append(_task(t))
            bar.update(1)
    else:
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(int(workers), initializer=_worker_init) as pool:
            for r in pool.imap_unordered(_task, tasks):
                results.append(r)
                bar.update(1)
    bar.close()
    _write_lists(out_dir, results)
    meta = {
        "generator": "tgsformer_core.data.synthetic",
        "seed": int(seed),
        "n_train_scenes": int(n_train_scenes),
        "n_val_scenes": int(n_val_scenes),
        "frames": int(sum(len(r["frames"]) for r in results)),
        "frames_without_occupied_voxels": int(sum(n == 0 for r in results for n in r["occupied"])),
        "room_shapes": {r["scene"]: r.get("shape", "box") for r in sorted(results, key=lambda r: r["scene"])},
        "seconds": round(time.perf_counter() - t0, 2),
        "workers": int(workers),
        "config": json.loads(json.dumps(dataclasses.asdict(cfg))),
    }
    (out_dir / "synthetic_config.json").write_text(json.dumps(meta, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="tgsformer generate",
        description="Write the synthetic indoor benchmark in the Occ-ScanNet and EmbodiedOcc-ScanNet formats.",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (gets occscannet/ and scene_occ/)")
    p.add_argument("--train", type=int, default=200, help="number of training scenes")
    p.add_argument("--val", type=int, default=20, help="number of validation scenes")
    p.add_argument("--frames", type=int, default=30, help="frames per scene")
    p.add_argument("--height", type=int, default=240, help="image height (pixels)")
    p.add_argument("--width", type=int, default=320, help="image width (pixels)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2, help="processes (one scene each at a time)")
    p.add_argument("--write-labels", action="store_true", help="also write per-pixel label PNGs")
    p.add_argument(
        "--world",
        default="v2",
        choices=sorted(WORLDS),
        help=(
            "generator settings: v2 (default, alias train: the shipped model's world), v3 (appearance independent of class, shape variety, "
            "wider cameras), unseen (never used in training: U rooms and corridors, camera at 0.35-0.75 m), "
            "unseen_appearance (v2's layouts in swapped class palettes; use with --seed 0 --train 0), "
            "v2_independent (v2's layouts painted by v3's class-independent rule; for training), v1"
        ),
    )
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    cfg = world_config(a.world, write_labels=a.write_labels)
    t0 = time.perf_counter()
    generate_dataset(a.out, a.train, a.val, a.frames, (a.height, a.width), a.seed, a.workers, cfg, progress=not a.no_progress)
    print(f"wrote {a.train} train + {a.val} val scenes to {a.out} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
