"""Hungarian matching of decoder queries to ground-truth instances (DETR / Mask2Former, video-level).

A query predicts one mask per view ([Q, V, h, w]) and a ground-truth instance spans all views ([M, V, H, W]), so
the mask costs are computed over the points of every view at once: the same random points are used in each view
(the views are channels of one map), as the authors' video Mask2Former does. The cost of pairing query q with
target m is::

    C[q, m] = cls * (-softmax(class_logits[q])[label_m])
            + mask * mean_p BCE(mask_logit[q, p], target[m, p])
            + dice * (1 - (2 sum_p s_q t_m + 1) / (sum_p s_q + sum_p t_m + 1)),   s = sigmoid(mask_logit)

and ``scipy.optimize.linear_sum_assignment`` picks the min-cost one-to-one assignment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from .points import point_sample, random_points

__all__ = [
    "MatchCosts",
    "RELEASE_MATCH_COSTS",
    "Target",
    "hungarian_match",
    "match_cost_matrix",
    "pairwise_dice_cost",
    "pairwise_sigmoid_ce_cost",
    "solve_assignment",
]

# A target is {"labels": [M] long (model class index 0..K-1), "masks": [M, V, H, W] bool/float}.
Target = dict


@dataclass(frozen=True)
class MatchCosts:
    """Weights of the matching cost terms and the number of sampled points.

    Defaults are Mask2Former's (class 2, mask 5, dice 5, 12544 points). The authors' release hard-codes the class
    cost at 1.0 (``RELEASE_MATCH_COSTS``).
    """

    cls: float = 2.0
    mask: float = 5.0
    dice: float = 5.0
    num_points: int = 12544

    def __post_init__(self) -> None:
        if self.cls == 0 and self.mask == 0 and self.dice == 0:
            raise ValueError("at least one matching cost weight must be non-zero")
        if self.num_points <= 0:
            raise ValueError(f"num_points must be positive, got {self.num_points}")


RELEASE_MATCH_COSTS = MatchCosts(cls=1.0, mask=5.0, dice=5.0, num_points=12544)


def pairwise_sigmoid_ce_cost(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of every (prediction, target) pair.

    Args:
        logits: [Q, P] predicted mask logits at P points.
        labels: [M, P] target values in [0, 1] at the same points.

    Returns:
        [Q, M]: ``mean_p BCEWithLogits(logits[q, p], labels[m, p])``.
    """
    num_points = logits.shape[1]
    pos = F.softplus(-logits)  # BCE against label 1
    neg = pos + logits  # BCE against label 0: softplus(x) = softplus(-x) + x
    # BCE is linear in the label, so the pairwise table is two matrix products.
    return (pos @ labels.T + neg @ (1.0 - labels).T) / num_points


def pairwise_dice_cost(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Dice loss (with +1 smoothing) of every (prediction, target) pair.

    Args:
        logits: [Q, P] predicted mask logits.
        labels: [M, P] target values in [0, 1].

    Returns:
        [Q, M]: ``1 - (2 s.t + 1) / (sum s + sum t + 1)`` with ``s = sigmoid(logits)``.
    """
    probs = logits.sigmoid()
    numerator = 2.0 * probs @ labels.T
    denominator = probs.sum(-1)[:, None] + labels.sum(-1)[None, :]
    return 1.0 - (numerator + 1.0) / (denominator + 1.0)


@torch.no_grad()
def match_cost_matrix(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    labels: torch.Tensor,
    masks: torch.Tensor,
    costs: MatchCosts = MatchCosts(),
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Matching cost of one sample.

    Args:
        class_logits: [Q, K+1] class logits (last = no object).
        mask_logits: [Q, V, h, w] mask logits of every view.
        labels: [M] long target classes in 0..K-1.
        masks: [M, V, H, W] target masks (any resolution; bool or float).
        costs: term weights and point count.
        generator: seeds the shared random points.

    Returns:
        [Q, M] float32 cost, on the logits' device.
    """
    probs = class_logits.float().softmax(-1)  # [Q, K+1]
    cost_class = -probs[:, labels.long()]  # [Q, M]
    num_queries, num_views = mask_logits.shape[:2]
    if masks.shape[1] != num_views:
        raise ValueError(f"targets have {masks.shape[1]} views but predictions have {num_views}")
    # One point set for the sample: every query and target is read at the same places in every view.
    pts = random_points(1, costs.num_points, device=mask_logits.device, generator=generator)
    target_pts = point_sample(masks.to(mask_logits.device).float(), pts.expand(masks.shape[0], -1, -1))
    pred_pts = point_sample(mask_logits.float(), pts.expand(num_queries, -1, -1))
    target_pts = target_pts.flatten(1)  # [M, V*P]
    pred_pts = pred_pts.flatten(1)  # [Q, V*P]
    return (
        costs.mask * pairwise_sigmoid_ce_cost(pred_pts, target_pts)
        + costs.dice * pairwise_dice_cost(pred_pts, target_pts)
        + costs.cls * cost_class
    )


def solve_assignment(cost: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Min-cost one-to-one assignment of rows to columns (scipy's Hungarian solver).

    Args:
        cost: [R, C] finite costs (R != C allowed).

    Returns:
        ``(rows, cols)`` int64 CPU tensors of length ``min(R, C)``, rows ascending.
    """
    cost_np = cost.detach().cpu().double().numpy() if isinstance(cost, torch.Tensor) else np.asarray(cost, float)
    if not np.isfinite(cost_np).all():
        raise ValueError("matching cost is not finite (NaN/inf in the class or mask logits)")
    rows, cols = linear_sum_assignment(cost_np)
    return torch.as_tensor(rows, dtype=torch.int64), torch.as_tensor(cols, dtype=torch.int64)


@torch.no_grad()
def hungarian_match(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    targets: Sequence[Target],
    costs: MatchCosts = MatchCosts(),
    generator: torch.Generator | None = None,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """One-to-one assignment of queries to targets, per sample.

    Args:
        class_logits: [B, Q, K+1].
        mask_logits: [B, Q, V, h, w].
        targets: B dicts ``{"labels": [M_b] long, "masks": [M_b, V, H, W]}``.
        costs: cost weights and point count.
        generator: seeds the point sampling (samples are drawn in batch order).

    Returns:
        B pairs ``(query_idx, target_idx)`` of int64 CPU tensors of length ``min(Q, M_b)``, sorted by query index
        (scipy's order); query ``query_idx[i]`` is matched to target ``target_idx[i]``.
    """
    if class_logits.shape[0] != len(targets) or mask_logits.shape[0] != len(targets):
        raise ValueError(f"batch of {class_logits.shape[0]} predictions but {len(targets)} targets")
    out: list[tuple[torch.Tensor, torch.Tensor]] = []
    for b, target in enumerate(targets):
        labels = target["labels"]
        if labels.numel() == 0:
            empty = torch.zeros(0, dtype=torch.int64)
            out.append((empty, empty.clone()))
            continue
        cost = match_cost_matrix(class_logits[b], mask_logits[b], labels, target["masks"], costs, generator)
        out.append(solve_assignment(cost))
    return out
