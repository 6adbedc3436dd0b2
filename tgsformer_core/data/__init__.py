"""Datasets: Occ-ScanNet and EmbodiedOcc-ScanNet loaders, Temporal-Occ-ScanNet windows, photometric
augmentation, and a synthetic indoor benchmark written in both on-disk formats.

Modules: :mod:`.occscannet` (per frame), :mod:`.embodied` (per scene), :mod:`.temporal`
(window sampler), :mod:`.augment`, :mod:`.synthetic` (generator; CLI
``python -m tgsformer_core.data.synthetic``). Format facts live in :mod:`._formats`.
"""

from tgsformer_core.data._io import DataError
from tgsformer_core.data.augment import AppearanceAugmentConfig, PhotometricConfig, appearance_augment, photometric_augment
from tgsformer_core.data.embodied import EmbodiedScanNetDataset, global_grid
from tgsformer_core.data.occscannet import (
    OccScanNetDataset,
    collate_frames,
    frame_from_batch,
)
from tgsformer_core.data.temporal import TemporalWindowSampler, pad_window

__all__ = [
    "AppearanceAugmentConfig",
    "DataError",
    "EmbodiedScanNetDataset",
    "OccScanNetDataset",
    "PhotometricConfig",
    "TemporalWindowSampler",
    "appearance_augment",
    "collate_frames",
    "frame_from_batch",
    "global_grid",
    "pad_window",
    "photometric_augment",
]
