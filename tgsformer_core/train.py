"""Old entry point, kept so ``python -m tgsformer_core.train`` / ``torchrun -m tgsformer_core.train``
keep working: the code lives in :mod:`tgsformer_core.training.train`."""

from tgsformer_core.training.train import main

if __name__ == "__main__":
    raise SystemExit(main())
