"""Binning of projected Gaussians into square screen tiles (plain PyTorch, any device, no gradient)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class TileBins:
    """Per-tile Gaussian lists, front to back.

    Attributes:
        tile_size: tile side in pixels.
        tiles_x, tiles_y: number of tiles along x and y (row-major tile id = ty * tiles_x + tx).
        starts: [tiles_x * tiles_y + 1] int64 offsets into ``ids``.
        ids: [I] int64 Gaussian indices (into the projected arrays); within a tile sorted by depth.
    """

    tile_size: int
    tiles_x: int
    tiles_y: int
    starts: Tensor
    ids: Tensor

    @property
    def num_tiles(self) -> int:
        return self.tiles_x * self.tiles_y


def pixel_boxes(means2d: Tensor, extents: Tensor, width: int, height: int) -> Tensor:
    """Inclusive pixel ranges [M, 4] (u0, u1, v0, v1) whose centres (u + 0.5) lie within mean +- extent.

    Empty boxes (off screen) have u0 > u1 or v0 > v1.
    """
    m = means2d.detach()
    u0 = torch.ceil(m[:, 0] - extents[:, 0] - 0.5).clamp_min(0)
    u1 = torch.floor(m[:, 0] + extents[:, 0] - 0.5).clamp_max(width - 1)
    v0 = torch.ceil(m[:, 1] - extents[:, 1] - 0.5).clamp_min(0)
    v1 = torch.floor(m[:, 1] + extents[:, 1] - 0.5).clamp_max(height - 1)
    return torch.stack([u0, u1, v0, v1], -1).to(torch.int64)


@torch.no_grad()
def bin_gaussians(
    means2d: Tensor, extents: Tensor, order: Tensor, width: int, height: int, tile_size: int = 16
) -> TileBins:
    """Assign every Gaussian to the tiles its 3-sigma box overlaps.

    Args:
        means2d: [M, 2] pixel coordinates.
        extents: [M, 2] box half sides in pixels.
        order: [M] front-to-back permutation (from ``sort_by_depth``).
        width, height: image size.
        tile_size: tile side in pixels.
    Returns:
        ``TileBins`` whose per-tile lists keep the ``order`` (so they are depth sorted).
    """
    device = means2d.device
    tiles_x = (width + tile_size - 1) // tile_size
    tiles_y = (height + tile_size - 1) // tile_size
    n_tiles = tiles_x * tiles_y
    box = pixel_boxes(means2d[order], extents[order], width, height)
    tx0, tx1 = box[:, 0] // tile_size, box[:, 1] // tile_size
    ty0, ty1 = box[:, 2] // tile_size, box[:, 3] // tile_size
    nx = (tx1 - tx0 + 1).clamp_min(0)
    ny = (ty1 - ty0 + 1).clamp_min(0)
    empty = (box[:, 0] > box[:, 1]) | (box[:, 2] > box[:, 3])
    counts = torch.where(empty, torch.zeros_like(nx), nx * ny)
    total = int(counts.sum())
    if total == 0:
        return TileBins(
            tile_size,
            tiles_x,
            tiles_y,
            torch.zeros(n_tiles + 1, dtype=torch.int64, device=device),
            torch.zeros(0, dtype=torch.int64, device=device),
        )
    rank = torch.repeat_interleave(torch.arange(len(counts), device=device), counts)
    first = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=device) - first[rank]
    tile = (ty0[rank] + local // nx[rank]) * tiles_x + tx0[rank] + local % nx[rank]
    # stable sort by tile keeps the depth order inside each tile
    tile_sorted, perm = torch.sort(tile, stable=True)
    ids = order[rank[perm]]
    per_tile = torch.bincount(tile_sorted, minlength=n_tiles)
    starts = torch.zeros(n_tiles + 1, dtype=torch.int64, device=device)
    starts[1:] = torch.cumsum(per_tile, 0)
    return TileBins(tile_size, tiles_x, tiles_y, starts, ids)
