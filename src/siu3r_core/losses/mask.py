"""Mask2Former-style segmentation loss over video-level (multi-view) query masks: the paper's L_mask.

For each decoder layer (the final one and every auxiliary one, each matched on its own):

    L_layer = w_ce * CE(class_logits, matched labels, no-object class weight 0.1)
            + w_mask * sum_rows mean_points BCE(point logits, point labels) / num_masks
            + w_dice * sum_rows dice(point logits, point labels) / num_masks

where a "row" is one (matched query, view) mask, points are drawn per row by uncertainty importance sampling,
and ``num_masks`` is the number of ground-truth instances in the batch. L_mask is the sum over layers. These are
the authors' formulas (their ``VideoMask2FormerLoss``), including normalising per-view rows by the instance count.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F

from .matching import MatchCosts, Target, hungarian_match
from .points import point_sample, sample_uncertain_points

__all__ = ["MaskLossConfig", "mask_loss", "layer_mask_loss"]


@dataclass(frozen=True)
class MaskLossConfig:
    """Weights and sampling parameters of the mask loss (defaults: Mask2Former / the authors' config)."""

    class_weight: float = 2.0
    mask_weight: float = 5.0
    dice_weight: float = 5.0
    no_object_weight: float = 0.1
    num_points: int = 12544
    oversample_ratio: float = 3.0
    importance_sample_ratio: float = 0.75
    # Weight of the class term inside the matching cost; the release hard-codes 1.0, Mask2Former uses 2.0.
    match_class_cost: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.importance_sample_ratio <= 1.0:
            raise ValueError(f"importance_sample_ratio must be in [0, 1], got {self.importance_sample_ratio}")
        if self.oversample_ratio < 1.0:
            raise ValueError(f"oversample_ratio must be >= 1, got {self.oversample_ratio}")

    def match_costs(self) -> MatchCosts:
        return MatchCosts(
            cls=self.match_class_cost, mask=self.mask_weight, dice=self.dice_weight, num_points=self.num_points
        )


def _class_loss(
    class_logits: torch.Tensor,
    targets: Sequence[Target],
    indices: Sequence[tuple[torch.Tensor, torch.Tensor]],
    no_object_weight: float,
) -> torch.Tensor:
    """Weighted-mean CE over all B*Q queries; unmatched queries target the no-object class (index K)."""
    batch, num_queries, num_classes_p1 = class_logits.shape
    target_classes = torch.full((batch, num_queries), num_classes_p1 - 1, dtype=torch.int64, device=class_logits.device)
    for b, (src, tgt) in enumerate(indices):
        if src.numel():
            target_classes[b, src.to(class_logits.device)] = (
                targets[b]["labels"].to(class_logits.device)[tgt.to(class_logits.device)].long()
            )
    weight = torch.ones(num_classes_p1, device=class_logits.device, dtype=torch.float32)
    weight[-1] = no_object_weight
    return F.cross_entropy(class_logits.float().transpose(1, 2), target_classes, weight=weight)


def _point_mask_losses(
    mask_logits: torch.Tensor,
    targets: Sequence[Target],
    indices: Sequence[tuple[torch.Tensor, torch.Tensor]],
    num_masks: float,
    config: MaskLossConfig,
    generator: torch.Generator | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Point-sampled BCE and dice of the matched (query, view) masks, each summed over rows / num_masks."""
    device = mask_logits.device
    preds, gts = [], []
    for b, (src, tgt) in enumerate(indices):
        if src.numel():
            preds.append(mask_logits[b, src.to(device)])  # [n_b, V, h, w]
            gts.append(targets[b]["masks"].to(device)[tgt.to(device)])  # [n_b, V, H, W]
    if not preds:
        zero = mask_logits.sum() * 0.0  # keeps the graph connected so DDP sees every parameter used
        return zero, zero.clone()
    pred = torch.cat(preds).flatten(0, 1)[:, None].float()  # [N*V, 1, h, w]
    gt = torch.cat(gts).flatten(0, 1)[:, None].float()  # [N*V, 1, H, W]
    coords = sample_uncertain_points(
        pred.detach(), config.num_points, config.oversample_ratio, config.importance_sample_ratio, generator
    )
    with torch.no_grad():
        point_labels = point_sample(gt, coords)[:, 0]  # [N*V, P]
    point_logits = point_sample(pred, coords)[:, 0]  # [N*V, P]
    bce = F.binary_cross_entropy_with_logits(point_logits, point_labels, reduction="none").mean(1).sum()
    probs = point_logits.sigmoid()
    numerator = 2.0 * (probs * point_labels).sum(-1)
    denominator = probs.sum(-1) + point_labels.sum(-1)
    dice = (1.0 - (numerator + 1.0) / (denominator + 1.0)).sum()
    return bce / num_masks, dice / num_masks


def layer_mask_loss(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    targets: Sequence[Target],
    config: MaskLossConfig = MaskLossConfig(),
    generator: torch.Generator | None = None,
    num_masks: float | None = None,
    indices: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
) -> tuple[dict[str, torch.Tensor], list[tuple[torch.Tensor, torch.Tensor]]]:
    """Mask loss of one decoder layer.

    Args:
        class_logits: [B, Q, K+1].
        mask_logits: [B, Q, V, h, w].
        targets: B dicts ``{"labels": [M_b] long 0..K-1, "masks": [M_b, V, H, W] bool/float}``.
        config: weights and sampling parameters.
        generator: seeds matching points and loss points (drawn in that order).
        num_masks: normaliser; default the batch's instance count (clamped to >= 1). Under DDP pass the
            all-reduced mean count so every rank normalises alike.
        indices: a precomputed matching (skips the Hungarian step).

    Returns:
        ``({"ce", "bce", "dice"}: weighted scalar terms, indices)``.
    """
    if indices is None:
        indices = hungarian_match(class_logits, mask_logits, targets, config.match_costs(), generator)
    if num_masks is None:
        num_masks = float(sum(int(t["labels"].numel()) for t in targets))
    num_masks = max(float(num_masks), 1.0)
    ce = _class_loss(class_logits, targets, indices, config.no_object_weight)
    bce, dice = _point_mask_losses(mask_logits, targets, indices, num_masks, config, generator)
    terms = {
        "ce": config.class_weight * ce,
        "bce": config.mask_weight * bce,
        "dice": config.dice_weight * dice,
    }
    return terms, list(indices)


def mask_loss(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    targets: Sequence[Target],
    aux_outputs: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
    config: MaskLossConfig = MaskLossConfig(),
    generator: torch.Generator | None = None,
    num_masks: float | None = None,
) -> tuple[dict[str, torch.Tensor], list[tuple[torch.Tensor, torch.Tensor]]]:
    """L_mask summed over the final and auxiliary decoder layers, each with its own Hungarian matching.

    Args:
        class_logits: [B, Q, K+1] final-layer class logits (index K = no object).
        mask_logits: [B, Q, V, h, w] final-layer mask logits (one mask per view).
        targets: B dicts ``{"labels": [M_b] long 0..K-1, "masks": [M_b, V, H, W] bool/float}``.
        aux_outputs: per auxiliary layer ``(class_logits [B,Q,K+1], mask_logits [B,Q,V,h,w])``.
        config: weights and sampling parameters.
        generator: seeds all random points (final layer first, then the auxiliary layers in order).
        num_masks: see :func:`layer_mask_loss`.

    Returns:
        ``(terms, indices)``: ``terms`` has the final layer's weighted ``ce``, ``bce``, ``dice``, each auxiliary
        layer's ``ce_{i}``, ``bce_{i}``, ``dice_{i}``, and ``total`` (their sum, = L_mask); ``indices`` is the
        final layer's matching (B pairs ``(query_idx, target_idx)``), which the text loss reuses.
    """
    terms, indices = layer_mask_loss(class_logits, mask_logits, targets, config, generator, num_masks)
    out = dict(terms)
    for i, (aux_cls, aux_mask) in enumerate(aux_outputs or ()):
        aux_terms, _ = layer_mask_loss(aux_cls, aux_mask, targets, config, generator, num_masks)
        out.update({f"{k}_{i}": v for k, v in aux_terms.items()})
    out["total"] = torch.stack([v for v in out.values()]).sum()
    return out, indices
