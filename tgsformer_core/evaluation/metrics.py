"""Semantic scene completion metrics: geometry IoU, per-class IoU and mIoU over a whole split.

Counts are a ``[C, C] int64`` confusion matrix (rows: ground truth, columns: prediction)
accumulated over every voxel of every update, never averages of per-frame scores, so they can be
summed across processes (:meth:`SSCMetrics.all_reduce_`) before :meth:`SSCMetrics.compute`.

- Voxels whose target is ``ignore_index`` (255) or outside the optional mask are not counted.
- Geometry ("completion") IoU compares ``pred > 0`` with ``target > 0``.
- ``IoU_c = TP_c / (TP_c + FP_c + FN_c)``; mIoU averages classes ``1 .. C-1``.
- A class with ``TP + FP + FN == 0`` over the split is "absent". With
  ``absent_class_iou="zero"`` (default) it scores 0 and counts in the mean over all 11 classes,
  which is what MonoScene / ISO / EmbodiedOcc report (their ``tp / (tp + fp + fn + 1e-5)``
  gives 0; we compute the other ratios exactly, without the epsilon). With ``"nan"`` its IoU is
  NaN and it is left out of the mean. ``compute()["absent_classes"]`` lists them either way.

Protocols (see prior_art_facts.md): local "all" scores every non-255 voxel of the box; local
"fov" passes ``mask=fov_mask(...)``; global passes the observed-at-least-once mask.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from tgsformer_core.classes import CLASS_NAMES, IGNORE_INDEX, N_CLASSES
from tgsformer_core.errors import InputError
from tgsformer_core.geometry.camera import check_image_hw, in_frustum
from tgsformer_core.geometry.grid import VoxelGrid

AbsentClassIoU = Literal["zero", "nan"]


def _ratio(num: int, den: int) -> float:
    return num / den if den > 0 else math.nan


class SSCMetrics:
    """Accumulates SSC counts over a split.

    Args:
        n_classes: labels including empty (12 for Occ-ScanNet); class 0 is empty.
        ignore_index: target label that is never scored (255).
        absent_class_iou: IoU of a class absent from both prediction and target over the split:
            ``"zero"`` (prior art: MonoScene / ISO) or ``"nan"`` (excluded from the mean).
        class_names: names of labels ``0 .. n_classes-1`` (default: the Occ-ScanNet names).
    """

    def __init__(
        self,
        n_classes: int = N_CLASSES,
        ignore_index: int = IGNORE_INDEX,
        absent_class_iou: AbsentClassIoU = "zero",
        class_names: tuple[str, ...] | None = None,
    ) -> None:
        if not isinstance(n_classes, int) or n_classes < 2:
            raise InputError(f"n_classes: expected an int >= 2, got {n_classes!r}")
        if not isinstance(ignore_index, int) or 0 <= ignore_index < n_classes:
            raise InputError(f"ignore_index: expected an int outside 0..{n_classes - 1}, got {ignore_index!r}")
        if absent_class_iou not in ("zero", "nan"):
            raise InputError(f"absent_class_iou: expected 'zero' or 'nan', got {absent_class_iou!r}")
        if class_names is None:
            class_names = CLASS_NAMES if n_classes == N_CLASSES else tuple(f"class_{i}" for i in range(n_classes))
        if len(class_names) != n_classes:
            raise InputError(f"class_names: expected {n_classes} names, got {len(class_names)}")
        self.n_classes = n_classes
        self.ignore_index = ignore_index
        self.absent_class_iou = absent_class_iou
        self.class_names = tuple(class_names)
        self.reset()

    def reset(self) -> None:
        """Zero every count."""
        self._cm = torch.zeros(self.n_classes, self.n_classes, dtype=torch.int64)

    def update(
        self,
        pred: Tensor,  # [...] int labels in 0..C-1 (argmax of the class probabilities)
        target: Tensor,  # [...] int labels in 0..C-1 or ignore_index, same shape
        mask: Tensor | None = None,  # [...] bool, True where scored, same shape
    ) -> None:
        """Add the voxels of one or more frames / scenes (any shape, e.g. ``[B, X, Y, Z]``)."""
        for name, t in (("pred", pred), ("target", target)):
            if not isinstance(t, Tensor):
                raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
            if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
                raise InputError(f"{name}: expected integer labels, got {t.dtype}")
        if pred.shape != target.shape:
            raise InputError(f"pred: expected the shape of target {list(target.shape)}, got {list(pred.shape)}")
        if pred.device != target.device:
            raise InputError(f"pred: on {pred.device}, target on {target.device}")
        valid = target != self.ignore_index
        if mask is not None:
            if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
                raise InputError(f"mask: expected a bool tensor, got {getattr(mask, 'dtype', type(mask).__name__)}")
            if mask.shape != target.shape:
                raise InputError(f"mask: expected the shape of target {list(target.shape)}, got {list(mask.shape)}")
            valid = valid & mask.to(valid.device)
        t = target[valid].to(torch.int64)
        p = pred[valid].to(torch.int64)
        if t.numel() == 0:
            return
        C = self.n_classes
        for name, v in (("target", t), ("pred", p)):
            lo, hi = int(v.min()), int(v.max())
            if lo < 0 or hi >= C:
                extra = f" or {self.ignore_index}" if name == "target" else ""
                raise InputError(f"{name}: expected labels in 0..{C - 1}{extra}, got values in [{lo}, {hi}]")
        self._cm += torch.bincount(t * C + p, minlength=C * C).reshape(C, C).cpu()

    # -- counts and distribution -----------------------------------------------------------------
    def counts_tensor(self) -> Tensor:
        """``[C, C] int64`` confusion matrix (rows: target, columns: prediction), a copy."""
        return self._cm.clone()

    def load_counts(self, counts: Tensor) -> None:  # counts: [C, C] integer
        """Replace the counts (e.g. by an all-reduced :meth:`counts_tensor`)."""
        C = self.n_classes
        if not isinstance(counts, Tensor) or counts.shape != (C, C):
            raise InputError(f"counts: expected a [{C}, {C}] tensor, got {getattr(counts, 'shape', type(counts).__name__)}")
        if counts.is_floating_point() or counts.dtype == torch.bool:
            raise InputError(f"counts: expected integer counts, got {counts.dtype}")
        if counts.numel() and int(counts.min()) < 0:
            raise InputError(f"counts: expected counts >= 0, got min {int(counts.min())}")
        self._cm = counts.detach().to("cpu", torch.int64).clone()

    def merge(self, other: SSCMetrics) -> SSCMetrics:
        """Add another accumulator's counts to this one (in place); returns self."""
        if not isinstance(other, SSCMetrics) or other.n_classes != self.n_classes or other.ignore_index != self.ignore_index:
            raise InputError(f"other: expected SSCMetrics with n_classes={self.n_classes}, ignore_index={self.ignore_index}")
        self._cm += other._cm
        return self

    def all_reduce_(self) -> SSCMetrics:
        """Sum the counts over every process of ``torch.distributed`` (no-op when not initialised).

        Every rank must call it (a collective); afterwards every rank holds the split's totals.
        """
        import torch.distributed as dist

        if not (dist.is_available() and dist.is_initialized()):
            return self
        t = self._cm.clone()
        if dist.get_backend() == "nccl":
            t = t.to(torch.device("cuda", torch.cuda.current_device()))
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        self._cm = t.cpu()
        return self

    # -- scores ------------------------------------------------------------------------------
    def compute(self) -> dict:
        """Scores (fractions in [0, 1], NaN where undefined) and the counts behind them.

        Returns a dict with ``iou``, ``precision``, ``recall`` (geometry: occupied vs empty),
        ``miou``, ``per_class`` (name -> IoU for classes ``1 .. C-1``), ``absent_classes``
        (names), and ``counts`` (``tp``, ``fp``, ``fn`` lists over all ``C`` labels,
        ``geo_tp``, ``geo_fp``, ``geo_fn``, ``n_voxels``, Python ints, and ``confusion``: the
        ``[C][C]`` matrix, rows the target label, columns the predicted one).
        """
        cm = self._cm
        tp = cm.diag()
        fp = cm.sum(0) - tp
        fn = cm.sum(1) - tp
        geo_tp = int(cm[1:, 1:].sum())
        geo_fp = int(cm[0, 1:].sum())
        geo_fn = int(cm[1:, 0].sum())
        per_class: dict[str, float] = {}
        absent: list[str] = []
        for c in range(1, self.n_classes):
            den = int(tp[c] + fp[c] + fn[c])
            if den == 0:
                absent.append(self.class_names[c])
                per_class[self.class_names[c]] = 0.0 if self.absent_class_iou == "zero" else math.nan
            else:
                per_class[self.class_names[c]] = int(tp[c]) / den
        vals = [v for v in per_class.values() if not math.isnan(v)]
        miou = sum(vals) / len(vals) if vals else math.nan
        return {
            "iou": _ratio(geo_tp, geo_tp + geo_fp + geo_fn),
            "precision": _ratio(geo_tp, geo_tp + geo_fp),
            "recall": _ratio(geo_tp, geo_tp + geo_fn),
            "miou": miou,
            "per_class": per_class,
            "absent_classes": absent,
            "counts": {
                "tp": tp.tolist(),
                "fp": fp.tolist(),
                "fn": fn.tolist(),
                "geo_tp": geo_tp,
                "geo_fp": geo_fp,
                "geo_fn": geo_fn,
                "n_voxels": int(cm.sum()),
                "confusion": cm.tolist(),
            },
        }


def format_table(results: dict, title: str = "") -> str:
    """The paper's table row (IoU, per-class IoUs, mIoU) in percent, 2 decimals, as Markdown.

    ``results`` is :meth:`SSCMetrics.compute`'s dict; print the returned string. NaN shows ``-``.
    """
    for k in ("iou", "miou", "per_class"):
        if k not in results:
            raise InputError(f"results: expected SSCMetrics.compute() output with key {k!r}, got keys {sorted(results)}")
    pct = lambda v: "-" if v is None or math.isnan(v) else f"{100.0 * v:.2f}"  # noqa: E731
    names = list(results["per_class"])
    head = ["Method", "IoU", *names, "mIoU"]
    row = [title or "-", pct(results["iou"]), *(pct(results["per_class"][n]) for n in names), pct(results["miou"])]
    widths = [max(len(a), len(b)) for a, b in zip(head, row)]
    line = lambda cells: "| " + " | ".join(c.rjust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    lines = ([f"**{title}**", ""] if title else []) + [line(head), "|" + "|".join("-" * (w + 1) + ":" for w in widths) + "|", line(row)]
    return "\n".join(lines)


def fov_mask(
    grid: VoxelGrid,
    K: Tensor,  # [3, 3] pinhole intrinsics (pixels)
    T_world_cam: Tensor,  # [4, 4] camera optical frame -> world (the grid lives in world)
    image_hw: tuple[int, int],
) -> Tensor:
    """``[X, Y, Z] bool``: voxel centre projects to ``0 <= u < W``, ``0 <= v < H`` with ``z > 0``.

    The local "fov" protocol (MonoScene / ISO style); computed in float64 on ``K``'s device.
    """
    if not isinstance(grid, VoxelGrid):
        raise TypeError(f"grid: expected a VoxelGrid, got {type(grid).__name__}")
    if not isinstance(K, Tensor) or K.shape != (3, 3):
        raise InputError(f"K: expected a [3, 3] tensor, got {getattr(K, 'shape', type(K).__name__)}")
    if not isinstance(T_world_cam, Tensor) or T_world_cam.shape != (4, 4):
        raise InputError(f"T_world_cam: expected a [4, 4] tensor, got {getattr(T_world_cam, 'shape', type(T_world_cam).__name__)}")
    H, W = check_image_hw(image_hw)

    Kd = K.detach().double()
    Td = T_world_cam.detach().to(Kd.device, torch.float64)
    pts = grid.centers(device=Kd.device, dtype=torch.float64).reshape(-1, 3)
    # z > 0: the smallest positive near plane; no far plane
    inside = in_frustum(pts, Kd, Td, (H, W), near_m=torch.finfo(torch.float64).tiny, far_m=float("inf"))
    return inside.reshape(grid.dims)
