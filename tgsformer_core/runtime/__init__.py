"""What runs online, on top of the model: :class:`MappingPipeline` (frame in, local occupancy
out, global map on demand). The ROS node and the offline runner both drive it."""

from tgsformer_core.runtime.pipeline import MappingPipeline

__all__ = ["MappingPipeline"]
