"""Field access and number checks shared by the readers (wrong types -> ConversionTypeError)."""

from __future__ import annotations

from typing import Any

import numpy as np

from msg_conversions.errors import ConversionError, ConversionTypeError


def field_of(msg: Any, name: str, what: str) -> Any:
    """``msg.<name>``; ConversionTypeError naming ``what`` message was expected when it is missing."""
    try:
        return getattr(msg, name)
    except AttributeError as err:
        raise ConversionTypeError(name, f"{what} with a {name!r} field", type(msg).__name__) from err


def int_field(msg: Any, name: str, what: str) -> int:
    """``int(msg.<name>)``: ConversionTypeError when missing or not an integer (bools and floats too)."""
    value = field_of(msg, name, what)
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise ConversionTypeError(name, "an integer", f"{type(value).__name__} {value!r:.40}")
    return int(value.__index__())


def flag_field(msg: Any, name: str, what: str) -> bool:
    """A ``bool`` / ``uint8`` flag field (``is_bigendian``) as ``bool``; ConversionTypeError otherwise."""
    value = field_of(msg, name, what)
    if not (isinstance(value, bool) or hasattr(value, "__index__")):
        raise ConversionTypeError(name, "a bool or an integer flag", type(value).__name__)
    return bool(value)


def str_field(msg: Any, name: str, what: str) -> str:
    """``msg.<name>`` as ``str``: ConversionTypeError when missing or not a string."""
    value = field_of(msg, name, what)
    if not isinstance(value, str):
        raise ConversionTypeError(name, "a string", type(value).__name__)
    return value


def float_array(values: Any, field: str) -> np.ndarray:
    """``values`` as a fresh float64 array; ConversionTypeError when they are not numbers."""
    if isinstance(values, (str, bytes)):
        raise ConversionTypeError(field, "numbers", type(values).__name__)
    try:
        return np.array(values, dtype=np.float64, copy=True)
    except (TypeError, ValueError, OverflowError) as err:
        raise ConversionTypeError(field, "numbers", f"{type(values).__name__} ({err})") from err


def uint8_buffer(data: Any) -> np.ndarray:
    """``data`` field (bytes, bytearray, array('B'), memoryview, uint8 ndarray, list of ints) -> flat uint8.

    ConversionTypeError for anything else (a str, a float array, an object), ConversionError for
    a list holding values outside 0..255.
    """
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise ConversionTypeError("data", "uint8 array", f"{data.dtype} array")
        return data.reshape(-1)
    if isinstance(data, (str, bool, int, float)) or data is None:
        raise ConversionTypeError("data", "bytes or a uint8 sequence", type(data).__name__)
    try:
        view = memoryview(data)
    except TypeError:
        view = None
    if view is not None:
        if view.itemsize != 1:
            raise ConversionTypeError("data", "a byte buffer", f"buffer of {view.itemsize}-byte items ({view.format})")
        return np.frombuffer(view, dtype=np.uint8)
    if not isinstance(data, (list, tuple)):
        raise ConversionTypeError("data", "bytes or a uint8 sequence", type(data).__name__)
    try:
        arr = np.asarray(data)
    except (TypeError, ValueError) as err:
        raise ConversionTypeError("data", "a flat sequence of ints 0..255", f"{type(data).__name__} ({err})") from err
    if arr.size and (arr.dtype.kind not in "iu" or arr.ndim != 1):
        raise ConversionTypeError("data", "a flat sequence of ints 0..255", f"{arr.dtype} values, shape {list(arr.shape)}")
    if arr.size and (arr.min() < 0 or arr.max() > 255):
        raise ConversionError("data", "byte values 0..255", f"range {arr.min()}..{arr.max()}")
    return arr.astype(np.uint8).reshape(-1)
