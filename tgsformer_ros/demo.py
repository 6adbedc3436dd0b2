"""``make demo`` / ``tgsformer demo``: the whole product on a synthetic room, end to end.

1. generate a synthetic RGB-D room with a camera trajectory (fixed seed, not a training room),
2. convert it to an MCAP bag,
3. start the mapper node (shipped ``tiny`` model) in its own process, recording Rerun,
4. replay the bag through real rclpy pub/sub with ``/clock`` (``use_sim_time``),
5. save the node's map through its ``~/save_map`` service and score it against the ground truth
   (embodied protocol), and print frames processed / dropped, latency, memory size and how to
   open the recording.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

REMAPS = {
    "image": "/camera/color/image_raw",
    "depth": "/camera/depth/image_raw",
    "camera_info": "/camera/color/camera_info",
    "pose": "/camera/pose",
}


def make_demo_bag(out: Path, seed: int = 2026, frames: int = 30, fps: float = 3.0, image_hw=(240, 320), with_tf: bool = False) -> tuple[Path, Path]:
    """Generate one synthetic room (its val split) and convert it (``with_tf``: with /tf and
    /tf_static). Returns ``(bag, global_pkl)``."""
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    data = out / "room"
    if not (data / "scene_occ").exists():
        generate_dataset(data, n_train_scenes=0, n_val_scenes=1, frames_per_scene=frames, image_hw=image_hw, seed=seed, workers=1, progress=False)
    pkls = sorted((data / "scene_occ" / "global_occ_package").glob("*.pkl"))
    if not pkls:
        raise RuntimeError(f"demo: the generator wrote no scene under {data}")
    bag = out / ("room_bag_tf" if with_tf else "room_bag")
    if not bag.exists():
        convert_sequence(pkls[0], bag, fps=fps, progress=False, with_tf=with_tf)
    return bag, pkls[0]


def input_topics(with_tf: bool = False) -> dict[str, str]:
    """The mapper's inputs and their bag topics; with TF the pose comes from /tf + /tf_static."""
    return {k: v for k, v in REMAPS.items() if not (with_tf and k == "pose")}


def mapper_command(rrd: Path, map_path: Path, checkpoint: str | None, extra: list[str] | None = None, with_tf: bool = False, threads: int = 0) -> list[str]:
    cmd = [
        sys.executable,
        "-m",
        "tgsformer_ros.mapper",
        "--ros-args",
        "-p",
        "use_sim_time:=true",
        "-p",
        f"rerun:=save:{rrd}",
        "-p",
        f"map_path:={map_path}",
        "-p",
        "queue_size:=8",
        "-p",
        f"threads:={int(threads)}",
    ]
    if checkpoint:
        cmd += ["-p", f"checkpoint:={checkpoint}"]
    if with_tf:
        cmd += ["-p", "pose_source:=tf"]
    for name, topic in input_topics(with_tf).items():
        cmd += ["-r", f"{name}:={topic}"]
    return cmd + list(extra or [])


class _Watcher:
    """Listens to the mapper's diagnostics; calls its services."""

    def __init__(self, node, mapper_name: str = "/mapper") -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        self.node = node
        self.values: dict[str, str] = {}
        self._lock = threading.Lock()
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.save = node.create_client(Trigger, f"{mapper_name}/save_map")

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if "mapping" in st.name:
                with self._lock:
                    self.values = {kv.key: kv.value for kv in st.values}

    def get(self, key: str, default: float = 0.0) -> float:
        with self._lock:
            try:
                return float(self.values.get(key, default))
            except ValueError:
                return default


def score_saved_map(map_path: Path, global_pkl: Path) -> dict[str, Any]:
    """Embodied-protocol IoU / mIoU of a saved Gaussian memory against a scene's ground truth."""
    import torch

    from tgsformer_core.data.embodied import load_global_package
    from tgsformer_core.evaluation.evaluate import score_global
    from tgsformer_core.evaluation.metrics import SSCMetrics
    from tgsformer_core.mapping.memory import GaussianMemory

    frames_dir = next((global_pkl.parent.parent / "streme_occ_new_package").glob("*/"), None)
    labels, grid, masks = load_global_package(global_pkl, frames_dir=frames_dir)
    observed = torch.zeros(labels.shape, dtype=torch.bool)
    for m in masks.values():
        observed |= m
    mem = GaussianMemory.load(map_path)
    metrics = SSCMetrics()
    score_global(metrics, mem.all(), grid, labels, observed)
    return {"metrics": metrics.compute(), "memory_primitives": len(mem), "memory_bytes": mem.nbytes()}


def run_demo(
    out: Path,
    rate: float = 1.0,
    checkpoint: str | None = None,
    frames: int = 30,
    fps: float = 3.0,
    timeout_s: float = 240.0,
    progress: bool = True,
    with_tf: bool = False,
    threads: int = 0,
) -> dict[str, Any]:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from bags.golden import stop_mapper
    from bags.play import BagPlayer
    from tgsformer_core.evaluation.metrics import format_table

    t_start = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    print(f"[1/5] generating a synthetic room and its bag in {out} ...", flush=True)
    bag, global_pkl = make_demo_bag(out, frames=frames, fps=fps, with_tf=with_tf)
    rrd, map_path = out / "demo.rrd", out / "map.safetensors"
    for p in (rrd, map_path):
        if p.exists():
            p.unlink()
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    print("[2/5] starting the mapper node (shipped tiny model) ...", flush=True)
    log_file = (out / "mapper.log").open("w")
    proc = subprocess.Popen(mapper_command(rrd, map_path, checkpoint, with_tf=with_tf, threads=threads), env=env, stdout=log_file, stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node("tgsformer_demo")
    watcher = _Watcher(node)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    result: dict[str, Any] = {}
    try:
        player = BagPlayer(bag, node=node, rate=rate, publish_clock=True, services=False)
        deadline = time.monotonic() + 120
        while node.count_subscribers(REMAPS["image"]) < 1:
            if proc.poll() is not None:
                raise RuntimeError(f"demo: the mapper exited with code {proc.returncode}; see {out / 'mapper.log'}")
            if time.monotonic() > deadline:
                raise RuntimeError("demo: the mapper did not subscribe within 120 s")
            time.sleep(0.1)
        if not player.wait_for_subscribers(timeout_s=30, topics=list(input_topics(with_tf).values()) + (["/tf", "/tf_static"] if with_tf else [])):
            raise RuntimeError("demo: the mapper did not match every input topic within 30 s")
        time.sleep(0.5)
        print(f"[3/5] replaying {frames} frames at {fps * rate:g} frames/s through rclpy with /clock ...", flush=True)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=frames, desc="frames processed", unit="frame", dynamic_ncols=True)
        play_thread = threading.Thread(target=player.play, daemon=True)
        play_thread.start()
        last_change, last = time.monotonic(), -1.0
        while True:
            done = watcher.get("frames_processed") + watcher.get("frames_dropped") + watcher.get("frames_skipped")
            if bar is not None:
                bar.n = int(watcher.get("frames_processed"))
                bar.refresh()
            if done != last:
                last, last_change = done, time.monotonic()
            if not play_thread.is_alive() and done >= frames:
                break
            if not play_thread.is_alive() and time.monotonic() - last_change > 15:
                break
            if time.monotonic() - t_start > timeout_s:
                print("demo: timed out waiting for the mapper", file=sys.stderr)
                break
            if proc.poll() is not None:
                raise RuntimeError(f"demo: the mapper exited with code {proc.returncode}; see {out / 'mapper.log'}")
            time.sleep(0.2)
        time.sleep(1.2)  # one more diagnostics period
        if bar is not None:
            bar.n = int(watcher.get("frames_processed"))
            bar.close()
        print("[4/5] saving the map through ~/save_map and scoring it ...", flush=True)
        from std_srvs.srv import Trigger

        if not watcher.save.wait_for_service(timeout_sec=10):
            raise RuntimeError("demo: ~/save_map service not available")
        fut = watcher.save.call_async(Trigger.Request())
        t0 = time.monotonic()
        while not fut.done() and time.monotonic() - t0 < 30:
            time.sleep(0.05)
        if not fut.done() or not fut.result().success:
            raise RuntimeError(f"demo: save_map failed: {fut.result().message if fut.done() else 'timeout'}")
        result = {
            "frames": frames,
            "frames_processed": int(watcher.get("frames_processed")),
            "frames_dropped": int(watcher.get("frames_dropped")),
            "frames_skipped": int(watcher.get("frames_skipped")),
            "latency_p50_ms": watcher.get("latency_p50_ms"),
            "latency_p95_ms": watcher.get("latency_p95_ms"),
            "worker_p50_ms": watcher.get("worker_p50_ms"),
        }
    finally:
        stop_mapper(proc, 30.0)
        log_file.close()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    scored = score_saved_map(map_path, global_pkl)
    result.update(
        {
            "iou": scored["metrics"]["iou"],
            "miou": scored["metrics"]["miou"],
            "memory_primitives": scored["memory_primitives"],
            "memory_mb": scored["memory_bytes"] / 2**20,
            "rrd": str(rrd),
            "seconds": time.monotonic() - t_start,
        }
    )
    try:
        from tgsformer_core.viz import render_preview_from_rrd

        result["preview_png"] = str(
            render_preview_from_rrd(
                rrd, out / "preview.png", f"tgsformer demo: IoU {100 * result['iou']:.1f}, mIoU {100 * result['miou']:.1f} (embodied protocol)"
            )
        )
    except Exception as e:  # noqa: BLE001 -- a picture is a nicety; the demo's result stands without it
        print(f"demo: could not render the preview picture: {e}", file=sys.stderr)
    print("[5/5] done\n")
    print(format_table(scored["metrics"], "demo room, embodied protocol (the node's saved map vs ground truth)"))
    print(
        f"\nframes processed {result['frames_processed']} / {frames}, dropped {result['frames_dropped']}, skipped by policy {result['frames_skipped']}; "
        f"latency p50 {result['latency_p50_ms']:.0f} ms, p95 {result['latency_p95_ms']:.0f} ms (receive -> publish); "
        f"memory {result['memory_primitives']} Gaussians ({result['memory_mb']:.2f} MiB); {result['seconds']:.0f} s end to end"
    )
    print(f"\nopen the recording with:  rerun {rrd}\n(or .venv/bin/rerun {rrd}); a still picture: {result.get('preview_png', '-')}")
    (out / "demo_summary.json").write_text(json.dumps({k: v for k, v in result.items()}, indent=2, default=float))
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tgsformer demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="demo_out", help="folder for the room, the bag, demo.rrd and the map")
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--fps", type=float, default=3.0, help="sensor rate written into the bag")
    p.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the shipped tiny model)")
    p.add_argument("--threads", type=int, default=0, help="the mapper's torch / OpenMP threads (its 'threads' parameter; 0 = OMP_NUM_THREADS, else 1)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument(
        "--tf", action="store_true", help="camera pose from /tf + /tf_static (pose_source:=tf) instead of the pose topic; needs tf2_msgs (make venv builds it)"
    )
    args = p.parse_args(argv)
    if args.threads < 0:
        p.error(f"--threads: expected an int >= 0, got {args.threads}")
    try:
        run_demo(
            Path(args.out),
            rate=args.rate,
            checkpoint=args.checkpoint,
            frames=args.frames,
            fps=args.fps,
            progress=args.progress,
            with_tf=args.tf,
            threads=args.threads,
        )
    except RuntimeError as e:
        print(str(e), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
