"""The ``tgsformer`` CLI (help and error paths) and the demo pipeline at a reduced size, with its
Rerun recording read back."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tgsformer_ros.cli import SUBCOMMANDS


def cli(*args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tgsformer_ros.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_top_level_help_lists_every_command():
    r = cli("--help")
    assert r.returncode == 0
    for name in SUBCOMMANDS:
        assert name in r.stdout


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_subcommand_has_help(name):
    r = cli(name, "--help")
    assert r.returncode == 0, r.stderr
    assert "usage" in r.stdout.lower()


def test_unknown_command_is_an_error():
    r = cli("frobnicate")
    assert r.returncode == 2 and "unknown command 'frobnicate'" in r.stderr


@pytest.mark.parametrize(
    "args,needle",
    [
        (("train", "--data", "/nonexistent/data"), "does not exist"),
        (("eval", "--data", "/nonexistent/data"), "does not exist"),
        (("run", "/nonexistent/bag"), "tgsformer run:"),
        (("convert", "/nonexistent/src", "/tmp/never_written_bag"), "nonexistent"),
    ],
)
def test_missing_inputs_give_clear_errors(args, needle):
    r = cli(*args)
    assert r.returncode != 0
    assert needle in (r.stderr + r.stdout)
    assert "Traceback" not in r.stderr


def test_run_rejects_a_zero_byte_bag(tmp_path):
    bag = tmp_path / "empty.mcap"
    bag.write_bytes(b"")
    r = cli("run", str(bag))
    assert r.returncode == 2 and "Traceback" not in r.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_demo_reduced_size_records_every_frame(tmp_path):
    """The demo end to end (node process, replay, save_map, scoring) on a 4-frame room."""
    from rerun.chunk import RrdReader

    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 5)
    from tgsformer_ros.demo import run_demo

    frames = 4
    res = run_demo(tmp_path / "demo", frames=frames, fps=2.0, progress=False, timeout_s=200)
    # every frame is mapped or skipped by the node's policy (frame_policy newest: on a loaded
    # machine a newer ready frame supersedes an older one); none is lost
    assert res["frames_processed"] + res["frames_skipped"] == frames and res["frames_dropped"] == 0
    assert res["frames_processed"] >= 1
    assert 0.0 <= res["iou"] <= 1.0 and res["memory_primitives"] > 0
    rrd = Path(res["rrd"])
    assert rrd.is_file() and rrd.stat().st_size > 0
    seen: dict[str, set[int]] = {}
    for chunk in RrdReader(str(rrd)).stream():
        batch = chunk.to_record_batch()
        path = chunk.entity_path if hasattr(chunk, "entity_path") else batch.schema.metadata.get(b"rerun:entity_path", b"").decode()
        if "frame" not in batch.schema.names:
            continue
        for v in batch.column("frame").to_pylist():
            if v is not None:
                seen.setdefault(str(path), set()).add(int(v))
    want = set(range(res["frames_processed"]))  # the rerun 'frame' timeline counts mapped frames
    needed = ["/world/camera", "/world/camera/image", "/world/local_occupancy"]
    for ent in needed:
        got = {f for p, fs in seen.items() if p.rstrip("/").endswith(ent.rstrip("/")) for f in fs}
        assert got >= want, (ent, sorted(seen))
    scal = {f for p, fs in seen.items() if "/metrics/" in p for f in fs}
    assert scal >= want, sorted(seen)


@pytest.mark.ros
@pytest.mark.slow
def test_demo_keeps_up_at_two_frames_per_second(tmp_path):
    """At 2 frames/s (the step is ~0.1 s on this 2-core VM) the node maps nearly every frame.

    Guards the GIL switch interval the mapper sets (tgsformer_ros/mapper.py: main): with
    Python's default 5 ms the worker's torch ops waited for the executor threads and `make demo`
    mapped 3-14 of 30 frames at 3 frames/s. 80% leaves room for a slower CI machine and for the
    first frames arriving while DDS discovery settles."""
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 90 + 5)
    from tgsformer_ros.demo import run_demo

    frames = 20
    res = run_demo(tmp_path / "demo", frames=frames, fps=2.0, progress=False, timeout_s=200)
    assert res["frames_dropped"] == 0, res
    assert res["frames_processed"] >= 0.8 * frames, res
