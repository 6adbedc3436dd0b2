"""Building-scale mapping: flat step cost, map publishing proportional to what changed, bounded RAM.

A synthetic building: ``--rooms`` furnished rooms from the project's generator
(``tgsformer_core.data``), placed in a row ``--pitch-m`` apart (>= 100 m with the defaults), each
walked by a generated camera trajectory and rendered (RGB + sensor depth). ``--frames`` frames in
all run offline through the node's pipeline (``MappingPipeline.make_frame`` + ``process``, the
calls the node's worker makes) with the node's bounded-RAM policy (``--max-primitives``). Every
``--publish-every`` frames the node's map publisher work is done as the node's publisher thread
does it (``map_prepare`` + ``map_apply`` + the ``~/map_updates`` and ``~/map_markers`` messages of
the changed blocks, :class:`tgsformer_ros.map_publisher.MapMessages`); the full ``~/map``
snapshot is built as well and timed apart.

Every 200 frames one row: primitives in RAM / spilled, RSS, step p50 (the window's frames),
map update p50 (re-splat + update messages), changed blocks per frame, map update time per
changed block, full ``~/map`` build p50, map blocks / voxels. At the end: the goals (step p50
last window / first window, update cost per changed block last / first, RSS) and, as the
baseline of the same run, one from-scratch rebuild of the whole block map.

    python benchmarks/bench_scale.py [--frames 2000] [--rooms 10] [--threads 1] [--max-primitives 40000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mib() -> tuple[float, float]:
    """(current, peak) resident set size of this process, MiB (Linux /proc)."""
    vals = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            k, v = line.split(":")
            vals[k] = int(v.split()[0]) / 1024
    return vals.get("VmRSS", 0.0), vals.get("VmHWM", 0.0)


def building(rooms: int, frames: int, pitch_m: float, seed: int, image_hw):
    """``(room, offset [3], poses [n, 4, 4] room frame)`` per room; rooms in a row along x."""
    from tgsformer_core.data._scene import build_room
    from tgsformer_core.data._trajectory import camera_trajectory

    rng = np.random.default_rng(seed)
    per = [frames // rooms + (1 if i < frames % rooms else 0) for i in range(rooms)]
    out = []
    for i, n in enumerate(per):
        room = build_room(rng)
        offset = np.array([i * pitch_m - room.lo[0], -room.lo[1], 0.0])
        out.append((room, offset, camera_trajectory(room, n, rng)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--rooms", type=int, default=10)
    ap.add_argument("--pitch-m", type=float, default=12.0, help="distance between room origins along x")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--max-primitives", type=int, default=40_000, help="the node's max_primitives (0 = unbounded)")
    ap.add_argument("--spill-mode", choices=("spill", "forget"), default="spill")
    ap.add_argument("--publish-every", type=int, default=5, help="frames between map publishes (the node: map_publish_period_s)")
    ap.add_argument("--report-every", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--out", type=Path, default=None, help="markdown table (default benchmarks/results/scale_threads<N>.md)")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from tqdm import tqdm

    from tgsformer_core.data._camera import default_intrinsics
    from tgsformer_core.data._render import DepthModel, render_frame
    from tgsformer_core.mapping.spill import SpillConfig
    from tgsformer_core.runtime.pipeline import MappingPipeline
    from tgsformer_ros.map_publisher import MapMessages

    spill = SpillConfig(max_primitives=args.max_primitives, mode=args.spill_mode) if args.max_primitives else None
    pipe = MappingPipeline.from_checkpoint(args.checkpoint, spill=spill)
    hw = pipe.image_hw
    K = default_intrinsics(hw)
    plan = building(args.rooms, args.frames, args.pitch_m, args.seed, hw)
    span = plan[-1][1][0] + (plan[-1][0].hi[0] - plan[-1][0].lo[0]) - plan[0][1][0]
    msgs = MapMessages("map", max_marker_voxels=500_000)
    render_rng = np.random.default_rng(args.seed + 1)
    depth_model = DepthModel()

    machine = f"{platform.machine()} cpu_count={os.cpu_count()} torch={torch.__version__} threads={args.threads} load1={os.getloadavg()[0]:.1f}"
    head = (
        f"machine: {machine}\n"
        f"building: {args.rooms} rooms over {span:.0f} m (x), {args.frames} frames, image {hw[1]}x{hw[0]}, "
        f"max_primitives={args.max_primitives} ({args.spill_mode}), map publish every {args.publish_every} frames, "
        f"blocks {pipe.block_map.block_voxels}^3 x {pipe.block_map.voxel_size_m} m\n"
    )
    cols = ["frames", "room", "prims RAM", "prims spilled", "memory MiB", "RSS MiB", "step p50 ms", "map update p50 ms", "changed blocks / frame", "update us / changed block", "full ~/map p50 ms", "map blocks", "map voxels"]
    lines = [head, "| " + " | ".join(cols) + " |", "|" + "---:|" * len(cols)]
    print(head + lines[1] + "\n" + lines[2], flush=True)
    out = args.out or ROOT / "benchmarks" / "results" / f"scale_threads{args.threads}.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    win = {"step": [], "update": [], "full": [], "changed": 0, "update_per_block": []}
    frame_i = 0
    from builtin_interfaces.msg import Time

    stamp = Time(sec=0, nanosec=0)
    bar = tqdm(total=args.frames, desc="bench_scale", unit="frame", file=sys.stderr, mininterval=10)
    for r, (room, offset, poses) in enumerate(plan):
        for T_room in poses:
            rendered = render_frame(room, T_room, K, hw, render_rng, depth_model)
            T = T_room.copy()
            T[:3, 3] += offset
            frame = pipe.make_frame(rendered.rgb, K, T, rendered.depth_m, stamp_ns=frame_i * 100_000_000)
            t0 = time.perf_counter()
            pipe.process(frame)
            win["step"].append((time.perf_counter() - t0) * 1e3)
            frame_i += 1
            bar.update(1)
            if frame_i % args.publish_every == 0:
                t0 = time.perf_counter()
                job = pipe.map_prepare()
                pipe.map_apply(job)
                changed = pipe.block_map.take_changed()
                msgs.updates(pipe.block_map, changed, 0.0, stamp)
                msgs.decimation = msgs.decimation_for(pipe.block_map.n_voxels)
                msgs.markers(pipe.block_map, changed, 0.0, stamp)
                dt = (time.perf_counter() - t0) * 1e3
                win["update"].append(dt)
                win["changed"] += len(changed)
                if changed:
                    win["update_per_block"].append(dt * 1e3 / len(changed))
                t0 = time.perf_counter()
                msgs.full_map(pipe.block_map, 0.0, stamp)
                win["full"].append((time.perf_counter() - t0) * 1e3)
            if frame_i % args.report_every == 0 or frame_i == args.frames:
                rss, _ = rss_mib()
                n_sp = pipe.spill.n_spilled if pipe.spill is not None else 0
                p50 = lambda xs: float(np.percentile(xs, 50)) if xs else float("nan")  # noqa: E731
                n_frames = len(win["step"])
                row = {
                    "frames": frame_i,
                    "room": r,
                    "prims_ram": len(pipe.memory),
                    "prims_spilled": n_sp,
                    "memory_mib": pipe.memory.nbytes() / 2**20,
                    "rss_mib": rss,
                    "step_p50_ms": p50(win["step"]),
                    "update_p50_ms": p50(win["update"]),
                    "changed_blocks_per_frame": win["changed"] / max(1, n_frames),
                    "update_us_per_block": p50(win["update_per_block"]),
                    "full_map_p50_ms": p50(win["full"]),
                    "map_blocks": len(pipe.block_map),
                    "map_voxels": pipe.block_map.n_voxels,
                }
                rows.append(row)
                line = (
                    f"| {frame_i} | {r} | {row['prims_ram']} | {n_sp} | {row['memory_mib']:.1f} | {rss:.0f} | {row['step_p50_ms']:.0f} | {row['update_p50_ms']:.0f} | "
                    f"{row['changed_blocks_per_frame']:.1f} | {row['update_us_per_block']:.0f} | {row['full_map_p50_ms']:.0f} | {row['map_blocks']} | {row['map_voxels']} |"
                )
                lines.append(line)
                print(line, flush=True)
                out.write_text("\n".join(lines) + "\n(partial: the run is still going)\n")
                win = {"step": [], "update": [], "full": [], "changed": 0, "update_per_block": []}
    bar.close()

    # the baseline of this run: rebuild every block from scratch (what a non-incremental map does)
    bm = pipe.block_map
    all_keys = list(bm.blocks)
    t0 = time.perf_counter()
    bm.mark_keys(all_keys)
    n_rebuilt = pipe.map_apply(pipe.map_prepare())
    rebuild_s = time.perf_counter() - t0
    _, peak = rss_mib()
    first, last = rows[0], rows[-1]
    goals = [
        "",
        f"step p50: first window {first['step_p50_ms']:.0f} ms, last {last['step_p50_ms']:.0f} ms: ratio {last['step_p50_ms'] / first['step_p50_ms']:.2f} (goal <= 1.3)",
        f"map update per changed block: first {first['update_us_per_block']:.0f} us, last {last['update_us_per_block']:.0f} us: ratio {last['update_us_per_block'] / first['update_us_per_block']:.2f} while the map grew {first['map_blocks']} -> {last['map_blocks']} blocks",
        f"baseline (same run): rebuilding all {n_rebuilt} blocks from scratch took {rebuild_s:.1f} s vs a map update p50 of {last['update_p50_ms']:.0f} ms",
        f"RSS: peak {peak:.0f} MiB; primitives in RAM at most {max(r['prims_ram'] for r in rows)} (cap {args.max_primitives}), spilled at the end {last['prims_spilled']}"
        + (
            f"; frames over the cap with nothing farther than keep_radius_m ({pipe.spill.cfg.keep_radius_m:g} m) left to spill: {pipe.spill.stats['cap_unreachable']}"
            if pipe.spill is not None
            else ""
        ),
    ]
    for g in goals:
        print(g, flush=True)
    lines += goals
    out.write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "rows": rows, "rebuild_s": rebuild_s, "rebuild_blocks": n_rebuilt, "peak_rss_mib": peak}, indent=1))
    print(f"wrote {out}", flush=True)
    if pipe.spill is not None:
        pipe.spill.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
