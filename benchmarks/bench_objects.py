"""Object layer update cost vs changed blocks, as the map grows (one run, one process).

A block map (0.08 m voxels, 16^3-voxel blocks) is filled with random furniture-like blobs of the
object classes plus a floor; the layer is built once (full pass), then for each map size and
each number of changed blocks ``k`` the content of ``k`` random blocks is replaced (blobs moved)
and ``ObjectLayer.update`` is timed (median of ``--repeats``). Cost must follow ``k``, not the
map size. ``python benchmarks/bench_objects.py [--sizes 64 512 4096] [--changed 1 8 64] [--reid-updates 0 10]``.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from tgsformer_core.geometry.cavf import pack_keys
from tgsformer_core.mapping.block_map import Block, BlockMap
from tgsformer_core.mapping.objects import OBJECT_LABELS, ObjectConfig, ObjectLayer

B = 16


def random_block(rng) -> Block:
    """A floor layer plus 1-3 random boxes of object classes, inside one block."""
    vox = np.zeros((B, B, B), np.uint16)
    vox[:, :, 0] = 2
    for _ in range(int(rng.integers(1, 4))):
        lo = rng.integers(0, B - 4, 3)
        lo[2] = 1
        hi = lo + rng.integers(2, 8, 3)
        vox[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = rng.choice(OBJECT_LABELS)
    idx = np.nonzero(vox.ravel())[0]
    return Block(idx.astype(np.int16), vox.ravel()[idx], rng.uniform(0.4, 1.0, len(idx)).astype(np.float32))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 512, 4096], help="map sizes in blocks (a square floor of blocks)")
    p.add_argument("--changed", type=int, nargs="+", default=[1, 8, 64])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--reid-updates", type=int, nargs="+", default=[ObjectConfig().reid_updates], help="one table per value (0 = no re-identification)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.system()}, torch threads 1")
    for reid in args.reid_updates:
        rng = np.random.default_rng(0)  # the same maps and edits for every value
        print(f"\nreid_updates {reid}:")
        print("| map blocks | map voxels | objects | full pass ms | " + " | ".join(f"update ms, {k} changed" for k in args.changed) + " |")
        print("|---|---|---|---|" + "---|" * len(args.changed))
        for n in args.sizes:
            side = int(np.ceil(np.sqrt(n)))
            bm = BlockMap(0.08, B)
            keys = [int(k) for k in pack_keys(torch.tensor([[i // side, i % side, 0] for i in range(n)])).tolist()]
            for k in keys:
                bm.blocks[k] = random_block(rng)
            layer = ObjectLayer(ObjectConfig(reid_updates=reid))
            t0 = time.perf_counter()
            layer.rebuild(bm)
            full_ms = (time.perf_counter() - t0) * 1e3
            cells = []
            for k in args.changed:
                ts = []
                for _ in range(args.repeats):
                    ch = [keys[i] for i in rng.choice(n, size=min(k, n), replace=False)]
                    for c in ch:
                        bm.blocks[c] = random_block(rng)
                    t0 = time.perf_counter()
                    layer.update(bm, ch)
                    ts.append((time.perf_counter() - t0) * 1e3)
                cells.append(f"{np.median(ts):.1f}")
            n_vox = sum(len(b) for b in bm.blocks.values())
            print(f"| {n} | {n_vox} | {len(layer)} | {full_ms:.0f} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
