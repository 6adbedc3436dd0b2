"""What runs online, on top of the model: :class:`MappingPipeline` (frame in, local occupancy
out, global map on demand) and :class:`FrameSync` (which frame to map, the one sync policy).
The ROS node and the offline runner both drive them."""

from tgsformer_core.runtime.frame_sync import FrameSync, FrameSyncConfig
from tgsformer_core.runtime.pipeline import MappingPipeline

__all__ = ["FrameSync", "FrameSyncConfig", "MappingPipeline"]
