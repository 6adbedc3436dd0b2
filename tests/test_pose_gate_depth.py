"""Outliers before the map: the pose gate, valid-depth fractions, and frames without depth that
must leave the memory untouched (issue 14, item 4)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from _model_fixtures import (
    camera_pose,
    intrinsics,
    render,
    scene_grid,
    small_tiny_config,
)
from test_memory import HW, K, brute_force_fov, random_map, random_pose

from tgsformer_core.geometry.camera import project_to_image
from tgsformer_core.mapping.frame import Frame
from tgsformer_core.runtime.pose_gate import (
    PoseGate,
    PoseVerdict,
    valid_depth_fraction,
    valid_depth_mask,
)

S = 1_000_000_000  # ns per second


def T_at(x, y=0.0, z=1.2):
    return camera_pose((x, y, z))


# -- PoseGate ------------------------------------------------------------------------------------
def test_plausible_motion_is_accepted_and_allowance_grows_with_time():
    gate = PoseGate(max_speed_m_s=2.0, max_jump_m=0.5, relocalize_frames=3)
    assert gate.check(0, T_at(0.0)).verdict is PoseVerdict.ACCEPT
    d = gate.check(S // 10, T_at(0.6))  # 0.6 m in 0.1 s: allowed 0.5 + 0.2 = 0.7
    assert d.verdict is PoseVerdict.ACCEPT and d.jump_m == pytest.approx(0.6) and d.allowed_m == pytest.approx(0.7)
    d = gate.check(2 * S // 10, T_at(1.4))  # 0.8 m in 0.1 s: too fast
    assert d.verdict is PoseVerdict.REJECT and d.jump_m == pytest.approx(0.8)
    assert gate.last_accepted[0] == S // 10  # the rejected frame did not move the reference
    assert gate.check(10 * S, T_at(15.0)).verdict is PoseVerdict.ACCEPT  # 14.4 m in 9.9 s: 0.5 + 19.8 allowed


def test_single_outlier_is_rejected_then_normal_frames_go_on():
    gate = PoseGate(max_speed_m_s=5.0, max_jump_m=1.0, relocalize_frames=3)
    verdicts = []
    for i in range(10):
        x = 10_000.0 if i == 4 else 0.05 * i  # one pose 10 km away
        verdicts.append(gate.check(i * S // 10, T_at(x)).verdict)
    assert verdicts.count(PoseVerdict.REJECT) == 1 and verdicts[4] is PoseVerdict.REJECT
    assert all(v is PoseVerdict.ACCEPT for i, v in enumerate(verdicts) if i != 4)


def test_teleports_that_disagree_are_never_accepted():
    gate = PoseGate(max_speed_m_s=5.0, max_jump_m=1.0, relocalize_frames=3)
    gate.check(0, T_at(0.0))
    for i in range(1, 11):  # 10 teleports of 100 m, each to a new place
        assert gate.check(i * S // 10, T_at(100.0 * i)).verdict is PoseVerdict.REJECT
    assert gate.check(11 * S // 10, T_at(0.1)).verdict is PoseVerdict.ACCEPT  # back home: still the reference


def test_consistent_jump_is_a_relocalisation():
    gate = PoseGate(max_speed_m_s=5.0, max_jump_m=1.0, relocalize_frames=3)
    gate.check(0, T_at(0.0))
    out = [gate.check(i * S // 10, T_at(50.0 + 0.05 * i)).verdict for i in range(1, 6)]
    assert out == [PoseVerdict.REJECT, PoseVerdict.REJECT, PoseVerdict.RELOCALIZED, PoseVerdict.ACCEPT, PoseVerdict.ACCEPT]
    assert gate.last_accepted[1][0] == pytest.approx(50.25)


def test_out_of_range_and_non_finite_poses_are_never_accepted():
    gate = PoseGate(relocalize_frames=2)
    for i in range(5):
        assert gate.check(i, T_at(1e9)).verdict is PoseVerdict.OUT_OF_RANGE
    bad = T_at(0.0)
    bad[0, 0] = np.nan
    assert gate.check(10, bad).verdict is PoseVerdict.OUT_OF_RANGE
    assert gate.last_accepted is None
    assert gate.check(11, T_at(0.0)).verdict is PoseVerdict.ACCEPT


def test_reset_accepts_the_next_frame_anywhere():
    gate = PoseGate()
    gate.check(0, T_at(0.0))
    assert gate.check(1, T_at(500.0)).verdict is PoseVerdict.REJECT
    gate.reset()
    assert gate.check(2, T_at(500.0)).verdict is PoseVerdict.ACCEPT


@pytest.mark.parametrize(
    "kw",
    [
        {"max_speed_m_s": float("inf")},
        {"max_speed_m_s": 0.0},
        {"max_jump_m": -1.0},
        {"max_jump_m": float("nan")},
        {"relocalize_frames": 1},
        {"relocalize_frames": 2.5},
        {"max_abs_position_m": 1e400},
    ],
)
def test_gate_parameters_are_validated(kw):
    with pytest.raises(ValueError):
        PoseGate(**kw)


# -- valid depth -----------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_valid_depth_fraction_matches_per_pixel_reference(seed):
    rng = np.random.default_rng(seed)
    d = rng.uniform(-1.0, 15.0, (17, 23)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = np.nan
    d[rng.random(d.shape) < 0.05] = np.inf
    d[rng.random(d.shape) < 0.05] = -np.inf
    d[rng.random(d.shape) < 0.1] = 0.0
    ref = [[bool(np.isfinite(v) and 0.1 <= v <= 10.0) for v in row] for row in d.tolist()]
    assert valid_depth_mask(d, 0.1, 10.0).tolist() == ref
    assert valid_depth_fraction(d, 0.1, 10.0) == pytest.approx(np.mean(ref))


def test_valid_depth_fraction_empty_and_single():
    assert valid_depth_fraction(np.zeros((0, 4), np.float32), 0.1, 10.0) == 0.0
    assert valid_depth_fraction(np.array([[2.0]]), 0.1, 10.0) == 1.0
    assert valid_depth_fraction(np.array([[np.nan]]), 0.1, 10.0) == 0.0


# -- memory: retrieval only through pixels that saw something -------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_query_fov_pixel_mask_matches_brute_force(seed):
    mem = random_map(3000, seed)
    g = torch.Generator().manual_seed(100 + seed)
    T = random_pose(g, spread_m=0.5)
    mask = torch.rand(HW, generator=g) < 0.5
    gs, handles = mem.query_fov(K, T, HW, 0.1, 8.0, pixel_valid=mask)
    full, _ = mem.query_fov(K, T, HW, 0.1, 8.0)
    # reference: every stored mean, independent float64 projection, nearest pixel centre
    allg = mem.all()
    inside = brute_force_fov(allg.means, K, T, HW, 0.1, 8.0)
    keep = []
    for p, ok in zip(allg.means.double(), inside.tolist()):
        if not ok:
            continue
        pc = T.double()[:3, :3].T @ (p - T.double()[:3, 3])
        uvw = K.double() @ pc
        u, v = float(uvw[0] / uvw[2]), float(uvw[1] / uvw[2])
        r, c = min(int(np.floor(v + 0.5)), HW[0] - 1), min(int(np.floor(u + 0.5)), HW[1] - 1)
        if bool(mask[r, c]):
            keep.append(p.tolist())
    assert len(full) > 50, "the pose sees too little of the map: the comparison would be vacuous"
    assert 0 < len(gs) < len(full)
    assert sorted(map(tuple, np.round(np.array(keep) / 1e-5).astype(int).tolist())) == sorted(
        map(tuple, np.round(gs.means.double().numpy() / 1e-5).astype(int).tolist())
    )
    assert handles.shape == (len(gs),)


def test_query_fov_pixel_mask_all_true_all_false_and_validation():
    mem = random_map(2000, 5)
    T = random_pose(torch.Generator().manual_seed(9), spread_m=0.3)
    full, h_full = mem.query_fov(K, T, HW, 0.1, 8.0)
    same, h_same = mem.query_fov(K, T, HW, 0.1, 8.0, pixel_valid=torch.ones(HW, dtype=torch.bool))
    assert torch.equal(h_full, h_same) and torch.equal(full.means, same.means)
    none, h_none = mem.query_fov(K, T, HW, 0.1, 8.0, pixel_valid=torch.zeros(HW, dtype=torch.bool))
    assert len(none) == 0 and h_none.numel() == 0
    with pytest.raises(ValueError, match="pixel_valid"):
        mem.query_fov(K, T, HW, 0.1, 8.0, pixel_valid=torch.ones((HW[0], HW[1] + 1), dtype=torch.bool))
    with pytest.raises(ValueError, match="pixel_valid"):
        mem.query_fov(K, T, HW, 0.1, 8.0, pixel_valid=torch.ones(HW))


# -- the model: frames without depth are no evidence ----------------------------------------------------
@pytest.fixture(scope="module")
def mapped():
    """A small model and the memory it built from three frames of the synthetic scene."""
    from tgsformer_core.models import TGSFormer

    torch.manual_seed(0)
    model = TGSFormer(small_tiny_config()).eval()
    mem = model.new_memory()
    H, W = model.cfg.image_hw
    frames = []
    grid = scene_grid()
    Kn = intrinsics(H, W)
    for i, yaw in enumerate((-10.0, 0.0, 10.0)):
        T = camera_pose((0.1 * i, 0.0, 1.2), yaw_deg=yaw)
        rgb, depth, _ = render(H, W, Kn, T)  # the scene's ray-cast depth (inf where nothing is hit)
        fr = Frame(
            torch.from_numpy(rgb).float().permute(2, 0, 1)[None].contiguous(),
            torch.from_numpy(Kn).float()[None],
            torch.from_numpy(T).float()[None],
            torch.from_numpy(depth).float()[None, None],
            [i],
        )
        frames.append(fr)
        with torch.no_grad():
            model.step(fr, mem, grid)
    return model, mem, frames, grid


def _memory_state(mem):
    gs = mem.all()
    order = torch.argsort(mem.keys()[:, 0] * 10**12 + mem.keys()[:, 1] * 10**6 + mem.keys()[:, 2])
    return {n: getattr(gs, n)[order].clone() for n in ("means", "scales", "rotations", "opacities", "sem_logits", "features")}


def test_frames_without_valid_depth_leave_memory_untouched(mapped):
    """Frames at real poses whose depth is all NaN / 0 / inf / beyond range: 0 % removed, the
    stored primitives bit for bit the same (before the fix three all-NaN frames removed ~11 % of
    the shipped tiny model's memory of a synthetic room)."""
    model, mem, frames, grid = mapped
    mem = copy.deepcopy(mem)
    before = _memory_state(mem)
    assert len(mem) > 100
    for fr, invalid in zip(frames + frames[:1], (float("nan"), 0.0, float("inf"), 50.0)):
        bad = fr.depth.clone().fill_(invalid)
        with torch.no_grad():
            out = model.step(type(fr)(fr.image, fr.K, fr.T_world_cam, bad, fr.stamp_ns), mem, grid)
        assert out.n_local == 0 and out.n_retrieved == 0
    after = _memory_state(mem)
    for k, v in before.items():
        assert torch.equal(v, after[k]), k


def test_depth_hole_protects_what_lies_behind_it(mapped):
    """Half the image without returns: the primitives projecting into the hole keep their exact
    values; the other half is updated as usual."""
    model, mem, frames, grid = mapped
    mem = copy.deepcopy(mem)
    fr = frames[1]
    H, W = model.cfg.image_hw
    depth = fr.depth.clone()
    depth[..., : W // 2] = float("nan")
    Kt, T = fr.K[0], fr.T_world_cam[0]
    gs = mem.all()
    u, v, z = project_to_image(gs.means, Kt, T)
    in_hole = (z > 0.05) & (u >= 0) & (u < W // 2 - W // 8) & (v >= 0) & (v < H)
    protected = {tuple(k) for k in mem.keys()[in_hole].tolist()}
    state = dict(zip(map(tuple, mem.keys().tolist()), gs.sem_logits))
    assert len(protected) > 20
    with torch.no_grad():
        out = model.step(type(fr)(fr.image, fr.K, fr.T_world_cam, depth, fr.stamp_ns), mem, grid)
    assert out.n_retrieved > 0
    after = dict(zip(map(tuple, mem.keys().tolist()), mem.all().sem_logits))
    for k in protected:
        assert k in after and torch.equal(after[k], state[k]), k
