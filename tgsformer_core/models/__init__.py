"""The learned part of TGSFormer: image encoder, depth prior, lifter, GSE blocks, DTE, model.

Heavy third-party modules (transformers) are imported only when a component that needs them is
built, so importing this package is cheap.
"""

from tgsformer_core.models.tgsformer import MonoOutput, StepOutput, TGSFormer

__all__ = ["MonoOutput", "StepOutput", "TGSFormer"]
