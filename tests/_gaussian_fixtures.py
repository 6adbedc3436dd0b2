"""Shared helpers of the block-map / spill / map-message tests: random Gaussians, one thread."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tgsformer_core.geometry.gaussians import GaussianSet


def random_gaussians(rng: np.random.Generator, n: int, lo, hi, scale=(0.02, 0.16), opacity=(0.2, 1.0), logit_scale: float = 3.0, feature_dim: int = 0) -> GaussianSet:
    """``n`` Gaussians with means uniform in the box ``lo..hi`` (world metres), scales uniform in
    ``scale`` (metres), random unit quaternions, opacities uniform in ``opacity``, normal logits."""
    q = rng.normal(size=(n, 4))
    return GaussianSet(
        means=torch.tensor(rng.uniform(np.asarray(lo, float), np.asarray(hi, float), size=(n, 3)), dtype=torch.float32),
        scales=torch.tensor(rng.uniform(*scale, size=(n, 3)), dtype=torch.float32),
        rotations=torch.tensor(q / np.linalg.norm(q, axis=1, keepdims=True), dtype=torch.float32),
        opacities=torch.tensor(rng.uniform(*opacity, size=n), dtype=torch.float32),
        sem_logits=torch.tensor(rng.normal(scale=logit_scale, size=(n, 11)), dtype=torch.float32),
        features=torch.tensor(rng.normal(size=(n, feature_dim)), dtype=torch.float32) if feature_dim else None,
    )


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Many small splats: on the shared 2-core machine one thread is several times faster."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
