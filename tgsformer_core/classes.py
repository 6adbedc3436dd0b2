"""The 12 Occ-ScanNet semantic classes, the ignore label and the colour palette.

Class 0 is free space ("empty"); classes 1..11 are the occupied classes that Gaussians carry
logits for (``sem_logits[:, k]`` is class ``k + 1``). Label 255 marks unknown voxels that every
loss and metric ignores.
"""

from __future__ import annotations

import numpy as np

from tgsformer_core.errors import InputError

CLASS_NAMES: tuple[str, ...] = (
    "empty",
    "ceiling",
    "floor",
    "wall",
    "window",
    "chair",
    "bed",
    "sofa",
    "table",
    "tvs",
    "furniture",
    "objects",
)
"""Names indexed by label value."""

N_CLASSES: int = len(CLASS_NAMES)
"""Number of labels including empty (C = 12)."""

N_OCCUPIED_CLASSES: int = N_CLASSES - 1
"""Number of semantic logits per Gaussian (C - 1 = 11)."""

OCCUPIED_CLASS_NAMES: tuple[str, ...] = CLASS_NAMES[1:]
"""The classes a metric's ``per_class`` has (labels ``1 .. C-1``: every class but empty)."""

EMPTY: int = 0
IGNORE_INDEX: int = 255

PALETTE: np.ndarray = np.array(
    [
        (128, 128, 128),  # 0 empty (never drawn as occupied)
        (255, 202, 251),  # 1 ceiling
        (208, 192, 122),  # 2 floor
        (199, 210, 255),  # 3 wall
        (82, 42, 127),  # 4 window
        (224, 250, 30),  # 5 chair
        (255, 0, 65),  # 6 bed
        (144, 177, 144),  # 7 sofa
        (246, 110, 31),  # 8 table
        (0, 216, 0),  # 9 tvs
        (135, 177, 214),  # 10 furniture
        (1, 92, 121),  # 11 objects
    ],
    dtype=np.uint8,
)
"""RGB colour per label, ``[12, 3] uint8`` (ISO's palette for 1..11)."""


def class_name(label: int) -> str:
    """Name of a label value, ``"unknown"`` for 255."""
    if label == IGNORE_INDEX:
        return "unknown"
    if not 0 <= label < N_CLASSES:
        raise InputError(f"label: expected 0..{N_CLASSES - 1} or {IGNORE_INDEX}, got {label}")
    return CLASS_NAMES[label]
