"""A saved map with known objects: two sofas and a chair, Gaussians written straight into the memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SOFA_A = ((1.0, 1.0, 0.04), (2.6, 1.8, 0.8))
SOFA_B = ((4.0, 3.0, 0.04), (5.6, 3.8, 0.8))
CHAIR = ((2.0, 4.0, 0.04), (2.4, 4.4, 0.9))
BOXES = {"sofa_a": (SOFA_A, "sofa"), "sofa_b": (SOFA_B, "sofa"), "chair": (CHAIR, "chair")}
"""name -> ((lo, hi) world box in metres, class)."""


def _blob(lo, hi, cls: str, feature_dim: int):
    import torch

    from tgsformer_core.classes import CLASS_NAMES
    from tgsformer_core.geometry.gaussians import GaussianSet

    g = np.stack(np.meshgrid(*[np.arange(a, b, 0.08) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    logits = torch.full((n, 11), -4.0)
    logits[:, CLASS_NAMES.index(cls) - 1] = 6.0
    return GaussianSet(
        torch.tensor(g, dtype=torch.float32), torch.full((n, 3), 0.05), torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1), torch.full((n,), 0.99), logits, torch.zeros(n, feature_dim)
    )


def write_object_map(path: Path) -> Path:
    """Save the map (shipped model's memory layout) to ``path``; returns it."""
    from tgsformer_core.geometry.gaussians import GaussianSet
    from tgsformer_core.runtime.pipeline import MappingPipeline

    p = MappingPipeline.from_checkpoint()
    d = p.memory.feature_dim
    p.memory.insert(GaussianSet.cat([_blob(*box, cls, d) for box, cls in BOXES.values()]))
    p.save_map(path)
    return path


def which_box(centroid) -> str | None:
    """The crafted object whose box (+- 0.1 m) holds ``centroid``."""
    for name, ((lo, hi), _) in BOXES.items():
        if all(lo[i] - 0.1 <= centroid[i] <= hi[i] + 0.1 for i in range(3)):
            return name
    return None
