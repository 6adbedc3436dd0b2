"""Evaluation: semantic scene completion metrics and the paper's local / embodied protocols
(``python -m tgsformer_core.evaluation.evaluate``)."""
