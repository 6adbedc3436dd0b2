"""The network's voxel-key decisions, observed and (for the golden check) overridden.

Several steps of the model turn a float coordinate into an integer voxel key with
``floor(x / voxel_size_m)`` (:func:`tgsformer_core.geometry.cavf.voxel_keys`): the GSE's sparse
self-encoding (camera frame, ``sparse_voxel_m``), CAVF and the memory's hash (world frame). Such a
step is discontinuous: a coordinate within float rounding of a voxel face can land on either side
on two CPUs whose matrix kernels round differently (MKL's AVX-512 and AVX2 ``sgemm`` paths), and
the neighbourhood a Gaussian sees then differs, which can move class probabilities far more than
rounding (see ``bags/golden_numerics.py`` and the golden check's notes).

Sensor depth makes this common rather than rare: depth arrives in whole millimetres, so the
camera-frame ``z`` of a lifted Gaussian is exactly a multiple of ``sparse_voxel_m`` (0.12 m) for
one Gaussian in 120, and the world -> camera round trip leaves it one ulp either side of the face.

While a :class:`DecisionProbe` is active (a context manager; one at a time, not thread-safe: the
golden tools run the model on one thread), every :func:`voxel_keys` call reports its inputs and
keys to it, and the probe may return other keys (flip chosen decisions to the other side of
their face). Inactive, the cost is one ``is None`` test per call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

FLOAT32_EPS = float(torch.finfo(torch.float32).eps)


@dataclass(frozen=True)
class NearFaceDecision:
    """One coordinate whose voxel key is within ``tol`` of a face.

    Identified by the order of the :func:`voxel_keys` calls since the probe started (``call``),
    the row (Gaussian) and the axis within that call."""

    call: int
    row: int
    axis: int
    site: str
    margin_m: float
    """Distance of the coordinate from the nearest face (metres, computed in float64)."""
    coord_m: float
    """The coordinate (``x - origin``, metres)."""
    key: int
    """The key floor() gave."""

    @property
    def ident(self) -> tuple[int, int, int]:
        return (self.call, self.row, self.axis)


def rounding_tolerance_m(coords: Tensor, ulps: float) -> Tensor:  # [N, 3] -> [N]
    """``ulps`` float32 epsilons of the largest coordinate magnitude of each row (at least 1 m).

    The error of a coordinate computed through a 3x3 transform is bounded by a few ulps of its
    operands' magnitude, not of the coordinate itself (``x_cam = 0`` on the optical axis)."""
    scale = coords.detach().abs().amax(-1).clamp_min(1.0).double()
    return scale * (ulps * FLOAT32_EPS)


@dataclass
class DecisionProbe:
    """Records near-face decisions of every :func:`voxel_keys` call while active; flips some.

    Args:
        tol_ulps: a decision is *near* when its coordinate is within this many float32 epsilons
            (of the row's largest coordinate, see :func:`rounding_tolerance_m`) of a face.
        flip: identities ``(call, row, axis)`` whose key is moved to the other side of its face
            (only near decisions are flipped; an identity that is not near is ignored and stays
            in :attr:`unmatched_flips`).
    """

    tol_ulps: float = 16.0
    flip: frozenset[tuple[int, int, int]] = frozenset()
    near: list[NearFaceDecision] = field(default_factory=list)
    calls: int = 0
    flipped: list[NearFaceDecision] = field(default_factory=list)

    def __enter__(self) -> DecisionProbe:
        global _ACTIVE
        if _ACTIVE is not None:
            raise RuntimeError("a DecisionProbe is already active")
        _ACTIVE = self
        return self

    def __exit__(self, *exc) -> None:
        global _ACTIVE
        _ACTIVE = None

    @property
    def unmatched_flips(self) -> set[tuple[int, int, int]]:
        return set(self.flip) - {d.ident for d in self.flipped}

    def observe(
        self,
        rel: Tensor,  # [N, 3] coordinates minus origin, metres
        voxel_size_m: float,
        keys: Tensor,  # [N, 3] int64 floor(rel / voxel_size_m)
        site: str,
    ) -> Tensor:  # [N, 3] int64, flipped where asked
        call = self.calls
        self.calls += 1
        if rel.numel() == 0:
            return keys
        f = rel.detach().double() / voxel_size_m
        face = torch.round(f)
        margin = (f - face).abs() * voxel_size_m  # [N, 3] metres to the nearest face
        near = margin <= rounding_tolerance_m(rel, self.tol_ulps)[:, None]
        if not bool(near.any()):
            return keys
        out = keys
        for row, axis in near.nonzero().tolist():
            d = NearFaceDecision(call, row, axis, site, float(margin[row, axis]), float(rel[row, axis]), int(keys[row, axis]))
            self.near.append(d)
            if d.ident in self.flip:
                if out is keys:
                    out = keys.clone()
                # the face is between keys face-1 and face: move to the side floor() did not take
                k = int(face[row, axis])
                out[row, axis] = k - 1 if int(keys[row, axis]) == k else k
                self.flipped.append(d)
        return out


_ACTIVE: DecisionProbe | None = None


def active_probe() -> DecisionProbe | None:
    """The probe in force (None almost always)."""
    return _ACTIVE
