"""Exact, pickle-free training checkpoints: model + optimizer + step in safetensors + JSON.

``torch.load`` would unpickle arbitrary code from a file; these checkpoints hold only tensors
(safetensors) and a JSON document, so a downloaded checkpoint can never execute anything.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from tgsformer_core.errors import CheckpointError

STATE_FORMAT = 1


def _atomic_save_tensors(tensors: dict[str, torch.Tensor], path: Path, metadata: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_training_state(
    path: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    step: int,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write ``model.*`` / ``optim.*`` tensors and a JSON header to ``path`` atomically."""
    tensors: dict[str, torch.Tensor] = {f"model.{k}": v for k, v in model.state_dict().items()}
    sd = optimizer.state_dict()
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optim.{pid}.{k}"] = v
            else:
                scalars.setdefault(str(pid), {})[k] = v
    tensors["rng.torch"] = torch.get_rng_state()
    header = {
        "format": STATE_FORMAT,
        "step": int(step),
        "param_groups": sd["param_groups"],
        "optim_scalars": scalars,
        "extra": extra or {},
    }
    _atomic_save_tensors(tensors, Path(path), {"tgsformer_train_state": json.dumps(header)})


def load_training_state(
    path: str | Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Restore what :func:`save_training_state` wrote; returns the header (``step``, ``extra``)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training state: no file at {path}")
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if "tgsformer_train_state" not in meta:
        raise CheckpointError(f"training state: {path} is not a tgsformer training state (no header)")
    header = json.loads(meta["tgsformer_train_state"])
    tensors = load_file(str(path), device=str(map_location))
    model_sd = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    missing, unexpected = model.load_state_dict(model_sd, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"training state {path}: missing {missing[:5]}, unexpected {unexpected[:5]}")
    if optimizer is not None:
        state: dict[int, dict[str, Any]] = {}
        for k, v in tensors.items():
            if k.startswith("optim."):
                _, pid, name = k.split(".", 2)
                state.setdefault(int(pid), {})[name] = v
        for pid, sc in header["optim_scalars"].items():
            state.setdefault(int(pid), {}).update(sc)
        optimizer.load_state_dict({"state": state, "param_groups": header["param_groups"]})
    if "rng.torch" in tensors:
        torch.set_rng_state(tensors["rng.torch"].cpu())
    return header
