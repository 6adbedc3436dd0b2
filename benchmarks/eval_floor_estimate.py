"""The floor estimate measured: embodied val of a data set with a configured floor that is wrong
by ``--floor-z`` metres (the rooms' floor is z = 0), with and without the estimator, the way
``MappingPipeline`` runs it (an estimate before each step; the configured floor until one exists).

    .venv/bin/python benchmarks/eval_floor_estimate.py --data data/synth2_val8 --floor-z 1.3
    .venv/bin/python benchmarks/eval_floor_estimate.py --data data/synth3_val8 --floor-z 1.3 --no-estimate

Prints one JSON line: IoU / mIoU (%) and each scene's final estimate (None: never enough floor).
"""

from __future__ import annotations

import argparse
import json


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset root with a val split (EmbodiedOcc-ScanNet layout)")
    ap.add_argument("--floor-z", type=float, default=0.0, help="the configured floor (metres; the rooms' floor is at 0)")
    ap.add_argument("--no-estimate", dest="estimate", action="store_false", help="the configured floor throughout")
    ap.add_argument("--checkpoint", default=None, help="default: the shipped model")
    args = ap.parse_args(argv)
    import torch

    from tgsformer_core.data.embodied import EmbodiedScanNetDataset
    from tgsformer_core.evaluation.evaluate import evaluate_embodied
    from tgsformer_core.geometry.floor import FloorEstimator
    from tgsformer_core.models.checkpoint import model_from, shipped_checkpoint

    torch.set_num_threads(1)
    model, cfg = model_from(args.checkpoint or shipped_checkpoint(), "tiny", {"lifter.floor_z_m": args.floor_z}, "cpu")
    model.eval()
    estimates: list[FloorEstimator] = []
    if args.estimate:
        step, new_memory = model.step, model.new_memory

        def new_memory_and_estimator(*a, **k):  # one scene: a fresh memory and a fresh estimate
            estimates.append(FloorEstimator(cfg.lifter.min_depth_m, cfg.lifter.max_depth_m))
            return new_memory(*a, **k)

        def step_with_estimate(frame, memory, grid=None, **k):
            z = estimates[-1].add(frame.depth[0, 0], frame.K[0], frame.T_world_cam[0])
            model.cfg.lifter.floor_z_m = args.floor_z if z is None else z
            return step(frame, memory, grid, **k)

        model.step, model.new_memory = step_with_estimate, new_memory_and_estimator
    ds = EmbodiedScanNetDataset(args.data, split="val", image_hw=tuple(cfg.image_hw))
    g = evaluate_embodied(model, ds, None, progress=False)["global"]
    out = {"data": args.data, "configured_floor_z_m": args.floor_z, "estimate": args.estimate, "iou": round(100 * g["iou"], 2), "miou": round(100 * g["miou"], 2)}
    if args.estimate:
        out["final_estimates"] = [e.z_m for e in estimates]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
