"""Datasets: the processed ScanNet layout, raw ScanNet conversion, ScanRefer files, synthetic rooms, loaders.

Modules: ``layout`` (processed layout I/O), ``scannet_raw`` (.sens, label zips, label table),
``prepare_scannet`` (raw -> processed), ``scanrefer`` (referral files), ``pairs`` (IoU, pair sampling),
``synthetic`` (procedural rooms), ``dataset`` (torch Dataset + collate). See docs/DATA.md.
"""

from .dataset import ProcessedScanNet, collate
from .pairs import PairRules, pairwise_iou

__all__ = ["ProcessedScanNet", "collate", "PairRules", "pairwise_iou"]
