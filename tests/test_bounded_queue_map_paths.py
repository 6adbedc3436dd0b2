"""Input buffers bounded in bytes (issue 14, item 6) and map paths confined to map_dir (item 5)."""

from __future__ import annotations

import os
import random

import pytest

from tgsformer_core.runtime.bounded_queue import BoundedQueue
from tgsformer_ros.map_paths import (
    MapPathError,
    check_map_name,
    resolve_map_file,
    startup_map_location,
)


# -- BoundedQueue --------------------------------------------------------------------------------
def _reference(ops, max_items, max_bytes):
    """Brute force: a plain list, evict from the front until both bounds hold."""
    q, out = [], []
    for item, n in ops:
        if n > max_bytes:
            out.append([item])
            continue
        q.append((item, n))
        ev = []
        while len(q) > max_items or sum(x[1] for x in q) > max_bytes:
            ev.append(q.pop(0)[0])
        out.append(ev)
    return [x[0] for x in q], out


@pytest.mark.parametrize("seed", range(5))
def test_bounded_queue_matches_reference(seed):
    rng = random.Random(seed)
    max_items, max_bytes = rng.randint(1, 6), rng.randint(1, 100)
    ops = [(i, rng.choice([0, 1, rng.randint(0, 60), rng.randint(0, 150)])) for i in range(rng.randint(0, 60))]
    q = BoundedQueue(max_items, max_bytes)
    evicted = [q.append(item, n) for item, n in ops]
    kept, ref_evicted = _reference(ops, max_items, max_bytes)
    assert list(q) == kept and evicted == ref_evicted
    assert q.nbytes == sum(n for i, n in ops if i in kept) <= max_bytes and len(q) <= max_items


def test_bounded_queue_byte_bound_holds_for_large_items():
    """32 depth images of 24 MB: a count bound of 32 held 768 MB; the byte bound holds 100 MB."""
    q = BoundedQueue(32, 100 * 2**20)
    dropped = sum(len(q.append(object(), 24 * 2**20)) for _ in range(32))
    assert len(q) == 4 and q.nbytes == 96 * 2**20 and dropped == 28


def test_bounded_queue_edge_cases():
    q = BoundedQueue(3, 10)
    assert len(q) == 0 and q.nbytes == 0 and list(q) == []
    big = object()
    assert q.append(big, 11) == [big] and len(q) == 0
    a, b = object(), object()
    q.append(a, 4)
    q.append(b, 4)
    q.remove(a)
    assert list(q) == [b] and q.nbytes == 4 and q[0] is b
    with pytest.raises(ValueError):
        q.remove(a)
    assert q.resize(max_bytes=3) == [b] and len(q) == 0
    with pytest.raises(ValueError):
        q.append(a, -1)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            BoundedQueue(bad, 10)
        with pytest.raises(ValueError):
            BoundedQueue(3, bad)


# -- map paths ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../../x", "/etc/passwd", "/tmp/x.safetensors", "a/../../b", "..", "~/x", "a/", "x\x00y", "."])
def test_paths_leaving_map_dir_are_refused(tmp_path, name):
    assert check_map_name(name) is not None
    with pytest.raises(MapPathError):
        resolve_map_file(tmp_path, name)


def test_plain_names_resolve_inside_map_dir(tmp_path):
    assert resolve_map_file(tmp_path, "map.safetensors") == (tmp_path / "map.safetensors").resolve()
    assert resolve_map_file(tmp_path, "robot1/map.safetensors") == (tmp_path / "robot1" / "map.safetensors").resolve()
    with pytest.raises(MapPathError, match="empty"):
        resolve_map_file(tmp_path, "")


def test_symlink_out_of_map_dir_is_refused(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    maps = tmp_path / "maps"
    maps.mkdir()
    os.symlink(outside, maps / "link")
    os.symlink(outside / "victim.txt", maps / "file_link.safetensors")
    for name in ("link/x.safetensors", "file_link.safetensors"):
        with pytest.raises(MapPathError, match="outside map_dir"):
            resolve_map_file(maps, name)


def test_opt_out_allows_any_path(tmp_path):
    assert resolve_map_file(tmp_path, "/elsewhere/m.safetensors", allow_any=True) == __import__("pathlib").Path("/elsewhere/m.safetensors")
    assert resolve_map_file(tmp_path, "../m.safetensors", allow_any=True) == tmp_path / "../m.safetensors"


def test_startup_location_keeps_old_map_path_working(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "roshome"))
    monkeypatch.chdir(tmp_path)
    assert startup_map_location("", str(tmp_path / "maps" / "m.safetensors"), False) == (tmp_path / "maps", "m.safetensors")
    assert startup_map_location("", "demo_out/m.safetensors", False) == (tmp_path / "demo_out", "m.safetensors")  # relative to the cwd, as 0.2
    assert startup_map_location("", "", False) == (tmp_path / "roshome" / "tgsformer_maps", "")
    assert startup_map_location(str(tmp_path), "m.safetensors", False) == (tmp_path, "m.safetensors")
    for bad in ("/abs/m.safetensors", "../m.safetensors"):
        with pytest.raises(MapPathError):
            startup_map_location(str(tmp_path), bad, False)  # map_dir given: names inside it only
    assert startup_map_location(str(tmp_path), "/abs/m.safetensors", True) == (tmp_path, "/abs/m.safetensors")


def test_frame_sync_buffers_are_bounded_in_bytes():
    """FrameSync with the node's defaults: 32 depth images of 24 MB and 32 images of 24 MB hold
    at most max_buffer_bytes each (before: 32 x 24 MB of depth alone, 611 MB measured)."""
    from msg_conversions.poses import interpolate_pose
    from tgsformer_core.runtime.frame_sync import FrameSync, FrameSyncConfig, Kind, Reason

    sync = FrameSync(FrameSyncConfig(queue_size=32, max_buffer_bytes=100 * 2**20), interpolate=interpolate_pose)
    big = 24 * 2**20
    drops = []
    for i in range(32):
        sync.add_depth(i, object(), (2000, 3000), nbytes=big)
        drops += sync.add_image(i, object(), (2000, 3000), i, nbytes=big)
    assert sync.buffered_bytes <= 2 * 100 * 2**20 and sync.queue_len == 4
    assert len(drops) == 28 and all(d.kind is Kind.DROP and d.reason is Reason.QUEUE_FULL for d in drops)
    assert "max_buffer_bytes" in drops[0].detail
