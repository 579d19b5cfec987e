"""Photometric loss on rendered target views (the paper's lambda_1 term): MSE (the release's choice) or L1."""

from __future__ import annotations

from typing import Literal

import torch

__all__ = ["photometric_loss"]

Kind = Literal["mse", "l1"]


def photometric_loss(
    rendered: torch.Tensor,
    target: torch.Tensor,
    kind: Kind = "mse",
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean per-element image error.

    Args:
        rendered: [..., 3, H, W] rendered colours (e.g. [B, N, 3, H, W] for N target views), in [0, 1].
        target: same shape, ground-truth colours.
        kind: ``"mse"`` (mean squared error, as the authors train) or ``"l1"`` (mean absolute error).
        valid: optional [..., 1 or 3, H, W] mask broadcastable to the images; the mean then runs over valid
            elements only.

    Returns:
        Scalar loss.
    """
    if rendered.shape != target.shape:
        raise ValueError(f"rendered {tuple(rendered.shape)} and target {tuple(target.shape)} differ in shape")
    if kind not in ("mse", "l1"):
        raise ValueError(f"kind must be 'mse' or 'l1', got {kind!r}")
    diff = rendered - target.to(rendered.dtype)
    err = diff.square() if kind == "mse" else diff.abs()
    if valid is None:
        return err.mean()
    weight = valid.to(rendered.dtype).expand_as(err)
    return (err * weight).sum() / weight.sum().clamp(min=1.0)
