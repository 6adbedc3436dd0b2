"""Weight interpolation between two checkpoints: exact ends, the per-tensor mix against a
brute-force reference, integer tensors from b, a loadable result, and clear errors."""

import json
import subprocess
import sys

import pytest
import torch
from _model_fixtures import random_frame, small_tiny_config
from safetensors.torch import load_file
from test_model_tgsformer import SMALL_GRID

from tgsformer_core.errors import CheckpointError, InputError
from tgsformer_core.models import TGSFormer
from tgsformer_core.models.checkpoint import load_checkpoint, save_checkpoint
from tgsformer_core.training.interpolate import interpolate_checkpoints, interpolate_state


def _two_checkpoints(tmp_path, cfg_b=None):
    """Two checkpoints of one architecture: b is a perturbed copy of a with other BatchNorm statistics."""
    torch.manual_seed(0)
    cfg = small_tiny_config()
    model = TGSFormer(cfg)
    model.train()
    model.forward_mono(random_frame(cfg, seed=1))  # BatchNorm statistics away from their init
    save_checkpoint(model, cfg, tmp_path / "a", metadata={"stage": 2, "step": 10})
    torch.manual_seed(1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    model.forward_mono(random_frame(cfg, seed=2))
    model_b = model if cfg_b is None else TGSFormer(cfg_b)
    save_checkpoint(model_b, cfg if cfg_b is None else cfg_b, tmp_path / "b", metadata={"stage": 2, "step": 20})
    return tmp_path / "a", tmp_path / "b"


def test_ends_are_exact_and_the_middle_is_the_per_tensor_mean(tmp_path):
    a, b = _two_checkpoints(tmp_path)
    sa, sb = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
    assert any(not torch.equal(sa[k], sb[k]) for k in sa if sa[k].is_floating_point())
    ints = [k for k in sa if not sa[k].is_floating_point()]
    assert ints and any(not torch.equal(sa[k], sb[k]) for k in ints)  # num_batches_tracked moved
    for alpha, want in ((0.0, sa), (1.0, sb)):
        got = interpolate_state(sa, sb, alpha)
        for k in sa:
            assert torch.equal(got[k], want[k]) if sa[k].is_floating_point() else torch.equal(got[k], sb[k]), (alpha, k)
    alpha = 0.3
    got = interpolate_state(sa, sb, alpha)
    for k in sa:  # brute force, element by element in Python floats, on a few entries of every tensor
        if not sa[k].is_floating_point():
            assert torch.equal(got[k], sb[k]), k
            continue
        fa, fb, fg = sa[k].flatten(), sb[k].flatten(), got[k].flatten()
        for i in torch.linspace(0, fa.numel() - 1, min(5, fa.numel())).long().tolist():
            ref = (1 - alpha) * float(fa[i]) + alpha * float(fb[i])
            assert abs(float(fg[i]) - ref) <= 1e-6 * max(1.0, abs(ref)), (k, i)


def test_written_checkpoint_loads_and_runs_between_its_ends(tmp_path):
    a, b = _two_checkpoints(tmp_path)
    out = tmp_path / "mid"
    proc = subprocess.run(
        [sys.executable, "-m", "tgsformer_core.training.interpolate", str(a), str(b), "--alpha", "0.5", "--out", str(out)],
        capture_output=True, text=True, check=True,
    )
    assert json.loads(proc.stdout) == {"out": str(out), "alpha": 0.5}
    mid, cfg = load_checkpoint(out)
    ma, _ = load_checkpoint(a)
    mb, _ = load_checkpoint(b)
    for k, v in mid.state_dict().items():
        if v.is_floating_point():
            torch.testing.assert_close(v, 0.5 * (ma.state_dict()[k] + mb.state_dict()[k]))
    with torch.no_grad():
        out_mid = mid.forward_mono(random_frame(cfg, seed=3), SMALL_GRID)
    assert torch.isfinite(out_mid.stage_probs[0]["dte"]).all()
    assert json.loads((out / "metadata.json").read_text()) == {"stage": 2, "interpolated": {"a": str(a), "b": str(b), "alpha": 0.5}}


def test_bad_inputs_are_clear_errors(tmp_path):
    a, b = _two_checkpoints(tmp_path)
    sa, sb = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
    with pytest.raises(InputError, match="alpha"):
        interpolate_state(sa, sb, 1.5)
    k = next(iter(sb))
    with pytest.raises(CheckpointError, match="different tensors"):
        interpolate_state(sa, {n: t for n, t in sb.items() if n != k}, 0.5)
    with pytest.raises(CheckpointError, match=k.replace(".", r"\.")):
        interpolate_state(sa, {**sb, k: torch.zeros(3)}, 0.5)
    with pytest.raises(CheckpointError, match="not found"):
        interpolate_checkpoints(a, tmp_path / "nowhere", 0.5, tmp_path / "x")
    other = small_tiny_config(embed_dim=2 * small_tiny_config().embed_dim)
    a2, b2 = _two_checkpoints(tmp_path / "other", cfg_b=other)
    with pytest.raises(CheckpointError, match="not the same architecture"):
        interpolate_checkpoints(a2, b2, 0.5, tmp_path / "y")
    proc = subprocess.run([sys.executable, "-m", "tgsformer_core.training.interpolate", str(a), str(b), "--alpha", "-1", "--out", str(tmp_path / "z")], capture_output=True, text=True)
    assert proc.returncode == 2 and "alpha" in proc.stderr
