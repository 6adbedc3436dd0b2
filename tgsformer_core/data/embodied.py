"""EmbodiedOcc-ScanNet loader (embodied, per scene): real EmbodiedOcc-ScanNet and our synthetic copy.

Each item is one scene::

    scene          str
    frames         list of per-frame dicts, in frame order, each as
                   :class:`~.occscannet.OccScanNetDataset` returns plus
                   mask_in_global [X, Y, Z] bool (the global voxels this frame's box observes);
                   ``target`` is the frame's ``local_label`` (default) or ``target_1_4``
    global_labels  [X, Y, Z] int64 raw labels (0 empty, 1..11, 255 unknown)
    global_pts     [X, Y, Z, 3] float32 voxel centres
    global_mask    [X, Y, Z] bool
    global_origin  [3] float32 world corner of global voxel (0, 0, 0) = min(global_pts) - 0.04
    voxel_size_m   float (0.08)

All global arrays are returned indexed ``[x, y, z]`` so that
``VoxelGrid(global_origin, 0.08, global_labels.shape).centers()`` equals ``global_pts``: the axis
order on disk is read off ``global_pts`` itself and every global array (including each frame's
``mask_in_global``) is permuted the same way. (EmbodiedOcc itself takes ``min(global_pts)`` as the
origin and then floors ``(x - origin) / 0.08``, half a voxel off; ``global_pts`` are centres.)

Per-frame pose, intrinsics, voxel origin and images come from the Occ-ScanNet folder
(``occscannet_root``, default ``<root>/../occscannet`` as in EmbodiedOcc's ``data/`` layout).
A frame whose files are bad is reported once and dropped from its scene; a scene whose global
package is bad or that keeps no frame is reported and skipped (the next scene is returned).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from tgsformer_core.data._formats import (
    VOXEL_SIZE_M,
    embodied_list_name,
    embodied_phase,
    resolve_embodied_root,
    resolve_occ_root,
    stream_pkl_relpath,
)
from tgsformer_core.data._io import (
    DataError,
    check_labels,
    load_frame,
    n_occupied,
    read_pickle,
    require,
)

log = logging.getLogger("tgsformer.data")


def global_axis_order(global_pts: np.ndarray, path: Path, voxel: float = VOXEL_SIZE_M) -> tuple[int, int, int]:
    """``perm`` with ``perm[w]`` = the array axis along which world coordinate ``w`` increases."""
    if global_pts.ndim != 4 or global_pts.shape[-1] != 3 or min(global_pts.shape[:3]) < 1:
        raise DataError(f"{path}: global_pts: expected [X, Y, Z, 3], got {list(global_pts.shape)}")
    if not np.isfinite(global_pts).all():
        raise DataError(f"{path}: global_pts: non-finite values")
    p0 = global_pts[0, 0, 0].astype(np.float64)
    perm = [-1, -1, -1]
    for a in range(3):
        if global_pts.shape[a] < 2:
            continue
        step = global_pts[(1 if a == 0 else 0), (1 if a == 1 else 0), (1 if a == 2 else 0)].astype(np.float64) - p0
        w = int(np.argmax(np.abs(step)))
        if abs(step[w] - voxel) > 1e-3 or np.abs(np.delete(step, w)).max() > 1e-3:
            raise DataError(f"{path}: global_pts: axis {a} steps by {step.tolist()}, expected +{voxel} along one world axis")
        perm[w] = a
    missing = [w for w in range(3) if perm[w] < 0]
    free_axes = [a for a in range(3) if a not in perm]
    for w, a in zip(missing, free_axes):  # singleton axes: keep their position
        perm[w] = a
    if sorted(perm) != [0, 1, 2]:
        raise DataError(f"{path}: global_pts: cannot tell the axis order (steps map to world axes {perm})")
    return tuple(perm)  # type: ignore[return-value]


def _to_xyz(a: np.ndarray, perm: tuple[int, int, int]) -> np.ndarray:
    if perm == (0, 1, 2):
        return a
    rest = tuple(range(3, a.ndim))
    return np.ascontiguousarray(np.transpose(a, perm + rest))


class EmbodiedScanNetDataset(Dataset):
    """Per-scene EmbodiedOcc-ScanNet dataset (see the module docstring).

    Args:
        root: EmbodiedOcc-ScanNet folder (with ``global_occ_package/``) or a folder holding
            ``scene_occ/`` (our generator's output).
        split: ``"train"`` or ``"val"`` (phase ``test`` on disk).
        image_hw: output image size ``(H, W)``.
        occscannet_root: Occ-ScanNet folder with the per-frame pkls and images.
        variant: ``"full"`` or ``"mini"`` (``*_mini_online.txt``).
        frame_target: ``"local_label"`` (EmbodiedOcc's per-frame supervision) or ``"target_1_4"``.
        target_axes: stored order of the local volumes, ``"yxz"`` (default) or ``"xyz"``.
        min_occupied_voxels: frames with fewer occupied target voxels are dropped (default 0: keep).
        max_frames: keep at most this many frames per scene (None: all).
        max_skip: give up (``DataError``) after this many bad scenes for one index.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        image_hw: tuple[int, int] = (240, 320),
        occscannet_root: str | Path | None = None,
        variant: str = "full",
        frame_target: str = "local_label",
        target_axes: str = "yxz",
        min_occupied_voxels: int = 0,
        max_frames: int | None = None,
        max_skip: int = 16,
    ) -> None:
        if frame_target not in ("local_label", "target_1_4"):
            raise DataError(f"frame_target: expected 'local_label' or 'target_1_4', got {frame_target!r}")
        if target_axes not in ("yxz", "xyz"):
            raise DataError(f"target_axes: expected 'yxz' or 'xyz', got {target_axes!r}")
        self.root = resolve_embodied_root(Path(root))
        self.phase = embodied_phase("val" if split == "test" else split)
        self.occ_root = resolve_occ_root(Path(occscannet_root) if occscannet_root is not None else self.root.parent)
        self.image_hw = (int(image_hw[0]), int(image_hw[1]))
        self.frame_target = frame_target
        self.target_axes = target_axes
        self.min_occupied_voxels = int(min_occupied_voxels)
        self.max_frames = max_frames
        self.max_skip = int(max_skip)
        list_path = self.root / embodied_list_name("val" if split == "test" else split, variant)
        if not list_path.is_file():
            raise FileNotFoundError(f"{self.root}: split list {list_path.name} not found")
        self.list_file = list_path
        self.scenes = [s.strip() for s in list_path.read_text().splitlines() if s.strip()]
        if not self.scenes:
            raise DataError(f"{list_path}: no scenes")
        self._bad_scenes: set[int] = set()
        self._bad_frames: set[str] = set()

    def __len__(self) -> int:
        return len(self.scenes)

    def _warn_frame(self, key: str, err: Exception) -> None:
        if key not in self._bad_frames:
            self._bad_frames.add(key)
            log.warning("skipping bad frame %s: %s", key, err)

    def load_scene(self, index: int) -> dict[str, Any]:
        """Scene ``index`` or :class:`DataError` (no skipping)."""
        scene = self.scenes[index]
        gpath = self.root / "global_occ_package" / f"{scene}.pkl"
        pts, labels, gmask, perm, stems = _read_global(gpath)
        dims = pts.shape[:3]
        if self.max_frames is not None:
            stems = stems[: self.max_frames]

        frames = []
        for stem in stems:
            spath = self.root / stream_pkl_relpath(self.phase, scene, stem)
            key = str(spath)
            if key in self._bad_frames:
                continue
            try:
                stream = read_pickle(spath)
                mig = _to_xyz(np.asarray(require(stream, "mask_in_global", spath)).astype(bool), perm)
                if mig.shape != dims:
                    raise DataError(f"{spath}: mask_in_global: expected shape {list(dims)}, got {list(mig.shape)}")
                override = require(stream, "local_label", spath) if self.frame_target == "local_label" else None
                item = load_frame(self.occ_root, scene, stem, self.image_hw, self.target_axes, target_override=override)
                n = n_occupied(item["target"])
                if n < self.min_occupied_voxels:
                    raise DataError(f"{spath}: {n} occupied voxels < min_occupied_voxels={self.min_occupied_voxels}")
            except DataError as e:
                self._warn_frame(key, e)
                continue
            item["mask_in_global"] = torch.from_numpy(mig)
            frames.append(item)
        if not frames:
            raise DataError(f"{gpath}: no usable frame among {len(stems)}")
        origin = pts.reshape(-1, 3).min(0).astype(np.float64) - 0.5 * VOXEL_SIZE_M
        return {
            "scene": scene,
            "frames": frames,
            "global_labels": torch.from_numpy(labels.astype(np.int64)),
            "global_pts": torch.from_numpy(np.ascontiguousarray(pts)),
            "global_mask": torch.from_numpy(gmask),
            "global_origin": torch.from_numpy(origin).float(),
            "voxel_size_m": VOXEL_SIZE_M,
        }

    def __getitem__(self, index: int) -> dict[str, Any]:
        n = len(self.scenes)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for {n} scenes")
        index %= n
        for k in range(min(self.max_skip, n)):
            i = (index + k) % n
            if i in self._bad_scenes:
                continue
            try:
                return self.load_scene(i)
            except DataError as e:
                self._bad_scenes.add(i)
                log.warning("skipping bad scene %s: %s", self.scenes[i], e)
        raise DataError(f"{self.list_file}: {min(self.max_skip, n)} consecutive bad scenes from index {index}")


def _read_global(gpath: Path):
    """``(pts, labels, global_mask, perm, frame stems)`` of a global package, indexed [x, y, z]."""
    pkg = read_pickle(gpath)
    pts = np.asarray(require(pkg, "global_pts", gpath), dtype=np.float32)
    perm = global_axis_order(pts, gpath)
    pts = _to_xyz(pts, perm)
    dims = pts.shape[:3]
    labels = _to_xyz(check_labels(require(pkg, "global_labels", gpath), gpath, "global_labels", None), perm)
    if labels.shape != dims:
        raise DataError(f"{gpath}: global_labels: expected shape {list(dims)} (as global_pts), got {list(labels.shape)}")
    gmask = _to_xyz(np.asarray(require(pkg, "global_mask", gpath)).astype(bool), perm)
    if gmask.shape != dims:
        raise DataError(f"{gpath}: global_mask: expected shape {list(dims)}, got {list(gmask.shape)}")
    scene_dim = tuple(int(v) for v in np.asarray(require(pkg, "scene_dim", gpath)).reshape(-1))
    if sorted(scene_dim) != sorted(dims):
        raise DataError(f"{gpath}: scene_dim: expected a permutation of {list(dims)}, got {list(scene_dim)}")
    paths = list(require(pkg, "valid_img_paths", gpath))
    stems = sorted({str(p).replace("\\", "/").split("/")[-1].rsplit(".", 1)[0] for p in paths}, key=lambda s: (int(s) if s.isdigit() else 0, s))
    return pts, labels, gmask, perm, stems


def load_global_package(global_pkl: str | Path, frames_dir: str | Path | None = None):
    """Ground truth of one EmbodiedOcc-format scene, for scoring a map built from any source.

    Returns:
        ``(global_labels [X,Y,Z] int64, grid: VoxelGrid, masks)`` where ``masks`` maps each frame
        stem (``"00010"``) to its ``mask_in_global [X,Y,Z] bool`` read from ``frames_dir``
        (``<scene>_<stem>_new.pkl`` files; empty when ``frames_dir`` is None).
    """
    from tgsformer_core.geometry.grid import VoxelGrid

    gpath = Path(global_pkl)
    pts, labels, _, perm, stems = _read_global(gpath)
    scene = gpath.stem
    masks: dict[str, torch.Tensor] = {}
    if frames_dir is not None:
        for stem in stems:
            spath = Path(frames_dir) / f"{scene}_{stem}_new.pkl"
            if spath.is_file():
                masks[stem] = torch.from_numpy(_to_xyz(np.asarray(require(read_pickle(spath), "mask_in_global", spath)).astype(bool), perm))
    origin = pts.reshape(-1, 3).min(0).astype(np.float64) - 0.5 * VOXEL_SIZE_M
    grid = VoxelGrid(origin.tolist(), VOXEL_SIZE_M, tuple(labels.shape))
    return torch.from_numpy(labels.astype(np.int64)), grid, masks


def global_grid(item: dict[str, Any]):
    """The :class:`~tgsformer_core.geometry.grid.VoxelGrid` of a scene item's global arrays."""
    from tgsformer_core.geometry.grid import VoxelGrid

    return VoxelGrid(item["global_origin"].tolist(), float(item["voxel_size_m"]), tuple(item["global_labels"].shape))
