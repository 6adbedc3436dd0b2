"""Map files on hostile disks: checksums, corrupt files refused, orphan temp files, durable
renames, kill -9 mid-save (issue 14, item 5)."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch
from safetensors.torch import save as safetensors_save
from test_memory import assert_same_set, random_map

from tgsformer_core.mapping import memory as memory_module
from tgsformer_core.mapping.memory import CHECKSUM_KEY, GaussianMemory, payload_checksum


@pytest.fixture()
def saved(tmp_path):
    mem = random_map(200, 3, feature_dim=4)
    path = tmp_path / "map.safetensors"
    mem.save(path)
    return mem, path, path.read_bytes()


def _header(data: bytes) -> tuple[int, dict]:
    n = int.from_bytes(data[:8], "little")
    return n, json.loads(data[8 : 8 + n])


def test_saved_file_carries_a_checksum_that_load_verifies(saved):
    mem, path, data = saved
    _, header = _header(data)
    assert header["__metadata__"][CHECKSUM_KEY] == payload_checksum(data)
    assert_same_set(GaussianMemory.load(path).all(), mem.all(), rtol=0, atol=0)


def test_fifty_random_bytes_appended_are_refused(saved, tmp_path):
    _, _, data = saved
    bad = tmp_path / "appended.safetensors"
    bad.write_bytes(data + os.urandom(50))
    with pytest.raises(ValueError, match="corrupted"):  # safetensors itself notices the uncovered tail
        GaussianMemory.load(bad)


def test_a_flipped_semantic_byte_is_caught_only_by_the_checksum(saved, tmp_path):
    """A bit flip inside sem_logits keeps every structural check happy (keys, shapes, counts):
    without a checksum it loads as a silently different map; with one it is refused."""
    _, _, data = saved
    n, header = _header(data)
    lo, _ = header["sem_logits"]["data_offsets"]
    at = 8 + n + lo + 41  # a byte inside one logit
    flipped = data[:at] + bytes([data[at] ^ 0x04]) + data[at + 1 :]
    bad = tmp_path / "flipped.safetensors"
    bad.write_bytes(flipped)
    with pytest.raises(ValueError, match="payload checksum mismatch"):
        GaussianMemory.load(bad)
    # the same flip in a file without a checksum loads (the structure is intact): what the checksum adds
    meta = dict(header["__metadata__"])
    del meta[CHECKSUM_KEY]
    raw = json.dumps({**header, "__metadata__": meta}, separators=(",", ":")).encode()
    raw += b" " * ((8 - len(raw) % 8) % 8)
    unverified = tmp_path / "flipped_v1.safetensors"
    unverified.write_bytes(len(raw).to_bytes(8, "little") + raw + flipped[8 + n :])
    assert len(GaussianMemory.load(unverified)) == 200


def _corruptions(data: bytes) -> dict[str, bytes]:
    n, header = _header(data)
    start = 8 + n
    out = {
        "empty": b"",
        "4 bytes": data[:4],
        "header length only": data[:8],
        "half the header": data[: 8 + n // 2],
        "header, no tensor bytes": data[:start],
        "truncated by half": data[: len(data) // 2],
        "last byte missing": data[:-1],
        "junk": b"\x07" * 100,
        "header length beyond the file": (len(data) * 4).to_bytes(8, "little") + data[8:],
        "one tensor byte flipped": data[: start + 5] + bytes([data[start + 5] ^ 0x01]) + data[start + 6 :],
        "last tensor byte flipped": data[:-1] + bytes([data[-1] ^ 0x80]),
        "64 tensor bytes overwritten": data[:start] + bytes(64 * [0x3F]) + data[start + 64 :],
        "50 bytes appended": data + b"\x00" * 50,
    }
    # metadata edits that keep the header the same length (so the offsets stay valid)
    meta = header["__metadata__"]
    for name, key, new in (("count edited", "count", str(int(meta["count"]) + 1)), ("checksum edited", CHECKSUM_KEY, "0" * 64)):
        raw = data[8:start].decode()
        old = json.dumps(meta[key])[1:-1]
        edited = raw.replace(f'"{key}":"{old}"', f'"{key}":"{new}"')
        assert edited != raw
        out[name] = len(edited).to_bytes(8, "little") + edited.encode() + data[start:]
    # a well-formed file that lost a tensor but kept the original checksum
    tensors = {"means": torch.zeros(2, 3)}
    out["tensors replaced, old checksum"] = safetensors_save(tensors, metadata=dict(meta))
    return out


def test_every_kind_of_corrupt_file_is_refused_with_a_clear_error(saved, tmp_path):
    _, path, data = saved
    kinds = _corruptions(data)
    assert len(kinds) >= 16
    for name, content in kinds.items():
        p = tmp_path / f"bad_{abs(hash(name))}.safetensors"
        p.write_bytes(content)
        with pytest.raises(ValueError, match="corrupted|not a readable safetensors|invalid|format") as e:
            GaussianMemory.load(p)
        assert str(p) in str(e.value), name
    with pytest.raises(FileNotFoundError):
        GaussianMemory.load(tmp_path)  # a folder, not a file
    assert len(GaussianMemory.load(path)) == 200  # the good file still loads


def test_file_without_checksum_still_loads_with_a_warning(saved, tmp_path, caplog):
    mem, _, data = saved
    _, header = _header(data)
    meta = dict(header["__metadata__"])
    del meta[CHECKSUM_KEY]
    from safetensors import safe_open

    with safe_open(str(saved[1]), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    old = tmp_path / "v1_no_checksum.safetensors"
    old.write_bytes(safetensors_save(tensors, metadata=meta))  # what 0.2 and earlier wrote
    with caplog.at_level(logging.WARNING, logger="tgsformer_core.mapping.memory"):
        loaded = GaussianMemory.load(old)
    assert_same_set(loaded.all(), mem.all(), rtol=0, atol=0)
    assert any("unverified" in r.getMessage() and str(old) in r.getMessage() for r in caplog.records)
    loaded.save(old)  # saving it again adds the checksum
    assert CHECKSUM_KEY in _header(old.read_bytes())[1]["__metadata__"]


def test_orphan_temp_files_of_this_map_are_removed_at_the_next_save(tmp_path):
    path = tmp_path / "map.safetensors"
    orphans = [tmp_path / ".map.safetensors.k2j3h4.tmp", tmp_path / ".map.safetensors.zz.tmp"]
    keep = [tmp_path / ".other.safetensors.abc.tmp", tmp_path / "notes.txt", tmp_path / "map.safetensors.bak"]
    for p in orphans + keep:
        p.write_bytes(b"half a map")
    random_map(10, 1).save(path)
    assert sorted(os.listdir(tmp_path)) == sorted(p.name for p in keep + [path])


def test_folder_is_fsynced_after_the_rename(tmp_path, monkeypatch):
    path = tmp_path / "map.safetensors"
    seen = []

    def record(folder):
        seen.append((folder, path.exists()))

    monkeypatch.setattr(memory_module, "_fsync_dir", record)
    random_map(10, 1).save(path)
    assert seen == [(tmp_path, True)]


def test_kill_9_during_save_leaves_previous_map_and_next_save_cleans_up(tmp_path):
    """A real process killed by SIGKILL while it writes the temp file (its _write_file stalls
    half way, as a slow disk would): the old map stays intact, the orphan is removed next time."""
    path = tmp_path / "map.safetensors"
    random_map(100, 2).save(path)
    before = path.read_bytes()
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        from tgsformer_core.mapping import memory as m
        from test_memory import random_map
        def stalling(p, data):
            with open(p, "wb") as f:
                f.write(data[: len(data) // 2]); f.flush()
                print("WRITING", flush=True)
                time.sleep(60)
        m._write_file = stalling
        random_map(2000, 4).save({str(path)!r})
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "WRITING"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    tmps = [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    assert len(tmps) == 1 and path.read_bytes() == before  # the orphan, and the old map untouched
    assert len(GaussianMemory.load(path)) == 100
    t0 = time.monotonic()
    random_map(50, 5).save(path)
    assert time.monotonic() - t0 < 30
    assert sorted(os.listdir(tmp_path)) == ["map.safetensors"]
    assert len(GaussianMemory.load(path)) == 50
