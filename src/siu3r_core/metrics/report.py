"""Reports: ``results.json`` document, per-scene CSV and a markdown table laid out like the paper's Table 1."""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Sequence

from .protocol import PROTOCOLS

TABLE1_COLUMNS = [
    ("absrel", "AbsRel↓"),
    ("rmse", "RMSE↓"),
    ("psnr", "PSNR↑"),
    ("ssim", "SSIM↑"),
    ("lpips", "LPIPS↓"),
    ("context_miou", "ctx mIoU_s↑"),
    ("context_map", "ctx mAP↑"),
    ("context_pq", "ctx PQ↑"),
    ("context_text_miou", "ctx mIoU_t↑"),
    ("target_miou", "novel mIoU_s↑"),
    ("target_map", "novel mAP↑"),
    ("target_pq", "novel PQ↑"),
    ("target_text_miou", "novel mIoU_t↑"),
]

# The paper's Table 1 (ScanNet, 2 context views; /work/shared/paper/siu3r_paper.tex, tab:main), in the
# column order above, as printed there. None = the method does not support the task ("-" in the paper).
PAPER_TABLE1: list[tuple[str, list[str | None]]] = [
    ("pixelSplat (paper)", ["0.1812", "0.4106", "24.93", "0.8065", "0.2003"] + [None] * 8),
    ("MVSplat (paper)", ["0.1697", "0.3923", "23.80", "0.7871", "0.2284"] + [None] * 8),
    ("NoPoSplat (paper)", ["0.0944", "0.2434", "25.91", "0.8147", "0.1878"] + [None] * 8),
    ("Mask2Former (paper)", [None] * 5 + ["0.5466", "0.2486", "0.6071", None] + [None] * 4),
    ("LSeg (paper)", [None] * 5 + ["0.2601", None, None, "0.2127"] + [None] * 4),
    (
        "LSM (paper)",
        [
            "0.07468",
            "0.2190",
            "21.88",
            "0.7336",
            "0.3035",
            "0.2745",
            None,
            None,
            "0.1925",
            "0.2707",
            None,
            None,
            "0.1905",
        ],
    ),
    (
        "SIU3R w/o R→U (paper)",
        ["0.07421", "0.2081", "25.96", "0.8220", "0.1841", "0.5512", "0.2529", "0.6123", "0.4572"] + [None] * 4,
    ),
    (
        "SIU3R w/o U→R (paper)",
        [
            "0.09619",
            "0.2414",
            "25.51",
            "0.8168",
            "0.1951",
            "0.5893",
            "0.2636",
            "0.6569",
            "0.5125",
            "0.5875",
            "0.2527",
            "0.6456",
            "0.5245",
        ],
    ),
    (
        "SIU3R (paper)",
        [
            "0.07421",
            "0.2081",
            "25.96",
            "0.8220",
            "0.1841",
            "0.5922",
            "0.2817",
            "0.6612",
            "0.5273",
            "0.5920",
            "0.2714",
            "0.6495",
            "0.5270",
        ],
    ),
]


# Keys of the authors' results.json, in their order
AUTHORS_KEYS = [
    "psnr",
    "ssim",
    "lpips",
    "absrel",
    "rmse",
    "context_ious_per_class",
    "context_miou",
    "target_ious_per_class",
    "target_miou",
    "context_pqs_per_class",
    "context_pq",
    "target_pqs_per_class",
    "target_pq",
    "context_map",
    "target_map",
]
_VIEW_KEYS = {
    "context": ("context_",),
    "novel": ("target_", "psnr", "ssim", "lpips", "absrel", "rmse"),
}


def authors_results(results: dict) -> dict:
    """Only the authors' ``results.json`` keys, in their order (what ``--protocol official --json`` prints)."""
    return {k: results[k] for k in AUTHORS_KEYS if k in results}


def select_views(results: dict, views: str) -> dict:
    """Keep the metrics of ``views``: ``context`` (context-view segmentation), ``novel`` (rendering, depth and
    target-view segmentation) or ``all``. Bookkeeping keys (``counts``, ``lpips_status``...) are kept."""
    if views == "all":
        return dict(results)
    if views not in _VIEW_KEYS:
        raise ValueError(f"views must be context, novel or all, got {views!r}")
    metric_keys = set(AUTHORS_KEYS) | {"context_text_miou", "target_text_miou"}
    keep = _VIEW_KEYS[views]
    return {k: v for k, v in results.items() if k not in metric_keys or k.startswith(keep)}


def _fmt(key: str, v: float | None, missing: str) -> str:
    if v is None or (isinstance(v, float) and (math.isnan(v) or v < 0)):
        return missing
    return f"{v:.2f}" if key == "psnr" else f"{v:.4f}"


def table1_values(results: dict) -> list[float | None]:
    """Our numbers in ``TABLE1_COLUMNS`` order (mAP = ``map`` of the torchmetrics-style dict)."""
    vals = []
    for key, _ in TABLE1_COLUMNS:
        v = results.get(key)
        if isinstance(v, dict):
            v = v.get("map")
        vals.append(None if v is None else float(v))
    return vals


def render_table1(
    results: dict, run_name: str = "siu3r (this run)", protocol: str = "corrected", include_paper: bool = True
) -> str:
    """Markdown table in the paper's Table-1 layout: our run, then the paper's published rows.

    ``results``: one protocol's result dict (``Scorer.compute()``). Our unavailable numbers print as
    ``n/a``; tasks a published method does not support print as ``-``.
    """
    header = "| method | " + " | ".join(label for _, label in TABLE1_COLUMNS) + " |"
    sep = "|---|" + "---|" * len(TABLE1_COLUMNS)
    lines = [
        f"Protocol: **{protocol}**. Depth: AbsRel/RMSE after least-squares scale and shift. "
        "ctx = context views (2D-only), novel = target views (3D-aware)"
        + (
            " including the context views (authors' protocol)."
            if protocol == "official"
            else " without the context views."
        ),
        "",
        header,
        sep,
    ]
    ours = [_fmt(k, v, "n/a") for (k, _), v in zip(TABLE1_COLUMNS, table1_values(results))]
    lines.append(f"| {run_name} | " + " | ".join(ours) + " |")
    if include_paper:
        for name, vals in PAPER_TABLE1:
            cells = ["-" if v is None else v for v in vals]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "Paper rows: published numbers (authors' evaluator), for reference only; they were not recomputed here.",
        ]
    return "\n".join(lines) + "\n"


def results_document(
    results: dict[str, dict], default: str = "corrected", meta: dict | None = None, coverage: dict | None = None
) -> dict:
    """The ``results.json`` document: one block per protocol (``official`` holds the authors' keys with
    their meanings), the protocol switches, coverage and free-form metadata."""
    doc: dict = {"protocol": default}
    for name, res in results.items():
        doc[name] = res
    doc["protocols"] = {name: PROTOCOLS[name].to_json() for name in results if name in PROTOCOLS}
    if coverage is not None:
        doc["coverage"] = coverage
    if meta:
        doc["meta"] = meta
    return doc


def _json_default(o):
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)


def results_json(doc: dict) -> str:
    """The text of ``results.json`` (NaN as null)."""
    return json.dumps(_nan_to_none(doc), indent=2, default=_json_default) + "\n"


def _nan_to_none(x):
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    if isinstance(x, float) and math.isnan(x):
        return None
    return x


def rows_to_csv(rows: Sequence[dict]) -> str:
    """Per-scene rows -> CSV text (empty cells for unmeasured values)."""
    if not rows:
        return ""
    buf = io.StringIO()
    fields = list(rows[0].keys())
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(
            {k: ("" if r.get(k) is None else (f"{r[k]:.6f}" if isinstance(r[k], float) else r[k])) for k in fields}
        )
    return buf.getvalue()
