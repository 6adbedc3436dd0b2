"""Model checkpoints: ``model.safetensors`` + ``config.yaml`` (+ ``metadata.json``), no pickle.

A checkpoint is a folder (or the path of its ``.safetensors`` file) holding:

- ``model.safetensors``: the model's full ``state_dict`` (frozen Depth-Anything weights and
  BatchNorm statistics included);
- ``config.yaml``: the :class:`TGSFormerConfig` (read back with ``config_from_yaml``);
- ``metadata.json`` (optional): anything JSON-serialisable, e.g. step and metrics.

``torch.load`` / pickle are never used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from tgsformer_core.errors import CheckpointError, InputError
from tgsformer_core.models.config import (
    TGSFormerConfig,
    config_from_yaml,
    config_to_yaml,
)

WEIGHTS_NAME = "model.safetensors"
CONFIG_NAME = "config.yaml"
METADATA_NAME = "metadata.json"
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "checkpoints"
"""Where checkpoints shipped with the package live (``<preset>/model.safetensors``)."""


def _weights_path(path: str | Path) -> Path:
    p = Path(path)
    return p if p.suffix == ".safetensors" else p / WEIGHTS_NAME


def save_checkpoint(model: nn.Module, cfg: TGSFormerConfig, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``model`` and ``cfg``; ``path`` is a folder or a ``*.safetensors`` file. Returns the weights path."""
    wp = _weights_path(path)
    wp.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    save_file(tensors, str(wp), metadata={"format": "tgsformer.model", "variant": cfg.variant})
    config_to_yaml(cfg, wp.parent / CONFIG_NAME)
    if metadata is not None:
        (wp.parent / METADATA_NAME).write_text(json.dumps(metadata, indent=2, sort_keys=True, default=str))
    return wp


def load_weights(model: nn.Module, path: str | Path, strict: bool = True) -> None:
    """Load a checkpoint's tensors into ``model``.

    Raises:
        CheckpointError: a tensor whose shape differs (naming the first one and both shapes),
            or, with ``strict``, missing / unexpected tensor names (counts and first names).
    """
    wp = _weights_path(path)
    if not wp.is_file():
        raise CheckpointError(f"checkpoint: expected weights at {wp}, not found")
    own = model.state_dict()
    with safe_open(str(wp), framework="pt", device="cpu") as f:
        names = list(f.keys())
        for k in names:  # shapes first, without reading tensors
            if k in own and tuple(f.get_slice(k).get_shape()) != tuple(own[k].shape):
                raise CheckpointError(
                    f"checkpoint {wp}: tensor {k!r} has shape {list(f.get_slice(k).get_shape())} in the file, the model expects {list(own[k].shape)}"
                )
        missing = [k for k in own if k not in names]
        unexpected = [k for k in names if k not in own]
        if strict and (missing or unexpected):
            parts = []
            if missing:
                parts.append(f"{len(missing)} missing tensors (first: {missing[0]!r})")
            if unexpected:
                parts.append(f"{len(unexpected)} unexpected tensors (first: {unexpected[0]!r})")
            raise CheckpointError(f"checkpoint {wp}: does not match the model: " + ", ".join(parts))
        state = {k: f.get_tensor(k) for k in names if k in own}
    model.load_state_dict(state, strict=False)


def load_checkpoint(path: str | Path, device: torch.device | str = "cpu") -> tuple[nn.Module, TGSFormerConfig]:
    """Build the model from the checkpoint's ``config.yaml``, load its weights (strict); eval mode."""
    from tgsformer_core.models.tgsformer import TGSFormer

    wp = _weights_path(path)
    cp = wp.parent / CONFIG_NAME
    if not cp.is_file():
        raise CheckpointError(f"checkpoint: expected {CONFIG_NAME} beside {wp}, not found")
    cfg = config_from_yaml(cp)
    model = TGSFormer(cfg, load_pretrained=False)
    load_weights(model, wp, strict=True)
    return model.to(device).eval(), cfg


def load_metadata(path: str | Path) -> dict[str, Any]:
    """The checkpoint's ``metadata.json`` ({} if absent)."""
    mp = _weights_path(path).parent / METADATA_NAME
    return json.loads(mp.read_text()) if mp.is_file() else {}


def shipped_checkpoint(preset: str = "tiny") -> Path:
    """Folder of the checkpoint shipped with the package for ``preset``.

    Raises:
        CheckpointError: none is shipped for that preset (train one and pass its path instead).
    """
    p = SHIPPED_DIR / preset
    if not (p / WEIGHTS_NAME).is_file() or not (p / CONFIG_NAME).is_file():
        have = sorted(d.name for d in SHIPPED_DIR.iterdir() if d.is_dir()) if SHIPPED_DIR.is_dir() else []
        raise CheckpointError(f"shipped checkpoint: expected {p / WEIGHTS_NAME} and {CONFIG_NAME} for preset {preset!r}, not found (shipped: {have})")
    return p


def rebuild_with_config(model: nn.Module, cfg: TGSFormerConfig, device: torch.device | str):
    """A model built from ``cfg`` carrying ``model``'s weights. A variant without some module
    (TGSFormer-C has no DTE) drops those weights; a config that adds the lifter's zero-initialised
    geometric branch (``lifter.geometric_input``) or the image encoder's zero-initialised
    geometry stem (``image_encoder.geometric_channels``) keeps those fresh weights; any other
    mismatch is an error."""
    from tgsformer_core.models.image_encoder import GEOMETRY_STEM_PREFIX
    from tgsformer_core.models.tgsformer import TGSFormer

    new = TGSFormer(cfg).to(device)
    missing, unexpected = new.load_state_dict(model.state_dict(), strict=False)
    bad = [k for k in unexpected if not k.startswith("dte.")]
    missing = [k for k in missing if not k.startswith(("lifter.geometric.", GEOMETRY_STEM_PREFIX))]
    if missing or bad:
        raise InputError(f"variant config does not fit the checkpoint: missing {missing[:5]}, unexpected {bad[:5]}")
    return new.eval()


def model_from(checkpoint: str | Path | None, preset: str, overrides: dict[str, Any] | None, device: torch.device | str):
    """``(model, cfg)`` from a checkpoint (weights kept, config overridden) or, without one, a
    randomly initialised model of ``preset`` with ``overrides`` (dotted keys)."""
    from tgsformer_core.models.config import apply_overrides, load_preset
    from tgsformer_core.models.tgsformer import TGSFormer

    if checkpoint:
        model, cfg = load_checkpoint(checkpoint, device=device)
        if overrides:
            cfg = apply_overrides(cfg, overrides)
            model = rebuild_with_config(model, cfg, device)
        return model, cfg
    cfg = apply_overrides(load_preset(preset), overrides) if overrides else load_preset(preset)
    return TGSFormer(cfg).to(device), cfg
