"""RerunVisualizer: write an .rrd, read it back chunk by chunk, check entities, timelines, values."""

from __future__ import annotations

import itertools
import os
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch

rr = pytest.importorskip("rerun")
pa = pytest.importorskip("pyarrow")

from tgsformer_core.classes import CLASS_NAMES, IGNORE_INDEX, PALETTE  # noqa: E402
from tgsformer_core.geometry.grid import VoxelGrid  # noqa: E402
from tgsformer_core.viz import RerunVisualizer, occupied_voxels, subsample_indices  # noqa: E402
from tgsformer_core.viz import rerun_sink as vis  # noqa: E402

H, W = 24, 32
STAMP0_NS = 1_700_000_000_123_456_789  # odd nanoseconds: sensor_time must survive exactly
FRAMES = (0, 1, 2)
K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]], dtype=np.float32)


def _pose(i: int) -> np.ndarray:
    T = np.eye(4, dtype=np.float32)
    c, s = np.cos(0.1 * i), np.sin(0.1 * i)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [0.5 * i, 0.1, 1.2]
    return T


def _unit_wxyz(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4)).astype(np.float32)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _log_run(v: RerunVisualizer, n_map: int = 300) -> dict:
    """Log FRAMES with every kind of content; returns what was logged, per frame."""
    rng = np.random.default_rng(0)
    logged = {}
    for i in FRAMES:
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 4.0, (H, W)).astype(np.float32)
        depth[0, 0] = np.nan  # invalid pixel -> 0
        q = _unit_wxyz(rng, 7)
        v.log_frame(i, STAMP0_NS + i * 100_000_000, rgb, depth, K, _pose(i))
        v.log_gaussians(
            torch.from_numpy(rng.normal(size=(7, 3)).astype(np.float32)),  # torch in works too
            rng.uniform(0.01, 0.1, (7, 3)),
            q,
            rng.integers(0, 12, 7),
            rng.uniform(0, 1, 7),
        )
        v.log_local_occupancy(rng.normal(size=(50 + i, 3)), rng.integers(1, 12, 50 + i))
        v.log_global_map(rng.normal(size=(n_map, 3)), rng.integers(1, 12, n_map))
        v.log_scalars(latency_ms=10.0 + i, primitives=100 * i, memory_mb=1.5)
        logged[i] = {"q_wxyz": q, "depth": depth, "n_local": 50 + i}
    return logged


def _read(path: Path) -> dict[str, list[tuple[bool, pa.RecordBatch]]]:
    """entity path -> [(is_static, record batch)] for the recording in ``path``."""
    out = defaultdict(list)
    for ch in rr.chunk.RrdReader(path).stream():
        out[ch.entity_path].append((ch.is_static, ch.to_record_batch()))
    return out


def _rows(chunks, component: str) -> dict[int, object]:
    """frame index -> value of ``component`` on that row, over all temporal chunks of an entity."""
    rows = {}
    for static, rb in chunks:
        if static or component not in rb.schema.names:
            continue
        for f, val in zip(rb.column("frame").to_pylist(), rb.column(component).to_pylist()):
            if val is not None:
                rows[f] = val
    return rows


def _stamps(chunks) -> dict[int, int]:
    rows = {}
    for static, rb in chunks:
        if not static:
            ns = rb.column("sensor_time").cast(pa.int64()).to_pylist()
            rows.update(zip(rb.column("frame").to_pylist(), ns))
    return rows


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("rr") / "sub" / "run.rrd"
    with RerunVisualizer(sink="save", path=path, log_gaussians=True, max_map_boxes=200, recording_id="r1") as v:
        logged = _log_run(v, n_map=300)
    assert path.stat().st_size > 0
    return path, _read(path), logged


def test_every_frame_has_every_entity(saved_run):
    _, ents, _ = saved_run
    expect = {
        "/world/camera": ["Transform3D:translation", "Transform3D:mat3x3", "Pinhole:image_from_camera", "Pinhole:resolution"],
        "/world/camera/image": ["EncodedImage:blob"],
        "/world/camera/depth": ["DepthImage:buffer", "DepthImage:meter"],
        "/world/gaussians": ["Ellipsoids3D:centers", "Ellipsoids3D:quaternions", "Ellipsoids3D:class_ids"],
        "/world/local_occupancy": ["Boxes3D:centers", "Boxes3D:class_ids", "Boxes3D:half_sizes"],
        "/world/map": ["Boxes3D:centers", "Boxes3D:class_ids"],
        "/metrics/latency_ms": ["Scalars:scalars"],
        "/metrics/primitives": ["Scalars:scalars"],
        "/metrics/memory_mb": ["Scalars:scalars"],
    }
    for entity, comps in expect.items():
        assert entity in ents, (entity, sorted(ents))
        for comp in comps:
            assert sorted(_rows(ents[entity], comp)) == list(FRAMES), (entity, comp)
        # sensor_time is the header stamp, to the nanosecond
        assert _stamps(ents[entity]) == {i: STAMP0_NS + i * 100_000_000 for i in FRAMES}, entity


def test_logged_values_round_trip(saved_run):
    _, ents, logged = saved_run
    cam = ents["/world/camera"]
    for i, t in _rows(cam, "Transform3D:translation").items():
        np.testing.assert_allclose(np.array(t[0]), _pose(i)[:3, 3], atol=1e-6)
    for i, m in _rows(cam, "Transform3D:mat3x3").items():
        # rerun stores 3x3 matrices column-major
        np.testing.assert_allclose(np.array(m[0]).reshape(3, 3).T, _pose(i)[:3, :3], atol=1e-6)
    for k in _rows(cam, "Pinhole:image_from_camera").values():
        np.testing.assert_allclose(np.array(k[0]).reshape(3, 3).T, K, atol=1e-6)
    assert all(r[0] == [W, H] for r in _rows(cam, "Pinhole:resolution").values())
    assert all(r[0] == [3, 2, 5] for r in _rows(cam, "Pinhole:camera_xyz").values())  # RDF: Right, Down, Forward
    # quaternions: given wxyz, stored xyzw
    for i, q in _rows(ents["/world/gaussians"], "Ellipsoids3D:quaternions").items():
        np.testing.assert_allclose(np.array(q), logged[i]["q_wxyz"][:, [1, 2, 3, 0]], atol=1e-6)
    # JPEG, not raw pixels
    assert set(x[0] for x in _rows(ents["/world/camera/image"], "EncodedImage:media_type").values()) == {"image/jpeg"}
    # depth: metres, NaN replaced by 0
    for i, buf in _rows(ents["/world/camera/depth"], "DepthImage:buffer").items():
        d = np.frombuffer(bytes(buf[0]), dtype=np.float32).reshape(H, W)
        want = np.nan_to_num(logged[i]["depth"], nan=0.0)
        np.testing.assert_array_equal(d, want)
    assert all(m[0] == 1.0 for m in _rows(ents["/world/camera/depth"], "DepthImage:meter").values())
    for i, c in _rows(ents["/world/local_occupancy"], "Boxes3D:centers").items():
        assert len(c) == logged[i]["n_local"]
    scal = _rows(ents["/metrics/latency_ms"], "Scalars:scalars")
    assert {i: v[0] for i, v in scal.items()} == {0: 10.0, 1: 11.0, 2: 12.0}


def test_map_is_capped_and_warned_once(saved_run):
    _, ents, _ = saved_run
    sizes = {i: len(c) for i, c in _rows(ents["/world/map"], "Boxes3D:centers").items()}
    assert sizes == {0: 200, 1: 200, 2: 200}  # 300 logged, max_map_boxes=200
    texts = [t for _, rb in ents["/log"] for t in rb.column("TextLog:text").to_pylist()]
    warns = [t for t in texts if "max_map_boxes" in t[0]]
    assert len(warns) == 1, texts


def test_static_annotation_context_and_view_coordinates(saved_run):
    path, ents, _ = saved_run
    static = [rb for is_static, rb in ents["/world"] if is_static]
    comps = {n for rb in static for n in rb.schema.names}
    assert {"AnnotationContext:context", "ViewCoordinates:xyz"} <= comps
    assert not [rb for is_static, rb in ents["/world"] if not is_static]
    ctx = next(rb for rb in static if "AnnotationContext:context" in rb.schema.names)
    entries = ctx.column("AnnotationContext:context").to_pylist()[0][0]  # row 0, instance 0
    assert [e["class_description"]["info"]["label"] for e in entries] == list(CLASS_NAMES)
    assert [e["class_id"] for e in entries] == list(range(12))
    rgba = [e["class_description"]["info"]["color"] for e in entries]
    assert [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in rgba] == [tuple(p) for p in PALETTE.tolist()]
    vc = next(rb for rb in static if "ViewCoordinates:xyz" in rb.schema.names)
    # REP-103 map frame: x Forward (5), y Left (4), z Up (1); right-handed, z up
    assert vc.column("ViewCoordinates:xyz").to_pylist()[0] == [[5, 4, 1]]
    assert rr.ViewCoordinates.FLU.as_arrow_array().to_pylist() == [[5, 4, 1]]
    reader = rr.chunk.RrdReader(path)
    assert [s.recording_id for s in reader.recordings()] == ["r1"]
    assert len(reader.blueprints()) == 1


def test_memory_sink_gaussians_off_and_closed(tmp_path):
    v = RerunVisualizer(sink="memory", log_images=False)  # log_gaussians defaults to False
    _log_run(v)
    v.log_text("hello", level="warning")
    v.close()
    p = tmp_path / "mem.rrd"
    p.write_bytes(v.memory_bytes())
    ents = _read(p)
    assert "/world/gaussians" not in ents  # disabled
    assert "/world/camera/image" not in ents and "/world/camera/depth" not in ents  # log_images=False
    assert sorted(_rows(ents["/world/camera"], "Pinhole:resolution")) == list(FRAMES)
    assert ["WARN"] in [lv for _, rb in ents["/log"] for lv in rb.column("TextLog:level").to_pylist()]
    with pytest.raises(RuntimeError, match="closed"):
        v.log_scalars(x=1.0)
    v.close()  # idempotent


def test_local_occupancy_switches_to_points_and_hides_boxes(tmp_path, monkeypatch):
    monkeypatch.setattr(vis, "LOCAL_BOXES_MAX", 10)
    p = tmp_path / "local.rrd"
    rng = np.random.default_rng(1)
    with RerunVisualizer(sink="save", path=p, blueprint=False) as v:
        for i, m in enumerate((5, 20, 5)):
            v.log_frame(i, i, None, None, K, np.eye(4), image_hw=(H, W))
            v.log_local_occupancy(rng.normal(size=(m, 3)), rng.integers(1, 12, m), voxel_size_m=0.2)
    ents = _read(p)["/world/local_occupancy"]
    boxes = {i: len(c) for i, c in _rows(ents, "Boxes3D:centers").items()}
    points = {i: len(c) for i, c in _rows(ents, "Points3D:positions").items()}
    assert boxes == {0: 5, 1: 0, 2: 5}  # frame 1: boxes cleared (empty), points drawn
    assert points == {1: 20, 2: 0}
    assert _rows(ents, "Points3D:radii")[1] == [pytest.approx(0.1)]
    assert _rows(ents, "Boxes3D:half_sizes")[0] == [[pytest.approx(0.1)] * 3]


def _listening_addrs(pid: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of the TCP sockets ``pid`` listens on."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    addrs = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # 0A = LISTEN
                addrs.append(f[1])
    return addrs


def _free_ports(n: int) -> list[int]:
    """``n`` distinct free loopback ports: the sockets stay bound until all are drawn, so the
    kernel cannot hand the same port out twice (one after the other, it may)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_serve_binds_loopback_only():
    grpc_port, web_port = _free_ports(2)
    v = RerunVisualizer(sink="serve", host="localhost", port=grpc_port, web_port=web_port)
    try:
        addrs = _listening_addrs(v.server_pid)
        want = {f"0100007F:{grpc_port:04X}", f"0100007F:{web_port:04X}"}  # 127.0.0.1, little-endian hex
        assert set(addrs) == want, addrs
        assert v.url == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        assert v.web_url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}")
        v.log_frame(0, 1, None, None, K, np.eye(4), image_hw=(H, W))
    finally:
        v.close()
    assert v._server.proc.poll() is not None  # the server child is gone


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.10", "example.com"])
def test_serve_refuses_non_loopback(host):
    with pytest.raises(ValueError, match="host"):
        RerunVisualizer(sink="serve", host=host)


def test_bad_inputs_name_the_field(tmp_path):
    with pytest.raises(ValueError, match="sink"):
        RerunVisualizer(sink="file")
    with pytest.raises(ValueError, match="path"):
        RerunVisualizer(sink="save")
    with RerunVisualizer(sink="memory", log_gaussians=True) as v:
        rgb = np.zeros((H, W, 3), np.uint8)
        with pytest.raises(ValueError, match=r"K: expected shape \[3, 3\], got \[3, 4\]"):
            v.log_frame(0, 0, rgb, None, np.zeros((3, 4)), np.eye(4))
        with pytest.raises(ValueError, match="T_world_cam: expected last row"):
            v.log_frame(0, 0, rgb, None, K, np.ones((4, 4)))
        with pytest.raises(ValueError, match="rgb: expected dtype uint8"):
            v.log_frame(0, 0, rgb.astype(np.float32), None, K, np.eye(4))
        with pytest.raises(ValueError, match="depth_m: expected"):
            v.log_frame(0, 0, rgb, np.zeros((H + 1, W), np.float32), K, np.eye(4))
        with pytest.raises(ValueError, match="image_hw"):
            v.log_frame(0, 0, None, None, K, np.eye(4))
        with pytest.raises(ValueError, match=r"labels: expected labels in 0..11, got min 0 max 255"):
            v.log_global_map(np.zeros((2, 3)), np.array([0, 255]))
        with pytest.raises(ValueError, match=r"labels: expected shape \[3\]"):
            v.log_local_occupancy(np.zeros((3, 3)), np.zeros(2, int))
        with pytest.raises(ValueError, match="centers: expected finite"):
            v.log_global_map(np.full((1, 3), np.nan), np.ones(1, int))
        with pytest.raises(ValueError, match="opacities"):
            v.log_gaussians(np.zeros((1, 3)), np.ones((1, 3)), np.array([[1.0, 0, 0, 0]]), [1], [1.5])
        with pytest.raises(ValueError, match="scales: expected > 0"):
            v.log_gaussians(np.zeros((1, 3)), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), [1])
        with pytest.raises(ValueError, match="latency_ms: expected a number"):
            v.log_scalars(latency_ms="fast")
        with pytest.raises(ValueError, match="level"):
            v.log_text("x", level="LOUD")


def test_subsample_is_deterministic():
    assert subsample_indices(10, 10) is None
    a, b = subsample_indices(1000, 100), subsample_indices(1000, 100)
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(a)) == 100 and np.all(np.diff(a) > 0) and a.max() < 1000
    assert not np.array_equal(a, subsample_indices(1000, 100, seed=1))


def _occupied_reference(labels: np.ndarray, grid: VoxelGrid):
    """Naive loop over every voxel (row-major), centre from VoxelGrid.centers()."""
    centers = grid.centers().numpy()
    out_c, out_l = [], []
    for i, j, k in itertools.product(*(range(d) for d in grid.dims)):
        lab = int(labels[i, j, k])
        if lab not in (0, IGNORE_INDEX):
            out_c.append(centers[i, j, k])
            out_l.append(lab)
    return np.array(out_c, np.float32).reshape(-1, 3), np.array(out_l, np.int64)


@pytest.mark.parametrize("dims", [(1, 1, 1), (3, 4, 5), (6, 2, 3)])
def test_occupied_voxels_matches_loop_reference(dims):
    rng = np.random.default_rng(sum(dims))
    grid = VoxelGrid(origin_m=(-1.0, 0.5, -0.2), voxel_size_m=0.08, dims=dims)
    labels = rng.integers(0, 12, dims)
    labels[rng.random(dims) < 0.2] = IGNORE_INDEX
    ref_c, ref_l = _occupied_reference(labels, grid)
    for arg in (labels, torch.from_numpy(labels), labels.astype(np.uint8)):
        c, lab = occupied_voxels(arg, grid)
        assert c.dtype == np.float32 and c.shape == (len(ref_l), 3)
        np.testing.assert_allclose(c, ref_c, atol=1e-6)  # float32 centre arithmetic
        np.testing.assert_array_equal(lab, ref_l)
    # probabilities: argmax over C = 12 gives the same labels (255 cannot come out of probs)
    lab_noign = np.where(labels == IGNORE_INDEX, 0, labels)
    probs = rng.random((*dims, 12)).astype(np.float32)
    probs[np.arange(probs.shape[0])[:, None, None], np.arange(dims[1])[None, :, None], np.arange(dims[2])[None, None, :], lab_noign] += 2.0
    ref_c, ref_l = _occupied_reference(lab_noign, grid)
    for arg in (probs, torch.from_numpy(probs)):
        c, lab = occupied_voxels(arg, grid)
        np.testing.assert_allclose(c, ref_c, atol=1e-6)
        np.testing.assert_array_equal(lab, ref_l)


def test_occupied_voxels_empty_and_errors():
    grid = VoxelGrid(origin_m=(0, 0, 0), voxel_size_m=0.1, dims=(2, 2, 2))
    c, lab = occupied_voxels(np.zeros((2, 2, 2), int), grid)
    assert c.shape == (0, 3) and lab.shape == (0,)
    with pytest.raises(ValueError, match=r"expected \[X, Y, Z\] = \[2, 2, 2\], got \[2, 2, 3\]"):
        occupied_voxels(np.zeros((2, 2, 3), int), grid)
    with pytest.raises(ValueError, match=r"C\] = \[2, 2, 2, 12\], got \[2, 2, 2, 11\]"):
        occupied_voxels(torch.zeros(2, 2, 2, 11), grid)
    with pytest.raises(ValueError, match="got 12"):
        occupied_voxels(np.full((2, 2, 2), 12), grid)
    with pytest.raises(ValueError, match="integer labels"):
        occupied_voxels(np.zeros((2, 2, 2), np.float32), grid)


def test_import_core_does_not_load_rerun():
    code = "import sys, tgsformer_core, tgsformer_core.viz\nprint(sorted(m for m in sys.modules if m.split('.')[0] in ('rerun', 'rerun_bindings')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_depth_uint16_mm_encoding(tmp_path):
    depth = np.array([[0.5, 1.2344, np.nan, -1.0], [70.0, np.inf, 0.0, 65.535]], np.float32)
    with RerunVisualizer(sink="memory", depth_encoding="uint16_mm", blueprint=False) as v:
        v.log_frame(0, 0, None, depth, K, np.eye(4))
        data = v.memory_bytes()
    p = tmp_path / "d.rrd"
    p.write_bytes(data)
    ents = _read(p)["/world/camera/depth"]
    buf = _rows(ents, "DepthImage:buffer")[0][0]
    got = np.frombuffer(bytes(buf), dtype=np.uint16).reshape(2, 4)
    np.testing.assert_array_equal(got, [[500, 1234, 0, 0], [0, 0, 0, 65535]])  # invalid / > 65.535 m -> 0
    assert _rows(ents, "DepthImage:meter")[0] == [1000.0]
    with pytest.raises(ValueError, match="depth_encoding"):
        RerunVisualizer(sink="memory", depth_encoding="png")
