"""Semantic mIoU (our own accumulator) and text-referred mask IoU.

Intersections and unions are accumulated over the whole dataset (not averaged per image), as in the
authors' ``MeanIoU``. Two switches reproduce their behaviour:
- ``void_gt_counts_as_fp``: class 0 is zeroed in both one-hots but its pixels are kept, so predicting
  class k on a GT-unlabeled pixel adds to k's union (their behaviour); otherwise such pixels are ignored;
- ``float32_state``: their state tensors are float32 (``torch.zeros(num_classes)``), so counts above
  2^24 round; we keep int64 counts unless reproducing them.
"""

from __future__ import annotations

import numpy as np
import torch


def intersection_union(
    pred: torch.Tensor, gt: torch.Tensor, num_classes: int, void_gt_counts_as_fp: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-class intersection and union counts for classes 1..num_classes.

    Args:
        pred, gt: int64 semantic maps of the same shape (any number of dims), 0 = void.
        num_classes: K (20 for ScanNet-20); ids above K raise.
        void_gt_counts_as_fp: see the module docstring.
    Returns:
        (intersection [K], union [K]) int64.
    """
    if pred.shape != gt.shape:
        raise ValueError(f"semantic maps differ in shape: {tuple(pred.shape)} vs {tuple(gt.shape)}")
    p = pred.reshape(-1).to(torch.int64)
    g = gt.reshape(-1).to(torch.int64)
    if p.numel() and (int(p.min()) < 0 or int(p.max()) > num_classes or int(g.min()) < 0 or int(g.max()) > num_classes):
        raise ValueError(f"semantic ids must lie in 0..{num_classes}")
    if not void_gt_counts_as_fp:
        keep = g != 0
        p, g = p[keep], g[keep]
    n = num_classes + 1
    pred_count = torch.bincount(p, minlength=n)
    gt_count = torch.bincount(g, minlength=n)
    inter = torch.bincount(p[p == g], minlength=n)
    union = pred_count + gt_count - inter
    return inter[1:], union[1:]


def iou_per_class(inter: torch.Tensor, union: torch.Tensor) -> torch.Tensor:
    """IoU per class, 0 where the union is 0 (float32 division, as torchmetrics-style code)."""
    inter_f = inter.to(torch.float32)
    union_f = union.to(torch.float32)
    return torch.where(union_f > 0, inter_f / union_f.clamp_min(1), torch.zeros_like(union_f))


class MeanIoUAccumulator:
    """Dataset-level mIoU over classes 1..K.

    ``compute()`` returns per-class IoUs and the mean: over all K classes with absent ones as 0
    (``absent_as_zero``, the authors' np.mean) or over classes with a non-empty union.
    """

    def __init__(self, num_classes: int, void_gt_counts_as_fp: bool, float32_state: bool, absent_as_zero: bool):
        self.num_classes = num_classes
        self.void_gt_counts_as_fp = void_gt_counts_as_fp
        self.absent_as_zero = absent_as_zero
        dtype = torch.float32 if float32_state else torch.int64
        self.intersection = torch.zeros(num_classes, dtype=dtype)
        self.union = torch.zeros(num_classes, dtype=dtype)

    def update(self, pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Add one sample (all its views together). Returns that sample's (intersection, union)."""
        inter, union = intersection_union(pred, gt, self.num_classes, self.void_gt_counts_as_fp)
        self.intersection += inter.to(self.intersection.dtype)
        self.union += union.to(self.union.dtype)
        return inter, union

    def compute(self) -> dict:
        """``{"per_class": [K floats], "miou": float | None}``."""
        per_class = iou_per_class(self.intersection, self.union)
        values = per_class.tolist()
        if self.absent_as_zero:
            miou = float(np.mean(values))
        else:
            present = (self.union > 0).tolist()
            kept = [v for v, p in zip(values, present) if p]
            miou = float(np.mean(kept)) if kept else None
        return {"per_class": values, "miou": miou}


def sample_miou(inter: torch.Tensor, union: torch.Tensor) -> float | None:
    """mIoU of one sample over the classes it contains (for per-scene rows)."""
    present = union > 0
    if not bool(present.any()):
        return None
    return float((inter[present].to(torch.float64) / union[present].to(torch.float64)).mean())


def mask_iou(pred: torch.Tensor, gt: torch.Tensor) -> float | None:
    """IoU of two boolean masks of the same shape; None when both are empty."""
    if pred.shape != gt.shape:
        raise ValueError(f"mask shapes differ: {tuple(pred.shape)} vs {tuple(gt.shape)}")
    p, g = pred.bool(), gt.bool()
    union = int((p | g).sum())
    if union == 0:
        return None
    return int((p & g).sum()) / union
