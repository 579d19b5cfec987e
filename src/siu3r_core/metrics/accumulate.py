"""The scorer: ``score_sample(pred, gt)`` -> a JSON-able per-sample record; ``add(record)``; ``compute()``.

Records make evaluation resumable and shardable: cache each sample's record (``record.to_json()``),
re-add cached records after a restart or on rank 0 after gathering shards, then ``compute()``.
``update(pred, gt)`` is ``add(score_sample(pred, gt))``.

``compute()`` returns the authors' ``results.json`` keys with the same meanings (``psnr``, ``ssim``,
``lpips``, ``absrel``, ``rmse``, ``context_ious_per_class``, ``context_miou``, ``target_ious_per_class``,
``target_miou``, ``context_pqs_per_class``, ``context_pq``, ``target_pqs_per_class``, ``target_pq``,
``context_map``, ``target_map``), plus ``context_text_miou`` / ``target_text_miou`` when the protocol
reports text mIoU_t, and bookkeeping under ``counts`` / ``lpips_status``. "target" means the target
views including the context views under ``official`` and the novel views only under ``corrected``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable, Sequence

import numpy as np
import torch

from ..classes import SCANNET20, ClassTable
from ..errors import BadInputError
from . import coco_map
from . import depth as depth_lib
from . import image as image_lib
from . import miou as miou_lib
from . import panoptic as pq_lib
from .protocol import Protocol, get_protocol
from .sample import Sample, ViewSet


# ------------------------------------------------------------------------------------------ records
@dataclass
class SegRecord:
    """Segmentation counts of one view set of one sample (JSON-able)."""

    inter: list[int]
    union: list[int]
    pq_iou_sum: list[float]
    pq_tp: list[int]
    pq_fp: list[int]
    pq_fn: list[int]
    map_gt: list[dict]  # [{"rle": {"size", "counts"}, "label"}]
    map_pred: list[dict]  # [{"rle", "label", "score"}]


@dataclass
class SampleRecord:
    """Everything ``compute()`` needs from one sample, under one protocol."""

    key: str
    scene: str
    context_ids: list[int]
    protocol: str
    target_view_ids: list[int] = field(default_factory=list)
    psnr: list[float] = field(default_factory=list)
    ssim: list[float] = field(default_factory=list)
    lpips: list[float] = field(default_factory=list)
    absrel: list[float] = field(default_factory=list)
    rmse: list[float] = field(default_factory=list)
    depth_skipped: int = 0
    context_seg: SegRecord | None = None
    target_seg: SegRecord | None = None
    context_text_iou: list[float] = field(default_factory=list)
    target_text_iou: list[float] = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "SampleRecord":
        d = dict(data)
        for k in ("context_seg", "target_seg"):
            if d.get(k) is not None:
                d[k] = SegRecord(**d[k])
        return cls(**d)

    def row(self) -> dict:
        """Per-scene CSV row: means over this sample's images / classes (None = not measured)."""

        def mean(xs: Sequence[float]) -> float | None:
            return float(np.mean(xs)) if len(xs) else None

        def seg_miou(s: SegRecord | None) -> float | None:
            if s is None:
                return None
            return miou_lib.sample_miou(torch.tensor(s.inter), torch.tensor(s.union))

        def seg_pq(s: SegRecord | None) -> float | None:
            if s is None:
                return None
            stats = pq_lib.PQStats(
                torch.tensor(s.pq_iou_sum, dtype=torch.double),
                torch.tensor(s.pq_tp),
                torch.tensor(s.pq_fp),
                torch.tensor(s.pq_fn),
            )
            return pq_lib.sample_pq(stats)

        return {
            "sample": self.key,
            "scene": self.scene,
            "context_ids": " ".join(map(str, self.context_ids)),
            "target_views": len(self.target_view_ids),
            "psnr": mean(self.psnr),
            "ssim": mean(self.ssim),
            "lpips": mean(self.lpips),
            "absrel": mean(self.absrel),
            "rmse": mean(self.rmse),
            "context_miou": seg_miou(self.context_seg),
            "target_miou": seg_miou(self.target_seg),
            "context_pq": seg_pq(self.context_seg),
            "target_pq": seg_pq(self.target_seg),
            "context_text_miou": mean(self.context_text_iou),
            "target_text_miou": mean(self.target_text_iou),
        }


# ------------------------------------------------------------------------------------ helpers
def _rle_json(rle: dict) -> dict:
    counts = rle["counts"]
    return {"size": list(rle["size"]), "counts": counts.decode("ascii") if isinstance(counts, bytes) else counts}


def _rle_coco(rle: dict) -> dict:
    counts = rle["counts"]
    return {"size": list(rle["size"]), "counts": counts.encode("ascii") if isinstance(counts, str) else counts}


def map_instances(
    pred: ViewSet, gt: ViewSet, stuff_ids: Sequence[int], strict_segments: bool, where: str
) -> tuple[list[dict], list[dict]]:
    """GT and predicted instances of one view set for mAP, as the authors' ``process_segmentation``.

    GT: every non-zero instance id except stuff classes, label = class of its first pixel - 1.
    Pred: every non-zero instance id (stuff included), label/score from ``pred.segments`` (first entry's
    label - 1, mean score of the entries with that id) or, without a table, first pixel's class - 1
    and score 1.0. ``strict_segments``: an id missing from the table is an error (the authors'
    evaluator fails there); otherwise it falls back to first pixel / 1.0.
    """
    stuff = {int(s) for s in stuff_ids}
    g_sem = gt.semantic.reshape(-1)
    g_inst = gt.instance.reshape(-1)
    shape = (gt.instance.shape[0] * gt.instance.shape[1], gt.instance.shape[2])  # views stacked by height
    gts, preds = [], []
    for gid in torch.unique(g_inst).tolist():
        if gid == 0:
            continue
        m = g_inst == gid
        label = int(g_sem[m][0]) - 1
        if label + 1 in stuff:
            continue
        gts.append({"mask": m.reshape(shape), "label": label})
    p_sem = pred.semantic.reshape(-1)
    p_inst = pred.instance.reshape(-1)
    table: dict[int, list] = {}
    if pred.segments is not None:
        for s in pred.segments:
            table.setdefault(int(s.id), []).append(s)
    for pid in torch.unique(p_inst).tolist():
        if pid == 0:
            continue
        m = p_inst == pid
        infos = table.get(pid)
        if pred.segments is None or (infos is None and not strict_segments):
            label, score = int(p_sem[m][0]) - 1, 1.0
        elif infos is None:
            raise BadInputError(
                where, f"instance id {pid} has no entry in pred.json (the authors' evaluator fails on this)"
            )
        else:
            label, score = int(infos[0].label) - 1, float(np.mean([s.score for s in infos]))
        preds.append({"mask": m.reshape(shape), "label": label, "score": score})
    return gts, preds


def _check_pair(pred: ViewSet, gt: ViewSet, what: str, where: str) -> ViewSet:
    """Put ``pred``'s views in ``gt``'s order; error (naming the sample) on missing views or size mismatch."""
    if pred.view_ids != gt.view_ids:
        missing = [v for v in gt.view_ids if v not in pred.view_ids]
        if missing:
            raise BadInputError(where, f"{what}: no prediction for view(s) {missing}")
        pred = pred.select([pred.view_ids.index(v) for v in gt.view_ids])
    ps, gs = pred.image_size(), gt.image_size()
    if ps is not None and gs is not None and ps != gs:
        raise BadInputError(where, f"{what}: prediction is {ps[1]}x{ps[0]} but ground truth is {gs[1]}x{gs[0]} (W x H)")
    for name in ("rgb", "depth", "semantic", "instance"):
        a, b = getattr(pred, name), getattr(gt, name)
        if a is not None and b is not None and a.shape[1:3] != b.shape[1:3]:
            raise BadInputError(where, f"{what}: {name} sizes differ ({tuple(a.shape)} vs {tuple(b.shape)})")
    return pred


# -------------------------------------------------------------------------------------- scorer
class Scorer:
    """Accumulates sample records under one protocol and computes the dataset-level metrics.

    Args:
        protocol: ``"official"``, ``"corrected"`` or a ``Protocol``.
        lpips: ``image.LpipsFn`` or None (then LPIPS is reported as unavailable, never as 0).
        lpips_status: why LPIPS is unavailable (from ``image.load_lpips_scorer``).
        table: class table (things / stuff split and K).
    """

    def __init__(
        self,
        protocol: str | Protocol = "corrected",
        lpips: image_lib.LpipsFn | None = None,
        lpips_status: str | None = None,
        table: ClassTable = SCANNET20,
    ):
        self.protocol = get_protocol(protocol)
        self.lpips = lpips
        self.lpips_status = "ok" if lpips is not None else (lpips_status or "unavailable: no LPIPS network given")
        self.table = table
        self.records: list[SampleRecord] = []
        self._pq = pq_lib.PQAccumulator(absent_as_zero=True, table=table)  # reused for per-sample counts

    # ------------------------------------------------------------------ per sample
    def _seg_record(self, pred: ViewSet, gt: ViewSet, where: str) -> SegRecord | None:
        if pred.semantic is None or gt.semantic is None or pred.instance is None or gt.instance is None:
            return None
        inter, union = miou_lib.intersection_union(
            pred.semantic, gt.semantic, self.table.num_classes, self.protocol.void_gt_counts_as_fp
        )
        st = self._pq.sample_stats(pred.semantic, pred.instance, gt.semantic, gt.instance)
        gts, preds = map_instances(pred, gt, self.table.stuff_ids, self.protocol.strict_segments, where)
        g_rles = coco_map.encode_masks(torch.stack([g["mask"] for g in gts])) if gts else []
        p_rles = coco_map.encode_masks(torch.stack([p["mask"] for p in preds])) if preds else []
        return SegRecord(
            inter.tolist(),
            union.tolist(),
            st.iou_sum.tolist(),
            st.tp.tolist(),
            st.fp.tolist(),
            st.fn.tolist(),
            [{"rle": _rle_json(r), "label": g["label"]} for r, g in zip(g_rles, gts)],
            [{"rle": _rle_json(r), "label": p["label"], "score": p["score"]} for r, p in zip(p_rles, preds)],
        )

    def score_sample(self, pred: Sample, gt: Sample) -> SampleRecord:
        """Score one sample (pure: the scorer's state is unchanged). Errors name the sample."""
        where = gt.key
        if pred.scene != gt.scene or [int(i) for i in pred.context_ids] != [int(i) for i in gt.context_ids]:
            raise BadInputError(where, f"prediction is for {pred.key}, ground truth for {gt.key}")
        p = self.protocol
        rec = SampleRecord(gt.key, gt.scene, [int(i) for i in gt.context_ids], p.name)

        # --- target views: all of them (official) or the novel ones only (corrected)
        ptgt = _check_pair(pred.target, gt.target, "target views", where)
        ctx = set(rec.context_ids)
        keep = [i for i, v in enumerate(gt.target.view_ids) if p.target_includes_context or v not in ctx]
        gtgt = gt.target.select(keep)
        ptgt = ptgt.select(keep)
        rec.target_view_ids = list(gtgt.view_ids)

        if keep and ptgt.rgb is not None and gtgt.rgb is not None:
            for i in range(len(keep)):
                pr, gr = ptgt.rgb[i], gtgt.rgb[i]
                if p.rgb_uint8_trunc:
                    if not ptgt.png_encoded:
                        pr = image_lib.encode_rgb_uint8(pr)
                    if not gtgt.png_encoded:
                        gr = image_lib.encode_rgb_uint8(gr)
                rec.psnr.append(image_lib.psnr(pr, gr, p.psnr_range_is_gt_max))
                rec.ssim.append(image_lib.ssim(pr, gr, p.ssim_range_from_data))
                if self.lpips is not None:
                    rec.lpips.append(image_lib.lpips_score(self.lpips, pr, gr))
        if keep and ptgt.depth is not None and gtgt.depth is not None:
            for i in range(len(keep)):
                pd, gd = ptgt.depth[i].to(torch.float32), gtgt.depth[i].to(torch.float32)
                if p.depth_png:
                    if not ptgt.png_encoded:
                        pd = depth_lib.encode_depth_png(pd, p.depth_render_scale)
                    if not gtgt.png_encoded:
                        gd = depth_lib.encode_depth_png(gd, 1.0)
                if not p.depth_fit_float32:
                    pd, gd = pd.double(), gd.double()
                absrel, rmse = depth_lib.depth_errors(pd, gd)
                if math.isnan(absrel):
                    rec.depth_skipped += 1
                else:
                    rec.absrel.append(absrel)
                    rec.rmse.append(rmse)

        # --- segmentation
        pctx = _check_pair(pred.context, gt.context, "context views", where)
        rec.context_seg = self._seg_record(pctx, gt.context, where)
        if keep:
            rec.target_seg = self._seg_record(ptgt, gtgt, where)

        # --- text-referred masks
        if p.text_miou:
            for t in pred.text:
                v = miou_lib.mask_iou(t.context_pred, t.context_gt)
                if v is not None:
                    rec.context_text_iou.append(v)
                if t.target_pred is not None and t.target_gt is not None:
                    tp, tg = t.target_pred, t.target_gt
                    if not p.target_includes_context and t.target_view_ids is not None:
                        sel = [i for i, vid in enumerate(t.target_view_ids) if vid not in ctx]
                        tp, tg = tp[sel], tg[sel]
                    if tp.shape[0]:
                        v = miou_lib.mask_iou(tp, tg)
                        if v is not None:
                            rec.target_text_iou.append(v)
        return rec

    def add(self, record: SampleRecord | dict) -> None:
        """Add a record (or its JSON form) computed by ``score_sample`` under the same protocol."""
        if isinstance(record, dict):
            record = SampleRecord.from_json(record)
        if record.protocol != self.protocol.name:
            raise ValueError(f"record scored under {record.protocol!r}, scorer is {self.protocol.name!r}")
        self.records.append(record)

    def update(self, pred: Sample, gt: Sample) -> SampleRecord:
        """``add(score_sample(pred, gt))``; returns the record (cache it to resume)."""
        rec = self.score_sample(pred, gt)
        self.add(rec)
        return rec

    def rows(self) -> list[dict]:
        """One per-scene row per sample, in the order added."""
        return [r.row() for r in self.records]

    # ---------------------------------------------------------------------- dataset level
    def _seg_metrics(self, recs: Iterable[SegRecord | None], prefix: str, out: dict) -> None:
        p = self.protocol
        k = self.table.num_classes
        mi = miou_lib.MeanIoUAccumulator(k, p.void_gt_counts_as_fp, p.miou_float32_counts, p.absent_classes_as_zero)
        pq = pq_lib.PQAccumulator(p.absent_classes_as_zero, self.table)
        mp = coco_map.CocoMapAccumulator(p.map_float32_iou_thresholds, p.map_skip_images_without_gt)
        n = 0
        for r in recs:
            if r is None:
                continue
            n += 1
            dt = mi.intersection.dtype
            mi.intersection += torch.tensor(r.inter).to(dt)
            mi.union += torch.tensor(r.union).to(dt)
            pq.stats += pq_lib.PQStats(
                torch.tensor(r.pq_iou_sum, dtype=torch.double),
                torch.tensor(r.pq_tp, dtype=torch.int),
                torch.tensor(r.pq_fp, dtype=torch.int),
                torch.tensor(r.pq_fn, dtype=torch.int),
            )
            mp.images.append(
                coco_map.MapImage(
                    [_rle_coco(g["rle"]) for g in r.map_gt],
                    [g["label"] for g in r.map_gt],
                    [_rle_coco(d["rle"]) for d in r.map_pred],
                    [d["label"] for d in r.map_pred],
                    [d["score"] for d in r.map_pred],
                )
            )
        if n == 0:
            for key in ("ious_per_class", "miou", "pqs_per_class", "pq", "map"):
                out[f"{prefix}_{key}"] = None
            return
        m = mi.compute()
        q = pq.compute()
        out[f"{prefix}_ious_per_class"] = m["per_class"]
        out[f"{prefix}_miou"] = m["miou"]
        out[f"{prefix}_pqs_per_class"] = q["per_class"]
        out[f"{prefix}_pq"] = q["pq"]
        res = mp.compute()
        out[f"{prefix}_map"] = coco_map.squeeze_singletons(res) if p.authors_output_format else res

    def compute(self) -> dict:
        """Dataset-level metrics in the authors' keys (None = not measured / unavailable)."""
        recs = self.records

        def mean(key: str) -> float | None:
            vals = [v for r in recs for v in getattr(r, key)]
            return float(np.mean(vals)) if vals else None

        out: dict = {
            "psnr": mean("psnr"),
            "ssim": mean("ssim"),
            "lpips": mean("lpips") if self.lpips is not None else None,
            "absrel": mean("absrel"),
            "rmse": mean("rmse"),
        }
        self._seg_metrics((r.context_seg for r in recs), "context", out)
        self._seg_metrics((r.target_seg for r in recs), "target", out)
        if self.protocol.text_miou:
            out["context_text_miou"] = mean("context_text_iou")
            out["target_text_miou"] = mean("target_text_iou")
        out["lpips_status"] = self.lpips_status
        out["counts"] = {
            "samples": len(recs),
            "target_images": sum(len(r.psnr) for r in recs),
            "depth_images": sum(len(r.absrel) for r in recs),
            "depth_images_without_valid_gt": sum(r.depth_skipped for r in recs),
            "context_seg_samples": sum(r.context_seg is not None for r in recs),
            "target_seg_samples": sum(r.target_seg is not None for r in recs),
            "text_queries": sum(len(r.context_text_iou) for r in recs),
        }
        out["class_order"] = {
            "ious_per_class": self.table.names,
            "pqs_per_class": [self.table.by_id(i).name for i in self._pq.class_ids],
            "map_classes": "0-based model index = semantic id - 1",
        }
        return out


class MultiScorer:
    """Several protocols scored in one pass: ``update`` feeds every scorer; ``compute`` -> {name: results}."""

    def __init__(self, protocols: Sequence[str | Protocol] = ("corrected", "official"), **kwargs):
        self.scorers = {get_protocol(p).name: Scorer(p, **kwargs) for p in protocols}

    def update(self, pred: Sample, gt: Sample) -> dict[str, SampleRecord]:
        return {name: s.update(pred, gt) for name, s in self.scorers.items()}

    def add(self, records: dict[str, SampleRecord | dict]) -> None:
        for name, rec in records.items():
            self.scorers[name].add(rec)

    def compute(self) -> dict[str, dict]:
        return {name: s.compute() for name, s in self.scorers.items()}

    def rows(self, protocol: str | None = None) -> list[dict]:
        name = protocol or next(iter(self.scorers))
        return self.scorers[name].rows()
