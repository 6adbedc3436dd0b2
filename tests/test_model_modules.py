"""Unit tests of the model components against brute-force references (fixed seeds)."""

import itertools
import math

import pytest
import torch
from _model_fixtures import camera_pose, intrinsics
from torch.testing import assert_close

from tgsformer_core.geometry.gaussians import GaussianSet, normalize_quat, quat_multiply, quat_to_rotmat, rotmat_to_quat
from tgsformer_core.models import encoder_block as eb
from tgsformer_core.models.config import DepthPriorConfig, EncoderBlockConfig, ImageEncoderConfig, LifterConfig, TemporalConfig
from tgsformer_core.models.depth_prior import DepthPrior
from tgsformer_core.models.encoder_block import CameraContext, DeformableAggregation, SparseSelfEncoding, neighbour_table
from tgsformer_core.models.image_encoder import ImageEncoder
from tgsformer_core.models.lifter import GaussianLifter, sample_depth_grid
from tgsformer_core.models.refine import N_REFINE_OUTPUTS, apply_refinement
from tgsformer_core.models.temporal import ConfidenceAwareCrossAttention, DualTemporalEncoder


def _random_gs(n: int, d: int = 8, spread: float = 1.0, seed: int = 0) -> GaussianSet:
    g = torch.Generator().manual_seed(seed)
    return GaussianSet(
        means=torch.randn(n, 3, generator=g) * spread + torch.tensor([0.0, 2.0, 0.8]),
        scales=0.02 + 0.1 * torch.rand(n, 3, generator=g),
        rotations=normalize_quat(torch.randn(n, 4, generator=g)),
        opacities=torch.rand(n, generator=g),
        sem_logits=torch.randn(n, 11, generator=g),
        features=torch.randn(n, d, generator=g),
    )


def _ctx(E: int, H: int = 48, W: int = 64, feats=None) -> CameraContext:
    K = torch.from_numpy(intrinsics(H, W)).float()
    T = torch.from_numpy(camera_pose()).float()
    if feats is None:
        feats = [torch.randn(1, E, math.ceil(H / s), math.ceil(W / s)) for s in (4, 8, 16, 32)]
    return CameraContext(K, T, (H, W), feats)


# -- image encoder --------------------------------------------------------------------------
def test_simple_cnn_encoder_shapes():
    enc = ImageEncoder(ImageEncoderConfig(backbone="simple_cnn"), 24)
    feats = enc(torch.rand(2, 3, 240, 320))
    assert [tuple(f.shape) for f in feats] == [(2, 24, 60, 80), (2, 24, 30, 40), (2, 24, 15, 20), (2, 24, 8, 10)]
    assert all(f.dtype == torch.float32 for f in feats)


def test_efficientnet_encoder_shapes_and_local_weights(tmp_path):
    from safetensors.torch import save_file
    from transformers import EfficientNetConfig, EfficientNetModel

    cfg = ImageEncoderConfig(backbone="efficientnet", width_coefficient=0.1, depth_coefficient=0.1)
    enc = ImageEncoder(cfg, 16).eval()
    feats = enc(torch.rand(1, 3, 64, 96))
    assert [tuple(f.shape[2:]) for f in feats] == [(16, 24), (8, 12), (4, 6), (2, 3)]
    # weights of a transformers EfficientNetModel with the same config load from a local file
    torch.manual_seed(1)
    hf = EfficientNetModel(EfficientNetConfig(width_coefficient=0.1, depth_coefficient=0.1, drop_connect_rate=0.2))
    path = tmp_path / "effnet.safetensors"
    save_file({"efficientnet." + k: v.contiguous() for k, v in hf.state_dict().items()}, str(path))
    import dataclasses

    loaded = ImageEncoder(dataclasses.replace(cfg, pretrained_path=str(path)), 16)
    assert_close(loaded.backbone.stem.convolution.weight, hf.embeddings.convolution.weight, rtol=0, atol=0)
    bad = EfficientNetModel(EfficientNetConfig(width_coefficient=0.2, depth_coefficient=0.1))
    save_file({k: v.contiguous() for k, v in bad.state_dict().items()}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(ValueError, match=r"tensor 'blocks\.\S+' has shape \[.*\], model expects \[.*\]"):
        ImageEncoder(dataclasses.replace(cfg, pretrained_path=str(tmp_path / "bad.safetensors")), 16)


# -- depth prior ----------------------------------------------------------------------------
def test_sensor_depth_prior_requires_depth_and_sanitises():
    dp = DepthPrior(DepthPriorConfig(source="sensor", sensor_feature_channels=8), (32, 48))
    img = torch.rand(1, 3, 32, 48)
    with pytest.raises(ValueError, match="source='sensor'"):
        dp(img, None)
    depth = torch.full((1, 1, 32, 48), 2.0)
    depth[0, 0, 0, :3] = torch.tensor([float("nan"), float("inf"), -1.0])
    d, fd = dp(img, depth)
    assert d[0, 0, 0, :3].tolist() == [0.0, 0.0, 0.0] and d[0, 0, 1, 0] == 2.0
    assert fd.shape == (1, 8, 8, 12)


def _tiny_da_cfg(**kw) -> DepthPriorConfig:
    return DepthPriorConfig(
        source="depth_anything", vit_hidden_size=32, vit_num_heads=2, vit_num_layers=2, vit_out_indices=(1, 2),
        neck_hidden_sizes=(8, 16), fusion_hidden_size=16, max_depth_m=20.0, **kw,
    )  # fmt: skip


def test_depth_anything_prior_frozen_and_local_folder(tmp_path):
    torch.manual_seed(0)
    dp = DepthPrior(_tiny_da_cfg(), (56, 84))
    assert not any(p.requires_grad for p in dp.parameters())
    dp.train()
    assert not dp.da.training  # frozen: stays in eval mode
    img = torch.rand(1, 3, 56, 84)
    d, fd = dp(img, None)
    assert d.shape == (1, 1, 56, 84) and fd.shape[:2] == (1, 16) and not d.requires_grad
    assert float(d.min()) >= 0 and float(d.max()) <= 20.0
    dp.da.save_pretrained(tmp_path / "da")  # config.json + model.safetensors
    loaded = DepthPrior(_tiny_da_cfg(local_path=str(tmp_path / "da")), (56, 84))
    d2, fd2 = loaded(img, None)
    assert_close(d2, d, rtol=0, atol=0)
    assert_close(fd2, fd, rtol=0, atol=0)


# -- lifter ---------------------------------------------------------------------------------
def test_sample_depth_grid_matches_loop_reference():
    g = torch.Generator().manual_seed(3)
    depth = 1 + 3 * torch.rand(2, 1, 12, 16, generator=g)
    depth[torch.rand(depth.shape, generator=g) < 0.6] = 0.0
    depth[0, 0, :4, :4] = float("nan")  # one whole cell invalid
    d, uv, valid = sample_depth_grid(depth, (3, 4), 0.1, 10.0)
    for b, (i, j) in itertools.product(range(2), itertools.product(range(3), range(4))):
        k = i * 4 + j
        best = None
        for r, c in itertools.product(range(4), range(4)):  # row-major: ties keep the first
            v = float(depth[b, 0, 4 * i + r, 4 * j + c])
            if math.isfinite(v) and 0.1 <= v <= 10.0:
                dist = (r - 1.5) ** 2 + (c - 1.5) ** 2
                if best is None or dist < best[0]:
                    best = (dist, v, 4 * j + c, 4 * i + r)
        assert bool(valid[b, k]) == (best is not None)
        if best is not None:
            assert float(d[b, k]) == best[1] and uv[b, k].tolist() == [best[2], best[3]]
    assert not bool(valid[0, 0])


def test_lifter_backprojects_and_moves_rigidly():
    H, W = 48, 64
    lifter = GaussianLifter(LifterConfig(grid_hw=(6, 8)), 5, 16)
    K = torch.from_numpy(intrinsics(H, W)).float()[None]
    T1 = torch.from_numpy(camera_pose()).float()[None]
    depth = 1.0 + torch.rand(1, 1, H, W)
    depth[0, 0, :8, :8] = 0  # first cell dropped
    fd = torch.randn(1, 5, 12, 16)
    gs1 = lifter(depth, fd, K, T1)[0]
    assert len(gs1) == 47 and gs1.features.shape == (47, 16)
    assert_close(gs1.scales, torch.full((47, 3), 0.01 + 0.15 * 0.5))
    assert_close(gs1.opacities, torch.full((47,), 0.5))
    assert bool((gs1.sem_logits == 0).all())
    # projecting the means back gives the sampled pixels and depths
    _, uv, valid = sample_depth_grid(depth, (6, 8), 0.1, 10.0)
    p_cam = (gs1.means - T1[0, :3, 3]) @ T1[0, :3, :3]
    proj = p_cam @ K[0].T
    assert_close(proj[:, :2] / proj[:, 2:], uv[0][valid[0]], atol=1e-3, rtol=0)
    # a rigid change of the camera pose moves means and rotations by the same transform
    G = torch.from_numpy(camera_pose((0.5, -1.0, 0.3), yaw_deg=70.0, pitch_deg=-30.0)).float()
    gs2 = lifter(depth, fd, K, (G @ T1[0])[None])[0]
    assert_close(gs2.means, gs1.means @ G[:3, :3].T + G[:3, 3], atol=1e-5, rtol=0)
    qG = rotmat_to_quat(G[:3, :3]).expand(47, 4)
    q = quat_multiply(qG, gs1.rotations)
    assert_close(torch.where(q[:, :1] < 0, -q, q), gs2.rotations, atol=1e-5, rtol=0)
    assert_close(gs2.features, gs1.features)


# -- GSE pieces -----------------------------------------------------------------------------
@pytest.mark.parametrize("dense", [True, False])
@pytest.mark.parametrize("n", [0, 1, 200])
def test_neighbour_table_matches_brute_force(n, dense, monkeypatch):
    if not dense:
        monkeypatch.setattr(eb, "DENSE_LOOKUP_MAX_CELLS", 0)
    g = torch.Generator().manual_seed(n)
    keys = torch.unique(torch.randint(-4, 5, (n, 3), generator=g), dim=0)
    got = neighbour_table(keys)
    want = torch.full((keys.shape[0], 27), -1, dtype=torch.int64)
    for v, o in itertools.product(range(keys.shape[0]), range(27)):
        hit = (keys == keys[v] + eb.NEIGHBOUR_OFFSETS[o]).all(-1).nonzero()
        if len(hit):
            want[v, o] = hit[0, 0]
    assert torch.equal(got, want)


def _random_sparse_conv(seed: int, E: int = 6, N: int = 60, v: float = 0.3):
    """A sparse self-encoding with a random bias and ``N`` random embeddings in 4 x 4 x 4 voxels."""
    torch.manual_seed(seed)
    conv = SparseSelfEncoding(E, v)
    with torch.no_grad():
        conv.bias.normal_()
    return conv, torch.randn(N, E), torch.rand(N, 3) * 1.2


def test_sparse_self_encoding_matches_loop_reference():
    E, N, v = 6, 60, 0.3
    conv, x, pts = _random_sparse_conv(0, E, N, v)
    out = conv(x, pts)
    keys = torch.floor(pts / v).long()
    W = conv.weight.reshape(27, E, E)
    for i in range(N):
        acc = conv.bias.clone()
        for o in range(27):
            members = (keys == keys[i] + eb.NEIGHBOUR_OFFSETS[o]).all(-1)
            if members.any():
                acc = acc + x[members].mean(0) @ W[o]
        assert_close(out[i], acc, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("split", [0, 1, 25, 59, 60])
def test_sparse_self_encoding_segments_equal_separate_calls(split):
    """``segment_start`` keeps two sets apart although they share voxels (the DTE's local and
    history streams overlap in space): the result equals one call per set. Reference: the two
    calls; the tolerance covers the float summation order of one addmm over both sets' voxels."""
    N = 60
    conv, x, pts = _random_sparse_conv(1, N=N)  # both sets in the same 4 x 4 x 4 voxels
    got = conv(x, pts, segment_start=split)
    parts = [conv(x[a:b], pts[a:b]) for a, b in ((0, split), (split, N)) if b > a]
    assert_close(got, torch.cat(parts), atol=1e-5, rtol=1e-5)
    if 0 < split < N:
        assert not torch.allclose(got, conv(x, pts), atol=1e-3)  # without the segments the sets mix


def test_deformable_fixed_keypoints_and_constant_features():
    E = 8
    cfg = EncoderBlockConfig(n_learned_points=0, n_weight_groups=2)
    agg = DeformableAggregation(E, cfg, 4)
    gs = _random_gs(5, E, spread=0.2)
    kp = agg.keypoints(gs.features, gs)
    R = quat_to_rotmat(gs.rotations)
    assert_close(kp[:, 0], gs.means)
    for a, sign in itertools.product(range(3), (1, -1)):
        j = 1 + 2 * a + (sign < 0)
        assert_close(kp[:, j], gs.means + sign * 0.45 * gs.scales[:, a : a + 1] * R[:, :, a], atol=1e-6, rtol=0)
    # constant image features c: weights sum to one -> output = W_out c + b; behind the camera -> b
    c = torch.randn(E)
    ctx = _ctx(E, feats=[c.view(1, E, 1, 1).expand(1, E, h, w).contiguous() for h, w in ((12, 16), (6, 8), (3, 4), (2, 2))])
    cam = torch.from_numpy(camera_pose()).float()
    front = GaussianSet(
        means=(torch.tensor([[0.0, 0.0, 2.0]]) @ cam[:3, :3].T + cam[:3, 3]), scales=torch.full((1, 3), 0.01),
        rotations=torch.tensor([[1.0, 0, 0, 0]]), opacities=torch.ones(1), sem_logits=torch.zeros(1, 11), features=torch.randn(1, E),
    )  # fmt: skip
    behind = front.replace(means=(torch.tensor([[0.0, 0.0, -2.0]]) @ cam[:3, :3].T + cam[:3, 3]))
    assert_close(agg(front.features, front, ctx)[0], agg.out(c), atol=1e-5, rtol=1e-5)
    assert_close(agg(behind.features, behind, ctx)[0], agg.out.bias, atol=1e-6, rtol=0)


def test_refinement_zero_delta_is_identity_and_bounded():
    gs = _random_gs(20, 4)
    R = torch.from_numpy(camera_pose()).float()[:3, :3]
    gs_in = gs.replace(scales=gs.scales.clamp(0.0101, 0.1599))
    same = apply_refinement(gs_in, torch.zeros(20, N_REFINE_OUTPUTS), R, gs.features, 0.01, 0.16, 0.2)
    for name in ("means", "scales", "rotations", "sem_logits"):
        assert_close(getattr(same, name), getattr(gs_in, name), atol=1e-4, rtol=1e-4)
    assert_close(same.opacities, gs_in.opacities.clamp(1e-4, 1 - 1e-4), atol=1e-5, rtol=1e-5)
    big = apply_refinement(gs_in, 1e3 * torch.randn(20, N_REFINE_OUTPUTS), R, gs.features, 0.01, 0.16, 0.2)
    step = (big.means - gs_in.means) @ R  # camera-frame displacement
    assert float(step.abs().max()) <= 0.2 + 1e-5
    assert float(big.scales.min()) >= 0.01 - 1e-6 and float(big.scales.max()) <= 0.16 + 1e-6


# -- temporal -------------------------------------------------------------------------------
def _cca_reference(cca, q, s, cq, cs, xq, xs):
    """Per-head softmax attention written out, with the modulation switch."""
    Q = cca.q(q + cca.pos(xq))
    K = cca.k(s + cca.pos(xs))
    V = cca.v(s)
    if cca.modulation == "q":
        Q = Q * cq[:, None]
    if cca.modulation in ("v", "v+a"):
        V = V * cs[:, None]
    h, d = cca.n_heads, cca.embed_dim // cca.n_heads
    heads = []
    for i in range(h):
        sl = slice(i * d, (i + 1) * d)
        a = torch.softmax(Q[:, sl] @ K[:, sl].T / math.sqrt(d), dim=-1)
        heads.append(a @ V[:, sl])
    out = torch.cat(heads, -1)
    if cca.modulation in ("a", "v+a"):
        out = out * cq[:, None]
    return cca.o(out)


@pytest.mark.parametrize("modulation", ["none", "q", "a", "v", "v+a"])
def test_cca_matches_reference_and_chunks(modulation):
    torch.manual_seed(0)
    E, Nq, Ns = 16, 7, 11
    cca = ConfidenceAwareCrossAttention(E, 4, modulation)
    args = (torch.randn(Nq, E), torch.randn(Ns, E), torch.rand(Nq), torch.rand(Ns), torch.randn(Nq, 3), torch.randn(Ns, 3))
    out = cca(*args)
    assert_close(out, _cca_reference(cca, *args), atol=1e-5, rtol=1e-5)
    cca.max_attention_pairs = 2 * Ns  # two queries per chunk
    assert_close(cca(*args), out, atol=1e-6, rtol=1e-6)


def test_cca_modulation_switches():
    torch.manual_seed(0)
    E = 16
    mods = ["none", "q", "a", "v", "v+a"]
    ccas = {}
    for m in mods:
        torch.manual_seed(0)
        ccas[m] = ConfidenceAwareCrossAttention(E, 4, m)
    args = [torch.randn(9, E), torch.randn(13, E), torch.rand(9), torch.rand(13), torch.randn(9, 3), torch.randn(13, 3)]
    outs = {m: ccas[m](*args) for m in mods}
    for a, b in itertools.combinations(mods, 2):
        assert not torch.allclose(outs[a], outs[b], atol=1e-4), (a, b)
    ones = list(args)
    ones[2], ones[3] = torch.ones(9), torch.ones(13)
    for m in mods[1:]:  # full confidence: every modulation is plain attention
        assert_close(ccas[m](*ones), ccas["none"](*ones), atol=1e-5, rtol=1e-5)
    zeros = list(args)
    zeros[3] = torch.zeros(13)
    assert_close(ccas["v"](*zeros), ccas["v"].o.bias.expand(9, E))  # untrusted sources carry nothing
    assert_close(ccas["v+a"](*args[:1], torch.zeros(0, E), args[2], torch.zeros(0), args[4], torch.zeros(0, 3)), ccas["v+a"].o.bias.expand(9, E))


@pytest.mark.parametrize(("n_local", "n_hist"), [(30, 20), (1, 1), (0, 5), (7, 0), (12, None), (300, 500)])
def test_dual_temporal_encoder_one_pass_equals_two_encoder_calls(n_local, n_hist):
    """The dual stream runs as one pass over both streams' rows
    (``TemporalEncoder.forward_both_ways``); the reference is the paper's two temporal encoder
    calls, each encoding its own means (``forward_streams_separately``, the 97b7449 path), and
    for monocular / empty history the one self-attention call. Forward: equal up to the float
    summation order of the larger matrix products (atol 1e-5 on unit-scale embeddings).
    Backward (stage 2 trains the DTE): the same, plus the order in which the two streams'
    gradient contributions are summed."""
    E = 16
    torch.manual_seed(3)
    dte = DualTemporalEncoder(E, TemporalConfig(mode="dual", n_heads=4), EncoderBlockConfig(n_learned_points=1, n_weight_groups=2), LifterConfig())
    ctx = _ctx(E)
    local = _random_gs(n_local, E, spread=0.3, seed=1)
    hist = None if n_hist is None else _random_gs(n_hist, E, spread=0.3, seed=2)

    def reference(local, hist):
        if hist is None or len(hist) == 0:
            c_l = dte.confidence(local)
            return dte.encoder(local, local, c_l, c_l, ctx), None
        return dte.forward_streams_separately(local, hist, ctx)

    got, want = dte(local, hist, ctx), reference(local, hist)
    for a, b in zip(got, want):
        assert (a is None) == (b is None)
        if a is not None:
            assert len(a) == len(b)
            assert_close(a.features, b.features, atol=1e-5, rtol=1e-5)
            assert_close(a.means, b.means, atol=1e-6, rtol=1e-6)
            assert_close(a.sem_logits, b.sem_logits, atol=1e-5, rtol=1e-5)
    loss = lambda out: sum(o.features.square().sum() + o.means.sum() + o.sem_logits.sum() for o in out if o is not None)  # noqa: E731
    grads = []
    for out_of in (lambda: dte(local, hist, ctx), lambda: reference(local, hist)):
        dte.zero_grad()
        out = out_of()
        if not any(o is not None and len(o) for o in out):
            return
        loss(out).backward()
        grads.append({n: p.grad.clone() for n, p in dte.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for n in grads[0]:
        # summation order only: the gradients reach ~140 here (the loss sums squares), where float32
        # rounding is ~1.6e-5; measured differences up to 1.5e-5 on (30, 20)
        assert_close(grads[0][n], grads[1][n], atol=1e-4, rtol=1e-4, msg=n)


@pytest.mark.parametrize("modulation", ["none", "q", "a", "v", "v+a"])
def test_dual_temporal_encoder_one_pass_every_modulation(modulation):
    """Each of table 6a's modulations gives the same streams in one pass as in the two calls."""
    E = 16
    torch.manual_seed(4)
    dte = DualTemporalEncoder(E, TemporalConfig(mode="dual", n_heads=4, modulation=modulation), EncoderBlockConfig(n_learned_points=1, n_weight_groups=2), LifterConfig())
    ctx = _ctx(E)
    local, hist = _random_gs(40, E, spread=0.3, seed=5), _random_gs(25, E, spread=0.3, seed=6)
    for a, b in zip(dte(local, hist, ctx), dte.forward_streams_separately(local, hist, ctx)):
        assert_close(a.features, b.features, atol=1e-5, rtol=1e-5)


def test_dual_temporal_encoder_modes():
    torch.manual_seed(0)
    E = 16
    block = EncoderBlockConfig(n_learned_points=1, n_weight_groups=2)
    lifter = LifterConfig()
    dual = DualTemporalEncoder(E, TemporalConfig(mode="dual", n_heads=4), block, lifter)
    torch.manual_seed(0)
    single = DualTemporalEncoder(E, TemporalConfig(mode="single", n_heads=4), block, lifter)
    ctx = _ctx(E)
    local = _random_gs(30, E, spread=0.3, seed=1).replace(scales=torch.full((30, 3), 0.05))
    hist = _random_gs(20, E, spread=0.3, seed=2).replace(scales=torch.full((20, 3), 0.05))
    mono, none = dual(local, None, ctx)
    assert none is None and len(mono) == 30
    mono_empty, _ = dual(local, hist[:0], ctx)
    assert_close(mono_empty.features, mono.features)
    l_d, h_d = dual(local, hist, ctx)
    assert not torch.allclose(l_d.features, mono.features) and not torch.allclose(h_d.means, hist.means)
    l_s, h_s = single(local, hist, ctx)
    assert h_s is hist  # single cross attention: history is not refined
    assert_close(l_s.features, l_d.features)  # same weights, same current->history stream
