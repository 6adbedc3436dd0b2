"""The embodied ``tiny`` step of this checkout vs a previous commit, in one run, on the same frames.

What is timed is what ``tgsformer run`` reports as ``step_ms``: per frame, ``make_frame`` +
``MappingPipeline.process`` (the node's per-frame path) with the shipped model, over every frame of
one synthetic room bag (the demo's room, ``--frames`` long). The previous implementation runs from a ``git
worktree`` of each ``--baseline`` commit (default a51de83, before the speed work, and 97b7449, after
it: the release the next speed issue measures against) created under the temporary folder, in a subprocess with ``PYTHONPATH`` pointing at it, through the same per-frame loop as
``bags.run.run_bag`` (timed the same way); this checkout runs the same way, after the thread set-up
of ``tgsformer run`` (``--threads``; a baseline without that set-up, like a51de83, uses torch's default;
one with it, like 97b7449, runs its own default, one thread).

Each configuration runs ``quiet`` and ``busy`` (a second process keeps one core busy with a fixed
Python busy loop, started before and stopped after the run). Configurations are interleaved
(A B A B ...) for ``--rounds`` rounds and medians are reported, because other work on a shared
machine drifts over minutes. Printed: a markdown table of median step p50 / p95 per configuration
and condition, the process CPU time per step, and the ratios busy / quiet and this / each baseline
(step p50 quiet and busy, CPU p50).

    .venv/bin/python benchmarks/bench_step_vs_baseline.py                # a51de83 and 97b7449 vs this checkout
    .venv/bin/python benchmarks/bench_step_vs_baseline.py --baseline 97b7449 --new-threads 0
    .venv/bin/python benchmarks/bench_step_vs_baseline.py --rounds 5 --keep-baseline
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _busy import BusyNeighbour  # noqa: E402


def make_bag(out: Path, frames: int) -> Path:
    """The demo's synthetic room as a bag (this checkout's converter; both versions read it)."""
    sys.path.insert(0, str(ROOT))
    from tgsformer_ros.demo import make_demo_bag

    bag, _ = make_demo_bag(out, frames=frames)
    return bag


def baseline_tree(commit: str, parent: Path) -> Path:
    """A detached ``git worktree`` of ``commit`` under ``parent`` (created when missing)."""
    tree = parent / f"tgsformer_{commit[:12]}"
    if not (tree / "bags" / "run.py").is_file():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--force", str(tree), commit], check=True, capture_output=True)
    return tree


def remove_tree(tree: Path) -> None:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False, capture_output=True)


RUNNER = r"""
import json, os, sys, time
from pathlib import Path
tree = Path(os.environ["PYTHONPATH"])
if (tree / "tgsformer_core" / "runtime" / "threads.py").is_file():  # what `tgsformer run` does first
    from tgsformer_core.runtime.threads import configure_threads, prepare_openmp
    prepare_openmp()
else:  # a51de83: no thread set-up, torch's default
    configure_threads = None
from bags.run import iter_bag_frames
if (tree / "tgsformer_core" / "runtime" / "pipeline.py").is_file():
    from tgsformer_core.runtime.pipeline import MappingPipeline
else:  # before the layered layout
    from tgsformer_core.pipeline import MappingPipeline
import torch
import tgsformer_core
assert Path(tgsformer_core.__file__).resolve().is_relative_to(tree.resolve()), tgsformer_core.__file__
if configure_threads is not None:
    configure_threads(int(sys.argv[3]))
pipe = MappingPipeline.from_checkpoint()
wall, cpu = [], []
for fr in iter_bag_frames(Path(sys.argv[1])):
    t0, c0 = time.perf_counter(), time.process_time()
    frame = pipe.make_frame(fr.rgb, fr.K, fr.T_world_cam, fr.depth_m, fr.stamp_ns)  # as bags.run.run_bag times it
    pipe.process(frame)
    wall.append((time.perf_counter() - t0) * 1e3)
    cpu.append((time.process_time() - c0) * 1e3)
Path(sys.argv[2]).write_text(json.dumps({"step_ms": wall, "cpu_ms": cpu, "torch_threads": torch.get_num_threads(), "memory": len(pipe.memory)}))
"""


def run_step(tree: Path, bag: Path, out_json: Path, threads: int, env_extra: dict[str, str]) -> dict:
    """The per-frame loop of ``tgsformer run`` (``make_frame`` + ``process``, timed the same way),
    run by ``tree``'s code in a subprocess; per-frame wall and process CPU milliseconds."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "MKL_NUM_THREADS")}
    env.update(PYTHONPATH=str(tree), **env_extra)
    cmd = [sys.executable, "-c", RUNNER, str(bag), str(out_json), str(threads)]
    res = subprocess.run(cmd, cwd=str(tree), env=env, capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(f"the step runner (PYTHONPATH={tree}) failed:\n{res.stderr[-2000:]}")
    return json.loads(out_json.read_text())


def _pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", nargs="+", default=["a51de83", "97b7449"], help="commits of previous implementations")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (A B A B ...)")
    ap.add_argument("--frames", type=int, default=20, help="frames of the synthetic room bag")
    ap.add_argument("--warmup", type=int, default=2, help="first frames of each run left out of the percentiles")
    ap.add_argument("--new-threads", type=int, nargs="+", default=[0, 2], help="--threads values for this checkout (0 = its default)")
    ap.add_argument("--baseline-one-thread", action="store_true", help="also time the baseline with OMP_NUM_THREADS=1")
    ap.add_argument("--new", default=str(ROOT), help="source tree of the new implementation (default: this checkout)")
    ap.add_argument("--workdir", default=None, help="folder for the bag, the worktree and the JSON files (default: a temporary one)")
    ap.add_argument("--keep-baseline", action="store_true", help="leave the baseline worktree in place")
    args = ap.parse_args(argv)

    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_step_"))
    work.mkdir(parents=True, exist_ok=True)
    bag = make_bag(work / "room", args.frames)
    trees = [baseline_tree(b, work) for b in args.baseline]
    configs: list[tuple[str, Path, int, dict[str, str]]] = []
    for b, tree in zip(args.baseline, trees):
        own = (tree / "tgsformer_core" / "runtime" / "threads.py").is_file()
        configs.append((f"{b} ({'its default threads' if own else 'torch default threads'})", tree, 0, {}))
        if args.baseline_one_thread and not own:
            configs.append((f"{b} OMP_NUM_THREADS=1", tree, 0, {"OMP_NUM_THREADS": "1"}))
    for t in args.new_threads:
        configs.append((f"this checkout --threads {t}" + (" (default)" if t == 0 else ""), Path(args.new), t, {}))
    results: dict[tuple[str, str], list[dict]] = {}
    try:
        from tqdm import tqdm

        bar = tqdm(total=args.rounds * len(configs) * 2, desc="runs", unit="run", dynamic_ncols=True)
        for r in range(args.rounds):
            for name, where, threads, env_extra in configs:
                for cond in ("quiet", "busy"):
                    out = work / f"r{r}_{abs(hash(name)) % 10**6}_{cond}.json"
                    if cond == "busy":
                        with BusyNeighbour():
                            s = run_step(where, bag, out, threads, env_extra)
                    else:
                        s = run_step(where, bag, out, threads, env_extra)
                    steps = s["step_ms"][args.warmup :]
                    s.update(step_ms_p50=_pct(steps, 50), step_ms_p95=_pct(steps, 95), cpu_ms_p50=_pct(s["cpu_ms"][args.warmup :], 50))
                    results.setdefault((name, cond), []).append(s)
                    bar.update(1)
                    bar.set_postfix(last=f"{s['step_ms_p50']:.0f} ms")
        bar.close()
    finally:
        if not args.keep_baseline:
            for tree in trees:
                remove_tree(tree)

    def med(name: str, cond: str, key: str) -> float:
        return statistics.median(s[key] for s in results[(name, cond)])

    bases = [next(n for n, where, *_ in configs if where == tree) for tree in trees]
    load = os.getloadavg()
    print(f"\nCPU, {os.cpu_count()} cores, load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (a shared machine: other work ran meanwhile)")
    print(f"embodied tiny step as `tgsformer run` times it (make_frame + process; {args.frames}-frame synthetic room, shipped model, first {args.warmup} frames left out);")
    print(f"p50 / p95 over frames, then the median over {args.rounds} interleaved rounds; ms. CPU = process CPU time per step (all threads).\n")
    head = ["implementation", "threads", "quiet p50", "quiet p95", "quiet CPU p50", "busy p50", "busy p95", "busy CPU p50", "busy / quiet"]
    for b in args.baseline:
        head += [f"this / {b}, quiet", f"this / {b}, busy", f"this / {b}, CPU quiet"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, *_ in configs:
        q, b = med(name, "quiet", "step_ms_p50"), med(name, "busy", "step_ms_p50")
        cq, cb = med(name, "quiet", "cpu_ms_p50"), med(name, "busy", "cpu_ms_p50")
        cells = [name, str(results[(name, "quiet")][0]["torch_threads"]), f"{q:.0f}", f"{med(name, 'quiet', 'step_ms_p95'):.0f}", f"{cq:.0f}", f"{b:.0f}", f"{med(name, 'busy', 'step_ms_p95'):.0f}", f"{cb:.0f}", f"{b / q:.2f}x"]
        for base in bases:
            cells += [f"{q / med(base, 'quiet', 'step_ms_p50'):.2f}x", f"{b / med(base, 'busy', 'step_ms_p50'):.2f}x", f"{cq / med(base, 'quiet', 'cpu_ms_p50'):.2f}x"]
        print("| " + " | ".join(cells) + " |")
    print("\nper round, step p50 ms (quiet / busy):")
    for name, *_ in configs:
        print(f"  {name}: " + ", ".join(f"{a['step_ms_p50']:.0f}/{c['step_ms_p50']:.0f}" for a, c in zip(results[(name, 'quiet')], results[(name, 'busy')])))
    (work / "results.json").write_text(json.dumps({f"{n}|{c}": v for (n, c), v in results.items()}, indent=2))
    print(f"\nraw summaries: {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
