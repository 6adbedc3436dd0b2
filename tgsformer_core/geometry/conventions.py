"""Conventions shared by the core, ``msg_conversions``, ``bags`` and the Rerun sink, each written once.

- Quaternions: the core stores ``wxyz`` (``GaussianSet.rotations``); ROS messages and Rerun take
  ``xyzw``. :func:`xyzw_from_wxyz` / :func:`wxyz_from_xyzw` are the only reorderings in the project.
- Intrinsics under resizing: :func:`scale_intrinsics` (plain scaling, no half-pixel shift, as
  ISO / EmbodiedOcc resize ScanNet's 1296x968 frames to 640x480).

Light on purpose (numpy only; torch tensors are handled by duck typing, torch is never imported),
so message conversion code may use it without loading the model stack.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

_WXYZ_TO_XYZW = [1, 2, 3, 0]
_XYZW_TO_WXYZ = [3, 0, 1, 2]


def xyzw_from_wxyz(q_wxyz: Any) -> Any:
    """``q_wxyz: [..., 4]`` (w, x, y, z) -> a new ``[..., 4]`` array / tensor (x, y, z, w)."""
    out = q_wxyz[..., _WXYZ_TO_XYZW]
    return np.ascontiguousarray(out) if isinstance(out, np.ndarray) else out.contiguous()


def wxyz_from_xyzw(q_xyzw: Any) -> Any:
    """``q_xyzw: [..., 4]`` (x, y, z, w) -> a new ``[..., 4]`` array / tensor (w, x, y, z)."""
    out = q_xyzw[..., _XYZW_TO_WXYZ]
    return np.ascontiguousarray(out) if isinstance(out, np.ndarray) else out.contiguous()


def scale_intrinsics(K: Any, src_hw: Sequence[int], dst_hw: Sequence[int]) -> Any:
    """``K: [3, 3]`` pixels for an ``src_hw = (H, W)`` image -> ``[3, 3]`` for the same view resized
    to ``dst_hw``: rows 0 (fx, skew, cx) and 1 (fy, cy) scale by ``W_dst / W_src`` and
    ``H_dst / H_src``. Returns the same kind it was given: a torch tensor (cloned, same dtype) or
    a ``float64`` numpy array. Callers validate ``K`` and the sizes (their own error types)."""
    sx = dst_hw[1] / src_hw[1]
    sy = dst_hw[0] / src_hw[0]
    out = K.clone() if hasattr(K, "clone") else np.array(K, dtype=np.float64, copy=True)
    out[0, :] *= sx
    out[1, :] *= sy
    return out


__all__ = ["scale_intrinsics", "wxyz_from_xyzw", "xyzw_from_wxyz"]
