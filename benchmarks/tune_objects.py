"""Sweep the object layer's thresholds on recorded **val** scenes (never the unseen split).

The model runs once per scene (:func:`~tgsformer_core.evaluation.objects.record_scenes`, cached
with ``--cache``); each configuration is scored on the final map by a full pass (which equals the
incremental result, tests/test_objects.py). The score to pick by: the smallest of recall and
precision at 0.3 m over bed, sofa and table (the quality goal), then their mean.
``python benchmarks/tune_objects.py --data D --cache val.pkl``
"""

from __future__ import annotations

import argparse
import itertools
import pickle
from pathlib import Path

import torch

from tgsformer_core.evaluation.objects import FOCUS_CLASSES, Counts, _dist, _valid_split, in_unknown_space, record_scenes, replay_scene
from tgsformer_core.mapping.objects import ObjectConfig, ObjectLayer


def final_maps(records):
    """The final block map of each record (replayed once with the default thresholds)."""
    return [replay_scene(r, ObjectConfig())[1] for r in records]


def score(records, maps, cfg: ObjectConfig) -> dict:
    counts = Counts()
    for rec, bm in zip(records, maps):
        layer = ObjectLayer(cfg)
        layer.rebuild(bm)
        objs = layer.objects()
        valid, invalid = _valid_split(rec)
        counts.add(objs, valid, invalid, _dist, [in_unknown_space(rec, layer.object_keys(o.id)) for o in objs])
    return counts.table()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="a generated dataset's val scenes")
    p.add_argument("--cache", type=Path, default=None, help="pickle of the recorded scenes (written if missing)")
    p.add_argument("--min-part-voxels", type=int, nargs="+", default=[1, 50, 100, 200, 400])
    p.add_argument("--min-voxels", type=int, nargs="+", default=[10, 30, 60])
    p.add_argument("--min-mean-confidence", type=float, nargs="+", default=[0.4, 0.5])
    p.add_argument("--min-voxel-confidence", type=float, nargs="+", default=[0.3])
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.cache is not None and args.cache.exists():
        records = pickle.loads(args.cache.read_bytes())
    else:
        records = record_scenes(args.data)
        if args.cache is not None:
            args.cache.write_bytes(pickle.dumps(records))
    maps = final_maps(records)
    print("| min_part_voxels | min_voxels | min_mean_conf | min_voxel_conf | " + " | ".join(f"{c} R / P" for c in FOCUS_CLASSES) + " | min | mean |")
    print("|---|---|---|---|" + "---|" * (len(FOCUS_CLASSES) + 2))
    for mp, mv, mm, mc in itertools.product(args.min_part_voxels, args.min_voxels, args.min_mean_confidence, args.min_voxel_confidence):
        t = score(records, maps, ObjectConfig(min_voxel_confidence=mc, min_voxels=mv, min_mean_confidence=mm, min_part_voxels=mp))
        vals = [x for c in FOCUS_CLASSES for x in (t[c]["recall"] or 0.0, t[c]["precision"] or 0.0)]
        cells = " | ".join(f"{t[c]['recall'] or 0:.2f} / {t[c]['precision'] or 0:.2f}" for c in FOCUS_CLASSES)
        print(f"| {mp} | {mv} | {mm} | {mc} | {cells} | {min(vals):.2f} | {sum(vals) / len(vals):.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
