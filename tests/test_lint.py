"""Lint as a test (as ros2/demos' test_linters and rosbags do): `make lint` must stay clean."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ruff() -> list[str]:
    exe = Path(sys.executable).with_name("ruff")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("ruff")
    if found:
        return [found]
    pytest.fail("ruff is not installed: it is pinned in requirements.txt / requirements.lock (make venv installs it)")


def test_ruff_is_clean():
    out = subprocess.run([*_ruff(), "check", "--no-cache", "--output-format", "concise", str(ROOT)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr


def test_public_all_lists_match_the_lazy_tables():
    """The literal ``__all__`` lists (what linters and IDEs read) name exactly what the lazy
    ``__getattr__`` tables resolve."""
    import tgsformer_core
    import tgsformer_core.geometry
    import tgsformer_core.runtime

    for mod in (tgsformer_core, tgsformer_core.geometry, tgsformer_core.runtime):
        assert mod.__all__ == sorted(mod._PUBLIC), mod.__name__
