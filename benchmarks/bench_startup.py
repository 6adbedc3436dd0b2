"""Node start-up: seconds from process start to the node's "mapper ready" log line, warm and cold.

Each run starts ``python -m tgsformer_ros.mapper`` (the shipped ``tiny`` model, its own ROS
domain) and stops it with SIGINT once the line appears. Two conditions, alternated for
``--rounds`` rounds (medians printed):

- ``warm``: the caches as a second start finds them (Python bytecode, the native kernels in
  ``$TGSFORMER_NATIVE_CACHE``, the OS file cache);
- ``cold``: an empty bytecode cache (``PYTHONPYCACHEPREFIX`` pointing at a new empty folder, so
  every module of the project, torch, rclpy and the rest is compiled from source) and an empty
  native-kernel cache: what the first run after an install pays. The OS file cache is not dropped
  (that needs root and slows every other process on a shared machine), so a first start after
  a reboot also reads the libraries from disk.

The native kernels are built on first use, i.e. by the first frame, not before "mapper ready":
``first-use kernel build`` times building all of them into an empty cache in a fresh process
(what the first frame after an install adds once per machine).

    .venv/bin/python benchmarks/bench_startup.py --rounds 3
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bags.golden import stop_mapper

ROOT = Path(__file__).resolve().parents[1]

BUILD_ALL = "from tgsformer_core.geometry import native; [native.load(n) for n in ('splat_grid', 'deformable_sample', 'max_last_dim')]; print(native.native_status())"


def time_to_ready(env: dict[str, str], timeout_s: float = 120.0) -> float:
    """Seconds from ``Popen`` to the "mapper ready" line on the node's output."""
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", f"__node:=startup_{os.getpid()}"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=str(ROOT), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if "mapper ready" in line:
                return time.perf_counter() - t0
            if time.perf_counter() - t0 > timeout_s:
                break
        raise RuntimeError(f"the node printed no 'mapper ready' line within {timeout_s:.0f} s (rc {proc.poll()})")
    finally:
        stop_mapper(proc, 20.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3, help="alternated warm / cold rounds")
    args = ap.parse_args(argv)
    base = {k: v for k, v in os.environ.items() if k not in ("PYTHONPYCACHEPREFIX", "TGSFORMER_NATIVE_CACHE")}
    base.update(ROS_DOMAIN_ID=str(random.randint(150, 230)), PYTHONPATH=str(ROOT))
    times: dict[str, list[float]] = {"warm": [], "cold": [], "first-use kernel build": []}
    with tempfile.TemporaryDirectory(prefix="startup_") as tmp:
        time_to_ready(base)  # fill the warm caches
        for r in range(args.rounds):
            times["warm"].append(time_to_ready(base))
            cold = dict(base, PYTHONPYCACHEPREFIX=f"{tmp}/pyc{r}", TGSFORMER_NATIVE_CACHE=f"{tmp}/native{r}")
            times["cold"].append(time_to_ready(cold))
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", BUILD_ALL], cwd=str(ROOT), env=dict(base, TGSFORMER_NATIVE_CACHE=f"{tmp}/build{r}"), check=True, capture_output=True)
            times["first-use kernel build"].append(time.perf_counter() - t0)
    load = os.getloadavg()
    print(f"{os.cpu_count()} cores, load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}; {args.rounds} alternated rounds, seconds\n")
    print("| condition | median | min | max | per round |")
    print("|---|---:|---:|---:|---|")
    for k, v in times.items():
        print(f"| {k} | {statistics.median(v):.2f} | {min(v):.2f} | {max(v):.2f} | {', '.join(f'{x:.2f}' for x in v)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
