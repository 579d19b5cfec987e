"""Depth metrics: AbsRel and RMSE after a least-squares scale-and-shift fit (as the authors' evaluator).

The fit ``g ~ s * d + t`` is solved over pixels with g > 0 (the only mask) with ``torch.linalg.lstsq`` (SVD driver),
then AbsRel = mean(|s d + t - g| / g) and RMSE = sqrt(mean((s d + t - g)^2)) over the same pixels.
"""

from __future__ import annotations

import math

import torch

from ..io.images import DEPTH_SCALE, UINT16_MAX

PNG_DEPTH_MAX = UINT16_MAX  # a 16-bit PNG holds at most 65535 (millimetres)


def authors_depth_units(depth: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """The authors' depth quantisation ``clip(int32(depth * scale * DEPTH_SCALE), 0, 65535)``: truncation.

    Args:
        depth: [..., H, W] float depth.
        scale: the authors' renderer multiplies predicted depth by 10; the GT uses 1.
    Returns:
        [..., H, W] int32 millimetres (what their evaluator writes into ``depth/`` and ``depth_gt/``).
    """
    d = depth.to(torch.float32)
    if scale != 1.0:
        d = d * torch.tensor(scale, dtype=torch.float32)
    mm = (d * DEPTH_SCALE).to(torch.int32)  # float->int truncates toward zero, as numpy's astype
    return mm.clamp(0, PNG_DEPTH_MAX)


def encode_depth_png(depth: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """The authors' depth PNG round trip: ``authors_depth_units(depth, scale) / DEPTH_SCALE``.

    Args:
        depth: [..., H, W] float depth.
        scale: the authors' renderer multiplies predicted depth by 10; the GT uses 1.
    Returns:
        [..., H, W] float32 depth in (scaled) metres as read back from the PNG. Multiplications are done
        in float32 like the authors' numpy code, so e.g. 0.3 m may come back as 0.299 m (truncation).
    """
    return authors_depth_units(depth, scale).to(torch.float32) / DEPTH_SCALE


def fit_scale_and_shift(pred: torch.Tensor, gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares (scale, shift) so that ``scale * pred + shift ~ gt`` over gt > 0.

    Args:
        pred, gt: [H, W] float tensors of the same dtype.
    Returns:
        scalar tensors (scale, shift).
    """
    valid = gt > 0
    p = pred[valid]
    g = gt[valid]
    a = torch.stack([p, torch.ones_like(p)], dim=1)
    # gelsd (SVD), not the CPU default gelsy: on a rank-deficient system (a constant or empty predicted depth)
    # gelsy returned a different, mostly wrong, answer on every call; gelsd gives the minimum-norm solution
    # (scale 0, shift mean(gt)) every time, and agrees with gelsy to float rounding on full-rank systems.
    sol = torch.linalg.lstsq(a, g, driver="gelsd").solution
    return sol[0], sol[1]


def depth_errors(pred: torch.Tensor, gt: torch.Tensor) -> tuple[float, float]:
    """(AbsRel, RMSE) of one image after the scale-and-shift fit; NaN when gt has no valid pixel.

    Args:
        pred: [H, W] predicted depth (any scale).
        gt: [H, W] ground-truth depth, 0 = invalid.
    """
    if pred.shape != gt.shape:
        raise ValueError(f"depth shapes differ: {tuple(pred.shape)} vs {tuple(gt.shape)}")
    valid = gt > 0
    if int(valid.sum()) == 0:
        return math.nan, math.nan
    scale, shift = fit_scale_and_shift(pred, gt)
    aligned = pred * scale + shift
    diff = aligned[valid] - gt[valid]
    absrel = torch.mean(torch.abs(diff) / gt[valid])
    rmse = torch.sqrt(torch.mean(diff**2))
    return float(absrel.item()), float(rmse.item())
