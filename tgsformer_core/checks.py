"""The one place for the argument checks repeated across the project (as kornia's ``core/check``).

Each check either returns the (converted) value or raises: ``TypeError`` for a value of the wrong
type, :class:`~tgsformer_core.errors.InputError` (a ``ValueError``) for a value of the right type
but out of range. Messages read ``"<name>: expected <what>, got <actual>"``. No torch import at
module level: this is used by ``msg_conversions`` and ``bags`` too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from tgsformer_core.errors import InputError


def check_number(name: str, value: Any, *, error: type[Exception] = InputError) -> float:
    """``value`` as a finite ``float``; bools and non-numbers raise ``TypeError``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise TypeError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name}: expected a number, got {value!r}") from err
    if not math.isfinite(v):
        raise error(f"{name}: expected a finite number, got {value!r}")
    return v


def check_positive(name: str, value: Any, *, allow_zero: bool = False, error: type[Exception] = InputError) -> float:
    """``value`` as a finite ``float`` that is ``> 0`` (``>= 0`` with ``allow_zero``)."""
    v = check_number(name, value, error=error)
    if v < 0 or (v == 0 and not allow_zero):
        raise error(f"{name}: expected a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def check_in_range(name: str, value: Any, lo: float, hi: float, *, error: type[Exception] = InputError) -> float:
    """``value`` as a finite ``float`` in the closed interval ``[lo, hi]``."""
    v = check_number(name, value, error=error)
    if not lo <= v <= hi:
        raise error(f"{name}: expected a number in [{lo}, {hi}], got {value!r}")
    return v


def check_image_hw(image_hw: Sequence[int], name: str = "image_hw") -> tuple[int, int]:
    """``(H, W)`` as positive ints, or an :class:`InputError` naming ``name``."""
    try:
        H, W = (int(s) for s in image_hw)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected (H, W) positive ints, got {image_hw!r}") from None
    if H <= 0 or W <= 0:
        raise InputError(f"{name}: expected (H, W) positive ints, got {image_hw!r}")
    return H, W


def check_shape(name: str, x: Any, shape: Sequence[int | None], *, error: type[Exception] = InputError) -> None:
    """``x.shape`` matches ``shape`` (``None`` = any size along that axis); a value without a
    ``shape`` raises ``TypeError``."""
    actual = getattr(x, "shape", None)
    if actual is None:
        raise TypeError(f"{name}: expected an array or tensor of shape {_shape_str(shape)}, got {type(x).__name__}")
    actual = tuple(int(s) for s in actual)
    if len(actual) != len(shape) or any(want is not None and want != got for want, got in zip(shape, actual, strict=False)):
        raise error(f"{name}: expected shape {_shape_str(shape)}, got {list(actual)}")


def _shape_str(shape: Sequence[int | None]) -> str:
    return "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"


__all__ = ["check_in_range", "check_number", "check_positive", "check_shape"]
