"""Instance mAP with pycocotools ``COCOeval`` (segm, RLE masks), laid out like torchmetrics' result dict.

torchmetrics' ``MeanAveragePrecision`` needs torchvision (which breaks the CPU torch wheel), so we
drive pycocotools the way torchmetrics 1.9 does with ``iou_type="segm", class_metrics=True``:
one COCO "image" per sample (all views of the sample stacked into one canvas), annotation ids from 1,
``iscrowd = 0``, area = RLE area, IoU thresholds 0.50:0.05:0.95, recall thresholds 0:0.01:1,
max detections (1, 10, 100), per-class AP/AR by re-running with one ``catIds`` each. Keys of the result:
``map, map_50, map_75, map_small, map_medium, map_large, mar_1, mar_10, mar_100, mar_small, mar_medium,
mar_large, map_per_class, mar_100_per_class, classes``.

Switches (see ``protocol.Protocol``): ``float32_thresholds`` (torchmetrics builds thresholds with a
float32 linspace) and ``skip_images_without_gt`` (torchmetrics drops images with no GT mask, so the
false positives on them are never counted).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass

import numpy as np
import torch

MAX_DETS = [1, 10, 100]
_STAT_KEYS = [
    "map",
    "map_50",
    "map_75",
    "map_small",
    "map_medium",
    "map_large",
    "mar_1",
    "mar_10",
    "mar_100",
    "mar_small",
    "mar_medium",
    "mar_large",
]


def encode_masks(masks: np.ndarray | torch.Tensor) -> list[dict]:
    """[N, H, W] bool masks -> N COCO compressed RLEs."""
    from pycocotools import mask as mask_utils

    m = masks.numpy() if isinstance(masks, torch.Tensor) else np.asarray(masks)
    return [mask_utils.encode(np.asfortranarray(x.astype(np.uint8))) for x in m]


@dataclass
class MapImage:
    """One COCO image: GT and predicted instances as RLEs; labels are arbitrary ints (class ids)."""

    gt_rles: list[dict]
    gt_labels: list[int]
    pred_rles: list[dict]
    pred_labels: list[int]
    pred_scores: list[float]


def _image_entry(image_id: int, rles: list[dict]) -> dict:
    """COCO image record; height/width from the first mask (as torchmetrics), needed to decode RLEs."""
    entry: dict = {"id": image_id}
    if rles:
        entry["height"], entry["width"] = int(rles[0]["size"][0]), int(rles[0]["size"][1])
    return entry


def _thresholds(float32: bool) -> tuple[np.ndarray, np.ndarray]:
    if float32:
        iou = np.array(torch.linspace(0.5, 0.95, 10).tolist(), dtype=np.float64)
        rec = np.array(torch.linspace(0.0, 1.0, 101).tolist(), dtype=np.float64)
    else:
        iou = np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True)
        rec = np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True)
    return iou, rec


class CocoMapAccumulator:
    """Collects one ``MapImage`` per sample; ``compute()`` runs COCOeval once (plus once per class)."""

    def __init__(
        self, float32_thresholds: bool = True, skip_images_without_gt: bool = True, class_metrics: bool = True
    ):
        self.float32_thresholds = float32_thresholds
        self.skip_images_without_gt = skip_images_without_gt
        self.class_metrics = class_metrics
        self.images: list[MapImage] = []

    def add(
        self,
        gt_masks: np.ndarray | torch.Tensor,
        gt_labels: list[int],
        pred_masks: np.ndarray | torch.Tensor,
        pred_labels: list[int],
        pred_scores: list[float],
    ) -> None:
        """Add one image. Masks: [N, H, W] bool; labels and scores: length N."""
        if len(gt_masks) != len(gt_labels) or not (len(pred_masks) == len(pred_labels) == len(pred_scores)):
            raise ValueError("masks, labels and scores must have the same length")
        self.images.append(
            MapImage(
                encode_masks(gt_masks) if len(gt_masks) else [],
                [int(x) for x in gt_labels],
                encode_masks(pred_masks) if len(pred_masks) else [],
                [int(x) for x in pred_labels],
                [float(x) for x in pred_scores],
            )
        )

    def _classes(self) -> list[int]:
        labels = [lab for im in self.images for lab in im.pred_labels + im.gt_labels]
        return sorted(set(labels))

    def _datasets(self):
        from pycocotools import mask as mask_utils
        from pycocotools.coco import COCO

        cats = [{"id": c, "name": str(c)} for c in self._classes()]
        gt = {"images": [], "annotations": [], "categories": cats, "info": {"description": "siu3r"}}
        dt = {"images": [], "annotations": [], "categories": cats, "info": {"description": "siu3r"}}
        gid = did = 1  # annotation ids start at 1 (COCOeval treats id 0 as "unmatched")
        for image_id, im in enumerate(self.images):
            if im.gt_rles or not self.skip_images_without_gt:
                gt["images"].append(_image_entry(image_id, im.gt_rles))
            for rle, lab in zip(im.gt_rles, im.gt_labels):
                gt["annotations"].append(
                    {
                        "id": gid,
                        "image_id": image_id,
                        "area": float(mask_utils.area(rle)),
                        "category_id": lab,
                        "iscrowd": 0,
                        "segmentation": rle,
                    }
                )
                gid += 1
            if im.pred_rles:
                dt["images"].append(_image_entry(image_id, im.pred_rles))
            for rle, lab, score in zip(im.pred_rles, im.pred_labels, im.pred_scores):
                dt["annotations"].append(
                    {
                        "id": did,
                        "image_id": image_id,
                        "area": float(mask_utils.area(rle)),
                        "category_id": lab,
                        "iscrowd": 0,
                        "segmentation": rle,
                        "score": score,
                    }
                )
                did += 1
        coco_gt, coco_dt = COCO(), COCO()
        coco_gt.dataset, coco_dt.dataset = gt, dt
        with contextlib.redirect_stdout(io.StringIO()):
            coco_gt.createIndex()
            coco_dt.createIndex()
        return coco_gt, coco_dt

    def _evaluator(self, coco_gt, coco_dt):
        from pycocotools.cocoeval import COCOeval

        ev = COCOeval(coco_gt, coco_dt, iouType="segm")
        iou, rec = _thresholds(self.float32_thresholds)
        ev.params.iouThrs = iou
        ev.params.recThrs = rec
        ev.params.maxDets = list(MAX_DETS)
        if not self.skip_images_without_gt:
            ev.params.imgIds = list(range(len(self.images)))
        return ev

    def compute(self) -> dict:
        """torchmetrics-style dict of Python floats (float32-rounded like torchmetrics under ``float32_thresholds``)."""
        classes = self._classes()
        out: dict = {}
        coco_gt, coco_dt = self._datasets()
        per_class_map: list[float] | None = None
        per_class_mar: list[float] | None = None
        if len(coco_gt.imgs) == 0 or len(coco_dt.imgs) == 0:
            stats = [-1.0] * 12  # torchmetrics' answer when nothing can be evaluated (no per-class lists)
        else:
            ev = self._evaluator(coco_gt, coco_dt)
            with contextlib.redirect_stdout(io.StringIO()):
                ev.evaluate()
                ev.accumulate()
                ev.summarize()
            stats = list(ev.stats)
            per_class_map, per_class_mar = [-1.0], [-1.0]
            if self.class_metrics:
                coco_gt, coco_dt = self._datasets()  # a fresh index, as torchmetrics does
                ev = self._evaluator(coco_gt, coco_dt)
                per_class_map, per_class_mar = [], []
                for c in classes:
                    ev.params.catIds = [c]
                    with contextlib.redirect_stdout(io.StringIO()):
                        ev.evaluate()
                        ev.accumulate()
                        ev.summarize()
                    per_class_map.append(float(ev.stats[0]))
                    per_class_mar.append(float(ev.stats[8]))
        # torchmetrics hands back float32 tensors; keep full precision when not reproducing it
        conv = (lambda v: float(np.float32(v))) if self.float32_thresholds else float  # noqa: E731
        for k, v in zip(_STAT_KEYS, stats):
            out[k] = conv(v)
        if per_class_map is not None and per_class_mar is not None:
            out["map_per_class"] = [conv(v) for v in per_class_map]
            out["mar_100_per_class"] = [conv(v) for v in per_class_mar]
        out["classes"] = classes
        return out


def squeeze_singletons(result: dict) -> dict:
    """torchmetrics squeezes one-element tensors to scalars before ``tolist``: do the same to lists of one."""
    return {k: (v[0] if isinstance(v, list) and len(v) == 1 else v) for k, v in result.items()}
