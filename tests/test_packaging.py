"""A non-editable install (a wheel, as ``pip install .`` or a colcon install without
``--symlink-install`` makes) carries everything the package reads at run time: the shipped
checkpoint, the presets, the native kernels' C sources and the ROS share files, and setuptools
does not have to guess which folders are data.

The suite otherwise runs from the editable install, which reads those files from the source tree,
so it cannot see a file that a wheel leaves behind."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NATIVE_SOURCES = sorted(p.name for p in (ROOT / "tgsformer_core/geometry/native").glob("*.c"))  # the tree's C kernels


def _tracked_copy(dst: Path) -> Path:
    """The working tree's tracked files (what a clean clone has), without build leftovers."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to list the tracked files")
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout.split(b"\0")
    for raw in names:
        if not raw:
            continue
        rel = raw.decode()
        src = ROOT / rel
        if src.is_file():  # a file deleted in the working tree but not yet in git is skipped
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> tuple[Path, str]:
    tmp = tmp_path_factory.mktemp("wheel")
    src = _tracked_copy(tmp / "src")
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    (whl,) = (tmp / "dist").glob("*.whl")
    return whl, out.stdout + out.stderr


def test_the_wheel_carries_the_run_time_files(wheel):
    whl, log = wheel
    names = set(zipfile.ZipFile(whl).namelist())
    assert NATIVE_SOURCES, "no native kernel sources in the tree"
    expected = [
        "tgsformer_core/checkpoints/tiny/model.safetensors",
        "tgsformer_core/checkpoints/tiny/config.yaml",
        "tgsformer_core/checkpoints/tiny/metadata.json",
        "tgsformer_core/models/presets/tiny.yaml",
        "tgsformer_core/models/presets/paper.yaml",
        *(f"tgsformer_core/geometry/native/{c}" for c in NATIVE_SOURCES),
        "bags/golden.py",  # `python -m bags.golden`, beside the bag folder the wheel leaves out
        "tgsformer_ros-0.1.0.data/data/share/tgsformer_ros/package.xml",
        "tgsformer_ros-0.1.0.data/data/share/tgsformer_ros/launch/mapper.launch.py",
        "tgsformer_ros-0.1.0.data/data/share/tgsformer_ros/config/mapper.yaml",
        "tgsformer_ros-0.1.0.data/data/share/tgsformer_ros/config/fastdds_large_data.xml",
        "tgsformer_ros-0.1.0.data/data/share/ament_index/resource_index/packages/tgsformer_ros",
    ]
    missing = [n for n in expected if n not in names]
    assert not missing, f"the wheel lacks {missing}"
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    assert not any(n.startswith("bags/golden/") for n in names), "the golden bag is test data, not package data"
    # setuptools' fallback for data folders it was not told about (deprecated; it will stop
    # including them): setup.py declares them, so it must not fire.
    assert "absent from the `packages` configuration" not in log, log


def test_the_installed_wheel_loads_the_shipped_model(wheel, tmp_path):
    whl, _ = wheel
    site = tmp_path / "site"
    with zipfile.ZipFile(whl) as z:  # a pure-Python wheel installs by unpacking (purelib)
        z.extractall(site)
    probe = (
        "import json, tgsformer_core\n"
        "from tgsformer_core.models.checkpoint import shipped_checkpoint, load_checkpoint, load_metadata\n"
        "from tgsformer_core.models.config import load_preset\n"
        "from tgsformer_core.geometry import native\n"
        "p = shipped_checkpoint('tiny')\n"
        "model, cfg = load_checkpoint(p)\n"
        "print(json.dumps({'package': tgsformer_core.__file__, 'checkpoint': str(p),\n"
        "    'parameters': sum(t.numel() for t in model.state_dict().values()),\n"
        "    'metadata': load_metadata(p), 'paper_embed_dim': load_preset('paper').embed_dim,\n"
        "    'native_sources': sorted(q.name for q in native.SOURCE_DIR.glob('*.c'))}))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}  # ahead of the editable install's path hook
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["package"].startswith(str(site)), got["package"]
    assert got["checkpoint"].startswith(str(site)), got["checkpoint"]

    from tgsformer_core.models.checkpoint import load_checkpoint, load_metadata, shipped_checkpoint
    from tgsformer_core.models.config import load_preset

    here = shipped_checkpoint("tiny")
    model, _ = load_checkpoint(here)
    assert got["parameters"] == sum(t.numel() for t in model.state_dict().values())
    assert got["metadata"] == load_metadata(here)
    assert got["paper_embed_dim"] == load_preset("paper").embed_dim
    assert got["native_sources"] == NATIVE_SOURCES
