"""Two-stage training: losses, the training loop (``python -m tgsformer_core.training.train``),
exact resumable training state, distributed helpers and the loss log / plots."""
