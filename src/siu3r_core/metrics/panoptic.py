"""Panoptic quality with the semantics of torchmetrics ``PanopticQuality`` and the authors' arguments.

``things`` / ``stuffs`` are semantic ids (stuff = wall, floor), ``return_per_class=True``,
``allow_unknown_preds_category=True``; semantic 0 (pred or GT) is void, panopticapi-style (segments
that are mostly void are neither FP nor FN; void pixels leave the IoU union). Stuff instance ids are
ignored (one segment per stuff class and image). All views of a sample are passed as one canvas, so a
thing must carry the same id in every view to count as one segment.

Per-class order is torchmetrics': things sorted, then stuffs sorted (3..20, 1, 2 for ScanNet-20).
Per-sample counts come from a vectorised twin of torchmetrics' update (``PQAccumulator.sample_stats``);
``sample_stats_torchmetrics`` runs torchmetrics itself and is what the tests compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..classes import SCANNET20, ClassTable


@dataclass
class PQStats:
    """Per-class matching counts. Arrays are indexed in torchmetrics' class order (see ``PQAccumulator.class_ids``)."""

    iou_sum: torch.Tensor  # [C] float64
    tp: torch.Tensor  # [C] int32
    fp: torch.Tensor  # [C] int32
    fn: torch.Tensor  # [C] int32

    def __iadd__(self, other: "PQStats") -> "PQStats":
        self.iou_sum += other.iou_sum
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        return self


def _make_metric(things: Sequence[int], stuffs: Sequence[int]):
    from torchmetrics.detection import PanopticQuality

    return PanopticQuality(
        things=set(things),
        stuffs=set(stuffs),
        return_per_class=True,
        allow_unknown_preds_category=True,
        sync_on_compute=False,
    )


def _check_shapes(*maps: torch.Tensor) -> None:
    if any(m.shape != maps[0].shape for m in maps) or maps[0].dim() != 3:
        raise ValueError(f"panoptic maps must all be [V, H, W], got {[tuple(m.shape) for m in maps]}")


def _fast_sample_stats(
    pred_sem: torch.Tensor,
    pred_inst: torch.Tensor,
    gt_sem: torch.Tensor,
    gt_inst: torch.Tensor,
    things: Sequence[int],
    stuffs: Sequence[int],
    class_ids: Sequence[int],
) -> PQStats:
    """torchmetrics' per-sample PQ counting with 1-D keys (segment = category * M + instance)."""
    known = torch.tensor(sorted(set(things) | set(stuffs)), dtype=torch.int64)
    stuff_t = torch.tensor(sorted(stuffs), dtype=torch.int64)
    void_cat = int(known.max()) + 1
    c = len(class_ids)

    def prep(sem: torch.Tensor, inst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sem = sem.reshape(-1).to(torch.int64)
        inst = inst.reshape(-1).to(torch.int64)
        inst = torch.where(torch.isin(sem, stuff_t), torch.zeros_like(inst), inst)  # one segment per stuff class
        ok = torch.isin(sem, known)  # unknown categories (0 included) become the void colour (void_cat, 0)
        return torch.where(ok, sem, torch.full_like(sem, void_cat)), torch.where(ok, inst, torch.zeros_like(inst))

    ps, pi = prep(pred_sem, pred_inst)
    gs, gi = prep(gt_sem, gt_inst)
    m = int(max(int(pi.max()) if pi.numel() else 0, int(gi.max()) if gi.numel() else 0)) + 1
    if int(min(pi.min(), gi.min())) < 0:
        raise ValueError("instance ids must be >= 0")
    void_key = void_cat * m
    p_keys, p_inv, p_area = torch.unique(ps * m + pi, return_inverse=True, return_counts=True)
    t_keys, t_inv, t_area = torch.unique(gs * m + gi, return_inverse=True, return_counts=True)
    nt = t_keys.numel()
    pair, n = torch.unique(p_inv * nt + t_inv, return_counts=True)
    pp, tt = pair // nt, pair % nt
    p_void = p_keys == void_key  # [P]
    t_void = t_keys == void_key  # [T]
    # pixels of each predicted segment on GT void, and of each GT segment predicted void
    pred_void_area = torch.zeros_like(p_area).index_add_(0, pp[t_void[tt]], n[t_void[tt]])
    void_target_area = torch.zeros_like(t_area).index_add_(0, tt[p_void[pp]], n[p_void[pp]])
    p_cat, t_cat = p_keys // m, t_keys // m
    cand = (~t_void[tt]) & (p_cat[pp] == t_cat[tt])
    cp, ct, cn = pp[cand], tt[cand], n[cand]
    union = p_area[cp] - pred_void_area[cp] + t_area[ct] - void_target_area[ct] - cn
    iou = cn.to(torch.float32) / union.to(torch.float32)  # torchmetrics divides int tensors -> float32
    hit = iou > 0.5
    lut = torch.full((void_cat + 1,), -1, dtype=torch.int64)
    lut[torch.tensor(list(class_ids), dtype=torch.int64)] = torch.arange(c)
    iou_sum = torch.zeros(c, dtype=torch.double).index_add_(0, lut[t_cat[ct[hit]]], iou[hit].to(torch.double))
    tp = torch.zeros(c, dtype=torch.int).index_add_(0, lut[t_cat[ct[hit]]], torch.ones(int(hit.sum()), dtype=torch.int))
    p_matched = torch.zeros(p_keys.numel(), dtype=torch.bool)
    p_matched[cp[hit]] = True
    t_matched = torch.zeros(nt, dtype=torch.bool)
    t_matched[ct[hit]] = True
    half = torch.tensor(0.5, dtype=torch.float32)
    fn_mask = (~t_void) & (~t_matched) & (void_target_area.to(torch.float32) / t_area.to(torch.float32) <= half)
    fp_mask = (~p_void) & (~p_matched) & (pred_void_area.to(torch.float32) / p_area.to(torch.float32) <= half)
    fn = torch.zeros(c, dtype=torch.int).index_add_(
        0, lut[t_cat[fn_mask]], torch.ones(int(fn_mask.sum()), dtype=torch.int)
    )
    fp = torch.zeros(c, dtype=torch.int).index_add_(
        0, lut[p_cat[fp_mask]], torch.ones(int(fp_mask.sum()), dtype=torch.int)
    )
    return PQStats(iou_sum, tp, fp, fn)


def pq_from_stats(stats: PQStats) -> tuple[torch.Tensor, torch.Tensor]:
    """(per-class PQ [C] float64 with 0 where a class has no TP/FP/FN, mask of classes that occur [C])."""
    sq = torch.where(stats.tp > 0.0, stats.iou_sum / stats.tp, 0.0)
    denom = stats.tp + 0.5 * stats.fp + 0.5 * stats.fn
    rq = torch.where(denom > 0.0, stats.tp / denom, 0.0)
    return sq * rq, denom > 0


class PQAccumulator:
    """Dataset-level PQ: per-sample torchmetrics counts, summed.

    ``compute()``: per-class PQ and the mean over all classes with absent ones as 0 (``absent_as_zero``,
    the authors' np.mean over the per-class list) or over the classes that occur (torchmetrics' own mean).
    """

    def __init__(self, absent_as_zero: bool, table: ClassTable = SCANNET20):
        self.things = table.thing_ids
        self.stuffs = table.stuff_ids
        self.absent_as_zero = absent_as_zero
        self._metric = None  # torchmetrics reference, built on first use
        c = len(self.things) + len(self.stuffs)
        self.stats = PQStats(
            torch.zeros(c, dtype=torch.double),
            torch.zeros(c, dtype=torch.int),
            torch.zeros(c, dtype=torch.int),
            torch.zeros(c, dtype=torch.int),
        )

    @property
    def class_ids(self) -> list[int]:
        """Semantic id of each per-class entry (torchmetrics order)."""
        return sorted(self.things) + sorted(self.stuffs)

    def sample_stats(
        self, pred_sem: torch.Tensor, pred_inst: torch.Tensor, gt_sem: torch.Tensor, gt_inst: torch.Tensor
    ) -> PQStats:
        """Counts of one sample. Maps: [V, H, W] int64 (views stacked; scored as one canvas).

        A vectorised twin of torchmetrics' per-sample update (same void handling, float32 IoUs, same
        matching rule IoU > 0.5), about 20x faster on 6 x 256 x 256 canvases; ``sample_stats_torchmetrics``
        is the reference it is tested against.
        """
        _check_shapes(pred_sem, pred_inst, gt_sem, gt_inst)
        return _fast_sample_stats(pred_sem, pred_inst, gt_sem, gt_inst, self.things, self.stuffs, self.class_ids)

    def sample_stats_torchmetrics(
        self, pred_sem: torch.Tensor, pred_inst: torch.Tensor, gt_sem: torch.Tensor, gt_inst: torch.Tensor
    ) -> PQStats:
        """Counts of one sample through torchmetrics ``PanopticQuality.update`` itself (slow reference)."""
        _check_shapes(pred_sem, pred_inst, gt_sem, gt_inst)
        v, h, w = pred_sem.shape
        # the authors concatenate views along the height: (1, V*H, W, 2)
        pred = torch.stack([pred_sem.reshape(1, v * h, w), pred_inst.reshape(1, v * h, w)], dim=-1).to(torch.int64)
        gt = torch.stack([gt_sem.reshape(1, v * h, w), gt_inst.reshape(1, v * h, w)], dim=-1).to(torch.int64)
        if self._metric is None:
            self._metric = _make_metric(self.things, self.stuffs)
        m = self._metric
        m.reset()
        m.update(pred, gt)
        return PQStats(
            m.iou_sum.clone(), m.true_positives.clone(), m.false_positives.clone(), m.false_negatives.clone()
        )

    def update(
        self, pred_sem: torch.Tensor, pred_inst: torch.Tensor, gt_sem: torch.Tensor, gt_inst: torch.Tensor
    ) -> PQStats:
        """Add one sample; returns its own counts."""
        s = self.sample_stats(pred_sem, pred_inst, gt_sem, gt_inst)
        self.stats += s
        return s

    def compute(self) -> dict:
        """``{"per_class": [[C floats]] (the authors' nested list), "pq": float | None, "class_ids": [...]}``."""
        pq, present = pq_from_stats(self.stats)
        per_class = pq.view(1, -1).tolist()
        if self.absent_as_zero:
            value: float | None = float(np.mean(per_class))
        else:
            value = float(pq[present].mean()) if bool(present.any()) else None
        return {"per_class": per_class, "pq": value, "class_ids": self.class_ids}


def sample_pq(stats: PQStats) -> float | None:
    """PQ of one sample over the classes that occur in it (for per-scene rows)."""
    pq, present = pq_from_stats(stats)
    return float(pq[present].mean()) if bool(present.any()) else None
