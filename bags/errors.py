"""Errors of the ``bags`` package: one base class, one class per kind of bad input.

Every message names the offending path (or field) and what was expected, so a user never has to
read a traceback from deep inside rosbags, PIL or pickle to know which file is wrong.
"""

from __future__ import annotations

from tgsformer_core.errors import TGSFormerError


class BagsError(TGSFormerError):
    """Base class of every error raised on purpose by ``bags`` (under the project's base,
    ``tgsformer_core.errors.TGSFormerError``, so it is a ``ValueError`` too)."""


class SourceError(BagsError, ValueError):
    """An input sequence (ScanNet / Occ-ScanNet / EmbodiedOcc folder) is missing, malformed or unreadable."""


class BagError(BagsError, ValueError):
    """A rosbag2 bag is missing, empty, malformed, or would overwrite something it must not."""
