"""TGSFormer core: Gaussians, splatting, fusion, memory, network, data, training (no ROS).

Layers, each importing only the ones above it::

    classes, errors         shared constants and the error base
    geometry/               GaussianSet, VoxelGrid, camera, splat_to_grid, CAVF, confidence
    mapping/                Frame (a posed observation), GaussianMemory (persistent state)
    models/                 config + presets, the network (TGSFormer), checkpoints
    runtime/                MappingPipeline: what the node and the offline runner drive
    training/, evaluation/  two-stage training, losses; metrics and the paper's protocols
    data/                   Occ-ScanNet / EmbodiedOcc loaders, the synthetic benchmark
    viz/                    Rerun sink, loopback viewer server, preview picture

The flat public API is re-exported here (as gsplat's ``__init__`` does); heavy optional parts
(transformers, rerun, matplotlib) are imported only when used.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

# Public name -> the module that defines it. Resolved on first access (PEP 562), so that
# ``import tgsformer_core.classes`` (used by msg_conversions) does not import torch.
_PUBLIC = {
    "GaussianSet": "tgsformer_core.geometry.gaussians",
    "VoxelGrid": "tgsformer_core.geometry.grid",
    "splat_to_grid": "tgsformer_core.geometry.splat",
    "voxel_fusion": "tgsformer_core.geometry.cavf",
    "primitive_confidence": "tgsformer_core.geometry.confidence",
    "Frame": "tgsformer_core.mapping.frame",
    "GaussianMemory": "tgsformer_core.mapping.memory",
    "TGSFormer": "tgsformer_core.models.tgsformer",
    "MappingPipeline": "tgsformer_core.runtime.pipeline",
}

__all__ = [
    "Frame",
    "GaussianMemory",
    "GaussianSet",
    "MappingPipeline",
    "TGSFormer",
    "VoxelGrid",
    "primitive_confidence",
    "splat_to_grid",
    "voxel_fusion",
]  # == sorted(_PUBLIC); a test checks

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from tgsformer_core.geometry.cavf import voxel_fusion
    from tgsformer_core.geometry.confidence import primitive_confidence
    from tgsformer_core.geometry.gaussians import GaussianSet
    from tgsformer_core.geometry.grid import VoxelGrid
    from tgsformer_core.geometry.splat import splat_to_grid
    from tgsformer_core.mapping.frame import Frame
    from tgsformer_core.mapping.memory import GaussianMemory
    from tgsformer_core.models.tgsformer import TGSFormer
    from tgsformer_core.runtime.pipeline import MappingPipeline


# The one lazy-export mechanism of the package __init__ files (this one, geometry, runtime):
# light packages stay importable without torch (msg_conversions uses geometry.conventions;
# runtime.threads sets OpenMP's environment before torch loads).
def _lazy_getattr(package: str, table: dict[str, str], namespace: dict[str, Any]) -> Callable[[str], Any]:
    """``__getattr__`` for ``package``: ``table[name]`` is imported on first access and the value is
    stored in ``namespace`` (the package's ``globals()``), so later lookups skip this function."""

    def __getattr__(name: str) -> Any:
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        namespace[name] = value
        return value

    return __getattr__


__getattr__ = _lazy_getattr(__name__, _PUBLIC, globals())


def __dir__() -> list[str]:
    return sorted([*globals(), *_PUBLIC])
