"""SSC losses vs brute-force references (fixed seeds), edge cases, stage weighting."""

from __future__ import annotations

import math

import pytest
import torch

from tgsformer_core.classes import IGNORE_INDEX, N_CLASSES
from tgsformer_core.training.losses import (
    LossConfig,
    SSCLoss,
    focal_loss,
    geo_scal_loss,
    inverse_log_frequency_weights,
    lovasz_softmax,
    multi_stage_loss,
    multi_stage_weights,
    sem_scal_loss,
    ssc_loss,
)

C = N_CLASSES


def _random_case(V: int, seed: int, n_cls: int = C, ignore_frac: float = 0.1, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    probs = torch.softmax(2.0 * torch.randn(V, n_cls, generator=g, dtype=dtype), dim=-1)
    target = torch.randint(0, n_cls, (V,), generator=g)
    target[torch.rand(V, generator=g) < ignore_frac] = IGNORE_INDEX
    valid = torch.rand(V, generator=g) < 0.8
    return probs, target, valid


# ----------------------------------------------------------------------------- brute force


def _focal_ref(probs, target, valid, gamma, alpha, cw, eps):
    num, den = 0.0, 0.0
    for v in range(probs.shape[0]):
        t = int(target[v])
        if not bool(valid[v]) or t == IGNORE_INDEX:
            continue
        pt = float(probs[v, t])
        w = 1.0 if cw is None else float(cw[t])
        num += -alpha * w * (1.0 - pt) ** gamma * math.log(min(max(pt, eps), 1.0))
        den += w
    return num / den if den > 0 else 0.0


def _jaccard_loss_of_set(S: set[int], G: set[int]) -> float:
    """Jaccard loss when the voxels in S are mispredicted for a class with ground truth G."""
    pred = (G - S) | (S - G)
    union = pred | G
    return 0.0 if not union else 1.0 - len(pred & G) / len(union)


def _lovasz_ref(probs, target, valid):
    """Lovasz extension by its integral form: f(m) = int_0^1 D({v : m_v >= tau}) dtau.

    Independent of the sort-based implementation: D is evaluated on explicit Python sets at every
    distinct error level and integrated exactly (the integrand is piecewise constant)."""
    idx = [v for v in range(probs.shape[0]) if bool(valid[v]) and int(target[v]) != IGNORE_INDEX]
    losses = []
    for c in range(probs.shape[1]):
        G = {v for v in idx if int(target[v]) == c}
        if not G:
            continue
        m = {v: abs(float(v in G) - float(probs[v, c])) for v in idx}
        levels = sorted(set(m.values()) | {0.0})
        f = 0.0
        for lo, hi in zip(levels[:-1], levels[1:]):
            S = {v for v in idx if m[v] >= hi}  # {m >= tau} for every tau in (lo, hi]
            f += (hi - lo) * _jaccard_loss_of_set(S, G)
        losses.append(f)
    return sum(losses) / len(losses) if losses else 0.0


def _scal_terms_ref(q, y, eps, need_pos_for_prec):
    """-log precision / recall / specificity of soft prediction q against binary y (floats)."""
    tp = sum(a * b for a, b in zip(q, y))
    n_pos, q_sum = sum(y), sum(q)
    n_neg = sum(1 - b for b in y)
    out = 0.0
    if q_sum > eps and (n_pos > 0 or not need_pos_for_prec):
        out += -math.log(min(max(tp / q_sum, eps), 1.0))
    if n_pos > 0:
        out += -math.log(min(max(tp / n_pos, eps), 1.0))
    if n_neg > 0:
        tn = sum((1 - a) * (1 - b) for a, b in zip(q, y))
        out += -math.log(min(max(tn / n_neg, eps), 1.0))
    return out


def _kept(probs, target, valid):
    keep = [v for v in range(probs.shape[0]) if bool(valid[v]) and int(target[v]) != IGNORE_INDEX]
    return [[float(x) for x in probs[v]] for v in keep], [int(target[v]) for v in keep]


def _geo_scal_ref(probs, target, valid, eps=1e-6):
    p, t = _kept(probs, target, valid)
    if not t:
        return 0.0
    return _scal_terms_ref([1 - r[0] for r in p], [float(x != 0) for x in t], eps, True)


def _sem_scal_ref(probs, target, valid, eps=1e-6):
    p, t = _kept(probs, target, valid)
    per = [
        _scal_terms_ref([r[c] for r in p], [float(x == c) for x in t], eps, True)
        for c in range(probs.shape[1])
        if c in t
    ]
    return sum(per) / len(per) if per else 0.0


# ----------------------------------------------------------------------------- focal


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("weighted", [False, True])
def test_focal_matches_loop(seed, weighted):
    probs, target, valid = _random_case(97, seed)
    probs[0, int(target[0]) % C] = 0.0  # a zero probability exercises the eps clamp
    cw = torch.linspace(0.2, 2.0, C, dtype=torch.float64) if weighted else None
    got = focal_loss(probs, target, valid, gamma=2.5, alpha=0.3, class_weights=cw)
    ref = _focal_ref(probs, target, valid, 2.5, 0.3, cw, 1e-6)
    # float32 evaluation inside the loss vs float64 loop: relative 1e-5.
    torch.testing.assert_close(got, torch.tensor(ref, dtype=torch.float32), rtol=1e-5, atol=1e-6)


def test_focal_gamma_zero_alpha_one_is_cross_entropy():
    probs, target, valid = _random_case(64, 3, ignore_frac=0.0)
    valid[:] = True
    got = focal_loss(probs, target, valid, gamma=0.0, alpha=1.0)
    ref = torch.nn.functional.nll_loss(torch.log(probs), target)
    torch.testing.assert_close(got, ref.float(), rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- lovasz


@pytest.mark.parametrize("seed,V,n_cls", [(0, 9, 3), (1, 14, 4), (2, 25, C)])
def test_lovasz_matches_integral_definition(seed, V, n_cls):
    probs, target, valid = _random_case(V, seed, n_cls=n_cls)
    got = lovasz_softmax(probs, target, valid)
    ref = _lovasz_ref(probs, target, valid)
    torch.testing.assert_close(got, torch.tensor(ref, dtype=torch.float32), rtol=1e-5, atol=1e-6)


def test_lovasz_with_ties_matches_definition():
    # Quantised probabilities produce tied errors; the extension's value does not depend on
    # the tie order.
    probs, target, valid = _random_case(20, 5, n_cls=3, ignore_frac=0.0)
    probs = torch.round(probs * 4) / 4
    got = lovasz_softmax(probs, target, valid)
    ref = _lovasz_ref(probs, target, valid)
    torch.testing.assert_close(got, torch.tensor(ref, dtype=torch.float32), rtol=1e-5, atol=1e-6)


def test_lovasz_on_hard_predictions_is_one_minus_iou():
    # With one-hot probs the errors are binary, and the extension equals the set function:
    # mean over present classes of 1 - IoU.
    g = torch.Generator().manual_seed(7)
    target = torch.randint(0, 4, (40,), generator=g)
    pred = torch.randint(0, 4, (40,), generator=g)
    probs = torch.nn.functional.one_hot(pred, 4).double()
    valid = torch.ones(40, dtype=torch.bool)
    ious = []
    for c in target.unique().tolist():
        inter = ((pred == c) & (target == c)).sum().item()
        union = ((pred == c) | (target == c)).sum().item()
        ious.append(1 - inter / union)
    got = lovasz_softmax(probs, target, valid)
    torch.testing.assert_close(got, torch.tensor(sum(ious) / len(ious), dtype=torch.float32))


def test_lovasz_perfect_prediction_is_zero():
    g = torch.Generator().manual_seed(0)
    target = torch.randint(0, C, (500,), generator=g)
    probs = torch.nn.functional.one_hot(target, C).float()
    target[::7] = IGNORE_INDEX
    valid = torch.ones(500, dtype=torch.bool)
    assert float(lovasz_softmax(probs, target, valid)) < 1e-7
    # and a wrong prediction is clearly positive
    assert float(lovasz_softmax(probs.roll(1, dims=1), target, valid)) > 0.5


# ----------------------------------------------------------------------------- scal terms


@pytest.mark.parametrize("seed,absent", [(0, False), (1, False), (2, True)])
def test_geo_and_sem_scal_match_reference(seed, absent):
    probs, target, valid = _random_case(60, seed)
    if absent:  # only classes 0, 2, 5 present: absent classes must not count in sem_scal
        target = torch.where(target == IGNORE_INDEX, target, torch.tensor([0, 2, 5])[target % 3])
    torch.testing.assert_close(
        geo_scal_loss(probs, target, valid),
        torch.tensor(_geo_scal_ref(probs, target, valid), dtype=torch.float32),
        rtol=1e-5,
        atol=1e-6,
    )
    torch.testing.assert_close(
        sem_scal_loss(probs, target, valid),
        torch.tensor(_sem_scal_ref(probs, target, valid), dtype=torch.float32),
        rtol=1e-5,
        atol=1e-6,
    )


def _edge_targets(V: int) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(11)
    ones = torch.ones(V, dtype=torch.bool)
    return {
        "all_empty": (torch.zeros(V, dtype=torch.long), ones),
        "all_occupied": (torch.randint(1, C, (V,), generator=g), ones),
        "all_ignored": (torch.full((V,), IGNORE_INDEX, dtype=torch.long), ones),
        "zero_valid": (torch.randint(0, C, (V,), generator=g), torch.zeros(V, dtype=torch.bool)),
        "one_voxel": (torch.tensor([0] * (V - 1) + [3]), torch.arange(V) == V - 1),
    }


@pytest.mark.parametrize(
    "case", ["all_empty", "all_occupied", "all_ignored", "zero_valid", "one_voxel"]
)
@pytest.mark.parametrize("pred", ["soft", "all_empty_pred"])
def test_losses_finite_on_degenerate_targets(case, pred):
    V = 50
    target, valid = _edge_targets(V)[case]
    g = torch.Generator().manual_seed(4)
    if pred == "soft":
        logits = torch.randn(V, C, generator=g)
    else:  # the model predicts (almost) nothing occupied: sum(q) ~ 0
        logits = torch.full((V, C), -30.0)
        logits[:, 0] = 30.0
    logits.requires_grad_(True)
    probs = torch.softmax(logits, dim=-1)
    cfg = LossConfig(sem_scal_weight=1.0)
    for name, val in [
        ("geo_scal", geo_scal_loss(probs, target, valid)),
        ("sem_scal", sem_scal_loss(probs, target, valid)),
        ("focal", focal_loss(probs, target, valid)),
        ("lovasz", lovasz_softmax(probs, target, valid)),
        ("ssc", ssc_loss(probs, target, valid, cfg)["total"]),
    ]:
        assert torch.isfinite(val), (case, pred, name, val)
        (grad,) = torch.autograd.grad(val, logits, retain_graph=True)
        assert torch.isfinite(grad).all(), (case, pred, name)
    if case in ("all_ignored", "zero_valid"):
        assert geo_scal_loss(probs, target, valid).item() == 0.0
    if case == "all_empty":  # only the specificity term is defined
        q = 1 - probs[:, 0].detach().double()
        torch.testing.assert_close(
            geo_scal_loss(probs, target, valid), (-torch.log((1 - q).mean())).float()
        )


def test_geo_scal_all_empty_reference_matches():
    probs, _, _ = _random_case(30, 9, ignore_frac=0.0)
    target = torch.zeros(30, dtype=torch.long)
    valid = torch.ones(30, dtype=torch.bool)
    ref = _geo_scal_ref(probs, target, valid)
    torch.testing.assert_close(
        geo_scal_loss(probs, target, valid), torch.tensor(ref, dtype=torch.float32)
    )


# ----------------------------------------------------------------------------- gradients


def test_gradients_flow_and_match_finite_differences():
    probs, target, valid = _random_case(12, 2, n_cls=4)
    # float64 in, float32 inside: check backprop numerically with a loose tolerance.
    for fn in (focal_loss, geo_scal_loss, sem_scal_loss, lovasz_softmax):
        x = probs.clone().requires_grad_(True)
        loss = fn(x, target, valid)
        (grad,) = torch.autograd.grad(loss, x)
        keep = valid & (target != IGNORE_INDEX)
        assert grad[keep].abs().sum() > 0, fn.__name__
        assert (grad[~keep] == 0).all(), fn.__name__  # masked voxels get no gradient
        h = 1e-3
        for v, c in [(int(keep.nonzero()[0]), 1), (int(keep.nonzero()[-1]), 0)]:
            xp, xm = probs.clone(), probs.clone()
            xp[v, c] += h
            xm[v, c] -= h
            fd = (fn(xp, target, valid) - fn(xm, target, valid)) / (2 * h)
            # central difference on float32 losses: absolute 2e-3.
            torch.testing.assert_close(grad[v, c].float(), fd.float(), rtol=2e-2, atol=2e-3)


def test_ssc_loss_backward_reaches_logits():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 5, 3, C, generator=g, requires_grad=True)
    target = torch.randint(0, C, (4, 5, 3), generator=g)
    out = ssc_loss(torch.softmax(logits, -1), target, None, LossConfig(sem_scal_weight=1.0))
    out["total"].backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


# ----------------------------------------------------------------------------- combination


def test_ssc_loss_terms_weights_and_fov():
    probs, target, valid = _random_case(200, 6, dtype=torch.float32)
    cw = inverse_log_frequency_weights([1e6 / (k + 1) for k in range(C)])
    cfg = LossConfig(class_weights=cw, sem_scal_weight=0.5)
    out = ssc_loss(probs, target, valid, cfg)
    all_vox = torch.ones_like(valid)
    focal_fov = focal_loss(probs, target, valid, 2.0, 1.0, cw)
    torch.testing.assert_close(out["focal"], 100.0 * focal_fov)
    torch.testing.assert_close(out["lovasz"], 2.0 * lovasz_softmax(probs, target, all_vox))
    torch.testing.assert_close(out["geo_scal"], geo_scal_loss(probs, target, valid))
    torch.testing.assert_close(out["sem_scal"], 0.5 * sem_scal_loss(probs, target, valid))
    torch.testing.assert_close(
        out["total"], out["focal"] + out["lovasz"] + out["geo_scal"] + out["sem_scal"]
    )
    # Lovasz ignores the fov mask; without restrict_to_fov nothing does.
    out_all = ssc_loss(probs, target, valid, LossConfig(class_weights=cw, restrict_to_fov=False))
    torch.testing.assert_close(out_all["lovasz"], out["lovasz"])
    focal_all = focal_loss(probs, target, all_vox, 2.0, 1.0, cw)
    torch.testing.assert_close(out_all["focal"], 100.0 * focal_all)
    assert not torch.allclose(out_all["focal"], out["focal"])
    # default: sem_scal off
    assert float(ssc_loss(probs, target, valid, LossConfig())["sem_scal"]) == 0.0


@pytest.mark.parametrize("shape", [(6, 5, 4), (2, 6, 5, 4)])
def test_ssc_loss_accepts_grid_and_batch_shapes(shape):
    g = torch.Generator().manual_seed(1)
    probs = torch.softmax(torch.randn(*shape, C, generator=g), -1)
    target = torch.randint(0, C, shape, generator=g)
    valid = torch.rand(shape, generator=g) < 0.7
    cfg = LossConfig()
    out = ssc_loss(probs, target, valid, cfg)
    flat = ssc_loss(probs.reshape(-1, C), target.reshape(-1), valid.reshape(-1), cfg)
    for k in ("focal", "lovasz", "geo_scal", "sem_scal", "total"):
        assert out[k].shape == () and torch.isfinite(out[k])
        torch.testing.assert_close(out[k], flat[k])


def test_ssc_loss_rejects_bad_inputs():
    probs = torch.softmax(torch.randn(4, 5, C), -1)
    target = torch.zeros(4, 5, dtype=torch.long)
    with pytest.raises(ValueError, match="target"):
        ssc_loss(probs, target[:, :4], None, LossConfig())
    with pytest.raises(ValueError, match="valid"):
        ssc_loss(probs, target, torch.ones(4, 4, dtype=torch.bool), LossConfig())
    bad = target.clone()
    bad[0, 0] = 12
    with pytest.raises(ValueError, match="target.*12"):
        ssc_loss(probs, bad, None, LossConfig())
    with pytest.raises(ValueError, match="class_weights"):
        ssc_loss(probs, target, None, LossConfig(class_weights=(1.0,) * 3))
    with pytest.raises(ValueError, match="valid.*bool"):
        focal_loss(probs[0], target[0], torch.ones(5, dtype=torch.long))
    with pytest.raises(ValueError, match="focal_gamma"):
        LossConfig(focal_gamma=-1.0)
    with pytest.raises(ValueError, match="supervised_stages"):
        LossConfig(supervised_stages=())
    with pytest.raises(ValueError, match="counts"):
        inverse_log_frequency_weights([10.0, 1.0])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_multi_stage_weights(n):
    w = multi_stage_weights(n)
    assert len(w) == n
    assert math.isclose(sum(w), 1.0, rel_tol=1e-12)
    assert all(b > a for a, b in zip(w, w[1:]))
    assert all(math.isclose(b / a, 2.0) for a, b in zip(w, w[1:]))


def test_multi_stage_weights_rejects_bad_n():
    for n in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n"):
            multi_stage_weights(n)


def test_multi_stage_loss_uses_only_configured_stages():
    g = torch.Generator().manual_seed(3)
    shape = (5, 4, 3)
    target = torch.randint(0, C, shape, generator=g)
    valid = torch.rand(shape, generator=g) < 0.8
    mk = lambda: torch.softmax(torch.randn(*shape, C, generator=g), -1)  # noqa: E731
    nan = torch.full((*shape, C), float("nan"))  # an unsupervised stage must never be read
    stages = {"gse0": nan, "gse1": mk(), "gse2": mk(), "dte": mk()}
    cfg = LossConfig(supervised_stages=("gse1", "dte"))
    out = multi_stage_loss(stages, target, valid, cfg)
    l1 = ssc_loss(stages["gse1"], target, valid, cfg)["total"]
    l2 = ssc_loss(stages["dte"], target, valid, cfg)["total"]
    torch.testing.assert_close(out["total"], l1 / 3 + 2 * l2 / 3)
    torch.testing.assert_close(out["stage/gse1"], l1)
    torch.testing.assert_close(out["stage/dte"], l2)
    assert "stage/gse0" not in out and "stage/gse2" not in out
    # weights follow the model's order, whatever the config's order
    out_rev = multi_stage_loss(stages, target, valid, LossConfig(supervised_stages=("dte", "gse1")))
    torch.testing.assert_close(out_rev["total"], out["total"])
    # three stages: 1/7, 2/7, 4/7
    cfg3 = LossConfig(supervised_stages=("gse1", "gse2", "dte"))
    out3 = multi_stage_loss(stages, target, valid, cfg3)
    l_mid = ssc_loss(stages["gse2"], target, valid, cfg)["total"]
    torch.testing.assert_close(out3["total"], (l1 + 2 * l_mid + 4 * l2) / 7)
    # module wrapper
    torch.testing.assert_close(SSCLoss(cfg)(stages, target, valid)["total"], out["total"])


def test_multi_stage_loss_missing_stage_is_named():
    probs = torch.softmax(torch.randn(3, 3, C), -1)
    target = torch.zeros(3, 3, dtype=torch.long)
    with pytest.raises(ValueError, match="dte"):
        multi_stage_loss({"gse2": probs}, target, None, LossConfig())


def test_inverse_log_frequency_weights():
    w = inverse_log_frequency_weights([math.e**2, math.e**4])
    assert w == pytest.approx((0.5, 0.25))


def test_loss_defaults_are_the_papers():
    """lambda1 = 100 on the focal term as the paper writes it (no alpha hiding a factor 0.25),
    lambda2 = 2, geo-scal 1, no sem-scal, Table 3's stages 1 and 2 (the second GSE output and
    the DTE), no class weights."""
    cfg = LossConfig()
    assert (cfg.focal_weight, cfg.focal_alpha, cfg.lovasz_weight, cfg.geo_scal_weight, cfg.sem_scal_weight) == (100.0, 1.0, 2.0, 1.0, 0.0)
    assert cfg.supervised_stages == ("gse2", "dte") and cfg.class_weights is None
    # the effective focal scale is 100: ssc_loss's focal term is 100 x the plain focal loss
    g = torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(50, C, generator=g), -1)
    target = torch.randint(0, C, (50,), generator=g)
    valid = torch.ones(50, dtype=torch.bool)
    plain = focal_loss(probs, target, valid, gamma=2.0, alpha=1.0)
    torch.testing.assert_close(ssc_loss(probs, target, valid, cfg)["focal"], 100.0 * plain)
