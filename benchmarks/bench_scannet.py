"""Depth registration cost and ScanNet-size conversion / mapping rates (docs/scannet.md).

``python benchmarks/bench_scannet.py [--frames N] [--out benchmarks/results/scannet.json]``:

1. ``register_depth`` of a 640x480 depth (ScanNet depth K) into 1296x968 (ScanNet colour K) and
   into the model's 320x240, C kernel and numpy path, alone and beside a busy process
   (:class:`_busy.BusyNeighbour`); median of 20 calls (5 for numpy).
2. A SensReader-style export of N frames at ScanNet's sizes (colour 1296x968 JPEG, depth 640x480
   PNG, own intrinsics, every 50th pose ``-inf``) written from a few rendered frames repeated
   along the trajectory; ``tgsformer convert`` and ``tgsformer run`` timed (frames/s) with the
   process's RSS sampled every 0.5 s (peak, and at 10 % / 50 % / 100 % of the run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _busy import BusyNeighbour


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class RssSampler:
    def __init__(self, period_s: float = 0.5) -> None:
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, args=(period_s,), daemon=True)

    def _run(self, period_s: float) -> None:
        t0 = time.perf_counter()
        while not self._stop.is_set():
            self.samples.append((time.perf_counter() - t0, rss_mb()))
            self._stop.wait(period_s)

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()

    def summary(self) -> dict:
        mb = [m for _, m in self.samples]
        at = {f"rss_mb_at_{p}pct": round(mb[min(len(mb) - 1, int(len(mb) * p / 100))], 1) for p in (10, 50, 100)}
        return {"rss_mb_peak": round(max(mb), 1), **at}


def bench_registration() -> dict:
    from _scannet_fixtures import K_COLOR, K_DEPTH

    from tgsformer_core.geometry.depth_registration import register_depth, register_depth_to_image

    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 4.0, (480, 640)).astype(np.float32)  # independent per pixel: the worst case for footprints
    T = np.eye(4)
    T[0, 3] = -0.025
    out = {}
    for busy in (False, True):
        ctx = BusyNeighbour() if busy else _Null()
        with ctx:
            for name, fn, n in (
                ("native_1296x968", lambda: register_depth(depth, K_DEPTH, T, K_COLOR, (968, 1296), native=True), 20),
                ("native_320x240", lambda: register_depth_to_image(depth, K_DEPTH, T, K_COLOR, (968, 1296), (240, 320)), 20),
                ("numpy_1296x968", lambda: register_depth(depth, K_DEPTH, T, K_COLOR, (968, 1296), native=False), 5),
            ):
                fn()
                ts = []
                for _ in range(n):
                    t0 = time.perf_counter()
                    fn()
                    ts.append((time.perf_counter() - t0) * 1e3)
                out[f"{name}{'_busy' if busy else ''}_ms"] = round(statistics.median(ts), 2)
    return out


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def write_big_export(folder: Path, n: int, n_distinct: int = 6) -> Path:
    from _scannet_fixtures import render_native, room_scene, write_export
    from PIL import Image

    rng, room, poses = room_scene(folder.parent / "gt", n_distinct)
    frames = render_native(room, poses, rng)
    write_export(folder, frames[:1], lost=())
    jpgs = [(folder / "color" / "0.jpg").read_bytes()]
    for i, f in enumerate(frames):  # encode each distinct frame once, then copy bytes
        p = folder / "color" / f"_{i}.jpg"
        Image.fromarray(f["rgb"]).save(p, quality=92)
        jpgs.append(p.read_bytes())
        p.unlink()
    pngs = []
    for i, f in enumerate(frames):
        p = folder / "depth" / f"_{i}.png"
        Image.fromarray(f["depth_mm"]).save(p)
        pngs.append(p.read_bytes())
        p.unlink()
    for i in range(n):
        k = i % n_distinct
        (folder / "color" / f"{i}.jpg").write_bytes(jpgs[k + 1])
        (folder / "depth" / f"{i}.png").write_bytes(pngs[k])
        T = np.full((4, 4), -np.inf) if i % 50 == 49 else frames[k]["T"]
        np.savetxt(folder / "pose" / f"{i}.txt", T)
    return folder


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/scannet.json"))
    ap.add_argument("--skip-rates", action="store_true")
    args = ap.parse_args()
    from tgsformer_core.runtime.threads import configure_threads

    configure_threads(1)
    res: dict = {"machine": f"{platform.node()}: {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}", "python": platform.python_version()}
    res["registration"] = bench_registration()
    print(json.dumps(res, indent=2), flush=True)
    if not args.skip_rates:
        from bags.convert import convert_sequence
        from bags.run import run_bag
        from tgsformer_core.runtime.pipeline import MappingPipeline

        with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as tmp:
            src = write_big_export(Path(tmp) / "scene" / "scene0000_00", args.frames)
            with RssSampler() as rss:
                t0 = time.perf_counter()
                rep = convert_sequence(src, Path(tmp) / "bag", progress=False)
                wall = time.perf_counter() - t0
            res["convert"] = {"frames_written": rep.frames_written, "skipped_nonfinite": len(rep.skipped_nonfinite), "wall_s": round(wall, 1),
                              "frames_per_s": round(rep.frames_written / wall, 2), "bag_mb": round(rep.bag_bytes / 1e6, 1), **rss.summary()}  # fmt: skip
            print(json.dumps(res["convert"]), flush=True)
            pipeline = MappingPipeline.from_checkpoint(None)
            with RssSampler() as rss:
                t0 = time.perf_counter()
                run = run_bag(Path(tmp) / "bag", pipeline=pipeline, progress=False)
                wall = time.perf_counter() - t0
            res["run"] = {"frames": run.frames, "registered_depth": run.registered_depth, "dropped": {k: v for k, v in run.skipped.items() if k.startswith("dropped")},
                          "wall_s": round(wall, 1), "frames_per_s": round(run.frames / wall, 2), "step_ms_p50": run.summary()["step_ms_p50"], **rss.summary()}  # fmt: skip
            print(json.dumps(res["run"]), flush=True)
    res["max_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
