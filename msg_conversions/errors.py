"""The exceptions of ``msg_conversions``: one base class, one subclass for wrong types.

``ConversionError`` (a ``ValueError``, under the project's base ``tgsformer_core.errors.TGSFormerError``) is what every conversion raises on purpose: callers catch
it to drop one bad message and go on. ``ConversionTypeError`` subclasses both it and
``TypeError``, for inputs of the wrong type (not a message with the expected fields, an array
where a list of bytes was expected, a ``str`` stamp ...), so ``except TypeError`` and
``except ConversionError`` both see it. When a conversion fails because a library underneath
raised (Pillow, numpy, struct), the error is raised ``from`` that exception, so the traceback
keeps the cause (``err.__cause__``).
"""

from __future__ import annotations

from tgsformer_core.errors import TGSFormerError


class ConversionError(TGSFormerError):
    """A message (or array) could not be converted.

    Every instance names the offending ``field`` (a message field such as ``"step"`` or an
    argument such as ``"points_xyz"``), what was ``expected`` and what was ``actual``ly found, so
    the text reads ``"<field>: expected <expected>, got <actual>"``.
    """

    def __init__(self, field: str, expected: str, actual: object) -> None:
        self.field = field
        self.expected = expected
        self.actual = actual
        super().__init__(f"{field}: expected {expected}, got {actual}")


class ConversionTypeError(ConversionError, TypeError):
    """An input of the wrong type (``isinstance(err, TypeError)`` and ``ConversionError``)."""
