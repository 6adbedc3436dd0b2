"""Mapper node under load: a 30-frame bag replayed at 1x, 2x and 5x its sensor rate.

Prints one table: frames processed / dropped, end-to-end latency (receive -> publish) p50/p95,
worker time p50, final memory size, and the largest input queue seen (it must never exceed
``queue_size``). The node runs in its own process with the default parameters (shipped model)
unless ``--checkpoint`` is given.

    python benchmarks/bench_node.py [--frames 30] [--fps 10] [--rates 1,2,5] [--policies newest,all]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_rate(bag: Path, rate: float, frames: int, checkpoint: str | None, queue_size: int, work: Path, frame_policy: str = "newest", threads: int = 0, settle_s: float = 3.0) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from bags.play import BagPlayer
    from tgsformer_ros.demo import REMAPS

    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", "__node:=bench_mapper", "-p", "use_sim_time:=true", "-p", f"queue_size:={queue_size}", "-p", "diagnostics_period_s:=0.25", "-p", "map_publish_period_s:=2.0", "-p", f"frame_policy:={frame_policy}", "-p", f"threads:={threads}"]
    if checkpoint:
        cmd += ["-p", f"checkpoint:={checkpoint}"]
    for k, v in REMAPS.items():
        cmd += ["-r", f"{k}:={v}"]
    proc = subprocess.Popen(cmd, stdout=(work / f"mapper_{frame_policy}_{rate}.log").open("w"), stderr=subprocess.STDOUT)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_node_player", context=ctx)
    vals: dict[str, str] = {}
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: [vals.update({kv.key: kv.value for kv in st.values}) for st in m.status if "bench_mapper" in st.name], 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    try:
        t0 = time.monotonic()
        while node.count_subscribers(REMAPS["image"]) < 1:
            if time.monotonic() - t0 > 120 or proc.poll() is not None:
                raise RuntimeError(f"mapper did not start; see {work}")
            time.sleep(0.1)
        player = BagPlayer(bag, node=node, rate=rate, publish_clock=True, services=False)
        player.wait_for_subscribers(timeout_s=30, topics=list(REMAPS.values()))
        # The player sees the node's subscriptions before the node has finished discovering the
        # player's publishers: in the first ~2 s of a fresh DDS participant frames are queued but
        # not all of their pose / depth / camera_info arrive, so they wait and the queue overflows
        # (measured: 5 of 30 frames mapped with a 0.5 s wait, 26-29 of 30 with 3 s). That is
        # start-up, not the steady state this benchmark reports, so it waits settle_s first.
        time.sleep(settle_s)
        player.play()
        get = lambda k: float(vals.get(k, 0))  # noqa: E731
        t1 = time.monotonic()
        while get("frames_processed") + get("frames_dropped") + get("frames_skipped") < frames and time.monotonic() - t1 < 60:
            time.sleep(0.1)
        time.sleep(0.6)
        return {
            "rate": rate,
            "policy": frame_policy,
            "processed": int(get("frames_processed")),
            "dropped": int(get("frames_dropped")),
            "skipped": int(get("frames_skipped")),
            "reasons": ", ".join(f"{k} {int(float(v))}" for k, v in sorted(vals.items()) if k.startswith(("dropped_", "skipped_")) and k != "dropped_over_rate" and float(v) > 0) or "-",
            "lat50": get("latency_p50_ms"),
            "lat95": get("latency_p95_ms"),
            "work50": get("worker_p50_ms"),
            "mem": int(get("memory_primitives")),
            "mem_mb": get("memory_mb"),
            "max_queue": max_queue_from_log(vals),
            "queue_size": queue_size,
        }
    finally:
        proc.terminate()
        proc.wait(timeout=20)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def max_queue_from_log(vals: dict[str, str]) -> int:
    return int(float(vals.get("max_queue_seen", vals.get("queue", 0))))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--fps", type=float, default=10.0, help="sensor rate written into the bag")
    p.add_argument("--rates", default="1,2,5")
    p.add_argument("--queue-size", type=int, default=4)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--policies", default="newest", help="frame_policy values to compare, e.g. newest,all")
    p.add_argument("--threads", type=int, default=0, help="the node's 'threads' parameter (0 = OMP_NUM_THREADS, else 1)")
    p.add_argument("--settle-s", type=float, default=3.0, help="wait after the subscriptions match before replaying (DDS discovery at start-up; see run_rate)")
    args = p.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 90 + 5))
    import torch

    from tgsformer_ros.demo import make_demo_bag

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        bag, _ = make_demo_bag(work, seed=31, frames=args.frames, fps=args.fps)
        rows = [run_rate(bag, float(r), args.frames, args.checkpoint, args.queue_size, work, pol, threads=args.threads, settle_s=args.settle_s) for pol in args.policies.split(",") for r in args.rates.split(",")]
    print(f"machine: {platform.machine()} cpu_count={os.cpu_count()} torch={torch.__version__}; bag: {args.frames} frames at {args.fps:g} Hz; queue_size {args.queue_size}; node threads {args.threads} (0 = default)")
    print("| frame_policy | replay rate | input rate (Hz) | processed | dropped | skipped (policy) | latency p50 (ms) | latency p95 (ms) | worker p50 (ms) | memory (Gaussians) | memory (MiB) | max queue / bound | by reason |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['policy']} | {r['rate']:g}x | {args.fps * r['rate']:g} | {r['processed']} | {r['dropped']} | {r['skipped']} | {r['lat50']:.0f} | {r['lat95']:.0f} | {r['work50']:.0f} | {r['mem']} | {r['mem_mb']:.2f} | {r['max_queue']} / {r['queue_size']} | {r['reasons']} |")
    ok = all(r["max_queue"] <= r["queue_size"] for r in rows)
    print(f"queue bound respected: {'yes' if ok else 'NO'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
