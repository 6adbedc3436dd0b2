"""On-disk facts of Occ-ScanNet and EmbodiedOcc-ScanNet, in one place (writer and loaders share them).

Occ-ScanNet (ISO, ``hongxiaoy/ISO``; re-listed by EmbodiedOcc)::

    <root>/posed_images/<scene>/<NNNNN>.jpg     colour (ScanNet: 1296x968)
    <root>/posed_images/<scene>/<NNNNN>.png     depth, 16-bit millimetres (ScanNet: 640x480)
    <root>/gathered_data/<scene>/<NNNNN>.pkl    dict: img, depth_gt (paths), cam_pose [4, 4]
                                                camera->world (OpenCV optical frame), intrinsic
                                                [4, 4] (use [:3, :3], for the jpg's size),
                                                voxel_origin [3], target_1_4 [60, 60, 36] uint8,
                                                target_1_16 [15, 15, 9] uint8
    <root>/train_subscenes.txt, val_subscenes.txt    ISO's lists: ``gathered_data/<scene>/<NNNNN>.pkl``
    <root>/train_final.txt, test_final.txt           EmbodiedOcc's filtered lists, same line format
    <root>/train_mini_final.txt, test_mini_final.txt EmbodiedOcc's Occ-ScanNet-mini lists

EmbodiedOcc-ScanNet (``YkiWu/EmbodiedOcc``, folder ``data/scene_occ``)::

    <root>/train_online.txt, test_online.txt    scene names (``_mini_online`` for the mini set)
    <root>/global_occ_package/<scene>.pkl       dict: scene_dim (X, Y, Z), global_labels [X, Y, Z],
                                                global_pts [X, Y, Z, 3] voxel centres, global_mask
                                                [X, Y, Z], valid_img_paths (list of .jpg paths)
    <root>/streme_occ_new_package/<phase>/<scene>_<NNNNN>_new.pkl
                                                dict: local_label [60, 60, 36], mask_in_global
                                                [X, Y, Z] bool; phase is ``train`` or ``test``

Axis order of the local targets. ISO indexes ``target_1_4`` as ``[x, y, z]`` ('ij' meshgrid of the
voxel centres) while EmbodiedOcc and SplatSSC first transpose it with ``(1, 0, 2)`` and then pair
it with the same 'ij' centres, i.e. they read the stored array as ``[y, x, z]``. EmbodiedOcc places
its Gaussians in world coordinates from depth and scores them against that transposed target, so
only the ``[y, x, z]`` reading is consistent with its published numbers (a plausible cause is a
default ``'xy'`` ``np.meshgrid`` in the dataset generator; unverified without the real files). We therefore take the stored order to be ``"yxz"``
(``local_label`` too, which EmbodiedOcc transposes the same way), write our synthetic files that
way, and let the loaders take ``target_axes="xyz"`` to follow ISO's reading instead. The global
volumes (``global_labels``, ``global_mask``, ``mask_in_global``) are consumed in the same index
order as ``global_pts`` with no transpose, so the loader derives their axis order from
``global_pts`` itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tgsformer_core.errors import DataError

VOXEL_SIZE_M: float = 0.08
LOCAL_DIMS: tuple[int, int, int] = (60, 60, 36)
"""Occ-ScanNet local box in voxels along world x, y, z (4.8 x 4.8 x 2.88 m)."""
COARSE_DIMS: tuple[int, int, int] = (15, 15, 9)
"""``target_1_16``: the local box downsampled 4x."""
COARSE_FACTOR: int = 4

STORED_TARGET_AXES: str = "yxz"
"""How the real (and our synthetic) ``target_1_4`` / ``local_label`` arrays are indexed on disk."""

EMBODIED_PHASES: dict[str, str] = {"train": "train", "val": "test"}
"""Our split name -> EmbodiedOcc's phase folder / list prefix."""

OCC_LIST_CANDIDATES: dict[tuple[str, str], tuple[str, ...]] = {
    ("train", "full"): ("train_final.txt", "train_subscenes.txt"),
    ("val", "full"): ("test_final.txt", "val_final.txt", "val_subscenes.txt"),
    ("train", "mini"): ("train_mini_final.txt",),
    ("val", "mini"): ("test_mini_final.txt", "val_mini_final.txt"),
}
"""Split list files tried in order for ``(split, variant)`` under an Occ-ScanNet root."""


def embodied_list_name(split: str, variant: str = "full") -> str:
    """``train_online.txt`` / ``test_online.txt`` (``*_mini_online.txt`` for ``variant="mini"``)."""
    phase = embodied_phase(split)
    return f"{phase}_mini_online.txt" if variant == "mini" else f"{phase}_online.txt"


def embodied_phase(split: str) -> str:
    if split not in EMBODIED_PHASES:
        raise DataError(f"split: expected one of {sorted(EMBODIED_PHASES)}, got {split!r}")
    return EMBODIED_PHASES[split]


def frame_pkl_relpath(scene: str, frame: str) -> str:
    """``gathered_data/<scene>/<frame>.pkl``: the line format of the Occ-ScanNet split lists."""
    return f"gathered_data/{scene}/{frame}.pkl"


def stream_pkl_relpath(phase: str, scene: str, frame: str) -> str:
    return f"streme_occ_new_package/{phase}/{scene}_{frame}_new.pkl"


def target_to_xyz(stored: np.ndarray, axes: str = STORED_TARGET_AXES) -> np.ndarray:
    """A stored local volume (indexed ``axes``) -> the same volume indexed ``[x, y, z]``."""
    if axes == "xyz":
        return stored
    if axes == "yxz":
        return np.ascontiguousarray(np.transpose(stored, (1, 0, 2)))
    raise DataError(f"target_axes: expected 'yxz' or 'xyz', got {axes!r}")


def target_from_xyz(xyz: np.ndarray, axes: str = STORED_TARGET_AXES) -> np.ndarray:
    """Inverse of :func:`target_to_xyz` (both orders are involutions)."""
    return target_to_xyz(xyz, axes)


def downsample_labels(labels: np.ndarray, factor: int = COARSE_FACTOR) -> np.ndarray:
    """Block-downsample an ``[X, Y, Z]`` uint8 label volume with the SSC rule used for ``target_1_16``.

    Each ``factor^3`` block with more than 95 % of its voxels 0 or 255 becomes 0 if it holds
    strictly more 0 than 255, else 255; any other block takes its most frequent occupied label
    (1..254; the smallest wins ties). This is the MonoScene/SSCNet ``_downsample_label`` rule that
    ISO's preprocessing applies.
    """
    X, Y, Z = labels.shape
    f = int(factor)
    if X % f or Y % f or Z % f:
        raise DataError(f"labels: expected dims divisible by {f}, got {labels.shape}")
    n = f**3
    blocks = labels.reshape(X // f, f, Y // f, f, Z // f, f).transpose(0, 2, 4, 1, 3, 5).reshape(-1, n)
    blocks = blocks.astype(np.int64)
    n0 = (blocks == 0).sum(-1)
    n255 = (blocks == 255).sum(-1)
    rows = np.repeat(np.arange(blocks.shape[0]), n)
    cnt = np.bincount(rows * 256 + blocks.reshape(-1), minlength=blocks.shape[0] * 256).reshape(-1, 256)
    cnt[:, 0] = 0
    cnt[:, 255] = 0
    majority = cnt.argmax(-1)
    mostly_free = (n0 + n255) > 0.95 * n
    out = np.where(mostly_free, np.where(n0 > n255, 0, 255), majority)
    return out.reshape(X // f, Y // f, Z // f).astype(np.uint8)


def resolve_occ_root(root: Path) -> Path:
    """An Occ-ScanNet root, or a folder holding one as ``occscannet/`` (our generator's layout)."""
    root = Path(root)
    for cand in (root, root / "occscannet"):
        if (cand / "gathered_data").is_dir():
            return cand
    raise FileNotFoundError(f"root: expected an Occ-ScanNet folder with gathered_data/ (or <root>/occscannet/), got {root}")


def resolve_embodied_root(root: Path) -> Path:
    """An EmbodiedOcc-ScanNet root, or a folder holding one as ``scene_occ/``."""
    root = Path(root)
    for cand in (root, root / "scene_occ"):
        if (cand / "global_occ_package").is_dir():
            return cand
    raise FileNotFoundError(f"root: expected an EmbodiedOcc-ScanNet folder with global_occ_package/ (or <root>/scene_occ/), got {root}")
