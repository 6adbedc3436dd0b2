"""Checks that the node's camera inputs describe one registered RGB-D camera.

The model takes depth *registered* to the colour image: the same optical frame, the same field of
view (any size of the same aspect; it is resized with nearest neighbour). A RealSense gives that
on ``aligned_depth_to_color/image_raw`` (frame_id = the colour optical frame); its raw
``depth/image_rect_raw`` is in ``camera_depth_optical_frame``, a few centimetres away with a
different field of view, and would put every depth pixel in the wrong place. With its own
``depth/camera_info`` the node registers such depth (``depth_registration: auto``,
:mod:`tgsformer_core.geometry.depth_registration`); without one there is nothing to register it
with, and it is dropped (``dropped_depth_unregistered``) with the reason, unless TF says the two
frames coincide.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from tgsformer_core.runtime.tf_tree import TfError

COINCIDE_M = 0.005
COINCIDE_DEG = 0.5


def depth_registration_problem(depth_frame: str, image_frame: str, lookup: Callable[[str, str, int], np.ndarray] | None, stamp_ns: int = 0) -> str | None:
    """Why depth in ``depth_frame`` is not registered to a colour image in ``image_frame`` (None: it is).

    Different names are accepted when TF (``lookup``) gives a transform between them within
    ``COINCIDE_M`` and ``COINCIDE_DEG`` (the same optical frame under two names).
    """
    d, c = depth_frame.lstrip("/"), image_frame.lstrip("/")
    if not d or not c or d == c:
        return None
    fix = (
        "remap depth/camera_info to the depth camera's camera_info so the node registers it (depth_registration:=auto), or "
        "subscribe the depth registered to colour (RealSense: align_depth.enable:=true, aligned_depth_to_color/image_raw; or depth_image_proc/register), or set require_registered_depth:=false"
    )
    if lookup is None:
        return f"depth is in frame '{d}' but the colour image in '{c}', and there is no TF to show they coincide: {fix}"
    try:
        T = lookup(c, d, stamp_ns)
    except TfError as e:
        return f"depth is in frame '{d}' but the colour image in '{c}' ({e}): {fix}"
    moved = float(np.linalg.norm(T[:3, 3]))
    turned = math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(T[:3, :3])) - 1.0) / 2.0))))
    if moved > COINCIDE_M or turned > COINCIDE_DEG:
        return f"depth is in frame '{d}', {moved * 100:.1f} cm and {turned:.1f} deg from the colour frame '{c}': it is not registered to the colour image; {fix}"
    return None
