"""``tgsformer objects MAP.safetensors``: the objects of a saved map (no ROS, no DDS).

Loads the Gaussian memory (and its spilled shards) as the node's ``load_map_on_start`` does,
splats it on the block map and runs one full pass of the object layer
(:mod:`tgsformer_core.mapping.objects`) with the thresholds given (defaults: the node's).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    from tgsformer_core.mapping.objects import ObjectConfig

    d = ObjectConfig()
    p = argparse.ArgumentParser(prog="tgsformer objects", description="List the objects of a saved map (tgsformer run --save-map, ~/save_map).")
    p.add_argument("map", type=Path, help="map file (.safetensors)")
    p.add_argument("--json", action="store_true", help="print JSON ({'objects': [...]}) instead of a table")
    p.add_argument("--class", dest="class_name", default="", help="only this class")
    p.add_argument("--checkpoint", default=None, help="model whose memory layout the map has (default: the shipped tiny model)")
    p.add_argument("--min-voxel-confidence", type=float, default=d.min_voxel_confidence)
    p.add_argument("--min-voxels", type=int, default=d.min_voxels)
    p.add_argument("--min-mean-confidence", type=float, default=d.min_mean_confidence)
    p.add_argument("--min-part-voxels", type=int, default=d.min_part_voxels)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from tgsformer_core.errors import TGSFormerError
    from tgsformer_core.mapping.objects import OBJECT_CLASSES, ObjectConfig, objects_json
    from tgsformer_core.runtime.pipeline import MappingPipeline

    try:
        if args.class_name and args.class_name not in OBJECT_CLASSES:
            raise TGSFormerError(f"--class: expected one of {', '.join(OBJECT_CLASSES)}, got {args.class_name!r}")
        cfg = ObjectConfig(args.min_voxel_confidence, args.min_voxels, args.min_mean_confidence, args.min_part_voxels)
        if not args.map.is_file():
            raise TGSFormerError(f"map: {args.map} does not exist")
        pipeline = MappingPipeline.from_checkpoint(args.checkpoint)
        pipeline.load_map(args.map)
        objs = [o for o in pipeline.map_objects(cfg) if not args.class_name or o.class_name == args.class_name]
    except TGSFormerError as e:
        print(f"tgsformer objects: {e}", file=sys.stderr)
        return 2
    if args.json:
        sys.stdout.write(objects_json(objs))
        return 0
    print(f"{len(objs)} objects in {args.map}")
    print(f"{'id':>5}  {'class':<10} {'score':>5}  {'voxels':>6}  centroid (m)              size (m)             yaw")
    for o in objs:
        c, s = o.centroid_m, o.size_m
        print(f"{o.id:>5}  {o.class_name:<10} {o.mean_probability:5.2f}  {o.n_voxels:>6}  ({c[0]:6.2f}, {c[1]:6.2f}, {c[2]:5.2f})  {s[0]:4.2f} x {s[1]:4.2f} x {s[2]:4.2f}  {o.yaw_rad:+.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
