#!/usr/bin/env python3
"""Install the torch build that ``make venv TORCH=cpu|cuda|auto`` asks for, at the lock's version.

    <venv>/bin/python tgsformer_ros/venv_torch.py --torch auto [--lock requirements.lock] [--dry-run]

requirements.lock pins torch by version only (``torch==2.13.0``); which *build* a machine gets
depends on where pip finds it, so this step runs before the lock is installed (the lock's pin is
then already satisfied and pip keeps the build chosen here):

- ``auto``: ``cuda`` when an NVIDIA driver is present (``nvidia-smi`` on PATH or
  ``/proc/driver/nvidia``), else ``cpu``.
- ``cpu``: the wheel pip's own configuration picks when that is a CPU build (a local
  ``2.13.0+cpu`` wheel in find-links, a mirror, aarch64's PyPI wheel); otherwise the PyTorch CPU
  index (``--index-url https://download.pytorch.org/whl/cpu``, or ``TORCH_INDEX_URL``).
- ``cuda``: PyPI's default Linux x86_64 wheel, which is a CUDA build and pulls its exactly pinned
  ``nvidia-*`` runtime (several GB); local find-links / extra indexes are skipped when they would
  hand out a CPU build instead. ``TORCH_INDEX_URL`` (e.g. https://download.pytorch.org/whl/cu128)
  picks another CUDA version.

It prints which build it installed. Standard library only: it runs before anything else is there.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CPU_INDEX = "https://download.pytorch.org/whl/cpu"
CUDA_REQ = re.compile(r"^(nvidia-|cuda-|triton)", re.IGNORECASE)


class TorchInstallError(RuntimeError):
    """The requested torch build could not be installed; the message says why."""


def nvidia_driver_present() -> bool:
    return shutil.which("nvidia-smi") is not None or Path("/proc/driver/nvidia").exists()


def locked_version(lock: Path) -> str:
    for line in lock.read_text().splitlines():
        m = re.match(r"^torch==([0-9][^\s;#+]*)\s*(?:[;#]|$)", line.strip())
        if m:
            return m.group(1)
    raise TorchInstallError(f"{lock} has no 'torch==<version>' line")


def installed(python: str) -> dict | None:
    """{'version', 'cuda'} of the torch ``python`` imports, or None."""
    code = "import json, torch; print(json.dumps({'version': torch.__version__, 'cuda': torch.version.cuda}))"
    proc = subprocess.run([python, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    return json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else None


def isolated_env() -> dict[str, str]:
    """pip without this machine's config files, find-links or extra indexes (plain PyPI)."""
    env = dict(os.environ, PIP_CONFIG_FILE=os.devnull)
    for k in ("PIP_FIND_LINKS", "PIP_EXTRA_INDEX_URL", "PIP_NO_INDEX"):
        env.pop(k, None)
    return env


def pick(python: str, spec: str, extra: list[str], env: dict[str, str] | None = None) -> dict | None:
    """What ``pip install --no-deps spec`` would install (metadata only): {'version', 'url', 'cuda_deps'}."""
    cmd = [python, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--no-deps", "--quiet", "--report", "-", spec, *extra]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        return None
    item = json.loads(proc.stdout)["install"][0]
    reqs = [r for r in item["metadata"].get("requires_dist") or [] if CUDA_REQ.match(r)]
    return {"version": item["metadata"]["version"], "url": item["download_info"]["url"], "cuda_deps": _applying(python, reqs)}


def _applying(python: str, requirements: list[str]) -> list[str]:
    """The Requires-Dist lines whose markers hold for ``python`` (one subprocess for all)."""
    code = (
        "import json, sys; from pip._vendor.packaging.requirements import Requirement\n"
        "reqs = json.loads(sys.argv[1])\n"
        "print(json.dumps([r for r in reqs if Requirement(r).marker is None or Requirement(r).marker.evaluate({'extra': ''})]))"
    )
    proc = subprocess.run([python, "-c", code, json.dumps(requirements)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise TorchInstallError(f"cannot evaluate torch's requirement markers: {proc.stderr.strip()[-500:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def describe(t: dict | None) -> str:
    if t is None:
        return "no torch"
    return f"torch {t['version']} ({'CUDA ' + t['cuda'] + ' build' if t['cuda'] else 'CPU build'})"


def choose(python: str, version: str, mode: str) -> tuple[list[str], dict[str, str] | None, str]:
    """(extra pip arguments, pip environment, what it is) for installing the wanted build."""
    spec = f"torch=={version}"
    index = os.environ.get("TORCH_INDEX_URL")
    if index:
        return ["--index-url", index], None, f"{spec} from TORCH_INDEX_URL={index}"
    if mode == "cpu":
        here = pick(python, spec, [])
        if here and ("+cpu" in here["version"] or not here["cuda_deps"]):
            return [], None, f"{spec} CPU build as pip's configuration finds it ({here['url']})"
        return ["--index-url", CPU_INDEX], None, f"{spec} from the PyTorch CPU index {CPU_INDEX}"
    here = pick(python, spec, [])
    if here and here["cuda_deps"]:
        return [], None, f"{spec} CUDA build ({here['url']})"
    plain = pick(python, spec, [], isolated_env())
    if plain and plain["cuda_deps"]:
        return [], isolated_env(), f"{spec} CUDA build from plain PyPI ({plain['url']}; local find-links only offer {here['version'] if here else 'nothing'})"
    raise TorchInstallError(
        f"no CUDA build of {spec} for this platform on PyPI (found {plain['version'] + ' without CUDA dependencies' if plain else 'nothing'}); "
        "set TORCH_INDEX_URL to a PyTorch CUDA index, e.g. https://download.pytorch.org/whl/cu128"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--torch", choices=["cpu", "cuda", "auto"], default=os.environ.get("TORCH", "auto"))
    p.add_argument("--lock", type=Path, default=ROOT / "requirements.lock")
    p.add_argument("--python", default=sys.executable, help="the venv's interpreter (default: this one)")
    p.add_argument("--dry-run", action="store_true", help="say what would be installed, install nothing")
    p.add_argument("--check", action="store_true", help="install nothing; fail unless the venv has the wanted build (run after the lock)")
    args = p.parse_args(argv)
    try:
        version = locked_version(args.lock)
        mode = args.torch
        if mode == "auto":
            mode = "cuda" if nvidia_driver_present() else "cpu"
            print(f"venv_torch: TORCH=auto -> {mode} (NVIDIA driver {'found' if mode == 'cuda' else 'not found'})")
        have = installed(args.python)
        if have and have["version"].split("+")[0] == version and bool(have["cuda"]) == (mode == "cuda"):
            print(f"venv_torch: {describe(have)} {'is' if args.check else 'already'} installed (TORCH={args.torch})")
            return 0
        if args.check:
            raise TorchInstallError(f"TORCH={args.torch} wants a {mode} build of torch {version}, the venv has {describe(have)}")
        extra, env, what = choose(args.python, version, mode)
        print(f"venv_torch: installing {what}" + (" [dry run]" if args.dry_run else ""), flush=True)
        if args.dry_run:
            return 0
        cmd = [args.python, "-m", "pip", "install", "--quiet", f"torch=={version}", *extra]
        if mode == "cpu":
            cmd.append("--no-deps")  # its dependencies (filelock, sympy, ...) are pinned in the lock, installed next
        if have:
            cmd.append("--force-reinstall")
        if subprocess.run(cmd, env=env).returncode != 0:
            hint = "; without access to the PyTorch CPU index, set TORCH_INDEX_URL to a mirror of it" if CPU_INDEX in cmd else ""
            raise TorchInstallError(f"'{' '.join(cmd)}' failed{hint}")
        print(f"venv_torch: installed torch {version} ({mode} build); `--check` after the lock confirms it")
    except TorchInstallError as err:
        print(f"venv_torch: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
