#!/usr/bin/env python3
"""Check that every pin of requirements.lock has a wheel for a Python version and platform.

    python .ci/check_lock.py --python-version 3.12 --arch x86_64 [--arch aarch64]

For each target, the lock's markers are evaluated for that Python and machine, and pip resolves
the selected pins against plain PyPI (this machine's pip configuration, local find-links and
extra indexes are ignored) with ``install --dry-run --no-deps --only-binary=:all:
--python-version --platform``. That needs no interpreter of that version and downloads only
metadata (torch included: its wheel is not fetched). The report names every package that does
not resolve, and the exit status is then 1.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
# manylinux_2_17 (CentOS 7) .. manylinux_2_39 (Ubuntu 24.04, ROS 2 Jazzy's platform); pip does
# not expand a --platform to the older glibc tags, so all of them are passed.
GLIBC_MINORS = range(39, 16, -1)


def platforms(arch: str) -> list[str]:
    tags = [f"manylinux_2_{m}_{arch}" for m in GLIBC_MINORS] + [f"manylinux2014_{arch}"]
    if arch == "x86_64":
        tags += ["manylinux2010_x86_64", "manylinux1_x86_64"]
    return tags


def marker_env(python_version: str, arch: str) -> dict[str, str]:
    return {
        "python_version": python_version,
        "python_full_version": python_version + ".0",
        "platform_machine": arch,
        "platform_system": "Linux",
        "sys_platform": "linux",
        "os_name": "posix",
        "implementation_name": "cpython",
        "platform_python_implementation": "CPython",
    }


def selected_pins(lock: Path, python_version: str, arch: str) -> tuple[list[str], list[str]]:
    """(pins that apply to the target, pins whose markers exclude it)."""
    take, skipped = [], []
    env = marker_env(python_version, arch)
    for raw in lock.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        if len(req.specifier) != 1 or next(iter(req.specifier)).operator != "==":
            raise SystemExit(f"check_lock: {lock.name}: not an exact pin: {raw!r}")
        pin = f"{req.name}{req.specifier}"
        (take if req.marker is None or req.marker.evaluate(env) else skipped).append(pin)
    return take, skipped


def pip_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PIP_CONFIG_FILE"] = os.devnull  # no config files: no local find-links, extra indexes, constraints
    for k in ("PIP_FIND_LINKS", "PIP_EXTRA_INDEX_URL", "PIP_CONSTRAINT", "PIP_NO_INDEX"):
        env.pop(k, None)
    env.setdefault("PIP_DEFAULT_TIMEOUT", "60")
    return env


def pip_resolve(pins: list[str], python_version: str, arch: str, wheels_only: bool = True) -> tuple[bool, str]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--no-deps",
            "--target", str(Path(tmp) / "t"), "--quiet",
            "--python-version", python_version, "--implementation", "cp",
        ]
        if wheels_only:
            cmd.append("--only-binary=:all:")
        for tag in platforms(arch):
            cmd += ["--platform", tag]
        proc = subprocess.run(cmd + pins, env=pip_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    text = "\n".join(line for line in proc.stdout.splitlines() if "is ignored: it is neither" not in line)
    return proc.returncode == 0, text


def reason(text: str) -> str:
    for pattern in (r"Could not find a version that satisfies the requirement .*", r"ERROR: .*"):
        if m := re.search(pattern, text):
            return m.group(0)[:300]
    return text.strip()[-300:]


def check(lock: Path, python_version: str, arch: str) -> list[tuple[str, str]]:
    """[(pin, why)] of the pins that do not resolve for the target; [] when all do.

    pip stops at the first pin it cannot find, so each failure is taken out and the rest
    resolved again, until all remaining pins resolve. A pin with no wheel but a source
    distribution (a pure-Python sdist such as empy) is checked again with sdists allowed and
    reported as such, not as a failure.
    """
    pins, skipped = selected_pins(lock, python_version, arch)
    t0 = time.monotonic()
    todo, bad, sdist_only = list(pins), [], []
    while todo:
        ok, text = pip_resolve(todo, python_version, arch)
        if ok:
            break
        m = re.search(r"No matching distribution found for (\S+)", text)
        culprit = next((p for p in todo if m and p.lower() == m.group(1).lower()), None)
        if culprit is None:  # pip failed in another way: show its own words
            bad.append(("(the set)", reason(text)))
            break
        todo.remove(culprit)
        if pip_resolve([culprit], python_version, arch, wheels_only=False)[0]:
            sdist_only.append(culprit)
        else:
            bad.append((culprit, reason(text)))
    took = time.monotonic() - t0
    note = f"; no wheel, sdist only: {', '.join(sdist_only)}" if sdist_only else ""
    if not bad:
        print(f"check_lock: Python {python_version} / {arch}: all {len(pins)} pins resolve "
              f"({len(skipped)} excluded by markers{note}) in {took:.0f} s")
        return []
    print(f"check_lock: Python {python_version} / {arch}: {len(bad)} of {len(pins)} pins do not resolve{note}:")
    for pin, why in bad:
        print(f"  {pin}: {why}")
    return bad


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lock", type=Path, default=ROOT / "requirements.lock")
    p.add_argument("--python-version", action="append", help="e.g. 3.12 (repeat; default 3.12)")
    p.add_argument("--arch", action="append", choices=["x86_64", "aarch64"], help="repeat; default x86_64")
    args = p.parse_args(argv)
    failed = 0
    for v in args.python_version or ["3.12"]:
        for arch in args.arch or ["x86_64"]:
            failed += bool(check(args.lock, v, arch))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
