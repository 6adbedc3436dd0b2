"""Soak test of the mapper node (minutes, not in CI): a camera moving over a large area at a
sustainable rate, watching that the process's memory tracks the map and nothing else.

The camera replays the RGB-D frames of one synthetic room (forth and back, so consecutive frames
stay close) while its pose is carried along a serpentine path over ``--area-m`` x ``--area-m``
at ``--speed-m-s``: the node sees a world of rooms smeared along the path, so the map keeps
growing with the area covered, as on a robot exploring a building. Frames are stamped with wall
time and published at ``--rate-hz`` (the node's pose gate sees plausible motion). Every 10 s it
prints one row: resident memory (VmRSS of the node process), primitives and their MiB, input
queue, buffered input bytes, map age (seconds since the last ``~/map``), frames processed,
dropped, skipped. At the end: the least-squares fit ``RSS = a + b * memory_mb`` and its largest
residual (RSS that the map size does not explain: a leak would grow it).

    python benchmarks/soak_node.py [--minutes 5] [--rate-hz 2] [--area-m 60] [--speed-m-s 1.0] [--out soak.md]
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TOPICS = {"image": "/soak/image", "depth": "/soak/depth", "camera_info": "/soak/camera_info", "pose": "/soak/pose"}


def serpentine_offset(distance_m: float, area_m: float, lane_m: float = 6.0) -> np.ndarray:
    """``[3]`` position after ``distance_m`` along a lawnmower path over ``area_m`` x ``area_m``
    (lanes ``lane_m`` apart, along x; back to the start when the area is covered)."""
    lane_len = area_m
    n_lanes = max(1, int(area_m // lane_m))
    per_cycle = n_lanes * lane_len + (n_lanes - 1) * lane_m
    d = distance_m % per_cycle
    lane, along = 0, d
    while along > lane_len + lane_m and lane < n_lanes - 1:
        along -= lane_len + lane_m
        lane += 1
    if along > lane_len:  # on the short turn to the next lane
        return np.array([lane_len if lane % 2 == 0 else 0.0, lane * lane_m + (along - lane_len), 0.0])
    x = along if lane % 2 == 0 else lane_len - along
    return np.array([x, lane * lane_m, 0.0])


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def room_frames(work: Path, image_hw: tuple[int, int], n: int):
    from bags.convert import convert_sequence
    from bags.run import iter_bag_frames
    from tgsformer_core.data.synthetic import generate_dataset

    generate_dataset(work / "data", 0, 1, frames_per_scene=n, image_hw=image_hw, seed=21, workers=1, progress=False)
    pkl = min((work / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))
    convert_sequence(pkl, work / "bag", fps=2.0, progress=False)
    frames = list(iter_bag_frames(work / "bag"))
    return frames + frames[-2:0:-1]  # forth and back: no jump from the last frame to the first


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--rate-hz", type=float, default=2.0, help="frames published per second")
    ap.add_argument("--area-m", type=float, default=60.0)
    ap.add_argument("--speed-m-s", type=float, default=1.0)
    ap.add_argument("--period-s", type=float, default=10.0, help="one row every this many seconds")
    ap.add_argument("--checkpoint", default="")
    ap.add_argument("--warmup-s", type=float, default=60.0, help="rows before this are left out of the RSS fit (model and allocator warm-up)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE", help="extra node parameter (repeatable), e.g. output_mode:=primitives")
    ap.add_argument("--out", type=Path, default=None, help="also write the table (markdown) here")
    args = ap.parse_args(argv)

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from msg_conversions.camera_info import msg_from_intrinsics
    from msg_conversions.images import msg_from_depth_m, msg_from_rgb
    from msg_conversions.poses import msg_from_T
    from tgsformer_ros.mapper import LATCHED

    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 90 + 5))
    work = Path(tempfile.mkdtemp(prefix="tgsformer_soak_"))
    print(f"# soak: {args.minutes:g} min, {args.rate_hz:g} Hz, {args.area_m:g} m x {args.area_m:g} m at {args.speed_m_s:g} m/s; work dir {work}", flush=True)
    frames = room_frames(work, (240, 320), 30)
    cmd = [sys.executable, "-m", "tgsformer_ros.mapper", "--ros-args", "-r", "__node:=soak_mapper", "-p", "diagnostics_period_s:=1.0", "-p", "map_publish_period_s:=5.0", "-p", "sensor_qos:=reliable"]
    if args.checkpoint:
        cmd += ["-p", f"checkpoint:={args.checkpoint}"]
    for p in args.param:
        cmd += ["-p", p]
    for k, v in TOPICS.items():
        cmd += ["-r", f"{k}:={v}"]
    log = (work / "mapper.log").open("w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "2")))

    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)  # not sys.argv: --param values are the node's, not the driver's
    node = rclpy.create_node("soak_driver", context=ctx)
    vals: dict[str, str] = {}
    last_map = [None]
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: [vals.update({kv.key: kv.value for kv in st.values}) for st in m.status if st.name.startswith("/soak_mapper:")], 10)
    node.create_subscription(PointCloud2, "/soak_mapper/map", lambda m: last_map.__setitem__(0, time.monotonic()), LATCHED)
    pubs = {
        "image": node.create_publisher(Image, TOPICS["image"], 10),
        "depth": node.create_publisher(Image, TOPICS["depth"], 10),
        "camera_info": node.create_publisher(CameraInfo, TOPICS["camera_info"], 10),
        "pose": node.create_publisher(PoseStamped, TOPICS["pose"], 10),
    }
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    get = lambda k: float(vals.get(k, 0))  # noqa: E731
    rows: list[dict] = []
    try:
        t_wait = time.monotonic()
        while node.count_subscribers(TOPICS["image"]) < 1 or "frames_processed" not in vals:
            if time.monotonic() - t_wait > 180 or proc.poll() is not None:
                raise RuntimeError(f"the mapper did not start; see {work / 'mapper.log'}")
            time.sleep(0.1)
        header = "| t (s) | RSS (MiB) | primitives | memory (MiB) | queue | buffered (MiB) | map age (s) | processed | dropped | skipped |"
        print(header + "\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", flush=True)
        t0 = time.monotonic()
        next_row, k = t0, 0
        while time.monotonic() - t0 < args.minutes * 60:
            now = time.monotonic()
            if now >= next_row:
                age = now - last_map[0] if last_map[0] is not None else float("nan")
                row = {"t": now - t0, "rss": rss_mb(proc.pid), "prims": int(get("memory_primitives")), "mem": get("memory_mb"), "queue": int(get("queue")), "buf": get("buffered_mb"), "age": age, "proc": int(get("frames_processed")), "drop": int(get("frames_dropped")), "skip": int(get("frames_skipped"))}
                rows.append(row)
                print(f"| {row['t']:.0f} | {row['rss']:.1f} | {row['prims']:,} | {row['mem']:.2f} | {row['queue']} | {row['buf']:.2f} | {row['age']:.1f} | {row['proc']} | {row['drop']} | {row['skip']} |", flush=True)
                next_row += args.period_s
            fr = frames[k % len(frames)]
            T = fr.T_world_cam.copy()
            T[:3, 3] += serpentine_offset(args.speed_m_s * (now - t0), args.area_m)
            stamp = time.time_ns()
            pubs["camera_info"].publish(msg_from_intrinsics(fr.K, fr.rgb.shape[:2], stamp, "cam"))
            pubs["pose"].publish(msg_from_T(T, stamp, "map"))
            pubs["depth"].publish(msg_from_depth_m(np.nan_to_num(fr.depth_m, nan=0.0).astype(np.float32), stamp, "cam"))
            pubs["image"].publish(msg_from_rgb(fr.rgb, stamp, "cam"))
            k += 1
            if proc.poll() is not None:
                raise RuntimeError(f"the mapper exited with {proc.returncode}; see {work / 'mapper.log'}")
            time.sleep(max(0.0, t0 + k / args.rate_hz - time.monotonic()))
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        if proc.poll() is None:
            proc.send_signal(2)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()

    counts = {k: v for k, v in vals.items() if k.startswith(("dropped_", "skipped_", "bad_", "frame_errors", "pose_"))}
    fit = [r for r in rows if r["t"] >= args.warmup_s]
    mem = np.array([r["mem"] for r in fit])
    rss = np.array([r["rss"] for r in fit])
    load = os.getloadavg()[0]
    lines = [f"machine: {platform.machine()}, {os.cpu_count()} cores, load average {load:.1f} at the end; {len(rows)} rows, {k} frames published at {args.rate_hz:g} Hz; extra parameters {args.param or 'none'}", f"final counts: {counts}"]
    if len(mem) >= 3 and np.ptp(mem) > 0:
        b, a = np.polyfit(mem, rss, 1)
        resid = rss - (a + b * mem)
        lines.append(f"after {args.warmup_s:g} s: RSS = {a:.1f} MiB + {b:.2f} x memory_mb (least squares over {len(fit)} rows); largest residual {np.abs(resid).max():.1f} MiB; RSS {rss[0]:.1f} -> {rss[-1]:.1f} MiB ({rss[-1] - rss[0]:+.1f}) while primitives went {mem[0]:.2f} -> {mem[-1]:.2f} MiB ({mem[-1] - mem[0]:+.2f})")
    else:
        lines.append("too few rows (or no map growth) to fit RSS against the map size")
    print("\n".join(lines), flush=True)
    if args.out:
        table = ["| t (s) | RSS (MiB) | primitives | memory (MiB) | queue | buffered (MiB) | map age (s) | processed | dropped | skipped |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        table += [f"| {r['t']:.0f} | {r['rss']:.1f} | {r['prims']:,} | {r['mem']:.2f} | {r['queue']} | {r['buf']:.2f} | {r['age']:.1f} | {r['proc']} | {r['drop']} | {r['skip']} |" for r in rows]
        args.out.write_text("\n".join(table + [""] + lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
