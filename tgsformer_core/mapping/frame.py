"""One posed camera observation, the unit of input of every TGSFormer entry point.

The dataset loaders, the offline runner, the ROS node and the demo all build ``Frame`` objects,
so the model sees the same thing whichever way the data arrived.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from tgsformer_core.errors import InputError


@dataclass
class Frame:
    """A batch of ``B`` posed RGB(-D) frames, already resized to the model's input size.

    Attributes:
        image: ``[B, 3, H, W] float32`` RGB in ``[0, 1]``.
        K: ``[B, 3, 3]`` pinhole intrinsics for the ``H x W`` image (pixels).
        T_world_cam: ``[B, 4, 4]`` camera (optical frame: z forward, x right, y down) -> world.
        depth: ``[B, 1, H, W]`` metric depth in metres (0 or NaN = invalid), or None.
        stamp_ns: ``B`` sensor stamps in nanoseconds (informational).
    """

    image: Tensor
    K: Tensor
    T_world_cam: Tensor
    depth: Tensor | None = None
    stamp_ns: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.image.dim() != 4 or self.image.shape[1] != 3:
            raise InputError(f"Frame.image: expected [B, 3, H, W], got {list(self.image.shape)}")
        B, _, H, W = self.image.shape
        if self.K.shape != (B, 3, 3):
            raise InputError(f"Frame.K: expected [{B}, 3, 3], got {list(self.K.shape)}")
        if self.T_world_cam.shape != (B, 4, 4):
            raise InputError(f"Frame.T_world_cam: expected [{B}, 4, 4], got {list(self.T_world_cam.shape)}")
        if not bool(torch.isfinite(self.T_world_cam).all()):
            raise InputError("Frame.T_world_cam: contains NaN or Inf")
        if not bool(torch.isfinite(self.K).all()):
            raise InputError("Frame.K: contains NaN or Inf")
        if self.depth is not None and self.depth.shape != (B, 1, H, W):
            raise InputError(f"Frame.depth: expected [{B}, 1, {H}, {W}], got {list(self.depth.shape)}")

    @property
    def batch_size(self) -> int:
        return int(self.image.shape[0])

    @property
    def image_hw(self) -> tuple[int, int]:
        return int(self.image.shape[2]), int(self.image.shape[3])

    def to(self, device: torch.device | str) -> Frame:
        return Frame(
            self.image.to(device),
            self.K.to(device),
            self.T_world_cam.to(device),
            None if self.depth is None else self.depth.to(device),
            list(self.stamp_ns),
        )

    def __getitem__(self, b: int) -> Frame:
        """The ``b``-th frame as a batch of one."""
        sl = slice(b, b + 1)
        return Frame(
            self.image[sl], self.K[sl], self.T_world_cam[sl],
            None if self.depth is None else self.depth[sl],
            self.stamp_ns[sl] if self.stamp_ns else [],
        )  # fmt: skip
