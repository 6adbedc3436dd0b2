"""The project's error classes: one base, one subclass per kind of failure.

Callers catch :class:`TGSFormerError` for anything the core raises on purpose (it is a
``ValueError``, so code written against the older, plain ``ValueError`` keeps working); an argument
of the wrong *type* raises ``TypeError`` instead (see :mod:`tgsformer_core.checks`). Causes are
chained (``raise ... from err``) so the original traceback is never lost. This module imports
nothing heavy: ``msg_conversions`` and ``bags`` may use it without pulling in torch.
"""

from __future__ import annotations


class TGSFormerError(ValueError):
    """Base class of every error the core raises on purpose."""


class InputError(TGSFormerError):
    """An argument of a public function has the wrong shape, range or value (the message names
    the argument, what was expected and what was found)."""


class ConfigError(TGSFormerError):
    """A configuration value or key is invalid."""


class CheckpointError(TGSFormerError):
    """A checkpoint is missing, malformed or does not match the model."""


class DataError(TGSFormerError):
    """A sample or file of a dataset that cannot be used (the message names path and field)."""


class MapFileError(TGSFormerError):
    """A saved map (Gaussian memory) is missing, corrupt, or from an incompatible version."""


__all__ = ["CheckpointError", "ConfigError", "DataError", "InputError", "MapFileError", "TGSFormerError"]
