"""ScanNet as ScanNet ships it: a SensReader export at native sizes (colour 1296x968, depth 640x480,
own intrinsics, ``-inf`` poses) and ``.sens`` files, through ``tgsformer convert`` and ``tgsformer run``."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from _scannet_fixtures import COLOR_HW, DEPTH_HW, K4, K_COLOR, K_DEPTH, ground_truth, render_native, room_scene, score, write_export

N_FRAMES = 8
LOST = (2, 5)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scannet")
    rng, room, poses = room_scene(root, N_FRAMES)
    frames = render_native(room, poses, rng)
    return {"root": root, "frames": frames, "native": write_export(root / "native" / "scene0000_00", frames, LOST),
            "exact43": write_export(root / "exact43" / "scene0000_00", frames, LOST, exact43=True, extrinsics=False)}  # fmt: skip


@pytest.fixture(scope="module")
def pipeline():
    from tgsformer_core.runtime.pipeline import MappingPipeline

    return MappingPipeline.from_checkpoint(None)


def sens_header(n: int, **kw):
    from bags.sens import SensHeader

    fields = dict(sensor_name="StructureSensor", intrinsic_color=K4(K_COLOR), extrinsic_color=np.eye(4), intrinsic_depth=K4(K_DEPTH),
                  extrinsic_depth=np.eye(4), color_compression=2, depth_compression=1, color_hw=COLOR_HW, depth_hw=DEPTH_HW,
                  depth_shift=1000.0, num_frames=n)  # fmt: skip
    fields.update(kw)
    return SensHeader(**fields)


def write_scene_sens(path: Path, frames: list[dict], lost=LOST, **kw) -> Path:
    from bags.sens import encode_color, encode_depth, write_sens

    def records():
        for i, f in enumerate(frames):
            T = np.full((4, 4), -np.inf) if i in lost else f["T"]
            yield T, 1_000_000 + 33_333 * i, 1_000_100 + 33_333 * i, encode_color(f["rgb"]), encode_depth(f["depth_mm"])

    return write_sens(path, sens_header(len(frames), **kw), records())


def test_native_export_converts_keeps_depth_own_and_maps_every_posed_frame_within_005_iou_of_exact_43(scene, pipeline, tmp_path):
    from _bag_read import read_topics

    from bags.convert import convert_sequence
    from bags.run import run_bag

    results = {}
    for name in ("native", "exact43"):
        bag = tmp_path / f"{name}_bag"
        rep = convert_sequence(scene[name], bag, progress=False)
        assert rep.frames_written == N_FRAMES - len(LOST) and rep.skipped_nonfinite == [str(i) for i in LOST]
        pipeline.reset()
        run = run_bag(bag, pipeline=pipeline, progress=False)
        assert run.frames == N_FRAMES - len(LOST), run.skipped
        assert not {k: v for k, v in run.skipped.items() if k.startswith("dropped_")}, run.skipped
        results[name] = (run, score(pipeline.memory.all(), ground_truth(scene["root"]), [i for i in range(N_FRAMES) if i not in LOST]))
        if name == "native":
            msgs = read_topics(bag)
            depth, info = msgs["/camera/depth/image_raw"][0], msgs["/camera/depth/camera_info"][0]
            assert (depth.height, depth.width, depth.header.frame_id) == (480, 640, "camera_depth_optical_frame")
            assert np.allclose(np.asarray(info.k).reshape(3, 3), K_DEPTH) and "/tf_static" in msgs
    native, exact = results["native"], results["exact43"]
    assert native[0].registered_depth == N_FRAMES - len(LOST) and exact[0].registered_depth == 0  # the 4:3 stream is aligned
    print(f"IoU native {native[1]['iou']:.4f} / exact 4:3 {exact[1]['iou']:.4f}; mIoU {native[1]['miou']:.4f} / {exact[1]['miou']:.4f}")
    assert abs(native[1]["iou"] - exact[1]["iou"]) <= 0.05


def test_register_depth_flag_writes_depth_registered_to_colour(scene, tmp_path):
    from _bag_read import read_topics

    from bags.convert import main

    assert main([str(scene["native"]), str(tmp_path / "bag"), "--register-depth", "--max-frames", "2", "--no-progress"]) == 0
    msgs = read_topics(tmp_path / "bag")
    depth, info = msgs["/camera/depth/image_raw"][0], msgs["/camera/depth/camera_info"][0]
    assert (depth.height, depth.width, depth.header.frame_id) == (968, 1296, "camera_color_optical_frame")
    assert np.allclose(np.asarray(info.k).reshape(3, 3), K_COLOR)
    d = np.frombuffer(bytes(depth.data), dtype="<u2").reshape(968, 1296)
    assert (d > 0).mean() > 0.9


def test_sens_round_trips_every_field(scene, tmp_path):
    from bags.sens import decode_color, decode_depth_mm, iter_records, open_sens_sequence

    frames = scene["frames"][:3]
    path = write_scene_sens(tmp_path / "scene0000_00.sens", frames, lost=(1,), sensor_name="Structure", depth_shift=1000.0)
    seq = open_sens_sequence(path)
    h = seq.header
    assert (h.version, h.sensor_name, h.color_compression, h.depth_compression, h.color_hw, h.depth_hw, h.depth_shift, h.num_frames) == (
        4, "Structure", 2, 1, COLOR_HW, DEPTH_HW, 1000.0, 3)
    np.testing.assert_allclose(h.intrinsic_color, K4(K_COLOR).astype(np.float32))
    np.testing.assert_allclose(h.intrinsic_depth, K4(K_DEPTH).astype(np.float32))
    assert np.array_equal(h.extrinsic_color, np.eye(4)) and np.array_equal(h.extrinsic_depth, np.eye(4))
    recs = [r for _, r in iter_records(path)]
    for i, (r, f) in enumerate(zip(recs, frames, strict=True)):
        assert (r.index, r.timestamp_color, r.timestamp_depth) == (i, 1_000_000 + 33_333 * i, 1_000_100 + 33_333 * i)
        if i == 1:
            assert np.isneginf(r.camera_to_world).all()
        else:
            np.testing.assert_allclose(r.camera_to_world, f["T"].astype(np.float32))
        assert np.array_equal(decode_depth_mm(h, r.depth_bytes, "x"), f["depth_mm"])  # zlib: lossless
        assert np.abs(decode_color(h, r.color_bytes, "x").astype(int) - f["rgb"]).mean() < 3  # JPEG
    got = list(seq.frames())
    assert [g.frame_id for g in got] == ["0", "2"] and seq.skipped_frame_ids == ["1"]
    assert got[0].rgb.shape == (*COLOR_HW, 3) and got[0].depth_mm.shape == DEPTH_HW and np.array_equal(got[0].T_color_depth, np.eye(4))


def test_sens_depth_shift_and_raw_compression(scene, tmp_path):
    from bags.sens import decode_depth_mm, encode_depth, iter_records, write_sens

    f = scene["frames"][0]
    raw = (f["depth_mm"].astype(np.int64) * 5 // 1000 * 1000 // 5).astype(np.uint16)  # representable at shift 5000
    path = write_sens(tmp_path / "a.sens", sens_header(1, depth_compression=0, color_compression=0, depth_shift=5000.0),
                      iter([(f["T"], 0, 0, f["rgb"].tobytes(), encode_depth(raw * 5, 0))]))  # fmt: skip
    (h, r), = iter_records(path)
    assert np.array_equal(decode_depth_mm(h, r.depth_bytes, "x"), raw) and r.color_bytes == f["rgb"].tobytes()


def test_sens_converts_and_maps(scene, pipeline, tmp_path):
    from bags.convert import convert_sequence
    from bags.run import run_bag

    path = write_scene_sens(tmp_path / "scene0000_00.sens", scene["frames"][:4], lost=(2,))
    rep = convert_sequence(path, tmp_path / "bag", progress=False)
    assert rep.layout == "sens" and rep.frames_written == 3 and rep.skipped_nonfinite == ["2"]
    pipeline.reset()
    run = run_bag(tmp_path / "bag", pipeline=pipeline, progress=False)
    assert run.frames == 3 and run.registered_depth == 3


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("truncate", "truncated .sens file"),
        ("version", "not a ScanNet .sens file"),
        ("garbage", "not a ScanNet .sens file"),
        ("color_type", "unsupported colour compression type 7"),
        ("depth_type", r"unsupported depth compression type 2 \(occi_ushort\)"),
        ("zlib", "cannot decompress the zlib depth"),
    ],
)
def test_bad_sens_is_a_one_line_error_and_writes_no_bag(scene, tmp_path, capsys, damage, message):
    from bags.convert import main

    path = tmp_path / "scene0000_00.sens"
    if damage == "color_type":
        write_scene_sens(path, scene["frames"][:2], color_compression=7)
    elif damage == "depth_type":
        write_scene_sens(path, scene["frames"][:2], depth_compression=2)
    else:
        write_scene_sens(path, scene["frames"][:2])
        data = bytearray(path.read_bytes())
        if damage == "truncate":
            data = data[: len(data) - 1000]
        elif damage == "version":
            data[0] = 3
        elif damage == "garbage":
            data = bytearray(b"PK\x03\x04 this is a zip file, not a .sens file" * 4)
        elif damage == "zlib":
            data = data[:-2000] + bytes(2000)  # the last frame's zlib stream broken at the end
        path.write_bytes(bytes(data))
    assert main([str(path), str(tmp_path / "bag"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and str(path) in err
    assert __import__("re").search(message, err), err
    assert not (tmp_path / "bag").exists() and not list(tmp_path.glob(".bag.partial-*"))
    assert zlib  # (imported for the zlib case's name)
