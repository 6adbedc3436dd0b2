"""ScanNet-shaped inputs rendered from a synthetic room with ground truth: a SensReader export at
ScanNet's native sizes (colour 1296x968, depth 640x480, each with its own intrinsics, ``-inf``
poses of lost tracking), the same scene at an exact 4:3 colour size with aligned depth, and
``.sens`` files; plus scoring a map against the room."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

K_COLOR = np.array([[1170.2, 0.0, 647.8], [0.0, 1170.2, 483.8], [0.0, 0.0, 1.0]])  # ScanNet-like, 1296x968
K_DEPTH = np.array([[577.6, 0.0, 319.5], [0.0, 577.6, 239.5], [0.0, 0.0, 1.0]])  # 640x480
COLOR_HW, DEPTH_HW, COLOR_43_HW = (968, 1296), (480, 640), (960, 1280)
SEED = 5


def K4(K: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = K
    return out


def scale_K(K: np.ndarray, src_hw, dst_hw) -> np.ndarray:
    out = K.copy()
    out[0] *= dst_hw[1] / src_hw[1]
    out[1] *= dst_hw[0] / src_hw[0]
    return out


def room_scene(root: Path, n_frames: int):
    """The synthetic val scene 0 (ground truth written under ``root/d``) and its camera poses."""
    from tgsformer_core.data.synthetic import SyntheticConfig, generate_dataset, scene_room_and_poses

    generate_dataset(root / "d", 0, 1, frames_per_scene=n_frames, image_hw=(120, 160), seed=SEED, workers=1, progress=False)
    rng, room, poses, _ = scene_room_and_poses("val", 0, SEED, SyntheticConfig(frames_per_scene=n_frames, image_hw=(120, 160)))
    return rng, room, poses


def render_native(room, poses, rng, T_color_depth: np.ndarray | None = None) -> list[dict]:
    """Per frame: native colour, its own-camera depth (mm) and depth aligned to a 4:3 colour (mm)."""
    from tgsformer_core.data._render import render_frame

    T_cd = np.eye(4) if T_color_depth is None else T_color_depth
    K43 = scale_K(K_COLOR, COLOR_HW, COLOR_43_HW)
    out = []
    for T in poses:
        rgb = render_frame(room, T, K_COLOR, COLOR_HW, rng).rgb
        own = render_frame(room, T @ T_cd, K_DEPTH, DEPTH_HW, rng).depth_clean_m
        aligned = render_frame(room, T, scale_K(K43, COLOR_43_HW, DEPTH_HW), DEPTH_HW, rng).depth_clean_m
        out.append({"T": T, "rgb": rgb, "depth_mm": mm(own), "aligned_mm": mm(aligned)})
    return out


def mm(depth_m: np.ndarray) -> np.ndarray:
    return np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)


def write_export(folder: Path, frames: list[dict], lost: tuple[int, ...], exact43: bool = False, extrinsics: bool = True) -> Path:
    """A SensReader export (``color/<i>.jpg``, ``depth/<i>.png``, ``pose/<i>.txt``, ``intrinsic/``);
    frames in ``lost`` get ScanNet's ``-inf`` pose. ``exact43``: colour resized to 1280x960 and the
    depth rendered aligned to it (the reference the native export is compared with)."""
    for d in ("color", "depth", "pose", "intrinsic"):
        (folder / d).mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        rgb = np.asarray(Image.fromarray(f["rgb"]).resize(COLOR_43_HW[::-1], Image.BILINEAR)) if exact43 else f["rgb"]
        Image.fromarray(rgb).save(folder / "color" / f"{i}.jpg", quality=92)
        Image.fromarray(f["aligned_mm"] if exact43 else f["depth_mm"]).save(folder / "depth" / f"{i}.png")
        np.savetxt(folder / "pose" / f"{i}.txt", np.full((4, 4), -np.inf) if i in lost else f["T"])
    K_c = scale_K(K_COLOR, COLOR_HW, COLOR_43_HW) if exact43 else K_COLOR
    np.savetxt(folder / "intrinsic" / "intrinsic_color.txt", K4(K_c))
    np.savetxt(folder / "intrinsic" / "intrinsic_depth.txt", K4(scale_K(K_c, COLOR_43_HW, DEPTH_HW) if exact43 else K_DEPTH))
    if extrinsics:
        np.savetxt(folder / "intrinsic" / "extrinsic_color.txt", np.eye(4))
        np.savetxt(folder / "intrinsic" / "extrinsic_depth.txt", np.eye(4))
    return folder


def ground_truth(root: Path):
    """``(labels, grid, masks by frame stem)`` of the rendered scene."""
    from tgsformer_core.data.embodied import load_global_package

    pkl = sorted((root / "d" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
    frames_dir = next(p.parent for p in (root / "d" / "scene_occ").rglob(f"{pkl.stem}_*_new.pkl"))
    return load_global_package(pkl, frames_dir=frames_dir)


def score(memory, gt, frame_indices) -> dict:
    """IoU / mIoU (0..1) of a Gaussian memory against the room, over the voxels those frames observe."""
    from tgsformer_core.evaluation.evaluate import score_global
    from tgsformer_core.evaluation.metrics import SSCMetrics

    labels, grid, masks = gt
    observed = None
    for i in frame_indices:
        m = masks[f"{10 * i:05d}"]  # the generator names frame i "{10 i:05d}" (frame_stride 10)
        observed = m.clone() if observed is None else observed | m
    metrics = SSCMetrics()
    score_global(metrics, memory, grid, labels, observed)
    return metrics.compute()
