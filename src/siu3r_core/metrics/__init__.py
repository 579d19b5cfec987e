"""Evaluation metrics and protocols (``siu3r eval``).

- ``sample``: in-memory predictions / GT of one sample (``Sample``, ``ViewSet``, ``ScoredSegment``, ``ReferralMasks``);
- ``protocol``: ``OFFICIAL`` (the authors' evaluator, quirks included) and ``CORRECTED`` (default);
- ``depth``, ``image``, ``miou``, ``panoptic``, ``coco_map``: the metrics;
- ``accumulate``: ``Scorer`` / ``MultiScorer`` (per-sample JSON records, dataset-level ``compute()``);
- ``report``: the text of ``results.json``, the per-scene CSV and the Table-1 markdown.

Maths only: no file is read or written here (the authors' prediction directories are ``prediction_dirs``; the
callers write the reports).

Heavy dependencies (torchmetrics, pycocotools) are imported when a metric is first computed.
"""

from __future__ import annotations

from .accumulate import MultiScorer, SampleRecord, Scorer
from .protocol import CORRECTED, DEFAULT_PROTOCOL, OFFICIAL, PROTOCOLS, Protocol, get_protocol
from .sample import ReferralMasks, Sample, ScoredSegment, ViewSet, sample_key

__all__ = [
    "CORRECTED",
    "DEFAULT_PROTOCOL",
    "OFFICIAL",
    "PROTOCOLS",
    "MultiScorer",
    "Protocol",
    "ReferralMasks",
    "Sample",
    "SampleRecord",
    "Scorer",
    "ScoredSegment",
    "ViewSet",
    "get_protocol",
    "sample_key",
]
