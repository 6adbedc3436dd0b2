"""Draw docs/architecture.png: the data flow through the node and the layers it runs in.

    .venv/bin/python docs/gen_architecture.py   # rewrites docs/architecture.png (matplotlib, no display)

The boxes follow docs/architecture.md: ROS inputs -> the node's shell (tgsformer_ros: callbacks,
FrameSync, the worker) -> the ROS-free core (tgsformer_core: the network, the Gaussian memory,
splatting) -> the node's outputs, published by the worker and by the map publisher's thread.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

OUT = Path(__file__).resolve().with_name("architecture.png")

ROS = "#dbe9f6"  # tgsformer_ros / msg_conversions
CORE = "#e3f1df"  # tgsformer_core
MEM = "#fbe7c6"  # the persistent memory
IO = "#eeeeee"  # topics


def box(ax, x, y, w, h, text, color, size=8.5, weight="normal"):
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08", fc=color, ec="#555555", lw=0.9))
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size, weight=weight, wrap=True)
    return (x, y, w, h)


def arrow(ax, a, b, text="", style="-|>", color="#333333", rad=0.0, dy=0.0):
    ax.add_patch(FancyArrowPatch(a, b, arrowstyle=style, mutation_scale=11, color=color, lw=1.0, connectionstyle=f"arc3,rad={rad}"))
    if text:
        ax.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2 + dy, text, ha="center", va="bottom", fontsize=7, color="#333333")


def right(b):
    return (b[0] + b[2], b[1] + b[3] / 2)


def left(b):
    return (b[0], b[1] + b[3] / 2)


def top(b):
    return (b[0] + b[2] / 2, b[1] + b[3])


def bottom(b):
    return (b[0] + b[2] / 2, b[1])


def draw(path: Path = OUT) -> Path:
    fig, ax = plt.subplots(figsize=(13.4, 6.6), dpi=110)
    ax.set_xlim(0, 13.4)
    ax.set_ylim(0, 6.6)
    ax.axis("off")

    # layer bands
    ax.add_patch(FancyBboxPatch((1.75, 4.45), 9.45, 1.95, boxstyle="round,pad=0.02", fc="#f4f8fc", ec="#9bb7d4", lw=1, ls="--"))
    ax.text(1.9, 6.25, "tgsformer_ros: the mapper node (rclpy) + msg_conversions", fontsize=9, weight="bold", color="#2d5a88", va="top")
    ax.add_patch(FancyBboxPatch((1.75, 0.25), 9.45, 3.95, boxstyle="round,pad=0.02", fc="#f6fbf4", ec="#9cc593", lw=1, ls="--"))
    ax.text(
        1.9,
        4.05,
        "tgsformer_core: ROS-free (PyTorch + C kernels); also run by `tgsformer run` and evaluation",
        fontsize=9,
        weight="bold",
        color="#3d7a34",
        va="top",
    )

    # inputs
    ins = [
        box(ax, 0.1, 5.55, 1.45, 0.45, "image / compressed", IO, 7.5),
        box(ax, 0.1, 5.0, 1.45, 0.45, "depth + depth info", IO, 7.5),
        box(ax, 0.1, 4.45, 1.45, 0.45, "camera_info", IO, 7.5),
        box(ax, 0.1, 3.9, 1.45, 0.45, "pose topic or /tf", IO, 7.5),
    ]
    ax.text(0.82, 6.15, "inputs", ha="center", fontsize=8.5, weight="bold")

    cb = box(ax, 2.0, 4.7, 1.9, 1.2, "subscription callbacks\ncheap checks, decode,\nsizes, encodings\n(drops counted)", ROS, 7.5)
    fs = box(ax, 4.3, 4.7, 1.9, 1.2, "FrameSync\nstamp pairing, pose\ninterpolation, depth\nregistration, queue", ROS, 7.5)
    wk = box(ax, 6.6, 4.7, 1.9, 1.2, "worker thread\npose gate, depth check,\nMappingPipeline.process", ROS, 7.5)
    mp = box(ax, 8.9, 4.7, 2.1, 1.2, "map publisher thread\nsnapshot under the lock,\nre-splat dirty blocks,\nprojected 2D map", ROS, 7.5)
    for b in ins:
        arrow(ax, right(b), left(cb))
    arrow(ax, right(cb), left(fs))
    arrow(ax, right(fs), left(wk))
    arrow(ax, right(wk), left(mp))

    # the network
    y = 2.3
    enc = box(ax, 2.0, y, 1.25, 0.8, "image\nencoder", CORE)
    dp = box(ax, 3.45, y, 1.25, 0.8, "depth\nprior", CORE)
    lf = box(ax, 4.9, y, 1.25, 0.8, "lifter\n(Gaussians)", CORE)
    gse = box(ax, 6.35, y, 1.25, 0.8, "GSE\nblocks", CORE)
    dte = box(ax, 7.8, y, 1.45, 0.8, "DTE (CCA)\ncurrent ⇄ history", CORE)
    cavf = box(ax, 9.5, y, 1.45, 0.8, "CAVF\nvoxel fusion", CORE)
    for a, b in ((enc, dp), (dp, lf), (lf, gse), (gse, dte), (dte, cavf)):
        arrow(ax, right(a), left(b))
    arrow(ax, bottom(wk), top(enc), rad=0.12)
    ax.text(5.0, 3.45, "one synced frame: RGB, depth, K, T_map_cam", fontsize=7, color="#333333", ha="center")

    mem = box(
        ax, 4.9, 0.55, 3.3, 1.0, "Gaussian memory (persistent)\nhash-indexed, one primitive per 0.12 m voxel;\nfar regions spilled to disk past a cap", MEM, 7.5
    )
    spl = box(ax, 8.6, 0.55, 2.4, 1.0, "Gaussian-to-voxel splatting\nlocal grid per frame;\nblock-sparse global map", CORE, 7.5)
    arrow(ax, (mem[0] + 2.6, mem[1] + mem[3]), (dte[0] + 0.4, dte[1]), "query_fov", dy=0.0)
    arrow(ax, (cavf[0] + 0.5, cavf[1]), (mem[0] + mem[2], mem[1] + 0.75), rad=-0.2)
    ax.text(8.75, 1.95, "update", fontsize=7, color="#333333", ha="center")
    arrow(ax, (cavf[0] + 1.1, cavf[1]), (spl[0] + 1.9, spl[1] + spl[3]))
    arrow(ax, (spl[0] + 2.4, spl[1] + 0.9), (mp[0] + 1.9, mp[1]), rad=0.25)

    # outputs
    outs = [
        "~/occupancy (local box)",
        "~/map, ~/map_updates",
        "~/map_markers, ~/objects",
        "~/projected_map (Nav2)",
        "/diagnostics, Rerun",
    ]
    ax.text(12.35, 6.15, "outputs", ha="center", fontsize=8.5, weight="bold")
    for i, t in enumerate(outs):
        b = box(ax, 11.4, 5.55 - 0.55 * i, 1.9, 0.45, t, IO, 7)
        if i == 0:  # the worker publishes each frame's local box itself
            arrow(ax, top(wk), left(b), color="#7a7a7a", rad=-0.3)
        elif i == 4:  # diagnostics (the node's timer) and the Rerun log of each step
            arrow(ax, (wk[0] + wk[2], wk[1] + 0.05), left(b), color="#7a7a7a")
        else:
            arrow(ax, right(mp), left(b), color="#7a7a7a")

    ax.text(0.1, 0.1, "docs/gen_architecture.py", fontsize=6.5, color="#888888")
    fig.savefig(path, bbox_inches="tight", facecolor="white")
    plt.close(fig)
    return path


if __name__ == "__main__":
    print(f"wrote {draw(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT)}")
