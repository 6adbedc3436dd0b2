"""A checkpoint on the line between two checkpoints of the same architecture (weight interpolation).

``θ = (1 - α) θ_a + α θ_b`` for every floating-point tensor (weights, biases, BatchNorm running
means and variances); integer tensors (BatchNorm's ``num_batches_tracked``) are taken from ``b``.
It is meaningful when ``b`` was fine-tuned from ``a`` (or both from one parent): the two then lie
in one basin, and the points between can keep some of what each learnt (docs/training.md, "Between
r6_s2 and r7_s2"). No training happens; the result is an ordinary checkpoint folder.

    python -m tgsformer_core.training.interpolate A B --alpha 0.5 --out runs/mid
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from tgsformer_core.errors import CheckpointError, InputError
from tgsformer_core.models.checkpoint import CONFIG_NAME, METADATA_NAME, WEIGHTS_NAME, _weights_path, load_metadata
from tgsformer_core.models.config import config_from_yaml


def interpolate_state(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor], alpha: float) -> dict[str, torch.Tensor]:
    """``(1 - alpha) * a + alpha * b`` per float tensor; non-float tensors from ``b``.

    Args:
        a, b: state dicts with the same names, shapes and dtypes.
        alpha: in [0, 1]; 0 gives ``a``, 1 gives ``b``.

    Raises:
        InputError: ``alpha`` outside [0, 1].
        CheckpointError: the names, a shape or a dtype differ (naming the first such tensor).
    """
    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"interpolate: alpha must be in [0, 1], got {alpha}")
    if a.keys() != b.keys():
        only_a = sorted(a.keys() - b.keys())
        only_b = sorted(b.keys() - a.keys())
        raise CheckpointError(f"interpolate: the checkpoints hold different tensors ({len(only_a)} only in a, first {only_a[:1]}; {len(only_b)} only in b, first {only_b[:1]})")
    out = {}
    for k, ta in a.items():
        tb = b[k]
        if ta.shape != tb.shape or ta.dtype != tb.dtype:
            raise CheckpointError(f"interpolate: tensor {k!r} is {list(ta.shape)} {ta.dtype} in a and {list(tb.shape)} {tb.dtype} in b")
        if ta.is_floating_point():
            # in float64 so that alpha = 0 / 1 return a / b exactly and the mix rounds once
            out[k] = ((1.0 - alpha) * ta.double() + alpha * tb.double()).to(ta.dtype).contiguous()
        else:
            out[k] = tb.clone()
    return out


def interpolate_checkpoints(a: str | Path, b: str | Path, alpha: float, out: str | Path) -> Path:
    """Write the interpolated checkpoint of folders (or weights files) ``a`` and ``b`` to folder ``out``.

    The config is ``a``'s; ``b``'s must be identical (the same architecture). ``metadata.json`` keeps
    the entries both ends agree on (e.g. ``stage``) and adds ``interpolated`` (both paths, ``alpha``).
    Returns the weights path.

    Raises:
        CheckpointError: a file is missing, the configs differ, or the tensors do not match.
    """
    wa, wb = _weights_path(a), _weights_path(b)
    for w in (wa, wb):
        if not w.is_file() or not (w.parent / CONFIG_NAME).is_file():
            raise CheckpointError(f"interpolate: expected {WEIGHTS_NAME} and {CONFIG_NAME} in {w.parent}, not found")
    if config_from_yaml(wa.parent / CONFIG_NAME) != config_from_yaml(wb.parent / CONFIG_NAME):
        raise CheckpointError(f"interpolate: {wa.parent / CONFIG_NAME} and {wb.parent / CONFIG_NAME} differ: not the same architecture")
    state = interpolate_state(load_file(str(wa)), load_file(str(wb)), alpha)
    od = Path(out)
    od.mkdir(parents=True, exist_ok=True)
    save_file(state, str(od / WEIGHTS_NAME), metadata={"format": "tgsformer.model", "interpolated": json.dumps({"a": str(wa), "b": str(wb), "alpha": alpha})})
    (od / CONFIG_NAME).write_text((wa.parent / CONFIG_NAME).read_text())
    meta_a, meta_b = load_metadata(wa), load_metadata(wb)
    meta = {k: v for k, v in meta_b.items() if k in meta_a and meta_a[k] == v}  # what both ends agree on, e.g. their training stage
    meta["interpolated"] = {"a": str(wa.parent), "b": str(wb.parent), "alpha": alpha}
    (od / METADATA_NAME).write_text(json.dumps(meta, indent=2, sort_keys=True))
    return od / WEIGHTS_NAME


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tgsformer_core.training.interpolate", description=__doc__.split("\n\n")[0])
    p.add_argument("a", help="checkpoint folder (alpha = 0)")
    p.add_argument("b", help="checkpoint folder (alpha = 1), the same architecture")
    p.add_argument("--alpha", type=float, required=True, help="weight of b, in [0, 1]")
    p.add_argument("--out", required=True, help="folder to write the checkpoint to")
    args = p.parse_args(argv)
    try:
        wp = interpolate_checkpoints(args.a, args.b, args.alpha, args.out)
    except (CheckpointError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(wp.parent), "alpha": args.alpha}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
