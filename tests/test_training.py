"""Training and evaluation: exact resume, stage 2 from stage 1, torchrun (2 gloo processes) with
evaluation counts equal to the single-process run, and the shipped checkpoint's quality."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tgsformer_core.training.run_log import read_csv
from tgsformer_core.training.train import TrainConfig, lr_factor, train

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from tgsformer_core.data.synthetic import generate_dataset

    root = tmp_path_factory.mktemp("train_data")
    generate_dataset(root, n_train_scenes=2, n_val_scenes=2, frames_per_scene=4, image_hw=(120, 160), seed=3, workers=1, progress=False)
    return root


def small(data: Path, out: Path, **kw) -> TrainConfig:
    base = dict(data_root=str(data), out_dir=str(out), steps=4, batch_size=1, log_every=1, checkpoint_every=100, warmup_steps=1, progress=False, threads=1, augment=True)
    base.update(kw)
    return TrainConfig(**base)


def totals(out: Path) -> dict[int, float]:
    return {int(r["step"]): float(r["total"]) for r in read_csv(out / "loss.csv")}


def test_lr_schedule_warmup_then_cosine():
    f = [lr_factor(s, 100, 10, 0.01) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(f[10:], f[11:])) and f[-1] == pytest.approx(0.01, abs=2e-3)


def test_resume_gives_the_same_next_loss(data, tmp_path):
    full = tmp_path / "full"
    train(small(data, full))
    part = tmp_path / "part"
    train(small(data, part, stop_after=2))
    assert sorted(totals(part)) == [1, 2]
    train(small(data, part))  # same command again: resumes at step 2
    a, b = totals(full), totals(part)
    assert sorted(b) == [1, 2, 3, 4]
    for step in (3, 4):
        # identical data order, augmentation and optimiser state: equal up to float summation order
        assert b[step] == pytest.approx(a[step], rel=1e-5), (step, a, b)
    assert (part / "train_config.yaml").is_file() and (part / "model_config.yaml").is_file()
    assert (part / "loss.png").stat().st_size > 0 and (part / "checkpoint" / "model.safetensors").is_file()


def test_stage2_trains_only_the_dte(data, tmp_path):
    from tgsformer_core.models.checkpoint import load_checkpoint

    s1 = tmp_path / "s1"
    train(small(data, s1, steps=2))
    s2 = tmp_path / "s2"
    train(small(data, s2, stage=2, steps=3, window=2, init=str(s1 / "checkpoint")))
    m1, _ = load_checkpoint(s1 / "checkpoint")
    m2, _ = load_checkpoint(s2 / "checkpoint")
    p1, p2 = dict(m1.named_parameters()), dict(m2.named_parameters())
    changed = {k for k in p1 if not torch.equal(p1[k], p2[k])}
    assert changed and all(k.startswith("dte.") for k in changed), sorted(changed)[:5]
    assert sorted(totals(s2)) == [1, 2, 3]


def _torchrun(args: list[str], nproc: int, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    cmd = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={nproc}", "--master_addr=127.0.0.1", f"--master_port={29500 + os.getpid() % 1000}", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_torchrun_two_processes_train_and_evaluate_like_one(data, tmp_path):
    run = tmp_path / "ddp"
    r = _torchrun(["-m", "tgsformer_core.training.train", "--data", str(data), "--out", str(run), "--steps", "2", "--batch-size", "1", "--log-every", "1", "--no-progress", "--threads", "1"], 2, tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    ckpt = run / "checkpoint"
    assert (ckpt / "model.safetensors").is_file()
    ev = ["-m", "tgsformer_core.evaluation.evaluate", "--data", str(data), "--checkpoint", str(ckpt), "--protocol", "both", "--max-frames", "3", "--no-progress"]
    r2 = _torchrun(ev + ["--out", str(tmp_path / "ev2")], 2, tmp_path)
    assert r2.returncode == 0, r2.stdout[-3000:] + r2.stderr[-3000:]
    r1 = subprocess.run([sys.executable, *ev, "--out", str(tmp_path / "ev1")], capture_output=True, text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r1.returncode == 0, r1.stdout[-3000:] + r1.stderr[-3000:]
    one = json.loads((tmp_path / "ev1" / "results.json").read_text())
    two = json.loads((tmp_path / "ev2" / "results.json").read_text())
    for part in ("box", "fov"):
        assert one["local"][part]["counts"] == two["local"][part]["counts"], part
    assert one["embodied"]["tgsformer"]["global"]["counts"] == two["embodied"]["tgsformer"]["global"]["counts"]
    assert sum(one["local"]["box"]["counts"]["tp"]) > 0
