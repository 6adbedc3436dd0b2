"""Occ-ScanNet loader (monocular, per frame): real Occ-ScanNet, Occ-ScanNet-mini and our synthetic copy.

Each item is one posed frame::

    image        [3, H, W] float32 RGB in [0, 1], resized (bilinear, antialiased) to image_hw
    depth        [1, H, W] float32 metres (0 = invalid), resized by nearest neighbour
    K            [3, 3]    float32 intrinsics for image_hw (the pkl's intrinsic[:3, :3] scaled by
                           W / W_jpg and H / H_jpg, as ISO and EmbodiedOcc do)
    T_world_cam  [4, 4]    float32 camera (OpenCV optical frame) -> world (the pkl's cam_pose)
    voxel_origin [3]       float32 world corner of voxel (0, 0, 0)
    target       [60, 60, 36] int64 labels indexed [x, y, z], aligned with
                           VoxelGrid(voxel_origin, 0.08, (60, 60, 36)).centers() (255 = unknown)
    fov_mask     [60, 60, 36] bool: the voxel centre projects inside the image_hw image, z > 0
    scene, frame, path     str (path = the frame's pkl)

Bad samples. A sample whose files are missing or unreadable, whose pose is non-finite or not a
rigid transform, whose labels are out of range, or whose target has fewer than
``min_occupied_voxels`` occupied voxels (default 1: all-empty and all-unknown targets are
dropped, like EmbodiedOcc's filtered lists) is reported once by path (``logging`` warning on
``tgsformer.data``) and skipped: ``dataset[i]`` then returns the nearest good frame *of the same
scene* (later frames first, then earlier ones, so temporal windows never mix scenes), or, if the
whole scene is bad, the next good sample after it (wrapping around). ``prefilter=True`` instead
checks every sample at construction (reads the whole split) and drops the bad ones so that
indices map 1:1 to good samples.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils.data import Dataset

from tgsformer_core.data._formats import OCC_LIST_CANDIDATES, resolve_occ_root
from tgsformer_core.data._io import DataError, load_frame, n_occupied
from tgsformer_core.mapping.frame import Frame

log = logging.getLogger("tgsformer.data")


@dataclass(frozen=True)
class FrameRef:
    scene: str
    frame: str


def parse_list_line(line: str) -> FrameRef | None:
    """``gathered_data/<scene>/<frame>.pkl`` (any prefix) -> ``FrameRef``; blank lines -> None."""
    s = line.strip().replace("\\", "/")
    if not s:
        return None
    parts = s.split("/")
    if len(parts) < 2 or not parts[-1].endswith(".pkl"):
        raise DataError(f"split list line: expected '.../<scene>/<frame>.pkl', got {line!r}")
    return FrameRef(parts[-2], parts[-1][: -len(".pkl")])


def _frame_key(ref: FrameRef) -> tuple:
    return (ref.scene, int(ref.frame) if ref.frame.isdigit() else 0, ref.frame)


def find_split_list(root: Path, split: str, variant: str = "full") -> Path:
    key = ("val" if split in ("val", "test") else split, variant)
    if key not in OCC_LIST_CANDIDATES:
        raise DataError(f"split, variant: expected train|val and full|mini, got {split!r}, {variant!r}")
    for name in OCC_LIST_CANDIDATES[key]:
        if (root / name).is_file():
            return root / name
    raise FileNotFoundError(f"{root}: no split list for {split!r} ({variant}); looked for {list(OCC_LIST_CANDIDATES[key])}")


class OccScanNetDataset(Dataset):
    """Per-frame Occ-ScanNet dataset (see the module docstring for items and the skip policy).

    Args:
        root: Occ-ScanNet folder (with ``gathered_data/``) or a folder holding ``occscannet/``.
        split: ``"train"`` or ``"val"`` (``"test"`` is an alias of ``"val"``).
        image_hw: output image size ``(H, W)``.
        augment: apply :func:`~.augment.photometric_augment` to the image, seeded by
            ``(seed, epoch, index)`` so it is reproducible (see :meth:`set_epoch`).
        variant: ``"full"`` or ``"mini"`` (EmbodiedOcc's ``*_mini_final.txt`` lists).
        list_file: explicit split list (overrides ``split`` / ``variant`` lookup).
        target_axes: stored order of ``target_1_4``: ``"yxz"`` (EmbodiedOcc / SplatSSC reading,
            default, and our synthetic files) or ``"xyz"`` (ISO's reading).
        min_occupied_voxels: samples with fewer occupied (1..11) target voxels are skipped.
        prefilter: validate every sample now and keep only the good ones.
        max_skip: give up (``DataError``) after trying this many bad samples for one index.
        seed: augmentation seed.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        image_hw: tuple[int, int] = (240, 320),
        augment: bool = False,
        variant: str = "full",
        list_file: str | Path | None = None,
        target_axes: str = "yxz",
        min_occupied_voxels: int = 1,
        prefilter: bool = False,
        max_skip: int = 64,
        seed: int = 0,
    ) -> None:
        if len(image_hw) != 2 or min(image_hw) <= 0:
            raise DataError(f"image_hw: expected (H, W) > 0, got {image_hw!r}")
        if target_axes not in ("yxz", "xyz"):
            raise DataError(f"target_axes: expected 'yxz' or 'xyz', got {target_axes!r}")
        self.root = resolve_occ_root(Path(root))
        self.split = split
        self.image_hw = (int(image_hw[0]), int(image_hw[1]))
        self.augment = bool(augment)
        self.target_axes = target_axes
        self.min_occupied_voxels = int(min_occupied_voxels)
        self.max_skip = int(max_skip)
        self.seed = int(seed)
        self.epoch = 0
        self.list_file = Path(list_file) if list_file is not None else find_split_list(self.root, split, variant)
        refs = [r for r in (parse_list_line(line) for line in self.list_file.read_text().splitlines()) if r is not None]
        self.refs: list[FrameRef] = sorted(set(refs), key=_frame_key)
        self._bad: set[int] = set()
        self._index_scenes()
        if prefilter:
            good = []
            for i, ref in enumerate(self.refs):
                try:
                    self._load(i)
                    good.append(ref)
                except DataError as e:
                    self._report(i, e)
            self.refs = good
            self._bad = set()
            self._index_scenes()
        if not self.refs:
            raise DataError(f"{self.list_file}: no usable samples")

    def _index_scenes(self) -> None:
        self._scene_bounds: list[tuple[int, int]] = []
        start = 0
        for i in range(1, len(self.refs) + 1):
            if i == len(self.refs) or self.refs[i].scene != self.refs[start].scene:
                self._scene_bounds.extend([(start, i)] * (i - start))
                start = i

    def _candidates(self, index: int):
        """``index``, then later and earlier frames of its scene, then the following samples."""
        s0, s1 = self._scene_bounds[index]
        yield from range(index, s1)
        yield from range(index - 1, s0 - 1, -1)
        n = len(self.refs)
        for k in range(1, n - (s1 - s0) + 1):
            yield (s1 - 1 + k) % n

    # -------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.refs)

    def scene_of_index(self) -> list[str]:
        """Scene name of every index (frames of a scene are contiguous and in frame order)."""
        return [r.scene for r in self.refs]

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    @property
    def bad_indices(self) -> set[int]:
        """Indices found bad so far (in this process)."""
        return set(self._bad)

    def pkl_path(self, index: int) -> Path:
        r = self.refs[index]
        return self.root / "gathered_data" / r.scene / f"{r.frame}.pkl"

    def _report(self, index: int, err: Exception) -> None:
        if index not in self._bad:
            self._bad.add(index)
            log.warning("skipping bad sample %s: %s", self.pkl_path(index), err)

    def _load(self, index: int) -> dict[str, Any]:
        r = self.refs[index]
        item = load_frame(self.root, r.scene, r.frame, self.image_hw, self.target_axes)
        n = n_occupied(item["target"])
        if n < self.min_occupied_voxels:
            raise DataError(f"{item['path']}: target_1_4: {n} occupied voxels < min_occupied_voxels={self.min_occupied_voxels}")
        return item

    def __getitem__(self, index: int) -> dict[str, Any]:
        n = len(self.refs)
        if not -n <= index < n:
            raise IndexError(f"index {index} out of range for {n} samples")
        index %= n
        tried = 0
        for i in self._candidates(index):
            if i in self._bad:
                continue
            if tried >= self.max_skip:
                break
            tried += 1
            try:
                item = self._load(i)
            except DataError as e:
                self._report(i, e)
                continue
            if self.augment:
                from tgsformer_core.data.augment import photometric_augment

                g = torch.Generator().manual_seed(((self.seed * 1_000_003 + self.epoch) * 1_000_033 + i) % (2**63))
                item["image"] = photometric_augment(item["image"], generator=g)
            return item
        raise DataError(f"{self.list_file}: no good sample found from index {index} ({tried} tried, {len(self._bad)} known bad)")


def collate_frames(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack per-frame dicts into a batch: tensors -> ``[B, ...]``, everything else -> lists."""
    if not items:
        raise DataError("collate_frames: expected at least one item, got 0")
    out: dict[str, Any] = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        if isinstance(vals[0], Tensor):
            shapes = {tuple(v.shape) for v in vals}
            if len(shapes) != 1:
                raise DataError(f"collate_frames: {k}: expected equal shapes, got {sorted(shapes)}")
            out[k] = torch.stack(vals)
        else:
            out[k] = vals
    return out


def frame_from_batch(batch: dict[str, Any]) -> Frame:
    """A :class:`~tgsformer_core.mapping.frame.Frame` from a collated batch (or a single item)."""
    image = batch["image"]
    if image.dim() == 3:  # one uncollated item
        batch = collate_frames([batch])
        image = batch["image"]
    return Frame(image=image, K=batch["K"], T_world_cam=batch["T_world_cam"], depth=batch.get("depth"), stamp_ns=[])
