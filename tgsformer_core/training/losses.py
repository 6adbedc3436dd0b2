"""SSC training losses (TGSFormer section 3.4, "Training Objective").

``L_ssc = lambda1 * L_focal + lambda2 * L_lovasz + L_geo_scal (+ optional L_sem_scal)`` applied
to the supervised stage outputs and combined with stage weights ``w_j = 2^j / (2^n - 1)``,
``j = 0..n-1`` (earliest stage first, so the weights sum to 1 and later stages weigh more).

Every loss here takes voxel *probabilities*, not logits: the decoupled splatting already yields
``probs[..., 0] = 1 - alpha`` (empty) and ``probs[..., k] = alpha * e_k`` for the occupied
classes, rows summing to 1. Logs are taken of ``probs.clamp(eps, 1)`` (``LossConfig.eps``); the
losses are evaluated in float32 whatever the input dtype.

Glossary: ``V`` voxels (flattened), ``C`` classes including empty (12 for Occ-ScanNet).
Masks: ``valid [V] bool`` selects the voxels a loss sees; label ``IGNORE_INDEX`` (255) is
always removed from it. A loss over zero selected voxels is an exact 0 that is still connected
to ``probs`` (so ``backward`` works and gives zero gradients).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from tgsformer_core.classes import EMPTY, IGNORE_INDEX
from tgsformer_core.errors import InputError

LOSS_TERMS: tuple[str, ...] = ("focal", "lovasz", "geo_scal", "sem_scal")
"""Keys of the weighted terms returned by :func:`ssc_loss` (plus ``"total"``)."""


@dataclass(frozen=True)
class LossConfig:
    """Weights and options of the SSC objective (one config for the whole loss)."""

    focal_weight: float = 100.0
    """lambda1: weight of the focal term (paper, supplementary "Stage 1": lambda1 = 100)."""
    focal_gamma: float = 2.0
    """Focusing exponent: a voxel's cross-entropy is scaled by ``(1 - p_t) ** gamma`` (Lin et al.
    2017 default; the paper does not state it, the prior art uses 2-2.5)."""
    focal_alpha: float = 1.0
    """Focal balancing factor, one scalar multiplying every voxel's term,
    ``-alpha * w_t * (1 - p_t)^gamma * log p_t``. The paper writes ``lambda1 * L_focal`` with
    lambda1 = 100 and no alpha, so the default is 1 (effective focal scale 100, the paper's).
    Per-class balancing is the job of ``class_weights`` (the binary ``alpha`` / ``1 - alpha``
    split has no multi-class meaning); 0.25 reproduces the prior art's code, where the
    effective scale is ``100 * 0.25 = 25``."""
    lovasz_weight: float = 2.0
    """lambda2: weight of the Lovasz-softmax term (paper, supplementary: lambda2 = 2)."""
    geo_scal_weight: float = 1.0
    """Weight of MonoScene's geometric scene-class-affinity term (paper eq. for L_ssc: 1, no
    lambda)."""
    sem_scal_weight: float = 0.0
    """Weight of MonoScene's semantic scene-class-affinity term (paper: not in L_ssc, so 0)."""
    class_weights: tuple[float, ...] | None = None
    """Per-class focal weights ``w_c`` (length ``C``, >= 0), e.g. from
    :func:`inverse_log_frequency_weights`; ``None`` weighs all classes 1. The focal term is the
    weighted mean ``sum(w_t * l) / sum(w_t)`` over the selected voxels."""
    eps: float = 1e-6
    """Probabilities are clamped to ``[eps, 1]`` before logs; ratios in the scal terms too."""
    supervised_stages: tuple[str, ...] = ("gse2", "dte")
    """Names of the model stage outputs to supervise. The paper's Table 3 numbers the stages
    0, 1 (the outputs of its two GSE blocks) and 2 (the DTE) and supervises stages 1 and 2 (best
    embodied result); the model names its GSE outputs from 1 (``'gse1'`` = paper stage 0), so
    paper stage 1 is ``'gse2'``, the last GSE output of a two-block model. Stage weights follow
    the model's order (earliest first), not this order."""
    restrict_to_fov: bool = True
    """If true, focal / geo-scal / sem-scal only see voxels with ``valid`` (the camera-frustum
    mask) true; Lovasz always sees every non-ignored voxel (prior-art protocol). If false, every
    non-ignored voxel is used by all terms and ``valid`` is unused."""

    def __post_init__(self) -> None:
        for name in ("focal_weight", "lovasz_weight", "geo_scal_weight", "sem_scal_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name}: expected a finite value >= 0, got {v}")
        if not (math.isfinite(self.focal_gamma) and self.focal_gamma >= 0):
            raise InputError(f"focal_gamma: expected a finite value >= 0, got {self.focal_gamma}")
        if not (math.isfinite(self.focal_alpha) and self.focal_alpha > 0):
            raise InputError(f"focal_alpha: expected a finite value > 0, got {self.focal_alpha}")
        if not 0 < self.eps < 0.5:
            raise InputError(f"eps: expected 0 < eps < 0.5, got {self.eps}")
        if self.class_weights is not None:
            cw = tuple(float(w) for w in self.class_weights)
            if not all(math.isfinite(w) and w >= 0 for w in cw) or sum(cw) <= 0:
                raise InputError(f"class_weights: expected finite values >= 0 with a positive sum, got {cw}")
            object.__setattr__(self, "class_weights", cw)
        stages = tuple(self.supervised_stages)
        if len(stages) == 0:
            raise InputError("supervised_stages: expected at least one stage name, got ()")
        if len(set(stages)) != len(stages):
            raise InputError(f"supervised_stages: expected unique names, got {stages}")
        object.__setattr__(self, "supervised_stages", stages)


def inverse_log_frequency_weights(counts: Sequence[float]) -> tuple[float, ...]:
    """Class weights ``1 / ln(count)`` from per-class voxel counts (MonoScene / SplatSSC style).

    Args:
        counts: length-``C`` voxel counts per class over the training set, each > 1.
    """
    cs = [float(c) for c in counts]
    if len(cs) == 0 or not all(math.isfinite(c) and c > 1 for c in cs):
        raise InputError(f"counts: expected a non-empty sequence of finite counts > 1, got {cs}")
    return tuple(1.0 / math.log(c) for c in cs)


# ----------------------------------------------------------------------------- validation


def _check_flat(probs: Tensor, target: Tensor, valid: Tensor) -> None:
    if probs.dim() != 2:
        raise InputError(f"probs: expected [V, C], got {list(probs.shape)}")
    if not probs.is_floating_point():
        raise InputError(f"probs: expected a floating dtype, got {probs.dtype}")
    V = probs.shape[0]
    if target.shape != (V,):
        raise InputError(f"target: expected [{V}], got {list(target.shape)}")
    if target.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8):
        raise InputError(f"target: expected an integer dtype, got {target.dtype}")
    if valid.shape != (V,):
        raise InputError(f"valid: expected [{V}], got {list(valid.shape)}")
    if valid.dtype != torch.bool:
        raise InputError(f"valid: expected dtype torch.bool, got {valid.dtype}")


def _select(probs: Tensor, target: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Float32 probs ``[M, C]`` and int64 labels ``[M]`` of the valid, non-ignored voxels."""
    C = probs.shape[1]
    keep = valid & (target != IGNORE_INDEX)
    t = target[keep].long()
    if t.numel() > 0 and bool(((t < 0) | (t >= C)).any()):
        bad = t[(t < 0) | (t >= C)].unique()[:8].tolist()
        raise InputError(f"target: expected labels in 0..{C - 1} or {IGNORE_INDEX}, got {bad}")
    return probs[keep].float(), t


def _zero(probs: Tensor) -> Tensor:
    """An exact float32 zero that keeps ``probs`` in the autograd graph."""
    return probs.float().sum() * 0.0


# ----------------------------------------------------------------------------- loss terms


def focal_loss(
    probs: Tensor,  # [V, C] probabilities, rows sum to 1
    target: Tensor,  # [V] int labels, 255 = ignore
    valid: Tensor,  # [V] bool
    gamma: float = 2.0,
    alpha: float = 0.25,
    class_weights: Tensor | Sequence[float] | None = None,  # [C]
    eps: float = 1e-6,
) -> Tensor:
    """Multi-class focal loss on probabilities (Lin et al. 2017), weighted mean over voxels.

    ``l_v = -alpha * w_t * (1 - p_t)^gamma * log(clamp(p_t, eps, 1))`` with ``p_t`` the
    probability of the target class and ``w_t = class_weights[t]`` (1 if ``None``); the result is
    ``sum_v l_v / sum_v w_t`` over the selected voxels (PyTorch's weighted-mean convention), or 0.
    """
    _check_flat(probs, target, valid)
    C = probs.shape[1]
    p, t = _select(probs, target, valid)
    if t.numel() == 0:
        return _zero(probs)
    pt = p.gather(1, t[:, None])[:, 0]
    logpt = torch.log(pt.clamp(eps, 1.0))
    mod = (1.0 - pt).clamp_min(0.0).pow(gamma)
    if class_weights is None:
        w = torch.ones_like(pt)
    else:
        cw = torch.as_tensor(class_weights, dtype=torch.float32, device=p.device)
        if cw.shape != (C,):
            raise InputError(f"class_weights: expected [{C}], got {list(cw.shape)}")
        w = cw[t]
    den = w.sum()
    if float(den) <= 0:
        return _zero(probs)
    return -(alpha * w * mod * logpt).sum() / den


def lovasz_softmax(
    probs: Tensor,  # [V, C] probabilities
    target: Tensor,  # [V] int labels, 255 = ignore
    valid: Tensor,  # [V] bool
) -> Tensor:
    """Lovasz-softmax loss (Berman et al. 2018), mean over classes present in the target.

    For class ``c``: errors ``m_v = |[t_v = c] - p_vc|`` sorted in decreasing order ``pi``; the
    loss is the Lovasz extension of the Jaccard loss, ``sum_i m_pi(i) * (D(P_i) - D(P_{i-1}))``
    with ``P_i`` the ``i`` largest errors and ``D(S) = 1 - |G \\ S| / |G u S|`` (``G`` the
    class's voxels). Classes absent from the (selected) target are skipped ("present" rule);
    no present class gives 0.
    """
    _check_flat(probs, target, valid)
    C = probs.shape[1]
    p, t = _select(probs, target, valid)
    if t.numel() == 0:
        return _zero(probs)
    fg = torch.nn.functional.one_hot(t, C).to(p.dtype)  # [M, C]
    errors = (fg - p).abs()
    errors_sorted, perm = torch.sort(errors, dim=0, descending=True)
    fg_sorted = fg.gather(0, perm)
    # Jaccard loss of each prefix set, then its increments (the extension's gradient).
    gts = fg_sorted.sum(0, keepdim=True)  # [1, C]
    inter = gts - fg_sorted.cumsum(0)  # |G \ P_i|
    union = gts + (1.0 - fg_sorted).cumsum(0)  # |G u P_i| >= 1 always
    jac = 1.0 - inter / union
    grad = torch.cat([jac[:1], jac[1:] - jac[:-1]], dim=0)
    per_class = (errors_sorted * grad).sum(0)  # [C]
    present = fg.sum(0) > 0
    return per_class[present].mean()


def _neg_log_ratio(num: Tensor, den: Tensor, active: Tensor, eps: float) -> Tensor:
    """``-log(clamp(num / den, eps, 1))`` where ``active``, else 0; finite values and grads."""
    ratio = (num / den.clamp_min(eps)).clamp(eps, 1.0)
    return torch.where(active, -torch.log(ratio), torch.zeros_like(ratio))


def geo_scal_loss(
    probs: Tensor,  # [V, C] probabilities, column 0 = empty
    target: Tensor,  # [V] int labels, 255 = ignore
    valid: Tensor,  # [V] bool
    eps: float = 1e-6,
) -> Tensor:
    """MonoScene geometric scene-class affinity on occupied (``t != 0``) vs empty.

    With ``q = 1 - p_empty`` and ``y = [t != 0]``: precision ``sum(q y) / sum(q)``, recall
    ``sum(q y) / sum(y)``, specificity ``sum((1 - q)(1 - y)) / sum(1 - y)``; the loss is the sum
    of their BCEs against 1 (``-log``). Guards: precision and recall only count when the target
    has occupied voxels (and precision when ``sum(q) > eps``), specificity only when it has
    empty voxels, so all-empty / all-occupied / all-ignored targets stay finite.
    """
    _check_flat(probs, target, valid)
    p, t = _select(probs, target, valid)
    if t.numel() == 0:
        return _zero(probs)
    q = 1.0 - p[:, EMPTY]
    y = (t != EMPTY).to(p.dtype)
    tp = (q * y).sum()
    n_pos, q_sum, n_neg = y.sum(), q.sum(), (1.0 - y).sum()
    has_pos = n_pos > 0
    prec = _neg_log_ratio(tp, q_sum, has_pos & (q_sum > eps), eps)
    rec = _neg_log_ratio(tp, n_pos, has_pos, eps)
    spec = _neg_log_ratio(((1.0 - q) * (1.0 - y)).sum(), n_neg, n_neg > 0, eps)
    return prec + rec + spec


def sem_scal_loss(
    probs: Tensor,  # [V, C] probabilities
    target: Tensor,  # [V] int labels, 255 = ignore
    valid: Tensor,  # [V] bool
    eps: float = 1e-6,
) -> Tensor:
    """MonoScene semantic scene-class affinity: per class, precision/recall/specificity BCEs.

    For every class ``c`` present in the selected target (empty included, as in MonoScene):
    ``-log`` of precision ``sum(p_c y_c) / sum(p_c)`` (if ``sum(p_c) > eps``), recall
    ``sum(p_c y_c) / sum(y_c)`` and specificity ``sum((1 - p_c)(1 - y_c)) / sum(1 - y_c)`` (if
    some voxel is not ``c``); mean over present classes, 0 if none.
    """
    _check_flat(probs, target, valid)
    C = probs.shape[1]
    p, t = _select(probs, target, valid)
    if t.numel() == 0:
        return _zero(probs)
    y = torch.nn.functional.one_hot(t, C).to(p.dtype)  # [M, C]
    tp = (p * y).sum(0)
    p_sum, n_pos = p.sum(0), y.sum(0)
    n_neg = (1.0 - y).sum(0)
    present = n_pos > 0
    prec = _neg_log_ratio(tp, p_sum, present & (p_sum > eps), eps)
    rec = _neg_log_ratio(tp, n_pos, present, eps)
    spec = _neg_log_ratio(((1.0 - p) * (1.0 - y)).sum(0), n_neg, present & (n_neg > 0), eps)
    per_class = prec + rec + spec  # [C], 0 for absent classes
    return per_class.sum() / present.sum().clamp_min(1).to(p.dtype)


# ----------------------------------------------------------------------------- combination


def ssc_loss(
    probs: Tensor,  # [..., C] probabilities, e.g. [X, Y, Z, C] or [B, X, Y, Z, C]
    target: Tensor,  # [...] int labels, 255 = ignore
    valid: Tensor | None,  # [...] bool camera-frustum (fov) mask, None = all voxels
    cfg: LossConfig,
) -> dict[str, Tensor]:
    """``L_ssc`` of one stage output: the weighted terms and their sum.

    Leading dimensions are flattened together, so a batch is one pooled set of voxels (as in
    MonoScene; Lovasz and the scal terms are not averaged per sample). Terms with weight 0 are
    not evaluated and return an exact 0.

    Returns:
        ``{"focal", "lovasz", "geo_scal", "sem_scal", "total"}`` float32 scalars; each term is
        already multiplied by its weight.
    """
    if probs.dim() < 2:
        raise InputError(f"probs: expected [..., C], got {list(probs.shape)}")
    lead = probs.shape[:-1]
    if target.shape != lead:
        raise InputError(f"target: expected {list(lead)}, got {list(target.shape)}")
    if valid is None:
        valid = torch.ones(lead, dtype=torch.bool, device=probs.device)
    if valid.shape != lead:
        raise InputError(f"valid: expected {list(lead)}, got {list(valid.shape)}")
    C = probs.shape[-1]
    p = probs.reshape(-1, C)
    t = target.reshape(-1)
    all_vox = torch.ones_like(t, dtype=torch.bool)
    fov = valid.reshape(-1) if cfg.restrict_to_fov else all_vox
    zero = _zero(p)
    out: dict[str, Tensor] = {}
    out["focal"] = cfg.focal_weight * focal_loss(p, t, fov, cfg.focal_gamma, cfg.focal_alpha, cfg.class_weights, cfg.eps) if cfg.focal_weight > 0 else zero
    out["lovasz"] = cfg.lovasz_weight * lovasz_softmax(p, t, all_vox) if cfg.lovasz_weight > 0 else zero
    out["geo_scal"] = cfg.geo_scal_weight * geo_scal_loss(p, t, fov, cfg.eps) if cfg.geo_scal_weight > 0 else zero
    out["sem_scal"] = cfg.sem_scal_weight * sem_scal_loss(p, t, fov, cfg.eps) if cfg.sem_scal_weight > 0 else zero
    out["total"] = out["focal"] + out["lovasz"] + out["geo_scal"] + out["sem_scal"]
    return out


def multi_stage_weights(n: int) -> list[float]:
    """Stage weights ``w_j = 2^j / (2^n - 1)``, ``j = 0..n-1`` (earliest first; sum to 1)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"n: expected an int >= 1, got {n!r}")
    den = float(2**n - 1)
    return [2.0**j / den for j in range(n)]


def multi_stage_loss(
    stage_probs: Mapping[str, Tensor],  # name -> [..., C] probabilities, earliest stage first
    target: Tensor,  # [...] int labels, 255 = ignore
    valid: Tensor | None,  # [...] bool fov mask, None = all voxels
    cfg: LossConfig,
) -> dict[str, Tensor]:
    """``L_total = sum_j w_j L_ssc^j`` over the stages named in ``cfg.supervised_stages``.

    The supervised stages are taken in ``stage_probs`` order (the model's, earliest first) and
    weighted by :func:`multi_stage_weights` of their count; other stages are ignored.

    Returns:
        ``"total"``; ``"stage/<name>"`` (that stage's unweighted ``L_ssc``) and
        ``"stage/<name>/<term>"`` (its weighted terms, for logging) per supervised stage.
    """
    missing = [s for s in cfg.supervised_stages if s not in stage_probs]
    if missing:
        raise InputError(f"stage_probs: expected supervised stages {list(cfg.supervised_stages)}, missing {missing} (got {list(stage_probs)})")
    names = [s for s in stage_probs if s in cfg.supervised_stages]
    weights = multi_stage_weights(len(names))
    out: dict[str, Tensor] = {}
    total: Tensor | None = None
    for name, w in zip(names, weights):
        terms = ssc_loss(stage_probs[name], target, valid, cfg)
        out[f"stage/{name}"] = terms["total"]
        for k in LOSS_TERMS:
            out[f"stage/{name}/{k}"] = terms[k]
        total = w * terms["total"] if total is None else total + w * terms["total"]
    assert total is not None  # cfg guarantees at least one stage
    out["total"] = total
    return out


class SSCLoss(nn.Module):
    """Thin module around :func:`multi_stage_loss` holding a :class:`LossConfig`."""

    def __init__(self, cfg: LossConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg if cfg is not None else LossConfig()

    def forward(
        self,
        stage_probs: Mapping[str, Tensor],  # name -> [..., C], earliest stage first
        target: Tensor,  # [...] int labels
        valid: Tensor | None = None,  # [...] bool fov mask
    ) -> dict[str, Tensor]:
        return multi_stage_loss(stage_probs, target, valid, self.cfg)
