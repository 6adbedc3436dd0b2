"""Per-stage CPU latency of the TGSFormer network (random weights), as one markdown table.

Rows: for each preset, the monocular path (``forward_mono`` + splat of the final set into a
60x60x36 / 0.08 m box) and a full embodied ``step`` on a memory pre-filled with
``--memory`` primitives (one per 0.12 m voxel of a 7.2 x 7.2 x 3 m room around the camera).
Milliseconds are medians over ``--frames`` frames after one warm-up frame (``time.perf_counter``
laps inside the model). Primitives: before CAVF = local + retrieved, after = fused. A last row per
preset repeats the step with a busy neighbour: a second process running a fixed busy loop on one
core, started before and stopped after those frames (``--no-busy`` skips it); compare its total
with the quiet step row above it.

    .venv/bin/python benchmarks/bench_model.py                 # tiny (10 frames) and paper (2)
    .venv/bin/python benchmarks/bench_model.py --presets tiny --frames 20 --threads 2
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _busy import BusyNeighbour

from tgsformer_core.runtime.threads import configure_threads, prepare_openmp

prepare_openmp()  # as the node does, before torch is imported
import torch  # noqa: E402

from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat, value_checks_deferred  # noqa: E402
from tgsformer_core.geometry.grid import VoxelGrid  # noqa: E402
from tgsformer_core.mapping.frame import Frame  # noqa: E402
from tgsformer_core.models import TGSFormer  # noqa: E402
from tgsformer_core.models.config import apply_overrides, load_preset  # noqa: E402

STAGES = ("encoder", "depth", "lifter", "gse", "memory_query", "dte", "cavf", "memory_update", "splat", "total")


def camera(yaw_deg: float) -> torch.Tensor:
    """``[4, 4]`` T_world_cam at (0, 0, 1.4) m looking horizontally (pitch 15 deg down), yawed."""
    p, y = math.radians(15.0), math.radians(yaw_deg)
    x_c = torch.tensor([math.cos(y), math.sin(y), 0.0])
    f = torch.tensor([-math.sin(y) * math.cos(p), math.cos(y) * math.cos(p), -math.sin(p)])
    T = torch.eye(4)
    T[:3, :3] = torch.stack([x_c, torch.linalg.cross(f, x_c), f], 1)
    T[:3, 3] = torch.tensor([0.0, 0.0, 1.4])
    return T


def make_frame(cfg, yaw_deg: float, seed: int) -> Frame:
    """Random RGB, smooth depth 1.5..3.5 m, ScanNet-like intrinsics."""
    g = torch.Generator().manual_seed(seed)
    H, W = cfg.image_hw
    K = torch.tensor([[0.9 * W, 0.0, (W - 1) / 2], [0.0, 0.9 * W, (H - 1) / 2], [0.0, 0.0, 1.0]])
    coarse = 1.5 + 2.0 * torch.rand(1, 1, 6, 8, generator=g)
    depth = torch.nn.functional.interpolate(coarse, size=(H, W), mode="bilinear", align_corners=False)
    return Frame(torch.rand(1, 3, H, W, generator=g), K[None], camera(yaw_deg)[None], depth, [seed])


def local_grid(T: torch.Tensor) -> VoxelGrid:
    """Occ-ScanNet's 60x60x36 box at 0.08 m, centred 2.4 m ahead of the camera on the floor."""
    fwd = T[:3, 2].clone()
    fwd[2] = 0
    fwd = fwd / fwd.norm()
    c = T[:3, 3] + 2.4 * fwd
    return VoxelGrid((float(c[0]) - 2.4, float(c[1]) - 2.4, 0.0), 0.08, (60, 60, 36))


def prefill(memory, n: int, feature_dim: int, seed: int = 0) -> None:
    """``n`` primitives at distinct 0.12 m voxel centres of a 7.2 x 7.2 x 3 m room around the origin."""
    if n == 0:
        return
    g = torch.Generator().manual_seed(seed)
    v = memory.voxel_size_m
    dims = torch.tensor([round(7.2 / v), round(7.2 / v), round(3.0 / v)])
    flat = torch.randperm(int(dims.prod()), generator=g)[:n]
    idx = torch.stack([flat // (dims[1] * dims[2]), (flat // dims[2]) % dims[1], flat % dims[2]], 1)
    means = (idx.float() + 0.5) * v + torch.tensor([-3.6, -3.6, 0.0])
    gs = GaussianSet(
        means=means, scales=0.02 + 0.1 * torch.rand(n, 3, generator=g), rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=torch.rand(n, generator=g), sem_logits=torch.randn(n, 11, generator=g), features=torch.randn(n, feature_dim, generator=g),
    )  # fmt: skip
    memory.insert(gs)


def bench(preset: str, frames: int, memory_size: int, overrides: dict | None = None, busy: bool = True) -> list[dict]:
    cfg = apply_overrides(load_preset(preset), overrides or {})
    if preset == "paper":  # random Depth-Anything weights predict ~10 m: keep those samples
        cfg = apply_overrides(cfg, {"lifter.max_depth_m": 20.0, "allow_random_weights": True})  # timing only
    torch.manual_seed(0)
    t0 = time.perf_counter()
    model = TGSFormer(cfg).eval()
    build_s = time.perf_counter() - t0
    params = model.parameter_counts()
    rows = []
    with torch.no_grad():
        laps, prims = [], []
        for i in range(frames + 1):
            fr = make_frame(cfg, 20.0 * i, i)
            out = model.forward_mono(fr)
            t = time.perf_counter()
            model.splat(out.stages[0]["dte"], local_grid(fr.T_world_cam[0]))
            ms = dict(out.timings_ms)
            ms["splat"] = (time.perf_counter() - t) * 1e3
            ms["total"] += ms["splat"]
            if i:
                laps.append(ms)
                prims.append((len(out.stages[0][f"gse{cfg.encoder_block.n_blocks}"]), len(out.stages[0]["dte"]), 0))
        rows.append(_row(preset, "mono", laps, prims, params, build_s))
        for neighbour in ("quiet", "busy") if busy else ("quiet",):
            memory = model.new_memory()
            prefill(memory, memory_size, cfg.embed_dim)
            laps, prims = [], []
            with BusyNeighbour() if neighbour == "busy" else contextlib.nullcontext():
                for i in range(frames + 1):
                    fr = make_frame(cfg, 20.0 * i, 100 + i)
                    with value_checks_deferred():  # as MappingPipeline.process runs it
                        out = model.step(fr, memory, local_grid(fr.T_world_cam[0]))
                    if i:
                        laps.append(out.timings_ms)
                        prims.append((out.n_local + out.n_retrieved, out.n_fused, out.n_retrieved))
            mode = f"step, memory {memory_size // 1000}k -> {len(memory) // 1000}k" + (", busy neighbour" if neighbour == "busy" else "")
            rows.append(_row(preset, mode, laps, prims, params, build_s))
    return rows


def _row(preset, mode, laps, prims, params, build_s) -> dict:
    med = {k: statistics.median(lap.get(k, 0.0) for lap in laps) for k in STAGES}
    return {
        "preset": preset, "mode": mode, **med, "params_M": params["total"] / 1e6, "trainable_M": params["trainable"] / 1e6,
        "before": statistics.median(p[0] for p in prims), "after": statistics.median(p[1] for p in prims),
        "retrieved": statistics.median(p[2] for p in prims), "build_s": build_s, "n": len(laps),
    }  # fmt: skip


def markdown(rows: list[dict]) -> str:
    head = ["preset", "mode", *STAGES, "params (M, trainable)", "prims before CAVF", "after CAVF", "retrieved", "frames"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["preset"], r["mode"], *(f"{r[k]:.1f}" for k in STAGES), f"{r['params_M']:.1f} ({r['trainable_M']:.1f})",
                 f"{r['before']:.0f}", f"{r['after']:.0f}", f"{r['retrieved']:.0f}", str(r["n"])]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "paper"])
    ap.add_argument("--frames", type=int, default=None, help="timed frames per row (default: tiny 10, paper 2)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = what the node uses: OMP_NUM_THREADS, else 1)")
    ap.add_argument("--no-busy", dest="busy", action="store_false", help="skip the step row with a busy neighbour")
    ap.add_argument("--memory", type=int, default=20_000, help="primitives pre-filled in the memory for the step row")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (YAML value), e.g. encoder_block.n_blocks=2")
    args = ap.parse_args(argv)
    import yaml

    overrides = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in args.set)}
    threads = configure_threads(args.threads)
    rows = []
    for p in args.presets:
        rows += bench(p, args.frames or (2 if p == "paper" else 10), args.memory, overrides, args.busy)
    print(f"CPU, torch {torch.__version__}, {threads} threads, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'default')}; milliseconds (median per frame); overrides {overrides or 'none'}\n")
    print(markdown(rows))


if __name__ == "__main__":
    main()
