"""Evaluation with the paper's protocols, torchrun-ready.

- **Local** (monocular, Occ-ScanNet): every frame predicted alone with ``forward_mono``; scored on
  the whole 60x60x36 box (``box``: every non-255 voxel, what the public code does) and inside the
  camera frustum (``fov``: voxel centre projects into the image with z > 0, the ISO protocol the
  paper names).
- **Embodied** (EmbodiedOcc-ScanNet): each scene streamed through ``step`` with a fresh Gaussian
  memory; after the last frame the memory is splatted onto every global voxel centre and scored
  on voxels observed (``mask_in_global``) in at least one processed frame, gt != 255.

Counts are TP/FP/FN summed over the split and all-reduced over processes, and items are sharded
without duplicates, so ``torchrun --nproc_per_node K`` gives exactly the single-process numbers
(EmbodiedOcc's evaluation counted only rank 0's scenes).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from tgsformer_core.evaluation.metrics import SSCMetrics, format_table
from tgsformer_core.training.distributed import (
    DistInfo,
    all_reduce_sum_,
    init_distributed,
    shard_indices,
    shutdown_distributed,
)

log = logging.getLogger("tgsformer.eval")

VARIANTS = ("no_temporal", "tgsformer_c", "no_cavf", "tgsformer")
"""The paper's embodied comparison, in the order its tables list them."""


@dataclass
class EmbodiedTrace:
    """Per-frame efficiency numbers of one scene (the paper's efficiency figure)."""

    scene: str
    primitives_per_frame: list[int] = field(default_factory=list)
    """Primitives the frame produced after fusion (what it adds to / merges into the memory)."""
    memory_primitives: list[int] = field(default_factory=list)
    memory_bytes: list[int] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)


def _model_from(checkpoint: str | None, preset: str, overrides: dict[str, Any], device: torch.device):
    from tgsformer_core.models.checkpoint import model_from

    model, cfg = model_from(checkpoint, preset, overrides, device)
    return model.eval(), cfg


@torch.no_grad()
def score_global(metrics: SSCMetrics, gaussians, grid, global_labels: torch.Tensor, observed: torch.Tensor) -> None:
    """Embodied protocol for one scene: splat ``gaussians`` (the final memory) on every global
    voxel of ``grid`` and add voxels ``observed`` at least once (gt != 255) to ``metrics``.

    Args:
        global_labels: ``[X, Y, Z]`` int labels aligned with ``grid``.
        observed: ``[X, Y, Z]`` bool, union of the processed frames' ``mask_in_global``.
    """
    from tgsformer_core.geometry.splat import splat_to_grid

    if len(gaussians) == 0:
        pred = torch.zeros(global_labels.shape, dtype=torch.int64)
    else:
        pred = splat_to_grid(gaussians, grid).argmax(-1).cpu()
    metrics.update(pred, global_labels, observed)


@torch.no_grad()
def evaluate_local(model, dataset, info: DistInfo | None = None, progress: bool = True, max_frames: int | None = None) -> dict[str, Any]:
    """Local protocol over ``dataset`` (an ``OccScanNetDataset``). Returns ``{"box", "fov", "primitives_per_frame"}``."""
    from tgsformer_core.data.occscannet import collate_frames, frame_from_batch
    from tgsformer_core.geometry.grid import VoxelGrid

    info = info or DistInfo()
    box, fov = SSCMetrics(), SSCMetrics()
    n = len(dataset) if max_frames is None else min(max_frames, len(dataset))
    mine = shard_indices(n, info)
    prims = torch.zeros(2, dtype=torch.float64)  # [sum of primitives, frames]
    it = mine
    if progress and info.is_main:
        from tqdm import tqdm

        it = tqdm(mine, desc="eval local", unit="frame", dynamic_ncols=True)
    for i in it:
        batch = collate_frames([dataset[i]])
        frame = frame_from_batch(batch).to(info.device)
        grid = VoxelGrid(batch["voxel_origin"][0].tolist(), 0.08, tuple(batch["target"].shape[1:4]))
        out = model.forward_mono(frame, [grid])
        probs = list(out.stage_probs[0].values())[-1]
        pred = probs.argmax(-1).cpu()
        target = batch["target"][0]
        box.update(pred, target)
        fov.update(pred, target, batch["fov_mask"][0].bool())
        prims += torch.tensor([float(len(list(out.stages[0].values())[-1])), 1.0], dtype=torch.float64)
    for m in (box, fov):
        m.all_reduce_()
    all_reduce_sum_(prims)
    return {"box": box.compute(), "fov": fov.compute(), "primitives_per_frame": float(prims[0] / prims[1].clamp_min(1))}


@torch.no_grad()
def evaluate_embodied(
    model, dataset, info: DistInfo | None = None, progress: bool = True, max_scenes: int | None = None, max_frames: int | None = None
) -> dict[str, Any]:
    """Embodied protocol over ``dataset`` (an ``EmbodiedScanNetDataset``, one item per scene)."""
    from tgsformer_core.data.occscannet import frame_from_batch
    from tgsformer_core.geometry.grid import VoxelGrid

    info = info or DistInfo()
    metrics = SSCMetrics()
    n = len(dataset) if max_scenes is None else min(max_scenes, len(dataset))
    mine = shard_indices(n, info)
    traces: list[EmbodiedTrace] = []
    it = mine
    if progress and info.is_main:
        from tqdm import tqdm

        it = tqdm(mine, desc="eval embodied", unit="scene", dynamic_ncols=True)
    for si in it:
        scene = dataset[si]
        memory = model.new_memory()
        trace = EmbodiedTrace(scene=scene["scene"])
        observed = torch.zeros(scene["global_labels"].shape, dtype=torch.bool)
        frames = scene["frames"] if max_frames is None else scene["frames"][:max_frames]
        for fr in frames:
            batch = {k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in fr.items()}
            frame = frame_from_batch(batch).to(info.device)
            t0 = time.perf_counter()
            out = model.step(frame, memory, None)
            trace.step_ms.append((time.perf_counter() - t0) * 1e3)
            trace.primitives_per_frame.append(int(out.n_fused))
            trace.memory_primitives.append(len(memory))
            trace.memory_bytes.append(int(memory.nbytes()))
            observed |= fr["mask_in_global"].bool()
        grid = VoxelGrid(scene["global_origin"].tolist(), float(scene["voxel_size_m"]), tuple(scene["global_labels"].shape))
        score_global(metrics, memory.all(), grid, scene["global_labels"], observed)
        traces.append(trace)
    metrics.all_reduce_()
    stats = torch.tensor(
        [sum(sum(t.primitives_per_frame) for t in traces), sum(len(t.primitives_per_frame) for t in traces),
         sum(t.memory_primitives[-1] for t in traces if t.memory_primitives), sum(t.memory_bytes[-1] for t in traces if t.memory_bytes),
         len(traces), sum(sum(t.step_ms) for t in traces)],
        dtype=torch.float64,
    )  # fmt: skip
    all_reduce_sum_(stats)
    return {
        "global": metrics.compute(),
        "primitives_per_frame": float(stats[0] / stats[1].clamp_min(1)),
        "final_memory_primitives": float(stats[2] / stats[4].clamp_min(1)),
        "final_memory_mb": float(stats[3] / stats[4].clamp_min(1) / 2**20),
        "step_ms": float(stats[5] / stats[1].clamp_min(1)),
        "traces": traces,
    }


def plot_efficiency(traces_by_variant: dict[str, EmbodiedTrace], png: str | Path) -> Path:
    """Primitives and memory bytes over the frames of one sequence, one line per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    for name, tr in traces_by_variant.items():
        x = range(1, len(tr.memory_primitives) + 1)
        axes[0].plot(x, tr.memory_primitives, label=name, lw=1.5)
        axes[1].plot(x, [b / 2**20 for b in tr.memory_bytes], label=name, lw=1.5)
    axes[0].set_title("Gaussian primitives in memory")
    axes[1].set_title("memory size (MiB)")
    for ax in axes:
        ax.set_xlabel("frame")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    scene = next(iter(traces_by_variant.values())).scene if traces_by_variant else ""
    fig.suptitle(f"efficiency over an embodied sequence ({scene})", fontsize=10)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return Path(png)


def variants_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown table of the embodied comparison (IoU, mIoU, primitives, memory)."""
    lines = [
        "| variant | IoU | mIoU | primitives / frame | final memory (primitives) | final memory (MiB) | step (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        g = r["global"]
        lines.append(
            f"| {name} | {100 * g['iou']:.2f} | {100 * g['miou']:.2f} | {r['primitives_per_frame']:.0f} | "
            f"{r['final_memory_primitives']:.0f} | {r['final_memory_mb']:.2f} | {r['step_ms']:.0f} |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tgsformer eval", description="Evaluate a checkpoint with the local and/or embodied protocol.")
    p.add_argument("--data", required=True, help="dataset root (Occ-ScanNet + EmbodiedOcc-ScanNet layout)")
    p.add_argument("--checkpoint", default=None, help="checkpoint folder or .safetensors (default: the shipped tiny model)")
    p.add_argument("--preset", default="tiny", help="preset when no checkpoint is given and none is shipped")
    p.add_argument("--protocol", choices=("local", "embodied", "both"), default="both")
    p.add_argument("--split", default="val")
    p.add_argument("--variants", default="tgsformer", help=f"comma list for the embodied protocol, or 'all' = {','.join(VARIANTS)}")
    p.add_argument("--max-frames", type=int, default=None, help="local: at most this many frames; embodied: frames per scene")
    p.add_argument("--max-scenes", type=int, default=None)
    p.add_argument("--out", default=None, help="folder for results.json, tables.md and the efficiency plot")
    p.add_argument("--device", default="auto")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p


def run_eval(args: argparse.Namespace) -> dict[str, Any]:
    from tgsformer_core.data.embodied import EmbodiedScanNetDataset
    from tgsformer_core.data.occscannet import OccScanNetDataset
    from tgsformer_core.models.checkpoint import shipped_checkpoint

    info = init_distributed(args.device)
    ckpt = args.checkpoint or shipped_checkpoint()
    results: dict[str, Any] = {"checkpoint": str(ckpt)}
    text: list[str] = []
    model, cfg = _model_from(ckpt, args.preset, {}, info.device)
    if args.protocol in ("local", "both"):
        ds = OccScanNetDataset(args.data, split=args.split, image_hw=tuple(cfg.image_hw))
        r = evaluate_local(model, ds, info, progress=args.progress, max_frames=args.max_frames)
        results["local"] = {"box": r["box"], "fov": r["fov"], "primitives_per_frame": r["primitives_per_frame"]}
        text += [
            format_table(r["box"], "local protocol, whole box"),
            format_table(r["fov"], "local protocol, camera frustum (ISO)"),
            f"primitives per frame: {r['primitives_per_frame']:.0f}",
        ]
    if args.protocol in ("embodied", "both"):
        names = VARIANTS if args.variants == "all" else tuple(v.strip() for v in args.variants.split(","))
        ds = EmbodiedScanNetDataset(args.data, split=args.split, image_hw=tuple(cfg.image_hw))
        per_variant: dict[str, Any] = {}
        traces = {}
        for name in names:
            if name not in VARIANTS:
                raise SystemExit(f"tgsformer eval: unknown variant {name!r}; expected one of {VARIANTS}")
            vmodel, _ = _model_from(ckpt, args.preset, {"variant": name}, info.device)
            r = evaluate_embodied(vmodel, ds, info, progress=args.progress, max_scenes=args.max_scenes, max_frames=args.max_frames)
            per_variant[name] = r
            if r["traces"]:
                traces[name] = r["traces"][0]
            text.append(format_table(r["global"], f"embodied protocol ({name})"))
        text.append(variants_table(per_variant))
        results["embodied"] = {k: {kk: vv for kk, vv in v.items() if kk != "traces"} for k, v in per_variant.items()}
        if args.out and info.is_main and traces:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            plot_efficiency(traces, Path(args.out) / "efficiency.png")
            results["efficiency_traces"] = {k: vars(t) for k, t in traces.items()}
    if info.is_main:
        print("\n\n".join(text))
        if args.out:
            out = Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
            (out / "tables.md").write_text("\n\n".join(text) + "\n")
    shutdown_distributed()
    return results


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    if not Path(args.data).exists():
        print(f"tgsformer eval: dataset root {args.data} does not exist", file=sys.stderr)
        return 2
    run_eval(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
