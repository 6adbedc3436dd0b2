"""Mapping state: the posed observation a step consumes (:class:`Frame`) and the persistent
Gaussian memory the steps update (:class:`GaussianMemory`). Depends on the geometry layer only."""

from tgsformer_core.mapping.frame import Frame
from tgsformer_core.mapping.memory import GaussianMemory

__all__ = ["Frame", "GaussianMemory"]
