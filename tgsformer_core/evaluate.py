"""Old entry point, kept so ``python -m tgsformer_core.evaluate`` / ``torchrun -m
tgsformer_core.evaluate`` keep working: the code lives in :mod:`tgsformer_core.evaluation.evaluate`."""

from tgsformer_core.evaluation.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
