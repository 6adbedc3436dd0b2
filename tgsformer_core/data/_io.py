"""Reading one Occ-ScanNet frame robustly (shared by the Occ-ScanNet and EmbodiedOcc loaders).

Every problem with a sample (missing or truncated file, wrong shape, non-finite pose, labels
outside ``{0..11, 255}``) raises :class:`DataError` naming the file and the field, so the
datasets can report the path once and skip the sample instead of crashing a run.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor

from tgsformer_core.classes import IGNORE_INDEX, N_CLASSES
from tgsformer_core.data._camera import grid_fov_mask, scale_intrinsics
from tgsformer_core.data._formats import LOCAL_DIMS, VOXEL_SIZE_M, target_to_xyz
from tgsformer_core.errors import DataError


def read_pickle(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            obj = pickle.load(f)
    except Exception as e:  # truncated pickles raise EOFError, UnpicklingError, ValueError, ...
        raise DataError(f"{path}: unreadable pickle ({type(e).__name__}: {e})") from e
    if not isinstance(obj, dict):
        raise DataError(f"{path}: expected a dict, got {type(obj).__name__}")
    return obj


def require(d: dict, key: str, path: Path):
    if key not in d:
        raise DataError(f"{path}: missing key {key!r} (has {sorted(d)})")
    return d[key]


def read_rgb(path: Path) -> np.ndarray:
    """``[H, W, 3] uint8`` RGB of an image file (decoded fully, so truncation is caught here)."""
    try:
        with Image.open(path) as im:
            im.load()
            return np.array(im.convert("RGB"))
    except Exception as e:
        raise DataError(f"{path}: unreadable image ({type(e).__name__}: {e})") from e


def read_depth_m(path: Path) -> np.ndarray:
    """``[H, W] float32`` metres of a 16-bit millimetre PNG (0 = missing; non-finite -> 0)."""
    try:
        with Image.open(path) as im:
            im.load()
            mm = np.asarray(im)
    except Exception as e:
        raise DataError(f"{path}: unreadable depth image ({type(e).__name__}: {e})") from e
    if mm.ndim != 2:
        raise DataError(f"{path}: depth: expected a single-channel image, got shape {mm.shape}")
    d = mm.astype(np.float32) / 1000.0
    d[~np.isfinite(d)] = 0.0
    return d


def resize_rgb(rgb: np.ndarray, image_hw: tuple[int, int]) -> Tensor:
    """``[H0, W0, 3] uint8`` -> ``[3, H, W] float32`` in ``[0, 1]`` (bilinear, antialiased)."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
    if tuple(x.shape[1:]) != tuple(image_hw):
        x = F.interpolate(x[None], size=tuple(image_hw), mode="bilinear", align_corners=False, antialias=True)[0]
    return x.clamp_(0.0, 1.0)


def resize_depth_nearest(depth: np.ndarray, image_hw: tuple[int, int]) -> Tensor:
    """``[H0, W0]`` metres -> ``[1, H, W]`` by nearest neighbour (pixel-centre aligned)."""
    H0, W0 = depth.shape
    H, W = image_hw
    rows = np.minimum(((np.arange(H) + 0.5) * H0 / H).astype(np.int64), H0 - 1)
    cols = np.minimum(((np.arange(W) + 0.5) * W0 / W).astype(np.int64), W0 - 1)
    return torch.from_numpy(np.ascontiguousarray(depth[rows][:, cols]))[None]


def check_pose(T, path: Path, key: str = "cam_pose") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise DataError(f"{path}: {key}: expected [4, 4], got {list(T.shape)}")
    if not np.isfinite(T).all():
        raise DataError(f"{path}: {key}: non-finite values")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or abs(np.linalg.det(R) - 1.0) > 1e-3:
        raise DataError(f"{path}: {key}: rotation is not orthonormal with det +1")
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-6:
        raise DataError(f"{path}: {key}: last row expected [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def check_intrinsic(K, path: Path) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape not in ((3, 3), (4, 4)):
        raise DataError(f"{path}: intrinsic: expected [3, 3] or [4, 4], got {list(K.shape)}")
    K = K[:3, :3]
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{path}: intrinsic: expected finite K with fx, fy > 0, got {K.tolist()}")
    return K


def check_labels(vol, path: Path, key: str, dims: tuple[int, ...] | None = LOCAL_DIMS) -> np.ndarray:
    v = np.asarray(vol)
    if dims is not None and tuple(v.shape) != tuple(dims):
        raise DataError(f"{path}: {key}: expected shape {list(dims)}, got {list(v.shape)}")
    if v.dtype.kind not in "iub":
        raise DataError(f"{path}: {key}: expected integer labels, got dtype {v.dtype}")
    bad = (v < 0) | ((v >= N_CLASSES) & (v != IGNORE_INDEX))
    if bad.any():
        raise DataError(f"{path}: {key}: labels outside 0..{N_CLASSES - 1} and {IGNORE_INDEX}: {np.unique(v[bad])[:8].tolist()}")
    return v


def n_occupied(target: np.ndarray | Tensor) -> int:
    """Number of voxels labelled 1..11."""
    return int(((target > 0) & (target < N_CLASSES)).sum())


def _resolve_file(occ_root: Path, scene: str, frame: str, ext: str, stored, pkl_path: Path) -> Path:
    """``posed_images/<scene>/<frame>.<ext>`` as EmbodiedOcc rebuilds it, else the pkl's own path."""
    cand = occ_root / "posed_images" / scene / f"{frame}.{ext}"
    if cand.exists():
        return cand
    if isinstance(stored, (str, Path)):
        p = Path(stored)
        for q in (p, occ_root / p):
            if q.exists():
                return q
    raise DataError(f"{pkl_path}: {ext} file not found at {cand} (nor at the pkl's {stored!r})")


def load_frame(
    occ_root: Path,
    scene: str,
    frame: str,
    image_hw: tuple[int, int] | None,
    target_axes: str = "yxz",
    target_override: np.ndarray | None = None,
) -> dict:
    """One frame as the loaders return it (see :class:`~.occscannet.OccScanNetDataset`), its
    image and depth resized to ``image_hw`` (None: the stored image's size), with ``image_path``
    the colour image file it was read from.

    ``target_override`` (stored axis order, e.g. EmbodiedOcc's ``local_label``) replaces the pkl's
    ``target_1_4``.
    """
    pkl_path = occ_root / "gathered_data" / scene / f"{frame}.pkl"
    d = read_pickle(pkl_path)
    T = check_pose(require(d, "cam_pose", pkl_path), pkl_path)
    K_native = check_intrinsic(require(d, "intrinsic", pkl_path), pkl_path)
    origin = np.asarray(require(d, "voxel_origin", pkl_path), dtype=np.float64).reshape(-1)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise DataError(f"{pkl_path}: voxel_origin: expected 3 finite metres, got {origin.tolist()}")
    stored = require(d, "target_1_4", pkl_path) if target_override is None else target_override
    stored = check_labels(stored, pkl_path, "target_1_4" if target_override is None else "local_label")
    target = target_to_xyz(stored, target_axes)

    image_path = _resolve_file(occ_root, scene, frame, "jpg", d.get("img"), pkl_path)
    rgb = read_rgb(image_path)
    depth = read_depth_m(_resolve_file(occ_root, scene, frame, "png", d.get("depth_gt"), pkl_path))
    src_hw = rgb.shape[:2]
    image_hw = src_hw if image_hw is None else image_hw
    K = scale_intrinsics(torch.from_numpy(K_native), src_hw, image_hw)
    fov = grid_fov_mask(origin, VOXEL_SIZE_M, LOCAL_DIMS, K.numpy(), T, image_hw)
    return {
        "image": resize_rgb(rgb, image_hw),
        "depth": resize_depth_nearest(depth, image_hw),
        "K": K.float(),
        "T_world_cam": torch.from_numpy(T).float(),
        "voxel_origin": torch.from_numpy(origin).float(),
        "target": torch.from_numpy(target.astype(np.int64)),
        "fov_mask": torch.from_numpy(fov),
        "scene": scene,
        "frame": frame,
        "path": str(pkl_path),
        "image_path": str(image_path),
    }
