"""Visualiser benchmark: what Rerun logging costs the mapper loop, and how big the .rrd gets.

Run from the repository root::

    python benchmarks/bench_visualize.py            # 60 frames per case
    python benchmarks/bench_visualize.py --quick    # 20 frames per case

One logged frame = what the mapper node logs per keyframe: a 240x320 RGB image (JPEG q80 unless
stated), a 240x320 float32 depth image, camera transform + pinhole, ~3,000 occupied local voxels
(boxes), 4 scalars, and every 10th frame the global map as 50,000 boxes. The images are smooth
synthetic scenes with mild noise (pure noise would make the JPEG unrealistically large).

Cases (every number printed is measured in this run):

1. ``log`` rows: the wall time the caller's thread spends inside the ``RerunVisualizer`` calls for one
   frame (p50 / p95 over frames; map frames and the rest separately, plus the amortised mean),
   and the overhead that is relative to a 100 ms and a 150 ms mapper step. The amortised row also
   gives the process CPU time per frame (``time.process_time``, all threads, close included): the
   load-independent cost, background threads included.
2. ``loop`` rows: the same frames inside a loop whose "mapper step" is a fixed CPU torch workload
   (float32 matmuls calibrated here to ~100 ms), with and without logging, interleaved in blocks
   of 10 frames. The difference includes rerun's background threads (chunk batcher, file writer)
   competing with the workload for the CPU, which the ``log`` rows do not see.
3. ``.rrd`` size per frame (file size after ``close()`` / frames): JPEG vs raw RGB, float32 vs
   uint16-millimetre depth.

Requirement checked: logging adds <= 10 % to a 100 ms mapper step.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
if str(_HERE.parent) not in sys.path:
    sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from tgsformer_core.viz import RerunVisualizer  # noqa: E402

H, W = 240, 320
N_LOCAL = 3_000
N_MAP = 50_000
MAP_EVERY = 10
STEP_MS = (100.0, 150.0)
VOXEL_M = 0.08


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def make_inputs(n_frames: int, seed: int = 0) -> list[dict]:
    """Per-frame arrays, built before timing."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    K = np.array([[280.0, 0, W / 2], [0, 280.0, H / 2], [0, 0, 1]], dtype=np.float32)
    map_c = (rng.random((N_MAP, 3)) * [16, 16, 3]).astype(np.float32)
    map_l = rng.integers(1, 12, N_MAP)
    frames = []
    for i in range(n_frames):
        phase = 0.05 * i
        base = np.stack(
            [
                128 + 100 * np.sin(xx / 37 + phase),
                128 + 100 * np.cos(yy / 23 - phase),
                128 + 60 * np.sin((xx + yy) / 51),
            ],
            axis=-1,
        )
        rgb = np.clip(base + rng.normal(0, 6, (H, W, 3)), 0, 255).astype(np.uint8)
        depth = (1.5 + 0.8 * np.sin(xx / 60) + yy / 200 + rng.normal(0, 0.01, (H, W))).astype(np.float32)
        T = np.eye(4, dtype=np.float32)
        T[:3, 3] = [0.05 * i, 0.0, 1.3]
        local_c = (rng.random((N_LOCAL, 3)) * [4.8, 4.8, 2.9] + [0.05 * i, -2.4, 0]).astype(np.float32)
        frames.append(
            dict(
                rgb=rgb,
                depth=depth,
                K=K,
                T=T,
                local_c=local_c,
                local_l=rng.integers(1, 12, N_LOCAL),
                map=(map_c, map_l) if i % MAP_EVERY == 0 else None,
            )
        )
    return frames


def log_one(v: RerunVisualizer, i: int, f: dict, stamp0_ns: int = 1_700_000_000_000_000_000) -> None:
    v.log_frame(i, stamp0_ns + i * 66_666_667, f["rgb"], f["depth"], f["K"], f["T"])
    v.log_local_occupancy(f["local_c"], f["local_l"])
    if f["map"] is not None:
        v.log_global_map(*f["map"])
    v.log_scalars(latency_ms=100.0, primitives=12_000.0, memory_primitives=48_000.0, memory_mb=35.0)


class Workload:
    """A fixed CPU stand-in for one mapper step: ``reps`` float32 matmuls of size ``n`` (one torch
    thread, so the timing does not hinge on thread spin-waits on a shared machine)."""

    def __init__(self, target_ms: float = 100.0, n: int = 256) -> None:
        g = torch.Generator().manual_seed(0)
        self.n = n
        self.a = torch.randn(n, n, generator=g)
        self.b = torch.randn(n, n, generator=g)
        self.out = torch.empty(n, n)
        self.reps = 50
        for _ in range(2):  # calibrate: best of 5 (the least disturbed run)
            ms = min(self._timed() for _ in range(5))
            self.reps = max(1, round(self.reps * target_ms / ms))
        self.calibrated_ms = statistics.median(self._timed() for _ in range(5))

    def _timed(self) -> float:
        t = time.perf_counter()
        self()
        return (time.perf_counter() - t) * 1e3

    def __call__(self) -> None:
        prev = torch.get_num_threads()
        torch.set_num_threads(1)
        for _ in range(self.reps):  # independent products: no drift into denormals
            torch.mm(self.a, self.b, out=self.out)
        torch.set_num_threads(prev)


def bench_log_only(frames: list[dict], out: Path, jpeg_quality: int | None, depth_encoding: str = "float32") -> dict:
    per_frame = []
    v = RerunVisualizer(
        sink="save", path=out, jpeg_quality=jpeg_quality, voxel_size_m=VOXEL_M, blueprint=False,
        depth_encoding=depth_encoding,
    )  # fmt: skip
    cpu0 = time.process_time()
    for i, f in enumerate(frames):
        t = time.perf_counter()
        log_one(v, i, f)
        per_frame.append((time.perf_counter() - t) * 1e3)
    t = time.perf_counter()
    v.close()
    close_ms = (time.perf_counter() - t) * 1e3
    cpu_ms = (time.process_time() - cpu0) * 1e3  # all threads of this process, incl. rerun's
    is_map = [f["map"] is not None for f in frames]
    return dict(
        all=per_frame,
        map=[ms for ms, m in zip(per_frame, is_map) if m],
        plain=[ms for ms, m in zip(per_frame, is_map) if not m],
        close_ms=close_ms,
        cpu_ms_per_frame=cpu_ms / len(frames),
        bytes=out.stat().st_size,
    )


def bench_loop(frames: list[dict], out: Path, work: Workload, block: int = 10) -> dict:
    base, logged = [], []
    v = RerunVisualizer(sink="save", path=out, voxel_size_m=VOXEL_M, blueprint=False)
    n = len(frames)
    for start in range(0, n, block):  # interleave A/B blocks against drift on a shared machine
        for with_log, sink in ((False, base), (True, logged)):
            for i in range(start, min(n, start + block)):
                t = time.perf_counter()
                work()
                if with_log:
                    log_one(v, i, frames[i])
                sink.append((time.perf_counter() - t) * 1e3)
    v.close()
    return dict(base=base, logged=logged)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 frames per case instead of 60")
    ap.add_argument("--frames", type=int, default=None)
    args = ap.parse_args(argv)
    n = args.frames or (20 if args.quick else 60)
    torch.set_num_threads(min(2, os.cpu_count() or 1))

    import rerun

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"torch {torch.__version__} ({torch.get_num_threads()} threads), rerun-sdk {rerun.__version__}, "
        f"python {platform.python_version()}; {n} frames per case"
    )
    frames = make_inputs(n)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        jpg = bench_log_only(frames, d / "jpeg.rrd", jpeg_quality=80)
        raw = bench_log_only(frames, d / "raw.rrd", jpeg_quality=None)
        mm = bench_log_only(frames, d / "mm.rrd", jpeg_quality=80, depth_encoding="uint16_mm")
        work = Workload(100.0)
        loop = bench_loop(frames, d / "loop.rrd", work)

    mean_ms = statistics.mean(jpg["all"])
    print()
    print("| case | p50 ms | p95 ms | mean ms | overhead vs 100 ms step | vs 150 ms step | notes |")
    print("|---|---|---|---|---|---|---|")

    def row(case: str, xs: list[float], notes: str = "") -> None:
        p50, p95, m = _pct(xs, 50), _pct(xs, 95), statistics.mean(xs)
        print(f"| {case} | {p50:.2f} | {p95:.2f} | {m:.2f} | {100 * m / STEP_MS[0]:.1f} % | {100 * m / STEP_MS[1]:.1f} % | {notes} |")

    row("log: frame without map", jpg["plain"], f"RGB JPEG q80 + depth + camera + {N_LOCAL} boxes + 4 scalars")
    row("log: frame with 50k map", jpg["map"], f"as above + {N_MAP} map boxes (every {MAP_EVERY}th frame)")
    row(
        "log: all frames (amortised)", jpg["all"],
        f"close() {jpg['close_ms']:.0f} ms once; process CPU incl. rerun threads {jpg['cpu_ms_per_frame']:.1f} ms/frame",
    )  # fmt: skip
    row("log: all frames, raw RGB", raw["all"], "jpeg_quality=None")
    row("log: all frames, depth uint16 mm", mm["all"], "depth_encoding='uint16_mm'")
    b50, l50 = _pct(loop["base"], 50), _pct(loop["logged"], 50)
    bm, lm = statistics.mean(loop["base"]), statistics.mean(loop["logged"])
    print(
        f"| loop: step only (baseline) | {b50:.2f} | {_pct(loop['base'], 95):.2f} | {bm:.2f} | - | - | "
        f"torch matmul stand-in, 1 thread, calibrated {work.calibrated_ms:.0f} ms ({work.reps} x {work.n}^2) |"
    )
    print(
        f"| loop: step + logging | {l50:.2f} | {_pct(loop['logged'], 95):.2f} | {lm:.2f} | "
        f"{100 * (lm - bm) / bm:+.1f} % (measured, mean) | - | p50 {100 * (l50 - b50) / b50:+.1f} % |"
    )
    kb = 1024.0
    print(
        f"| .rrd size per frame | - | - | - | - | - | JPEG q80 + float32 depth: {jpg['bytes'] / n / kb:.0f} KiB; "
        f"raw RGB: {raw['bytes'] / n / kb:.0f} KiB; JPEG + uint16 mm depth: {mm['bytes'] / n / kb:.0f} KiB "
        f"(map every {MAP_EVERY}th frame included) |"
    )
    cpu = jpg["cpu_ms_per_frame"]
    verdict = "PASS" if 100 * max(mean_ms, cpu) / STEP_MS[0] <= 10 else "FAIL"
    print(
        f"\nrequirement (logging <= 10 % of a 100 ms step): {verdict}: amortised log {mean_ms:.2f} ms/frame "
        f"= {100 * mean_ms / STEP_MS[0]:.1f} % in the caller thread, CPU incl. background threads "
        f"{cpu:.1f} ms/frame = {100 * cpu / STEP_MS[0]:.1f} %; {100 * (lm - bm) / bm:+.1f} % measured in the loop "
        f"(noisy on a shared machine)"
    )


if __name__ == "__main__":
    main()
