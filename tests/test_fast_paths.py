"""The speed rewrites (issue 9) against the implementations they replace, on random inputs.

Each fast path is compared with the previous code kept as a reference
(``tgsformer_core.models._torch_impl``, the a51de83 implementation), forward and backward, with
fixed seeds and empty / single-element inputs. The shipped model's outputs must not change beyond
float round-off (the golden bag pins them end to end: tests/test_ros_golden.py).
"""

import threading

import pytest
import torch
from torch.testing import assert_close

from tgsformer_core.geometry import splat as splat_mod
from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat, value_checks_are_deferred, value_checks_deferred
from tgsformer_core.models._torch_impl import deformable_sample_reference
from tgsformer_core.models.encoder_block import deformable_sample

LEVELS = ((12, 16), (6, 8), (3, 4), (2, 2))


def _sampling_inputs(N: int, P: int, E: int = 8, G: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    feats = [torch.randn(1, E, h, w, generator=g).requires_grad_() for h, w in LEVELS]
    # coordinates beyond [-1, 1] too (zero padding), and -2 (the "behind the camera" value)
    grid = torch.rand(N, P, 2, generator=g) * 2.6 - 1.3
    if N:
        grid[0, 0] = -2.0
    grid.requires_grad_()
    weights = torch.softmax(torch.randn(N, G, len(LEVELS) * P, generator=g), -1).reshape(N, G, len(LEVELS), P).requires_grad_()
    return feats, grid, weights


@pytest.mark.parametrize("N,P", [(0, 9), (1, 1), (1, 9), (37, 9), (200, 4)])
def test_deformable_sample_matches_the_grid_sample_loop(N, P):
    feats, grid, weights = _sampling_inputs(N, P, seed=N + P)
    ref = deformable_sample_reference(feats, grid, weights)
    out = deformable_sample(feats, grid, weights)
    # the same grid_sample values, summed over points in another order: float32 round-off only
    assert_close(out, ref, atol=1e-6, rtol=1e-5)
    if N == 0:
        return
    g = torch.randn_like(ref)
    got = torch.autograd.grad(out, [*feats, grid, weights], g)
    want = torch.autograd.grad(ref, [*feats, grid, weights], g)
    for a, b in zip(got, want):
        # gradients sum the same products in another order; the grid gradient scales with the
        # feature map width (pixels per unit of normalised coordinate), hence the looser atol
        assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_deformable_sample_reads_zeros_outside_and_behind():
    feats, grid, weights = _sampling_inputs(3, 2)
    with torch.no_grad():
        grid = torch.full_like(grid, -2.0)
        out = deformable_sample(feats, grid, weights)
    assert torch.equal(out, torch.zeros_like(out))


def _row_scatter_accumulate(n_targets, target, m2, opacity, inv_norm, probs, radius_sigma):
    """The previous ``_Accumulators.add`` + ``probabilities``: one scatter_add_ of [Q, C-1] rows."""
    log_empty = torch.zeros(n_targets, dtype=m2.dtype)
    num = torch.zeros(n_targets, probs.shape[1], dtype=m2.dtype)
    g = torch.exp(-0.5 * m2) * (m2 <= radius_sigma**2)
    ag = (opacity * g).clamp(max=1.0 - splat_mod.AG_CLAMP_EPS)
    log_empty.index_add_(0, target, torch.log1p(-ag))
    src = (g * inv_norm)[:, None] * probs
    num.scatter_add_(0, target[:, None].expand_as(src), src)
    empty = torch.exp(log_empty)[:, None]
    den = num.sum(-1, keepdim=True)
    scale = torch.where(den > 0, (1 - empty) / den.clamp_min(1e-30), torch.zeros_like(den))
    return torch.cat([empty, num * scale], dim=1)


@pytest.mark.parametrize("Q,K,T", [(0, 1, 5), (1, 1, 1), (5000, 40, 300)])
def test_splat_accumulators_equal_the_row_scatter(Q, K, T):
    g = torch.Generator().manual_seed(Q + K)
    target = torch.randint(0, T, (Q,), generator=g)
    gauss = torch.randint(0, K, (Q,), generator=g)
    m2 = torch.rand(Q, generator=g) * 12
    opacity, inv_norm = torch.rand(K, generator=g), torch.rand(K, generator=g) * 50
    probs = torch.softmax(torch.randn(K, 11, generator=g), -1)
    acc = splat_mod._Accumulators(T, 11, m2)
    acc.add(target, m2, opacity[gauss], inv_norm[gauss], probs.t().contiguous(), gauss, 3.0)
    ref = _row_scatter_accumulate(T, target, m2, opacity[gauss], inv_norm[gauss], probs[gauss], 3.0)
    # the same products summed per voxel; scatter_add_'s inner order differs: float32 round-off
    assert_close(acc.probabilities(), ref, atol=1e-7, rtol=1e-6)


def _bad_set(n: int = 4) -> dict:
    return dict(
        means=torch.full((n, 3), float("nan")), scales=torch.full((n, 3), 0.05), rotations=normalize_quat(torch.randn(n, 4)),
        opacities=torch.rand(n), sem_logits=torch.zeros(n, 11),
    )  # fmt: skip


def test_deferred_value_checks_skip_values_only_and_only_in_this_thread():
    with pytest.raises(ValueError, match="means: contains NaN"):
        GaussianSet(**_bad_set())
    with value_checks_deferred():
        assert value_checks_are_deferred()
        gs = GaussianSet(**_bad_set())  # values not checked here ...
        with pytest.raises(ValueError, match="means: contains NaN"):
            gs.validate()  # ... until validate()
        with pytest.raises(ValueError, match="expected shape"):  # structure is still checked
            GaussianSet(**dict(_bad_set(), scales=torch.ones(4, 2)))
        other: list = []

        def build():
            try:
                GaussianSet(**_bad_set())
            except ValueError as e:
                other.append(e)

        t = threading.Thread(target=build)
        t.start()
        t.join()
        assert other, "another thread must still check values"
    assert not value_checks_are_deferred()


@pytest.fixture(scope="module")
def tiny_model():
    from tgsformer_core.models.checkpoint import load_checkpoint, shipped_checkpoint

    model, _ = load_checkpoint(shipped_checkpoint("tiny"))
    return model.eval()


def _frames(model, n: int):
    from _model_fixtures import camera_pose, intrinsics

    from tgsformer_core.mapping.frame import Frame

    H, W = model.cfg.image_hw
    g = torch.Generator().manual_seed(3)
    out = []
    for i in range(n):
        T = torch.from_numpy(camera_pose()).float()
        T[:3, 3] += torch.tensor([0.1 * i, 0.05 * i, 0.0])
        depth = torch.nn.functional.interpolate(1.5 + 2 * torch.rand(1, 1, 6, 8, generator=g), size=(H, W), mode="bilinear")
        out.append(Frame(torch.rand(1, 3, H, W, generator=g), torch.from_numpy(intrinsics(H, W)).float()[None], T[None], depth, [i]))
    return out


def test_pipeline_step_equals_plain_step_with_every_check(tiny_model):
    """MappingPipeline.process (deferred checks, new kernels) gives the same probabilities and
    memory as model.step with every value check on, frame after frame."""
    from tgsformer_core.runtime.pipeline import MappingPipeline, local_grid_for_pose

    pipe = MappingPipeline(tiny_model)
    memory = tiny_model.new_memory()
    for fr in _frames(tiny_model, 3):
        grid = local_grid_for_pose(fr.T_world_cam[0].numpy())
        with torch.no_grad():
            want = tiny_model.step(fr, memory, grid)
        got = pipe.process(fr, grid)
        occupied = (want.probs.argmax(-1) > 0).sum()
        assert len(got.labels) == int(occupied) > 0
        assert len(pipe.memory) == len(memory)
        assert_close(pipe.memory.all().means, memory.all().means, atol=0, rtol=0)  # same code path, same floats


def test_pipeline_rejects_a_nan_set_before_it_reaches_the_memory(tiny_model):
    from tgsformer_core.runtime.pipeline import MappingPipeline

    pipe = MappingPipeline(tiny_model)
    fr = _frames(tiny_model, 1)[0]
    blk = tiny_model.gse[0].refine.mlp[-1]
    saved = blk.bias.detach().clone()
    try:
        with torch.no_grad():
            blk.bias[0] = float("nan")  # the network produces NaN means
        with pytest.raises(ValueError, match="contains NaN"):
            pipe.process(fr)
        assert len(pipe.memory) == 0
    finally:
        with torch.no_grad():
            blk.bias.copy_(saved)


def test_pipeline_outputs_and_memory_stay_writable_after_inference_mode(tiny_model):
    """process() runs the step under torch.inference_mode; what outlives it must be ordinary
    tensors: the kept Gaussians and the memory's storage (written in place later by load,
    spill page-in, or a caller's insert outside inference mode)."""
    from tgsformer_core.runtime.pipeline import MappingPipeline

    pipe = MappingPipeline(tiny_model, keep_gaussians=True)
    frames = _frames(tiny_model, 2)
    res = pipe.process(frames[0])
    assert res.gaussians is not None and len(res.gaussians) > 0
    assert not res.gaussians.means.is_inference()
    res.gaussians.means.add_(1.0)  # in place, outside inference mode
    before = len(pipe.memory)
    extra = pipe.memory.all()
    extra = extra.replace(means=extra.means + 50.0)  # far from everything stored
    pipe.memory.insert(extra)  # grows the storage in place outside inference mode
    assert len(pipe.memory) > before
    pipe.process(frames[1])  # and inside it again
    assert len(pipe.memory) > 0
