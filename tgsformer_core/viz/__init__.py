"""Visualisation: the Rerun sink of a mapping run, its loopback-only viewer server, and a still
preview picture. ``rerun`` and matplotlib are imported lazily, so importing this is cheap."""

from tgsformer_core.viz._arrays import occupied_voxels, subsample_indices
from tgsformer_core.viz.preview import render_preview_from_rrd
from tgsformer_core.viz.rerun_sink import (
    CAMERA,
    DEPTH,
    DEPTH_ENCODINGS,
    GAUSSIANS,
    IMAGE,
    LOCAL_BOXES_MAX,
    LOCAL_OCCUPANCY,
    MAP,
    METRICS,
    SINKS,
    TEXT_LEVELS,
    TEXT_LOG,
    WORLD,
    RerunVisualizer,
)
from tgsformer_core.viz.server import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, loopback_host

__all__ = [
    "CAMERA",
    "DEFAULT_GRPC_PORT",
    "DEFAULT_WEB_PORT",
    "DEPTH",
    "DEPTH_ENCODINGS",
    "GAUSSIANS",
    "IMAGE",
    "LOCAL_BOXES_MAX",
    "LOCAL_OCCUPANCY",
    "MAP",
    "METRICS",
    "RerunVisualizer",
    "SINKS",
    "TEXT_LEVELS",
    "TEXT_LOG",
    "WORLD",
    "loopback_host",
    "occupied_voxels",
    "render_preview_from_rrd",
    "subsample_indices",
]
