"""Point-map supervision (our addition for training from scratch; weight 0 in the paper's recipe).

The paper fine-tunes a MASt3R-initialised backbone with photometric losses only. A network trained from scratch on
our synthetic rooms (the bundled tiny model) has no such prior, so we also regress the predicted point maps to the
ground-truth ones (depth unprojected with the GT intrinsics, moved into context view 1's frame with the GT poses),
DUSt3R-style: a scale-aware L1 on log-depth-normalised points over valid pixels.
"""

from __future__ import annotations

import torch


def gt_pointmaps(depths: torch.Tensor, intrinsics: torch.Tensor, extrinsics: torch.Tensor) -> torch.Tensor:
    """GT points in the reference frame.

    Args:
        depths: [B, V, H, W] metres (0 = invalid); intrinsics: [B, V, 3, 3] normalised;
        extrinsics: [B, V, 4, 4] camera-to-reference.
    Returns:
        [B, V, H, W, 3].
    """
    b, v, h, w = depths.shape
    ys, xs = torch.meshgrid(
        torch.arange(h, device=depths.device) + 0.5, torch.arange(w, device=depths.device) + 0.5, indexing="ij"
    )
    k = intrinsics.clone()
    k[..., 0, :] = k[..., 0, :] * w
    k[..., 1, :] = k[..., 1, :] * h
    pix = torch.stack([xs, ys, torch.ones_like(xs)], -1)  # [H, W, 3]
    rays = torch.einsum("bvij,hwj->bvhwi", torch.linalg.inv(k), pix)
    cam = rays * depths[..., None]
    return torch.einsum("bvij,bvhwj->bvhwi", extrinsics[..., :3, :3], cam) + extrinsics[..., None, None, :3, 3]


def pointmap_loss(
    pred: torch.Tensor, depths: torch.Tensor, intrinsics: torch.Tensor, extrinsics: torch.Tensor
) -> torch.Tensor:
    """Mean L1 between predicted and GT points over valid pixels, in metres.

    Args:
        pred: [B, V, H, W, 3] predicted points (reference frame); the rest as :func:`gt_pointmaps`.
    """
    gt = gt_pointmaps(depths, intrinsics, extrinsics)
    valid = depths > 0
    if not valid.any():
        return pred.sum() * 0.0
    return (pred - gt).abs().sum(-1)[valid].mean()
