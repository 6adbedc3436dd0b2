"""Per-frame cost of the global Gaussian memory (``query_fov`` + ``update``) against its size.

Scene: a 3 m high slab whose voxels (0.12 m) are occupied at random with a fixed density of
100 primitives per m^3 (~17 % of voxels), so a larger memory is a larger map, not a denser one:
10^4 primitives span ~5.8 m x 5.8 m, 10^6 ~58 m x 58 m. Each frame a 640x480 camera
(fx = fy = 577 px, ScanNet-like) at 1.5 m height, random yaw, pitched 20 degrees down, looks
0.1-4 m ahead; the "network output" is the retrieved primitives plus a jittered copy, merged by
CAVF (not timed), and written back with ``update``. Timed: ``query_fov`` + ``update``.

``fast`` uses the spatial hash; ``baseline`` projects every stored primitive
(``method="brute_force"``) and then runs the same update. Run ``python benchmarks/_bench_memory.py``.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

import torch

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tgsformer_core.geometry.cavf import voxel_fusion
from tgsformer_core.geometry.confidence import primitive_confidence
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat
from tgsformer_core.mapping.memory import GaussianMemory

VOXEL_M = 0.12
DENSITY_PER_M3 = 100.0
HEIGHT_M = 3.0
IMAGE_HW = (480, 640)
K = torch.tensor([[577.0, 0.0, 320.0], [0.0, 577.0, 240.0], [0.0, 0.0, 1.0]])
NEAR_M, FAR_M = 0.1, 4.0
TARGET_SCALING = 3.0


def build_memory(n: int, seed: int = 0) -> tuple[GaussianMemory, float]:
    """A memory of ``n`` primitives in distinct random voxels of a square slab; returns its side."""
    g = torch.Generator().manual_seed(seed)
    side_m = math.sqrt(n / (DENSITY_PER_M3 * HEIGHT_M))
    nx, nz = max(1, round(side_m / VOXEL_M)), round(HEIGHT_M / VOXEL_M)
    flat = torch.randperm(nx * nx * nz, generator=g)[:n]
    idx = torch.stack([flat // (nx * nz), (flat // nz) % nx, flat % nz], 1).float()
    gs = GaussianSet(
        means=(idx + 0.05 + 0.9 * torch.rand(n, 3, generator=g)) * VOXEL_M,
        scales=0.02 + 0.04 * torch.rand(n, 3, generator=g),
        rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=torch.rand(n, generator=g),
        sem_logits=2 * torch.randn(n, 11, generator=g),
    )
    mem = GaussianMemory(voxel_size_m=VOXEL_M)
    mem.insert(gs)
    return mem, nx * VOXEL_M


def camera_pose(g: torch.Generator, side_m: float) -> torch.Tensor:
    """``[4, 4]`` T_world_cam: optical z forward, x right, y down; yaw random, pitch 20 deg down."""
    yaw = 2 * math.pi * float(torch.rand(1, generator=g))
    pitch = math.radians(20.0)
    fwd = torch.tensor([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    right = torch.tensor([math.sin(yaw), -math.cos(yaw), 0.0])
    down = torch.linalg.cross(fwd, right)
    T = torch.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = right, down, fwd
    margin = min(2.0, side_m / 2)
    T[:2, 3] = margin + (side_m - 2 * margin) * torch.rand(2, generator=g)
    T[2, 3] = 1.5
    return T


def network_output(hist: GaussianSet, g: torch.Generator) -> GaussianSet:
    """Stand-in for DTE + CAVF: the retrieved primitives and a jittered local copy, fused."""
    local = hist.replace(
        means=hist.means + 0.03 * torch.randn(hist.means.shape, generator=g),
        sem_logits=hist.sem_logits + 0.5 * torch.randn(hist.sem_logits.shape, generator=g),
    )
    both = GaussianSet.cat([hist, local])
    return voxel_fusion(both, primitive_confidence(both.sem_logits, both.opacities), VOXEL_M, 0.2)[0]


def time_frames(mem: GaussianMemory, side_m: float, n_frames: int, method: str, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    q_ms, u_ms, seen = [], [], []
    for i in range(n_frames + 1):  # frame 0 warms up
        T = camera_pose(g, side_m)
        t0 = time.perf_counter()
        hist, handles = mem.query_fov(K, T, IMAGE_HW, NEAR_M, FAR_M, method=method)
        t1 = time.perf_counter()
        fused = network_output(hist, g)
        t2 = time.perf_counter()
        mem.update(handles, fused)
        t3 = time.perf_counter()
        if i:
            q_ms.append(1e3 * (t1 - t0))
            u_ms.append(1e3 * (t3 - t2))
            seen.append(len(hist))
    total = [a + b for a, b in zip(q_ms, u_ms)]
    return {
        "total": statistics.median(total),
        "query": statistics.median(q_ms),
        "update": statistics.median(u_ms),
        "seen": statistics.median(seen),
    }


def memory_rows(quick: bool = False) -> list[dict]:
    """Rows ``{case, baseline, fast, ratio, notes}`` (times in ms per frame, medians)."""
    n_frames = 5 if quick else 20
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # per-frame ops are small; on a shared CPU, thread hand-offs add noise
    try:
        return _rows(n_frames)
    finally:
        torch.set_num_threads(threads)


def _rows(n_frames: int) -> list[dict]:
    rows, fast_ms = [], {}
    for n in (10**4, 10**5, 10**6):
        mem, side_m = build_memory(n)
        fast = time_frames(mem, side_m, n_frames, "index", seed=1)
        base = time_frames(mem, side_m, n_frames, "brute_force", seed=2)
        fast_ms[n] = fast["total"]
        rows.append(
            {
                "case": f"memory query_fov+update, {n:.0e} stored",
                "baseline": round(base["total"], 3),
                "fast": round(fast["total"], 3),
                "ratio": round(base["total"] / fast["total"], 2),
                "notes": (
                    f"median of {n_frames} frames, 1 CPU thread, ~{fast['seen']:.0f} prims in FOV, map {side_m:.0f} m square; "
                    f"index: query {fast['query']:.2f} + update {fast['update']:.2f} ms; "
                    f"brute-force query {base['query']:.2f} ms"
                ),
            }
        )
        del mem
    scaling = fast_ms[10**6] / fast_ms[10**4]
    rows.append(
        {
            "case": "memory per-frame cost, 1e6 vs 1e4 stored (indexed)",
            "baseline": round(fast_ms[10**4], 3),
            "fast": round(fast_ms[10**6], 3),
            "ratio": round(scaling, 2),
            "notes": (
                f"baseline = 1e4 ms, fast = 1e6 ms, ratio = 1e6 / 1e4 (target <= {TARGET_SCALING:g}x): "
                f"{'PASS' if scaling <= TARGET_SCALING else 'FAIL'}"
            ),
        }
    )
    return rows


def _print(rows: list[dict]) -> None:
    print(f"{'case':<52} {'baseline':>10} {'fast':>10} {'ratio':>7}  notes")
    for r in rows:
        print(f"{r['case']:<52} {r['baseline']:>10.3f} {r['fast']:>10.3f} {r['ratio']:>7.2f}  {r['notes']}")


if __name__ == "__main__":
    _print(memory_rows(quick="--quick" in sys.argv))
