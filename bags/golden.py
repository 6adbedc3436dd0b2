"""The golden regression bag: a few recorded frames of inputs and of the node's outputs.

``python -m bags.golden record`` regenerates ``bags/golden/`` on purpose (after a model or code
change that alters the outputs): it makes a small synthetic room, starts the mapper node (shipped
model, default parameters) in its own process, plays the inputs through rclpy and records inputs
and ``/mapper/occupancy`` with :class:`bags.record.BagRecorder`. ``python -m bags.golden check``
(and the test suite) replays only the inputs through a fresh node and compares what it publishes
with the recorded outputs, voxel by voxel.

Exact on the machine that recorded; elsewhere a mismatch passes only when float rounding at a
threshold explains it *exactly* (``bags/golden_numerics.py``): the inputs replayed offline with at
most a few internal voxel-key decisions that lie within float rounding of their face flipped must
reproduce every recorded voxel but those whose top-2 class probabilities are within rounding of
each other (bounded per frame). The flips used are printed. ``record`` also writes
``numerics.json`` (the recording CPU, its near-threshold decisions and voxels).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bags import topics as T

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
INPUT_TOPICS = (T.COLOR_IMAGE, T.DEPTH_IMAGE, T.COLOR_INFO, T.POSE)
OUTPUT_TOPIC = "/mapper/occupancy"
REMAPS = {"image": T.COLOR_IMAGE, "depth": T.DEPTH_IMAGE, "camera_info": T.COLOR_INFO, "pose": T.POSE}


def start_mapper(log_path: Path, extra: list[str] | None = None) -> subprocess.Popen:
    """The node in its own process with the golden settings (1 torch thread: reproducible floats;
    ``frame_policy:=all``: every frame is mapped in order even when the worker is slower than
    the replay, as the recording needs)."""
    cmd = [
        sys.executable,
        "-m",
        "tgsformer_ros.mapper",
        "--ros-args",
        "-p",
        "use_sim_time:=true",
        "-p",
        "queue_size:=16",
        "-p",
        "stale_after_s:=100.0",
        "-p",
        "sensor_qos:=reliable",
        "-p",
        "frame_policy:=all",
    ]
    for k, v in REMAPS.items():
        cmd += ["-r", f"{k}:={v}"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(cmd + list(extra or []), env=env, stdout=log_path.open("w"), stderr=subprocess.STDOUT)


def stop_mapper(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGINT a node process (the mapper finishes its frame and exits), SIGKILL it after
    ``timeout_s``, and reap it. The one stop of every process :func:`start_mapper`-like code
    starts (golden, demo, start-up benchmark, ROS tests)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _wait(pred, timeout: float, proc: subprocess.Popen | None = None) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"mapper exited with code {proc.returncode}")
        time.sleep(0.05)
    return False


def replay_through_node(
    input_bag: Path, n_frames: int, work: Path, record_to: Path | None = None, timeout_s: float = 120.0
) -> dict[int, dict[str, np.ndarray]]:
    """Play the input topics of ``input_bag`` into a fresh node; return its occupancy by stamp.

    With ``record_to`` the inputs and the node's output are also recorded there (MCAP)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import PointCloud2

    from bags.play import BagPlayer
    from bags.record import BagRecorder
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg

    proc = start_mapper(work / "mapper.log")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("golden_replay", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    clouds: dict[int, dict[str, np.ndarray]] = {}
    recorder = None
    try:
        node.create_subscription(PointCloud2, OUTPUT_TOPIC, lambda m: clouds.__setitem__(stamp_ns_from_msg(m.header.stamp), occupancy_from_msg(m)), 10)
        if not _wait(lambda: node.count_subscribers(T.COLOR_IMAGE) >= 1 and node.count_publishers(OUTPUT_TOPIC) >= 1, 90, proc):
            raise RuntimeError("golden: the mapper did not come up within 90 s")
        if record_to is not None:
            recorder = BagRecorder(node, record_to, topics=list(INPUT_TOPICS) + [OUTPUT_TOPIC], stamp="header")
        player = BagPlayer(input_bag, node=node, topics=list(INPUT_TOPICS), rate=1.0, publish_clock=True, services=False)
        # every input publisher matched by the node (and the recorder) before the first message
        if not player.wait_for_subscribers(timeout_s=30, topics=list(INPUT_TOPICS), count=2 if recorder is not None else 1):
            raise RuntimeError("golden: the player's topics were not matched within 30 s")
        time.sleep(0.5)
        player.play()
        if not _wait(lambda: len(clouds) >= n_frames, timeout_s, proc):
            raise RuntimeError(f"golden: the node published {len(clouds)} of {n_frames} frames; see {work / 'mapper.log'}")
        time.sleep(0.5)
    finally:
        if recorder is not None:
            recorder.close()
        stop_mapper(proc)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return clouds


def recorded_outputs(bag: Path) -> dict[int, dict[str, np.ndarray]]:
    """Occupancy clouds recorded in ``bag`` on :data:`OUTPUT_TOPIC`, by header stamp."""
    from bags.bagio import open_reader
    from msg_conversions.pointcloud import occupancy_from_msg
    from msg_conversions.stamps import stamp_ns_from_msg

    out = {}
    with open_reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == OUTPUT_TOPIC]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out[stamp_ns_from_msg(msg.header.stamp)] = occupancy_from_msg(msg)
    return out


def voxel_set(cloud: dict[str, np.ndarray], voxel_m: float = 0.08) -> set[tuple[int, int, int, int]]:
    """``{(kx, ky, kz, label)}`` of an occupancy cloud. Voxel centres lie half a voxel from the
    faces of the 0.08 m grid, so ``floor(xyz / voxel_m)`` is half a voxel from rounding either way
    (``floor(xyz / voxel_m + 0.5)`` in float32, the old key, sat within 5e-6 of an integer)."""
    from bags.golden_numerics import voxel_set_of

    return voxel_set_of(cloud["xyz"], cloud["label"], voxel_m)


def compare(recorded: dict[int, dict], replayed: dict[int, dict]) -> list[str]:
    """Differences between two occupancy streams (empty list when equal)."""
    problems = []
    if set(recorded) != set(replayed):
        problems.append(f"stamps differ: recorded {sorted(recorded)} vs replayed {sorted(replayed)}")
    for s in sorted(set(recorded) & set(replayed)):
        a, b = voxel_set(recorded[s]), voxel_set(replayed[s])
        if a != b:
            problems.append(f"stamp {s}: {len(a - b)} recorded voxels missing, {len(b - a)} extra (of {len(a)})")
    return problems


def shipped_weights_sha256() -> str:
    """sha256 of the shipped tiny model's weights (the model the golden outputs come from)."""
    import hashlib

    from tgsformer_core.models.checkpoint import shipped_checkpoint

    return hashlib.sha256((shipped_checkpoint("tiny") / "model.safetensors").read_bytes()).hexdigest()


def record_golden(out: Path = GOLDEN_DIR, frames: int = 4, seed: int = 11) -> Path:
    """Regenerate the golden bag (deliberately: it changes what CI expects)."""
    from bags.convert import convert_sequence
    from tgsformer_core.data.synthetic import generate_dataset

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        generate_dataset(tmp / "data", 0, 1, frames_per_scene=frames, image_hw=(120, 160), seed=seed, workers=1, progress=False)
        pkl = sorted((tmp / "data" / "scene_occ" / "global_occ_package").glob("*.pkl"))[0]
        convert_sequence(pkl, tmp / "inputs", fps=2.0, progress=False)
        rec = tmp / "golden"
        replay_through_node(tmp / "inputs", frames, tmp, record_to=rec)
        from bags.golden_numerics import input_frames, load_pipeline, write_sidecar

        write_sidecar(rec, load_pipeline(), input_frames(rec), shipped_weights_sha256())
        if out.exists():
            shutil.rmtree(out)
        shutil.copytree(rec, out)
    return out


@dataclass
class GoldenResult:
    """Outcome of :func:`check_golden_detailed`."""

    exact: bool
    """The node reproduced every recorded voxel."""
    problems: list[str]
    """Empty when the check passes."""
    explanation: object | None = None
    """``bags.golden_numerics.Explanation`` when the replay was not exact."""

    def report(self) -> str:
        if self.exact:
            return "golden outputs reproduced exactly"
        head = "golden outputs differ only by float rounding at thresholds:" if not self.problems else "golden check FAILED:"
        body = self.explanation.summary() if self.explanation is not None else ""
        return "\n".join([head, *self.problems, body]).rstrip()


def check_golden_detailed(bag: Path = GOLDEN_DIR, checkpoint: str | None = None) -> GoldenResult:
    """Replay ``bag``'s inputs through a fresh node; judge any difference (module docstring)."""
    from bags import golden_numerics as gn

    recorded = recorded_outputs(bag)
    if not recorded:
        return GoldenResult(False, [f"{bag}: no recorded {OUTPUT_TOPIC} messages"])
    with tempfile.TemporaryDirectory() as tmp:
        replayed = replay_through_node(bag, len(recorded), Path(tmp))
    diffs = compare(recorded, replayed)
    if not diffs:
        return GoldenResult(True, [])
    frames = gn.input_frames(bag)
    pipeline = gn.load_pipeline(checkpoint)
    # the offline replay stands in for the node only where it computes what the node did here
    mine = gn.replay_offline(pipeline, frames)
    node_sets = {s: voxel_set(c) for s, c in replayed.items()}
    if mine.voxels != node_sets:
        return GoldenResult(False, [*diffs, "the offline replay differs from the node's on this machine: not a float-rounding question"])
    expl = gn.explain(recorded, frames, pipeline, gn.recorded_margins_from(gn.read_sidecar(bag)), unflipped=mine)
    return GoldenResult(False, [] if expl.explained else expl.problems, expl)


def check_golden(bag: Path = GOLDEN_DIR) -> list[str]:
    """Problems of :func:`check_golden_detailed` (empty: passed); what was tolerated is printed."""
    result = check_golden_detailed(bag)
    if not result.exact:
        print(result.report())
    return result.problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bags.golden", description=__doc__.split("\n\n")[0])
    p.add_argument("action", choices=("record", "check"))
    p.add_argument("--bag", default=str(GOLDEN_DIR))
    args = p.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 90 + 5))
    if args.action == "record":
        print(f"recorded {record_golden(Path(args.bag))}")
        return 0
    result = check_golden_detailed(Path(args.bag))
    print(result.report())
    return 1 if result.problems else 0


if __name__ == "__main__":
    sys.exit(main())
