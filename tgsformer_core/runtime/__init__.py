"""What runs online, on top of the model: :class:`MappingPipeline` (frame in, local occupancy
out, global map on demand). The ROS node and the offline runner both drive it.

``MappingPipeline`` is resolved on first access (PEP 562), so ``tgsformer_core.runtime.threads``
can set OpenMP's environment before anything imports torch."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["MappingPipeline"]

if TYPE_CHECKING:
    from tgsformer_core.runtime.pipeline import MappingPipeline


def __getattr__(name: str) -> Any:
    if name == "MappingPipeline":
        from tgsformer_core.runtime.pipeline import MappingPipeline

        return MappingPipeline
    raise AttributeError(f"module 'tgsformer_core.runtime' has no attribute {name!r}")
