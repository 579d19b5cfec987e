"""Mask-guided depth continuity (the paper's "U->R", L_cont) on rendered depth.

Two selectable forms:

* ``"paper"``: for every pixel p of a segment, the squared distance of D(p) to the mean depth of its 4-neighbours
  that carry the same segment id, ``(D(p) - mean_{q in N_p} D(q))^2``; pixels with no such neighbour add nothing.
* ``"release"``: the authors' code, ``mean(|D[x+1] - D[x]| * same_x) + mean(|D[y+1] - D[y]| * same_y)``, where
  ``same`` marks neighbour pairs with the same segment id and the means run over all pairs, masked or not.

Segment ids are non-differentiable integers; pixels whose id equals ``ignore_id`` (default 0) never take part.
(The release treats its unassigned id 0 as one more segment and ignores only -1: pass ``ignore_id=-1`` with its
raw panoptic map to reproduce that.)
"""

from __future__ import annotations

from typing import Literal

import torch

__all__ = ["depth_continuity_loss", "paper_continuity", "release_continuity"]

Form = Literal["paper", "release"]


def _check(depth: torch.Tensor, segments: torch.Tensor) -> None:
    if depth.shape != segments.shape:
        raise ValueError(f"depth {tuple(depth.shape)} and segments {tuple(segments.shape)} must have the same shape")
    if depth.dim() < 2:
        raise ValueError(f"depth must be at least [H, W], got {tuple(depth.shape)}")


def release_continuity(depth: torch.Tensor, segments: torch.Tensor, ignore_id: int | None = 0) -> torch.Tensor:
    """L1 of same-segment first differences (authors' release).

    Args:
        depth: [..., H, W] rendered depth (e.g. [V, H, W] or [B, V, H, W]).
        segments: [..., H, W] integer segment ids, same shape.
        ignore_id: id that never forms a pair (None: every id counts).

    Returns:
        Scalar: ``mean(|dx| * same_x) + mean(|dy| * same_y)`` over all [..., H, W-1] and [..., H-1, W] pairs.
    """
    _check(depth, segments)
    seg = segments.detach()
    same_x = seg[..., :, 1:] == seg[..., :, :-1]
    same_y = seg[..., 1:, :] == seg[..., :-1, :]
    if ignore_id is not None:
        # equal ids, so testing one side of the pair suffices
        same_x &= seg[..., :, 1:] != ignore_id
        same_y &= seg[..., 1:, :] != ignore_id
    dx = (depth[..., :, 1:] - depth[..., :, :-1]).abs() * same_x
    dy = (depth[..., 1:, :] - depth[..., :-1, :]).abs() * same_y
    return _mean_or_zero(dx) + _mean_or_zero(dy)


def _mean_or_zero(x: torch.Tensor) -> torch.Tensor:
    # a 1-pixel-wide map has no pairs along that axis; contribute 0 rather than NaN
    return x.mean() if x.numel() else x.sum()


def paper_continuity(
    depth: torch.Tensor,
    segments: torch.Tensor,
    ignore_id: int | None = 0,
    reduction: Literal["mean", "sum"] = "mean",
) -> torch.Tensor:
    """Squared distance of each pixel's depth to the mean of its same-segment 4-neighbours (paper's Eq.).

    Args:
        depth: [..., H, W] rendered depth.
        segments: [..., H, W] integer segment ids, same shape.
        ignore_id: id whose pixels are neither centres nor neighbours (None: every id counts).
        reduction: ``"sum"`` is the paper's literal sum over segments and pixels; ``"mean"`` divides that sum by
            the number of pixels (all of them, as the release's mean does), so the weight does not scale with
            resolution.

    Returns:
        Scalar loss; gradient flows into both the centre and the neighbour depths.
    """
    _check(depth, segments)
    seg = segments.detach()
    valid = torch.ones_like(seg, dtype=torch.bool) if ignore_id is None else seg != ignore_id
    neighbour_sum = torch.zeros_like(depth)
    neighbour_cnt = torch.zeros_like(depth)
    # (centre slice, neighbour slice) for the four neighbours left, right, up, down
    shifts = (
        ((..., slice(None), slice(1, None)), (..., slice(None), slice(None, -1))),
        ((..., slice(None), slice(None, -1)), (..., slice(None), slice(1, None))),
        ((..., slice(1, None), slice(None)), (..., slice(None, -1), slice(None))),
        ((..., slice(None, -1), slice(None)), (..., slice(1, None), slice(None))),
    )
    for centre, nb in shifts:
        pair = (seg[centre] == seg[nb]) & valid[centre]
        neighbour_sum[centre] = neighbour_sum[centre] + depth[nb] * pair
        neighbour_cnt[centre] = neighbour_cnt[centre] + pair
    has_nb = neighbour_cnt > 0
    residual = torch.where(has_nb, depth - neighbour_sum / neighbour_cnt.clamp(min=1), torch.zeros_like(depth))
    total = residual.square().sum()
    if reduction == "sum":
        return total
    if reduction == "mean":
        return total / depth.numel()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


def depth_continuity_loss(
    depth: torch.Tensor,
    segments: torch.Tensor,
    form: Form = "release",
    ignore_id: int | None = 0,
) -> torch.Tensor:
    """L_cont in the chosen form (see the module docstring).

    Args:
        depth: [V, H, W] or [B, V, H, W] rendered depth of the context views.
        segments: same shape, integer segment (instance) ids; ``ignore_id`` (default 0) = no segment.
        form: ``"paper"`` (squared distance to the same-segment neighbour mean, mean-reduced) or ``"release"``.
        ignore_id: see above.

    Returns:
        Scalar loss.
    """
    if form == "paper":
        return paper_continuity(depth, segments, ignore_id, reduction="mean")
    if form == "release":
        return release_continuity(depth, segments, ignore_id)
    raise ValueError(f"form must be 'paper' or 'release', got {form!r}")
