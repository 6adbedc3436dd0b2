"""Geometry benchmark: fast Gaussian-to-voxel splatting vs a naive vectorised version.

Run from the repository root::

    python benchmarks/bench_geometry.py            # full sizes (about a minute on 2 cores)
    python benchmarks/bench_geometry.py --quick    # smaller sizes, fewer repeats

Prints the machine, then ONE markdown table (every number measured in this run):

1. local splat, no grad: 1,200 Gaussians (scales U(0.01, 0.16) m, random rotations, means
   uniform in the box) into a 60x60x36 grid of 0.08 m voxels;
2. the same forward + backward (weighted sum of the output);
3. global splat, no grad: 50k Gaussians into 200x220x90 voxels, time and peak RSS (measured in a
   child process with ``resource.getrusage``);
4. rows from ``benchmarks/_bench_memory.py`` (``memory_rows()``) if that module exists.

Rows are dicts with keys ``case, baseline, fast, ratio, notes``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

_HERE = Path(__file__).resolve().parent
for _p in (str(_HERE.parent), str(_HERE)):  # the repo root (tgsformer_core) and benchmarks/
    if _p not in sys.path:
        sys.path.insert(0, _p)

import torch  # noqa: E402
from torch import Tensor  # noqa: E402

from tgsformer_core.geometry.gaussians import GaussianSet, covariance, normalize_quat  # noqa: E402
from tgsformer_core.geometry.grid import VoxelGrid  # noqa: E402
from tgsformer_core.geometry.splat import AG_CLAMP_EPS, splat_to_grid  # noqa: E402

Row = dict  # keys: case, baseline, fast, ratio, notes


# --------------------------------------------------------------------------------------------
# the naive baseline
# --------------------------------------------------------------------------------------------
def naive_splat_to_grid(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float = 3.0) -> Tensor:
    """Naive vectorised splatting: every voxel of each Gaussian's cube of radius
    ``ceil(radius_sigma * max_scale / voxel)`` around its mean's voxel becomes a pair, the full
    Mahalanobis form is evaluated per pair, and all 11 class values of every pair are scattered
    (masked by the radius and the grid). Returns ``[X, Y, Z, 12]`` like :func:`splat_to_grid`."""
    v, dims = grid.voxel_size_m, torch.tensor(grid.dims)
    cov = covariance(gs.scales, gs.rotations)
    prec = torch.linalg.inv(cov)  # [N, 3, 3]
    inv_norm = 1.0 / ((2 * math.pi) ** 1.5 * torch.sqrt(torch.linalg.det(cov)))
    probs = torch.softmax(gs.sem_logits, -1)
    with torch.no_grad():
        rad = torch.ceil(radius_sigma * gs.scales.max(-1).values / v).to(torch.int64)  # [N]
        side = 2 * rad + 1
        counts = side**3
        gi = torch.repeat_interleave(torch.arange(len(gs)), counts)
        local = torch.arange(gi.numel()) - (torch.cumsum(counts, 0) - counts)[gi]
        s, r = side[gi], rad[gi]
        off = torch.stack([local // (s * s) - r, (local // s) % s - r, local % s - r], -1)
        vox = grid.world_to_index(gs.means.detach())[gi] + off  # [P, 3]
        in_grid = grid.contains_index(vox)
        flat = grid.flat_index(torch.minimum(vox.clamp_min(0), dims - 1))
    d = grid.index_to_world(vox, gs.dtype) - gs.means[gi]
    m2 = torch.einsum("pi,pij,pj->p", d, prec[gi], d)
    g = torch.exp(-0.5 * m2) * ((m2 <= radius_sigma**2) & in_grid)
    log_empty = gs.means.new_zeros(grid.num_voxels).index_add(
        0, flat, torch.log1p(-(gs.opacities[gi] * g).clamp(max=1 - AG_CLAMP_EPS))
    )
    num = gs.means.new_zeros(grid.num_voxels, probs.shape[1]).index_add(0, flat, (g * inv_norm[gi])[:, None] * probs[gi])
    empty = torch.exp(log_empty)
    den = num.sum(-1, keepdim=True)
    e = torch.where(den > 0, num / den.clamp_min(1e-30), torch.zeros_like(num))
    out = torch.cat([empty[:, None], (1 - empty)[:, None] * e], 1)
    return out.reshape(*grid.dims, -1)


def naive_pair_count(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float = 3.0) -> int:
    rad = torch.ceil(radius_sigma * gs.scales.max(-1).values / grid.voxel_size_m).to(torch.int64)
    return int(((2 * rad + 1) ** 3).sum())


def fast_pair_count(gs: GaussianSet, grid: VoxelGrid, radius_sigma: float = 3.0) -> int:
    """(Gaussian, voxel) pairs the fast path evaluates and scatters: the evaluated pairs inside the
    grid plus the 1e-3-voxel float-slack shell (about 0.1% more)."""
    from tgsformer_core.geometry import splat as S

    with torch.no_grad():
        terms = S._gaussian_terms(gs, radius_sigma)
        box = S._grid_boxes(terms, grid)
        hit = torch.nonzero(box > 0).squeeze(1)
        total = 0
        for a, b in S._budget_chunks(box[hit], 2**22):
            total += int(S._grid_columns(terms.take(hit[a:b]), grid, radius_sigma**2).count.sum())
        return total


# --------------------------------------------------------------------------------------------
# scenes and timing
# --------------------------------------------------------------------------------------------
def random_scene(n: int, grid: VoxelGrid, seed: int, smin: float = 0.01, smax: float = 0.16) -> GaussianSet:
    g = torch.Generator().manual_seed(seed)
    lo, size = torch.tensor(grid.origin_m), torch.tensor(grid.size_m)
    return GaussianSet(
        means=lo + torch.rand(n, 3, generator=g) * size,
        scales=smin + (smax - smin) * torch.rand(n, 3, generator=g),
        rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=0.05 + 0.9 * torch.rand(n, generator=g),
        sem_logits=torch.randn(n, 11, generator=g),
    )


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def paired_median_ms(fn_a: Callable[[], object], fn_b: Callable[[], object], repeats: int, warmup: int = 2) -> tuple[float, float]:
    """Medians (ms) of ``fn_a`` and ``fn_b`` timed alternately, so load spikes hit both alike."""
    for _ in range(warmup):
        fn_a(), fn_b()
    ta, tb = [], []
    for _ in range(repeats):
        for fn, ts in ((fn_a, ta), (fn_b, tb)):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ta), 1e3 * statistics.median(tb)


def with_grad(gs: GaussianSet) -> tuple[GaussianSet, list[Tensor]]:
    leaves = [t.detach().clone().requires_grad_(True) for t in (gs.means, gs.scales, gs.rotations, gs.opacities, gs.sem_logits)]
    return GaussianSet(*leaves), leaves


def row(case: str, baseline: str, fast: str, ratio: str, notes: str) -> Row:
    return {"case": case, "baseline": baseline, "fast": fast, "ratio": ratio, "notes": notes}


def local_rows(n: int, dims: tuple[int, int, int], repeats: int) -> list[Row]:
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.08, dims)
    gs = random_scene(n, grid, seed=0)
    with torch.no_grad():
        fast_out, naive_out = splat_to_grid(gs, grid), naive_splat_to_grid(gs, grid)
        err = float((fast_out - naive_out).abs().max())
        n_fast, n_naive = fast_pair_count(gs, grid), naive_pair_count(gs, grid)
        t_naive, t_fast = paired_median_ms(lambda: naive_splat_to_grid(gs, grid), lambda: splat_to_grid(gs, grid), repeats)
    scene = f"{n} G -> {'x'.join(map(str, dims))} @0.08 m"
    rows = [
        row(
            f"local splat fwd, no grad ({scene})",
            f"{t_naive:.1f} ms",
            f"{t_fast:.1f} ms",
            f"{t_naive / t_fast:.1f}x",
            f"median of {repeats}, runs alternating; pairs/s: naive {n_naive / t_naive / 1e3:.1f} M ({n_naive / 1e6:.2f} M cube pairs), "
            f"fast {n_fast / t_fast / 1e3:.1f} M ({n_fast / 1e6:.3f} M evaluated pairs); max abs(fast - naive) {err:.1e}",
        )
    ]
    from tgsformer_core.geometry.native import splat_grid_kernel

    if splat_grid_kernel() is not None:  # the default path above is the C kernel; the torch path is the baseline
        with torch.no_grad():
            torch_out = splat_to_grid(gs, grid, use_native=False)
            nerr = float((fast_out - torch_out).abs().max())
            t_torch, t_native = paired_median_ms(lambda: splat_to_grid(gs, grid, use_native=False), lambda: splat_to_grid(gs, grid), repeats)
        rows.append(
            row(
                f"local splat fwd, no grad: torch path vs C kernel ({scene})",
                f"{t_torch:.1f} ms",
                f"{t_native:.1f} ms",
                f"{t_torch / t_native:.1f}x",
                f"the C kernel (geometry/native/splat_grid.c, 1 thread) is what the rows above time; max abs(C - torch) {nerr:.1e}",
            )
        )
    threads = torch.get_num_threads()
    if threads != 1:  # a shared CPU makes multi-threaded runs erratic (OpenMP waits on busy cores)
        torch.set_num_threads(1)
        with torch.no_grad():
            t1_naive, t1_fast = paired_median_ms(lambda: naive_splat_to_grid(gs, grid), lambda: splat_to_grid(gs, grid), repeats)
        torch.set_num_threads(threads)
        rows.append(
            row(
                f"local splat fwd, no grad, 1 thread ({scene})",
                f"{t1_naive:.1f} ms",
                f"{t1_fast:.1f} ms",
                f"{t1_naive / t1_fast:.1f}x",
                f"as above with torch.set_num_threads(1); fast {n_fast / t1_fast / 1e3:.1f} M pairs/s",
            )
        )
    w = torch.rand(*dims, 12, generator=torch.Generator().manual_seed(1))

    def fwd_bwd(fn: Callable) -> Callable[[], None]:
        def run() -> None:
            g, _ = with_grad(gs)
            (fn(g, grid) * w).sum().backward()

        return run

    t_naive, t_fast = paired_median_ms(fwd_bwd(naive_splat_to_grid), fwd_bwd(splat_to_grid), repeats)
    g_fast, lf = with_grad(gs)
    (splat_to_grid(g_fast, grid) * w).sum().backward()
    g_naive, ln = with_grad(gs)
    (naive_splat_to_grid(g_naive, grid) * w).sum().backward()
    gerr = max(float((a.grad - b.grad).abs().max() / b.grad.abs().max().clamp_min(1e-30)) for a, b in zip(lf, ln))
    rows.append(
        row(
            f"local splat fwd+bwd ({scene})",
            f"{t_naive:.1f} ms",
            f"{t_fast:.1f} ms",
            f"{t_naive / t_fast:.1f}x",
            f"pairs/s: naive {n_naive / t_naive / 1e3:.1f} M, fast {n_fast / t_fast / 1e3:.1f} M; "
            f"max rel grad diff {gerr:.1e}",
        )
    )
    return rows


def _global_child(n: int, dims: tuple[int, int, int], repeats: int) -> None:
    """Runs in a fresh process: prints JSON with the time and the peak-RSS delta of one splat."""
    import psutil

    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", "2")))
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.08, dims)
    gs = random_scene(n, grid, seed=2)
    with torch.no_grad():
        splat_to_grid(gs[:100], VoxelGrid((0.0, 0.0, 0.0), 0.08, (20, 20, 20)))  # warm up lazy init
        rss0 = psutil.Process().memory_info().rss
        ms = median_ms(lambda: splat_to_grid(gs, grid), repeats, warmup=0)
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
        out_b = grid.num_voxels * 12 * gs.means.element_size()
        pairs, naive_pairs = fast_pair_count(gs, grid), naive_pair_count(gs, grid)
    print(json.dumps({"ms": ms, "peak_delta_b": peak - rss0, "out_b": out_b, "pairs": pairs, "naive_pairs": naive_pairs}))


def global_rows(n: int, dims: tuple[int, int, int], threads: int, repeats: int) -> list[Row]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_global-child", str(n), *map(str, dims), str(repeats)]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "BENCH_THREADS": str(threads)}, check=True)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    mib = 2.0**20
    return [
        row(
            f"global splat fwd, no grad ({n // 1000}k G -> {'x'.join(map(str, dims))} @0.08 m)",
            f"not run (naive: {r['naive_pairs'] / 1e6:.0f} M cube pairs)",
            f"{r['ms']:.0f} ms",
            "-",
            f"median of {repeats}; peak RSS delta {r['peak_delta_b'] / mib:.0f} MiB (output alone {r['out_b'] / mib:.0f} MiB, budget 4096); "
            f"{r['pairs'] / 1e6:.1f} M evaluated pairs, {r['pairs'] / r['ms'] / 1e3:.1f} M pairs/s",
        )
    ]


def markdown(rows: list[Row]) -> str:
    keys = ["case", "baseline", "fast", "ratio", "notes"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller scenes and fewer repeats")
    ap.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    ap.add_argument("--_global-child", nargs=5, type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._global_child:
        n, x, y, z, repeats = args._global_child
        _global_child(n, (x, y, z), repeats)
        return
    torch.set_num_threads(args.threads)
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} cpu_count={os.cpu_count()} "
        f"torch={torch.__version__} threads={torch.get_num_threads()} python={platform.python_version()}"
    )
    if args.quick:
        rows = local_rows(300, (30, 30, 18), repeats=5) + global_rows(5_000, (100, 110, 45), args.threads, repeats=1)
    else:
        rows = local_rows(1200, (60, 60, 36), repeats=11) + global_rows(50_000, (200, 220, 90), args.threads, repeats=3)

    # ---- HOOK: memory query benchmark rows --------------------------------------------------
    # benchmarks/_bench_memory.py (written separately) provides memory_rows() -> list of row dicts
    # with keys case, baseline, fast, ratio, notes; its rows join this table when it imports.
    try:
        from _bench_memory import memory_rows  # type: ignore[import-not-found]
    except ImportError:
        memory_rows = None
    if memory_rows is not None:
        takes_quick = "quick" in inspect.signature(memory_rows).parameters
        rows += list(memory_rows(quick=args.quick) if takes_quick else memory_rows())
    # ------------------------------------------------------------------------------------------
    print(markdown(rows))


if __name__ == "__main__":
    main()
