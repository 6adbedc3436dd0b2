"""What runs online, on top of the model: :class:`MappingPipeline` (frame in, local occupancy
out, global map on demand) and :class:`FrameSync` (which frame to map, the one sync policy).
The ROS node and the offline runner both drive them.

Names are resolved on first access (PEP 562), so ``tgsformer_core.runtime.threads`` can set
OpenMP's environment before anything imports torch."""

from __future__ import annotations

from typing import TYPE_CHECKING

from tgsformer_core import _lazy_getattr

_PUBLIC = {
    "FrameSync": "tgsformer_core.runtime.frame_sync",
    "FrameSyncConfig": "tgsformer_core.runtime.frame_sync",
    "MappingPipeline": "tgsformer_core.runtime.pipeline",
}
__all__ = ["FrameSync", "FrameSyncConfig", "MappingPipeline"]  # == sorted(_PUBLIC)

if TYPE_CHECKING:
    from tgsformer_core.runtime.frame_sync import FrameSync, FrameSyncConfig
    from tgsformer_core.runtime.pipeline import MappingPipeline


__getattr__ = _lazy_getattr(__name__, _PUBLIC, globals())
