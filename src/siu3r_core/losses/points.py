"""Point sampling for the mask losses (PointRend style), seeded through an optional ``torch.Generator``.

Coordinates are (x, y) in [0, 1] x [0, 1] over the whole map, so masks of different resolutions (predicted
h x w, ground truth H x W) are sampled at the same physical locations without resizing either.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["point_sample", "random_points", "sample_uncertain_points", "uncertainty"]


def random_points(
    n: int, num_points: int, *, device: torch.device | str, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Uniform random coordinates.

    Returns:
        [n, num_points, 2] float32 (x, y) in [0, 1), on ``device``. Drawn on the generator's device (so a CPU
        generator gives the same points whatever device the masks live on), then moved.
    """
    gen_device = generator.device if generator is not None else device
    pts = torch.rand(n, num_points, 2, generator=generator, device=gen_device)
    return pts.to(device)


def point_sample(features: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample feature maps at normalised coordinates.

    Args:
        features: [N, C, H, W] maps (masks are passed with C = views or C = 1).
        coords: [N, P, 2] (x, y) in [0, 1].

    Returns:
        [N, C, P]. Outside [0, 1] the map reads as zero; ``align_corners=False`` so (0, 0) is the outer corner
        of the top-left pixel, as in Mask2Former.
    """
    grid = (2.0 * coords - 1.0).unsqueeze(2).to(features.dtype)  # [N, P, 1, 2]
    out = F.grid_sample(features, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.squeeze(3)


def uncertainty(logits: torch.Tensor) -> torch.Tensor:
    """Mask2Former's point uncertainty: -|logit| (largest at the decision boundary, logit 0)."""
    return -logits.abs()


@torch.no_grad()
def sample_uncertain_points(
    logits: torch.Tensor,
    num_points: int,
    oversample_ratio: float,
    importance_sample_ratio: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Importance sampling of training points: most uncertain of an oversampled random set, plus fresh random ones.

    Args:
        logits: [N, 1, h, w] mask logits (one map per row).
        num_points: P, points returned per row.
        oversample_ratio: draw ``int(P * oversample_ratio)`` candidates per row.
        importance_sample_ratio: keep the ``int(P * ratio)`` most uncertain candidates; the rest are uniform.

    Returns:
        [N, P, 2] (x, y) in [0, 1], no gradient.
    """
    n = logits.shape[0]
    num_candidates = int(num_points * oversample_ratio)
    num_uncertain = int(importance_sample_ratio * num_points)
    num_random = num_points - num_uncertain
    candidates = random_points(n, num_candidates, device=logits.device, generator=generator)
    scores = uncertainty(point_sample(logits, candidates))[:, 0, :]  # [N, num_candidates]
    # only the chosen set matters (losses average over points), so skip topk's costly sort
    top = torch.topk(scores, k=num_uncertain, dim=1, sorted=False).indices  # [N, num_uncertain]
    chosen = torch.gather(candidates, 1, top.unsqueeze(-1).expand(-1, -1, 2))
    if num_random > 0:
        extra = random_points(n, num_random, device=logits.device, generator=generator)
        chosen = torch.cat([chosen, extra], dim=1)
    return chosen
