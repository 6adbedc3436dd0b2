"""3D semantic Gaussian primitives and the quaternion / covariance helpers they need.

Glossary of dimension letters used across ``tgsformer_core``:

- ``N``: Gaussians, ``M``: fused Gaussians / memory slots, ``P``: query points,
- ``V``: voxels, ``X, Y, Z``: grid dims, ``C``: classes incl. empty (12), ``C-1``: logits (11),
- ``D``: feature channels, ``B``: batch, ``H, W``: image rows / columns.

Quaternions are ``(w, x, y, z)`` everywhere in the core (ROS's ``x, y, z, w`` is converted in
``msg_conversions.poses`` only). Units are metres; Gaussian means live in the world frame.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from tgsformer_core.classes import N_OCCUPIED_CLASSES
from tgsformer_core.errors import InputError

UNIT_QUAT_TOL = 1e-3
"""Largest accepted deviation of ``|q|`` from 1 where unit quaternions are required."""


def normalize_quat(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Unit quaternions. ``q: [..., 4] (w, x, y, z)`` -> ``[..., 4]``."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_to_rotmat(q: Tensor) -> Tensor:
    """Rotation matrices of unit quaternions. ``q: [..., 4] (w, x, y, z)`` -> ``[..., 3, 3]``."""
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(R: Tensor) -> Tensor:
    """Unit quaternions ``[..., 4] (w, x, y, z)`` with ``w >= 0`` of rotations ``R: [..., 3, 3]``."""
    m = R
    t = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack([1 + t, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - t, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - t, m[..., 1, 2] + m[..., 2, 1]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - t], -1),
        ],
        dim=-2,
    )  # [..., 4 candidates, 4]; the candidate with the largest diagonal term is well conditioned
    diag = torch.stack([t, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = diag.argmax(-1, keepdim=True)[..., None].expand(*diag.shape[:-1], 1, 4)
    q = normalize_quat(torch.gather(cands, -2, best).squeeze(-2))
    return torch.where(q[..., :1] < 0, -q, q)


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``). ``[..., 4] wxyz`` each."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def covariance(scales: Tensor, rotations: Tensor) -> Tensor:
    """World covariances ``R S S^T R^T``. ``scales: [N, 3] m``, ``rotations: [N, 4] wxyz`` -> ``[N, 3, 3]``."""
    R = quat_to_rotmat(rotations)
    RS = R * scales[..., None, :]
    return RS @ RS.transpose(-1, -2)


def inverse_covariance(scales: Tensor, rotations: Tensor) -> Tensor:
    """``Sigma^-1 = R S^-2 R^T`` without a matrix inverse. Same shapes as :func:`covariance`."""
    R = quat_to_rotmat(rotations)
    RSi = R / scales[..., None, :]
    return RSi @ RSi.transpose(-1, -2)


def _check(name: str, t: object, shape: tuple, n: int | None, values: bool = True) -> None:
    if not isinstance(t, Tensor):
        raise TypeError(f"GaussianSet.{name}: expected a torch.Tensor, got {type(t).__name__}")
    if not t.is_floating_point():
        raise InputError(f"GaussianSet.{name}: expected a floating dtype, got {t.dtype}")
    if t.dim() != len(shape) or any(s is not None and s != a for s, a in zip(shape, t.shape)):
        want = "[" + ", ".join("N" if s is None else str(s) for s in shape) + "]"
        raise InputError(f"GaussianSet.{name}: expected shape {want}, got {list(t.shape)}")
    if n is not None and t.shape[0] != n:
        raise InputError(f"GaussianSet.{name}: expected {n} rows like means, got {t.shape[0]}")
    if values and t.numel() and not bool(torch.isfinite(t).all()):
        raise InputError(f"GaussianSet.{name}: contains NaN or Inf")


_value_checks = threading.local()


@contextlib.contextmanager
def value_checks_deferred() -> Iterator[None]:
    """Within this block (in this thread only), constructing a :class:`GaussianSet` checks types,
    shapes, dtypes and devices but not the values (finite, ``scales > 0``, unit quaternions,
    opacities in ``[0, 1]``): those checks cost a few full passes over every tensor, ~20 times per
    embodied step. The caller takes over: it calls :meth:`GaussianSet.validate` on what leaves
    the block (``TGSFormer.step`` does on the set it writes to the memory)."""
    prev = getattr(_value_checks, "deferred", False)
    _value_checks.deferred = True
    try:
        yield
    finally:
        _value_checks.deferred = prev


def value_checks_are_deferred() -> bool:
    """True inside :func:`value_checks_deferred` in this thread."""
    return getattr(_value_checks, "deferred", False)


@dataclass
class GaussianSet:
    """A set of ``N`` semantic 3D Gaussians (all tensors share dtype and device).

    Attributes:
        means: ``[N, 3]`` centres in metres, world frame.
        scales: ``[N, 3]`` standard deviations along the Gaussian's own axes, metres, ``> 0``.
        rotations: ``[N, 4]`` unit quaternions ``(w, x, y, z)``, Gaussian axes -> world.
        opacities: ``[N]`` occupancy weight ``a`` in ``[0, 1]``.
        sem_logits: ``[N, C-1]`` logits of the 11 occupied classes (column k = class k+1).
        features: ``[N, D]`` embeddings carried through the network and the memory, or None.

    Construction validates shapes, dtypes and values and raises ``ValueError`` naming the field;
    inside :func:`value_checks_deferred` only shapes, dtypes and devices (then :meth:`validate`).
    """

    means: Tensor
    scales: Tensor
    rotations: Tensor
    opacities: Tensor
    sem_logits: Tensor
    features: Tensor | None = None

    def __post_init__(self) -> None:
        self._run_checks(values=not getattr(_value_checks, "deferred", False))

    def validate(self) -> GaussianSet:
        """Run every check of the constructor, values included (also inside
        :func:`value_checks_deferred`); returns self. Raises ``ValueError`` naming the field."""
        self._run_checks(values=True)
        return self

    def _run_checks(self, values: bool) -> None:
        _check("means", self.means, (None, 3), None, values)
        n = self.means.shape[0]
        _check("scales", self.scales, (None, 3), n, values)
        _check("rotations", self.rotations, (None, 4), n, values)
        _check("opacities", self.opacities, (None,), n, values)
        _check("sem_logits", self.sem_logits, (None, N_OCCUPIED_CLASSES), n, values)
        if self.features is not None:
            _check("features", self.features, (None, None), n, values)
        for f in fields(self):
            t = getattr(self, f.name)
            if t is None:
                continue
            if t.device != self.means.device:
                raise InputError(f"GaussianSet.{f.name}: on {t.device}, means on {self.means.device}")
            if t.dtype != self.means.dtype:
                raise InputError(f"GaussianSet.{f.name}: dtype {t.dtype}, means have {self.means.dtype}")
        if n == 0 or not values:
            return
        with torch.no_grad():
            smin = float(self.scales.min())
            if smin <= 0:
                raise InputError(f"GaussianSet.scales: expected > 0 metres, got min {smin:g}")
            qdev = float((self.rotations.norm(dim=-1) - 1).abs().max())
            if qdev > UNIT_QUAT_TOL:
                raise InputError(
                    f"GaussianSet.rotations: expected unit quaternions (|q|-1 <= {UNIT_QUAT_TOL}), "
                    f"got max deviation {qdev:.3g}; normalise with normalize_quat()"
                )
            omin, omax = float(self.opacities.min()), float(self.opacities.max())
            if omin < 0 or omax > 1:
                raise InputError(f"GaussianSet.opacities: expected values in [0, 1], got [{omin:g}, {omax:g}]")

    # -- container protocol ------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.means.shape[0])

    def _map(self, fn) -> GaussianSet:
        return GaussianSet(**{f.name: (None if getattr(self, f.name) is None else fn(getattr(self, f.name))) for f in fields(self)})

    def __getitem__(self, index: Tensor | slice | int | Sequence[int]) -> GaussianSet:
        """Subset by a slice, a ``[K] int64`` index or an ``[N] bool`` mask (an int keeps the row)."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return self._map(lambda t: t[index])

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def dtype(self) -> torch.dtype:
        return self.means.dtype

    @property
    def feature_dim(self) -> int:
        return 0 if self.features is None else int(self.features.shape[1])

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> GaussianSet:
        return self._map(lambda t: t.to(device=device, dtype=dtype))

    def detach(self) -> GaussianSet:
        return self._map(lambda t: t.detach())

    def clone(self) -> GaussianSet:
        """A copy with its own storage (outside ``torch.inference_mode``: ordinary tensors)."""
        return self._map(lambda t: t.clone())

    def replace(self, **changes: Tensor | None) -> GaussianSet:
        """A copy with some attributes replaced (validated again)."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(kw)
        if unknown:
            raise InputError(f"GaussianSet.replace: unknown fields {sorted(unknown)}")
        kw.update(changes)
        return GaussianSet(**kw)

    def covariances(self) -> Tensor:
        """``[N, 3, 3]`` world covariances."""
        return covariance(self.scales, self.rotations)

    def nbytes(self) -> int:
        """Bytes held by the attribute and feature tensors."""
        return sum(getattr(self, f.name).element_size() * getattr(self, f.name).numel() for f in fields(self) if getattr(self, f.name) is not None)

    @staticmethod
    def empty(feature_dim: int = 0, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> GaussianSet:
        """A set with no Gaussians (``features`` is None when ``feature_dim == 0``)."""
        z = lambda *s: torch.zeros(*s, device=device, dtype=dtype)  # noqa: E731
        return GaussianSet(z(0, 3), z(0, 3) + 1, z(0, 4), z(0), z(0, N_OCCUPIED_CLASSES), z(0, feature_dim) if feature_dim else None)

    @staticmethod
    def cat(sets: Iterable[GaussianSet]) -> GaussianSet:
        """Concatenate along N. Either every set has features of one width or none has."""
        sets = list(sets)
        if not sets:
            raise InputError("GaussianSet.cat: expected at least one set")
        has_feat = {s.features is not None for s in sets}
        if len(has_feat) != 1:
            raise InputError("GaussianSet.cat: some sets have features and some do not")
        return GaussianSet(
            **{f.name: (None if getattr(sets[0], f.name) is None else torch.cat([getattr(s, f.name) for s in sets])) for f in fields(GaussianSet)}
        )
