"""The golden check's judgement: float rounding at a threshold passes, a real change fails.

The cross-CPU case is made on any machine: a replay with one near-face voxel-key decision flipped
is what a CPU that rounds that coordinate to the other side records (the AVX-512-recorded golden
bag differs from an AVX2 replay by exactly such a flip). Offline replays only (no DDS): the node's
own path is covered by tests/test_ros_golden.py, which also checks that the offline replay
computes what the node did.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from bags import golden_numerics as gn
from bags.golden import GOLDEN_DIR, recorded_outputs, voxel_set
from tgsformer_core.geometry.cavf import voxel_keys
from tgsformer_core.geometry.voxel_decisions import DecisionProbe, active_probe


@pytest.fixture(scope="module")
def frames():
    return gn.input_frames(GOLDEN_DIR)


@pytest.fixture(scope="module")
def pipeline():
    return gn.load_pipeline()


@pytest.fixture(scope="module")
def base(pipeline, frames):
    return gn.replay_offline(pipeline, frames)


def clouds_from(voxels: dict[int, set]) -> dict[int, dict[str, np.ndarray]]:
    """Voxel sets -> occupancy clouds (centres, labels) as recorded_outputs gives them."""
    out = {}
    for s, vs in voxels.items():
        arr = np.array(sorted(vs), dtype=np.int64).reshape(-1, 4)
        out[s] = {"xyz": ((arr[:, :3] + 0.5) * gn.VOXEL_M).astype(np.float32), "label": arr[:, 3].astype(np.uint32)}
    return out


# -- the probe ---------------------------------------------------------------------------------


def test_probe_observes_without_changing_keys_and_flips_only_near_decisions():
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(500, 3, generator=g) * 8 - 4
    v = 0.12
    on_face = torch.tensor([[21 * v, 0.5, 0.05], [1.0, -7 * v, 0.3]], dtype=torch.float32)  # within rounding of a face
    pts = torch.cat([pts, on_face, torch.zeros(0, 3)])
    want = torch.floor(pts / v).to(torch.int64)
    assert torch.equal(voxel_keys(pts, v), want) and active_probe() is None
    with DecisionProbe() as probe:
        assert torch.equal(voxel_keys(pts, v, site="t"), want)
        assert torch.equal(voxel_keys(torch.zeros(0, 3), v), torch.zeros(0, 3, dtype=torch.int64))
    near = {(d.row, d.axis) for d in probe.near}
    assert {(500, 0), (501, 1)} <= near, probe.near
    # random points are almost never within 16 ulps of a face: the probe finds only what is there
    f = pts.double() / v
    brute = {(r, a) for r, a in ((f - f.round()).abs() * v <= gn_tol(pts)[:, None]).nonzero().tolist()}
    assert near == brute and probe.calls == 2
    flips = frozenset({(0, 500, 0), (0, 501, 1), (0, 0, 0)})  # the last is not near: ignored
    with DecisionProbe(flip=flips) as probe:
        got = voxel_keys(pts, v)
    diff = (got != want).nonzero().tolist()
    assert diff == [[500, 0], [501, 1]]
    assert all(abs(int(got[r, a]) - int(want[r, a])) == 1 for r, a in diff)
    assert probe.unmatched_flips == {(0, 0, 0)}
    with DecisionProbe(), pytest.raises(RuntimeError, match="already active"), DecisionProbe():
        pass
    assert active_probe() is None


def gn_tol(pts):
    from tgsformer_core.geometry.voxel_decisions import rounding_tolerance_m

    return rounding_tolerance_m(pts, gn.TOL_ULPS)


# -- the judgement on the golden inputs ---------------------------------------------------------


def test_offline_replay_is_deterministic_and_sees_near_face_decisions(pipeline, frames, base):
    again = gn.replay_offline(pipeline, frames)
    assert again.voxels == base.voxels
    assert [d.ident for d in again.near] == [d.ident for d in base.near]
    # millimetre depth puts about one lifted Gaussian in 120 on a 0.12 m face of the sparse voxels
    assert any(d.site == "gse_sparse" for d in base.near)
    assert gn.explain(clouds_from(base.voxels), frames, pipeline).explained


def test_a_flipped_near_face_decision_is_explained_exactly(pipeline, frames, base):
    """What another CPU records: one decision on the other side of its face."""
    later = [d for d in base.near if base.frame_of_call[d.call] >= 1 and d.site == "gse_sparse"]
    chosen = None
    for d in sorted(later, key=lambda d: d.margin_m)[:12]:
        other = gn.replay_offline(pipeline, frames, {d.ident})
        changed = sum(len(other.voxels[s] ^ base.voxels[s]) for s in base.voxels)
        if changed >= 3:
            chosen, recorded = d, other
            break
    assert chosen is not None, "no near-face decision whose flip changes the output: pick another bag"
    expl = gn.explain(clouds_from(recorded.voxels), frames, pipeline)
    print(expl.summary())
    assert expl.explained, expl.problems
    assert [d.ident for d in expl.flips] == [chosen.ident]


def _perturbed(pipeline, name: str, index: tuple[int, ...], delta: float):
    other = copy.deepcopy(pipeline)
    with torch.no_grad():
        dict(other.model.named_parameters())[name][index] += delta
    return other


def test_one_weight_perturbed_fails(pipeline, frames, base):
    # one semantic logit's bias of the last GSE block's refinement head, +0.05
    bad = _perturbed(pipeline, "gse.1.refine.mlp.2.bias", (-2,), 0.05)
    expl = gn.explain(clouds_from(base.voxels), frames, bad, max_runs=20)
    assert not expl.explained
    assert any("not within float rounding" in p for p in expl.problems), expl.problems


def test_one_frame_dropped_fails(pipeline, frames, base):
    expl = gn.explain(clouds_from(base.voxels), frames[:1] + frames[2:], pipeline)
    assert not expl.explained and "stamps differ" in expl.problems[0]


def test_a_class_swapped_fails(pipeline, frames, base):
    stamp = sorted(base.voxels)[1]
    counts = np.bincount([v[3] for v in base.voxels[stamp]])
    a, b = (int(c) for c in np.argsort(counts)[-2:])  # the frame's two most common classes
    recorded = dict(base.voxels)
    recorded[stamp] = {(x, y, z, {a: b, b: a}.get(lab, lab)) for x, y, z, lab in base.voxels[stamp]}
    assert recorded[stamp] != base.voxels[stamp]
    expl = gn.explain(clouds_from(recorded), frames, pipeline, max_runs=20)
    assert not expl.explained
    assert any(str(stamp) in p for p in expl.problems)


def test_argmax_flips_within_rounding_are_tolerated_and_bounded(pipeline, frames, base):
    s = sorted(base.voxels)[1]
    margins = base.margins[s]
    occupied = {v[:3]: v for v in base.voxels[s]}
    # pretend the closest calls at the argmax that this machine does not see as within rounding
    # (margin above PROB_TOL here) went the other way on the recording machine, whose sidecar
    # says they were within rounding there
    close = [mk for mk in sorted((margins.get(k), k) for k in occupied) if mk[0] > gn.PROB_TOL][:2]
    recorded = {k: set(v) for k, v in base.voxels.items()}
    for _, k in close:
        recorded[s].discard(occupied[k])
    sidecar_margins = {s: {k: 0.0 for _, k in close}}
    ok = gn.explain(clouds_from(recorded), frames, pipeline, recorded_margins=sidecar_margins, max_runs=3)
    assert ok.explained and len(ok.threshold_flips[s]) == 2
    # the same two removals without margins that say "within rounding" are a real difference
    assert not gn.explain(clouds_from(recorded), frames, pipeline, max_runs=3).explained
    # more threshold flips than the bound fail even when each is within rounding
    many = sorted(occupied)[: gn.MIN_THRESHOLD_FLIPS + int(gn.THRESHOLD_FLIP_FRACTION * len(base.voxels[s])) + 1]
    recorded = {k: set(v) for k, v in base.voxels.items()}
    for k in many:
        recorded[s].discard(occupied[k])
    over = gn.explain(clouds_from(recorded), frames, pipeline, recorded_margins={s: dict.fromkeys(many, 0.0)}, max_runs=3)
    assert not over.explained and any("more than the bound" in p for p in over.problems)


def test_sidecar_round_trip(tmp_path, pipeline, frames, base):
    path = gn.write_sidecar(tmp_path, pipeline, frames, "abc")
    doc = gn.read_sidecar(tmp_path)
    assert path.name == gn.NUMERICS_FILE and doc["checkpoint_sha256"] == "abc"
    assert doc["machine"]["vector_isa"] is not None and "torch_cpu_capability" in doc["machine"]
    assert sum(len(f["near_face_decisions"]) for f in doc["frames"].values()) == len(base.near)
    margins = gn.recorded_margins_from(doc)
    for s, m in margins.items():
        assert all(base.margins[s].get(k) == pytest.approx(v) and v < 1e-3 for k, v in m.items())


def test_recorded_golden_bag_is_explained_here(pipeline, frames):
    """The committed bag (recorded on an AVX-512 Xeon) against this machine's offline replay:
    exact there, at most MAX_FLIPS near-face flips elsewhere (one on the AVX2 EPYCs)."""
    expl = gn.explain(recorded_outputs(GOLDEN_DIR), frames, pipeline, gn.recorded_margins_from(gn.read_sidecar(GOLDEN_DIR)))
    print(expl.summary())
    assert expl.explained, "\n".join(expl.problems)
    assert len(expl.flips) <= gn.MAX_FLIPS


def test_voxel_set_keys_are_half_a_voxel_from_rounding():
    rec = recorded_outputs(GOLDEN_DIR)
    for cloud in rec.values():
        f = cloud["xyz"].astype(np.float64) / gn.VOXEL_M
        assert np.abs(f - np.floor(f) - 0.5).max() < 1e-3  # centres: half-integers of the grid
        assert len(voxel_set(cloud)) == len(cloud["label"])  # one key per published voxel


def test_margin_grid_lookup_matches_a_table_of_every_voxel(pipeline, frames):
    """MarginGrid's index arithmetic against the brute-force table (key of every centre -> margin)."""
    from tgsformer_core.runtime.pipeline import local_grid_for_pose

    grid = local_grid_for_pose(frames[1].T_world_cam)
    g = torch.Generator().manual_seed(5)
    probs = torch.rand(*grid.dims, 12, generator=g).softmax(-1)
    mg = gn.MarginGrid.from_probs(probs, grid)
    top2 = torch.topk(probs.reshape(-1, 12), 2, dim=-1).values
    table = dict(zip(map(tuple, gn.voxel_key(grid.centers().reshape(-1, 3).numpy()).tolist()), (top2[:, 0] - top2[:, 1]).tolist(), strict=True))
    keys = list(table)
    for i in torch.randint(len(keys), (500,), generator=g).tolist():
        assert mg.get(keys[i]) == pytest.approx(table[keys[i]], abs=0)
    lo = tuple(int(v) - 1 for v in mg.first_key)
    assert mg.get(lo) == np.inf and mg.get(tuple(int(v) + n for v, n in zip(mg.first_key, grid.dims, strict=True))) == np.inf
    assert mg.below(0.05) == {k: m for k, m in table.items() if m < 0.05}
