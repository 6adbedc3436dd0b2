"""Profile of the embodied ``tiny`` step at one thread: per stage, per module and per ATen op.

What is profiled is what ``tgsformer run`` times (``make_frame`` + ``MappingPipeline.process``
with the shipped model) over the frames of the demo's synthetic room bag. Printed (markdown):

1. per stage (the model's own ``timings_ms`` laps), median ms over the profiled frames, and the
   process CPU time per step (``time.process_time``, less sensitive to a busy neighbour);
2. per module (forward hooks on the GSE / DTE sub-modules: anchor encoding, sparse
   self-encoding, deformable aggregation, FFN, refinement, CCA), median ms per frame, summed
   over the calls in one frame;
3. the top ATen ops by self CPU time under ``torch.profiler`` (a separate pass over the same
   frames, so the hooks do not perturb it), with calls per frame.

``--tree`` profiles another source tree (e.g. a ``git worktree`` of 97b7449) in a subprocess with
``PYTHONPATH`` pointing at it, so before / after come from one script on the same frames:

    .venv/bin/python benchmarks/profile_step.py --frames 12
    .venv/bin/python benchmarks/profile_step.py --tree /tmp/tgsformer_97b7449 --frames 12
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

HOOKED = ("anchor", "self_enc", "deform", "ffn", "refine", "cca")
"""Sub-module attribute names timed by forward hooks (wherever they occur in the model)."""


def _profile(bag: Path, warmup: int, top: int) -> None:
    """Runs inside the profiled tree (``PYTHONPATH``); prints the three tables."""
    try:
        from tgsformer_core.runtime.threads import configure_threads, prepare_openmp

        prepare_openmp()
    except ImportError:  # a tree before the thread set-up
        configure_threads = None
    import torch
    from torch.profiler import ProfilerActivity, profile

    from bags.run import iter_bag_frames
    from tgsformer_core.runtime.pipeline import MappingPipeline

    if configure_threads is not None:
        configure_threads(1)
    torch.set_num_threads(1)
    frames = list(iter_bag_frames(bag))

    def run(hooks: bool, prof=None) -> tuple[list[dict], list[float], list[dict]]:
        pipe = MappingPipeline.from_checkpoint()
        spent: dict[str, float] = {}
        handles = []
        if hooks:
            for name, mod in pipe.model.named_modules():
                leaf = name.rsplit(".", 1)[-1]
                if leaf in HOOKED:
                    key = ("dte." if name.startswith("dte.") else "gse.") + leaf
                    starts: list[float] = []
                    handles.append(mod.register_forward_pre_hook(lambda m, a, s=starts: s.append(time.perf_counter())))

                    def post(m, a, o, s=starts, k=key):
                        spent[k] = spent.get(k, 0.0) + (time.perf_counter() - s.pop()) * 1e3

                    handles.append(mod.register_forward_hook(post))
        stages, cpu, modules = [], [], []
        for i, fr in enumerate(frames):
            spent.clear()
            c0 = time.process_time()
            frame = pipe.make_frame(fr.rgb, fr.K, fr.T_world_cam, fr.depth_m, fr.stamp_ns)
            res = pipe.process(frame)
            c1 = time.process_time()
            if i == warmup - 1 and prof is not None:
                prof.start()
            if i >= warmup:
                stages.append(dict(res.timings_ms))
                cpu.append((c1 - c0) * 1e3)
                modules.append(dict(spent))
        for h in handles:
            h.remove()
        return stages, cpu, modules

    stages, cpu, modules = run(hooks=True)
    n = len(stages)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {n} profiled frames after {warmup} warm-up, load average {os.getloadavg()[0]:.1f}\n")
    names = [k for k in stages[0] if k != "total"] + ["total"]
    print("| " + " | ".join(names) + " | CPU per step |")
    print("|" + "---:|" * (len(names) + 1))
    print("| " + " | ".join(f"{statistics.median(s.get(k, 0.0) for s in stages):.1f}" for k in names) + f" | {statistics.median(cpu):.1f} |\n")
    keys = sorted({k for m in modules for k in m})
    print("| module (summed per frame) | ms |")
    print("|---|---:|")
    for k in keys:
        print(f"| {k} | {statistics.median(m.get(k, 0.0) for m in modules):.1f} |")
    print()

    prof = profile(activities=[ProfilerActivity.CPU])
    run(hooks=False, prof=prof)
    prof.stop()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    rows = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    print(f"| op | self CPU % | self CPU ms per frame | calls per frame |  (total self CPU {total / 1e3 / n:.1f} ms per frame)")
    print("|---|---:|---:|---:|")
    for e in rows:
        print(f"| `{e.key}` | {100 * e.self_cpu_time_total / total:.1f} | {e.self_cpu_time_total / 1e3 / n:.2f} | {e.count / n:.0f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", default=str(ROOT), help="source tree to profile (default: this checkout)")
    ap.add_argument("--frames", type=int, default=12, help="frames of the synthetic room bag")
    ap.add_argument("--warmup", type=int, default=2, help="first frames left out")
    ap.add_argument("--top", type=int, default=20, help="ATen ops listed")
    ap.add_argument("--workdir", default=None, help="folder for the bag (default: a temporary one)")
    ap.add_argument("--_inner", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._inner:
        _profile(Path(args._inner), args.warmup, args.top)
        return 0
    sys.path.insert(0, str(ROOT))
    from tgsformer_ros.demo import make_demo_bag

    work = Path(args.workdir or tempfile.mkdtemp(prefix="profile_step_"))
    bag, _ = make_demo_bag(work / "room", frames=args.frames)
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env.update(PYTHONPATH=str(Path(args.tree).resolve()), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_inner", str(bag), "--warmup", str(args.warmup), "--top", str(args.top)]
    return subprocess.run(cmd, cwd=args.tree, env=env, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
