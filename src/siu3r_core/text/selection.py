"""A referring sentence resolved to one instance of a lifted scene: by the trained text module (paper Eq. (txt):
the query with the largest text-query score, its mask lifted like Z) or, without one, by the class the sentence
names (``text.class_match``) and that class's best-scoring instance. Relational sentences go on to
``text.referral``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..classes import SCANNET20, ClassTable
from ..lifting import LiftingConfig, LiftResult
from ..render.labelled import render_labelled
from ..types import Cameras, Gaussians
from .class_match import match_class


@dataclass
class TextSelection:
    text: str
    query: int  # selected query (-1 for the class-name fallback)
    instance_id: int  # 0 if nothing matched
    score: float
    method: str  # "text_module" | "class_name_fallback"
    masks: torch.Tensor  # [V, H, W] bool on the context views
    gaussian_mask: torch.Tensor  # [N] bool
    note: str = ""


def referred_query(text_logits: torch.Tensor) -> tuple[int, float]:
    """The query a sentence refers to (largest text-query score, logits [Q]) and its softmax score."""
    text_logits = text_logits.detach().float().cpu()
    q = int(text_logits.argmax())
    return q, float(text_logits.softmax(-1)[q])


def query_mask(mask_logits: torch.Tensor, query: int, size: tuple[int, int]) -> torch.Tensor:
    """[V, H, W] mask probability of one query (mask_logits [Q, V, h, w]) at ``size`` (H, W)."""
    m = mask_logits[query].detach().float().cpu()[None]
    return F.interpolate(m, size=size, mode="bilinear", align_corners=False)[0].sigmoid()


def select_by_text_module(
    text: str,
    text_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    result: LiftResult,
    gaussians: Gaussians,
    cameras: Cameras,
    config: LiftingConfig | None = None,
    lifted: torch.Tensor | None = None,
) -> TextSelection:
    """Paper Eq. (txt): the query with the largest text-query score; its mask lifted like Z.

    Args:
        text_logits: [Q] scores of this sentence against every query; mask_logits: [Q, V, h, w].
        lifted: [V, H, W] that mask already rendered into ``cameras`` (``lift(..., extra=...)`` does it in the
            aggregation's pass); None renders it here (aggregation mode).
    """
    config = config or LiftingConfig()
    h, w = int(cameras.heights[0]), int(cameras.widths[0])
    q, score = referred_query(text_logits)
    if result.method == "aggregation" and lifted is not None:
        prob = lifted
    else:
        prob = query_mask(mask_logits, q, (h, w))
        if result.method == "aggregation":
            prob = render_labelled(gaussians, cameras, extra=prob.reshape(-1, 1), rgb=False).extra[..., 0]
    masks = prob >= config.text_mask_threshold
    gmask = masks.reshape(-1).clone()
    iid = result.query_to_instance.get(q, 0)
    note = ""
    if iid == 0 and masks.any():  # the query was not kept: name the instance it overlaps most
        inst = result.context.instance[masks]
        inst = inst[inst > 0]
        if inst.numel():
            iid = int(torch.mode(inst).values)
            note = "selected query was not a kept query; matched to the instance it overlaps most"
    if iid == 0:
        note = f'text "{text}": no match (the referred query covers no instance of this scene)'
    return TextSelection(text, q, iid, score, "text_module", masks, gmask, note)


def select_by_class_name(text: str, encoder, result: LiftResult, class_table: ClassTable = SCANNET20) -> TextSelection:
    """Fallback without a trained text module: the class whose name the sentence names (same text encoder, see
    :func:`text.class_match.match_class`), then the best-scoring instance of that class; instance 0 and a
    "no match" note if none."""
    seg = result.context
    cid, sim, note = match_class(text, encoder, class_table, {s.class_id for s in result.segments})
    if cid is not None:
        best = max((s for s in result.segments if s.class_id == cid), key=lambda s: s.score)
        masks = seg.instance == best.id
        return TextSelection(
            text,
            -1,
            best.id,
            sim,
            "class_name_fallback",
            masks,
            masks.reshape(-1).clone(),
            f"no trained text module: {note} and took its best-scoring instance",
        )
    empty = torch.zeros_like(seg.instance, dtype=torch.bool)
    return TextSelection(
        text, -1, 0, 0.0, "class_name_fallback", empty, empty.reshape(-1).clone(), f'text "{text}": {note}'
    )
