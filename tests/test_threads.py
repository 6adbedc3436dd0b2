"""Thread settings of the online pipeline (``tgsformer_core.runtime.threads``) and their use by
``tgsformer run`` (in its own process: OpenMP's environment is read when torch is imported)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_bags_run import bag  # noqa: F401  (the same small synthetic bag fixture)

from tgsformer_core.runtime import threads as th

ROOT = Path(__file__).resolve().parents[1]


def test_resolve_threads_explicit_then_env_then_default(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert th.resolve_threads(3) == 3
    assert th.resolve_threads(0) == th.resolve_threads(None) == th.DEFAULT_THREADS
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert th.resolve_threads(0) == 2 and th.resolve_threads(1) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")  # not a positive integer: ignored
    assert th.resolve_threads(0) == th.DEFAULT_THREADS
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads: expected an int >= 0"):
            th.resolve_threads(bad)


def test_prepare_openmp_only_before_torch_and_keeps_a_user_setting():
    import torch  # noqa: F401  (imported in this test process anyway)

    assert th.prepare_openmp() is False  # too late here: the runtime already read its environment
    code = "import os\nfrom tgsformer_core.runtime.threads import prepare_openmp\nok = prepare_openmp()\nimport torch\nprint(ok, os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=True).stdout.split()
    assert out == ["True", "PASSIVE"]
    env["OMP_WAIT_POLICY"] = "active"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=True).stdout.split()
    assert out == ["True", "active"]  # the user's choice wins
    with pytest.raises(ValueError, match="wait_policy"):
        th.prepare_openmp("sometimes")


def _run(bag: Path, tmp_path: Path, args: list[str], env_extra: dict[str, str]) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    env.update(env_extra)
    out = tmp_path / "summary.json"
    cmd = [sys.executable, "-m", "tgsformer_ros.cli", "run", str(bag), "--max-frames", "1", "--no-progress", "--json", str(out), *args]
    res = subprocess.run(cmd, env=env, cwd=str(ROOT), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(out.read_text())


def test_tgsformer_run_applies_the_threads_setting(bag, tmp_path):
    s = _run(bag, tmp_path, ["--threads", "2"], {})
    assert s["frames"] == 1 and s["torch_threads"] == 2 and s["omp_wait_policy"] == "PASSIVE"
    s = _run(bag, tmp_path, [], {})  # the default, on any machine
    assert s["torch_threads"] == th.DEFAULT_THREADS
    s = _run(bag, tmp_path, [], {"OMP_NUM_THREADS": "2"})  # 0 = follow OMP_NUM_THREADS
    assert s["torch_threads"] == 2


def test_tgsformer_run_rejects_negative_threads(bag, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    res = subprocess.run([sys.executable, "-m", "bags.run", str(bag), "--threads", "-1"], env=env, cwd=str(ROOT), capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "threads: expected an int >= 0" in res.stderr
