"""Multi-scale deformable attention (Deformable DETR), pure PyTorch.

One module serves both users in SIU3R:

* the ViT-adapter extractors (one value level: the ViT patch grid; queries are the spatial-prior tokens);
* the Mask2Former pixel-decoder encoder (three value levels; queries are the same flattened tokens).

The sampling is done with ``grid_sample`` (bilinear, zero padding, ``align_corners=False``), level by level, which
is the arithmetic of the reference implementation; no CUDA kernel is needed. Parameter names
(``sampling_offsets``, ``attention_weights``, ``value_proj``, ``output_proj``) follow the released state dict.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["MSDeformAttn", "multi_scale_deformable_attention", "grid_reference_points"]


def grid_reference_points(shapes: Sequence[tuple[int, int]], device: torch.device | None = None) -> Tensor:
    """Pixel-centre reference points of a list of grids, normalised to [0, 1].

    Args:
        shapes: ``[(h_l, w_l), ...]`` grid sizes, concatenated in this order.
        device: device of the result.

    Returns:
        ``[1, sum_l h_l*w_l, 2]`` float32 points in (x, y) order, row-major per grid.
    """
    pts = []
    for h, w in shapes:
        ys = torch.linspace(0.5, h - 0.5, h, dtype=torch.float32, device=device)
        xs = torch.linspace(0.5, w - 0.5, w, dtype=torch.float32, device=device)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        # divide after flattening, as the reference does (keeps the float32 rounding identical)
        pts.append(torch.stack((gx.reshape(-1)[None] / w, gy.reshape(-1)[None] / h), -1))
    return torch.cat(pts, 1)


def multi_scale_deformable_attention(
    value: Tensor,
    spatial_shapes: Sequence[tuple[int, int]],
    sampling_locations: Tensor,
    attention_weights: Tensor,
) -> Tensor:
    """Bilinearly sample every head's value maps at the given locations and mix them.

    Args:
        value: ``[B, S, nH, Dh]`` with ``S = sum_l h_l*w_l`` (levels concatenated, row-major).
        spatial_shapes: ``[(h_l, w_l)]`` for the ``nL`` levels.
        sampling_locations: ``[B, Lq, nH, nL, nP, 2]`` in [0, 1] (x, y), (0, 0) = top-left image corner.
        attention_weights: ``[B, Lq, nH, nL, nP]``, softmax-normalised over ``nL*nP``.

    Returns:
        ``[B, Lq, nH*Dh]``.
    """
    b, _, n_heads, d_head = value.shape
    _, n_q, _, n_levels, n_points, _ = sampling_locations.shape
    values = value.split([h * w for h, w in spatial_shapes], dim=1)
    grids = 2.0 * sampling_locations - 1.0  # grid_sample wants [-1, 1]
    # [B*nH, 1, Lq, nL, nP]
    weights = attention_weights.transpose(1, 2).reshape(b * n_heads, 1, n_q, n_levels, n_points)
    # inference: sample x weight written level by level into one [B*nH, Dh, Lq, nL, nP] buffer (no stacked copy
    # of the samples); with autograd (out= is not differentiable) the samples are stacked first. Same numbers.
    direct = not (
        torch.is_grad_enabled()
        and (value.requires_grad or attention_weights.requires_grad or sampling_locations.requires_grad)
    )
    prods, sampled_all = None, []
    for lvl, (h, w) in enumerate(spatial_shapes):
        # [B, h*w, nH, Dh] -> [B*nH, Dh, h, w]
        v = values[lvl].flatten(2).transpose(1, 2).reshape(b * n_heads, d_head, h, w)
        # [B, Lq, nH, nP, 2] -> [B*nH, Lq, nP, 2]
        g = grids[:, :, :, lvl].transpose(1, 2).flatten(0, 1)
        sampled = F.grid_sample(v, g, mode="bilinear", padding_mode="zeros", align_corners=False)
        if not direct:
            sampled_all.append(sampled)
            continue
        if prods is None:
            prods = sampled.new_empty(*sampled.shape[:3], n_levels, n_points)
        torch.mul(sampled, weights[..., lvl, :], out=prods[..., lvl, :])
    if not direct:
        prods = torch.stack(sampled_all, dim=-2) * weights
    # one sum over the nL*nP products, in the reference's order
    out = prods.flatten(-2).sum(-1)
    return out.view(b, n_heads * d_head, n_q).transpose(1, 2).contiguous()


class MSDeformAttn(nn.Module):
    """Multi-scale deformable attention layer.

    Args:
        d_model: channel width C of queries and values.
        n_levels: number of value levels nL.
        n_heads: heads nH (C must be divisible by nH).
        n_points: sampling points per head and level nP.
    """

    def __init__(self, d_model: int = 256, n_levels: int = 4, n_heads: int = 8, n_points: int = 4) -> None:
        super().__init__()
        if d_model % n_heads != 0:
            raise ValueError(f"d_model ({d_model}) must be divisible by n_heads ({n_heads})")
        self.d_model = d_model
        self.n_levels = n_levels
        self.n_heads = n_heads
        self.n_points = n_points
        self.sampling_offsets = nn.Linear(d_model, n_heads * n_levels * n_points * 2)
        self.attention_weights = nn.Linear(d_model, n_heads * n_levels * n_points)
        self.value_proj = nn.Linear(d_model, d_model)
        self.output_proj = nn.Linear(d_model, d_model)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Deformable-DETR init: offsets start on a per-head ring (radius = point index), uniform weights.

        A no-op on the meta device (a model built there adopts checkpoint tensors; initialising meta tensors
        costs seconds of Python dispatch and produces nothing)."""
        if self.sampling_offsets.weight.is_meta:
            return
        nn.init.constant_(self.sampling_offsets.weight, 0.0)
        thetas = torch.arange(self.n_heads, dtype=torch.float32) * (2.0 * math.pi / self.n_heads)
        grid = torch.stack([thetas.cos(), thetas.sin()], -1)
        grid = (grid / grid.abs().max(-1, keepdim=True)[0]).view(self.n_heads, 1, 1, 2)
        grid = grid.repeat(1, self.n_levels, self.n_points, 1)
        for i in range(self.n_points):
            grid[:, :, i, :] *= i + 1
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.view(-1))
        nn.init.constant_(self.attention_weights.weight, 0.0)
        nn.init.constant_(self.attention_weights.bias, 0.0)
        nn.init.xavier_uniform_(self.value_proj.weight)
        nn.init.constant_(self.value_proj.bias, 0.0)
        nn.init.xavier_uniform_(self.output_proj.weight)
        nn.init.constant_(self.output_proj.bias, 0.0)

    def forward(
        self,
        query: Tensor,
        reference_points: Tensor,
        value_input: Tensor,
        spatial_shapes: Sequence[tuple[int, int]],
        padding_mask: Tensor | None = None,
    ) -> Tensor:
        """Attend from every query to ``nP`` learned offsets around its reference point on each level.

        Args:
            query: ``[B, Lq, C]`` (positional embeddings already added by the caller).
            reference_points: ``[B or 1, Lq, nL, 2]`` in [0, 1], (x, y).
            value_input: ``[B, S, C]``, ``S = sum_l h_l*w_l``.
            spatial_shapes: ``[(h_l, w_l)]``, ``nL`` entries.
            padding_mask: optional ``[B, S]`` bool, True where the value is padding (zeroed).

        Returns:
            ``[B, Lq, C]``.
        """
        b, n_q, _ = query.shape
        _, n_in, _ = value_input.shape
        if sum(h * w for h, w in spatial_shapes) != n_in:
            raise ValueError("spatial_shapes do not match the value sequence length")
        value = self.value_proj(value_input)
        if padding_mask is not None:
            value = value.masked_fill(padding_mask[..., None], 0.0)
        value = value.view(b, n_in, self.n_heads, self.d_model // self.n_heads)
        offsets = self.sampling_offsets(query).view(b, n_q, self.n_heads, self.n_levels, self.n_points, 2)
        weights = self.attention_weights(query).view(b, n_q, self.n_heads, self.n_levels * self.n_points)
        weights = F.softmax(weights, -1).view(b, n_q, self.n_heads, self.n_levels, self.n_points)
        # offsets are in pixels of each level: normalise by (w, h)
        normalizer = torch.tensor(
            [[float(w), float(h)] for h, w in spatial_shapes], dtype=offsets.dtype, device=offsets.device
        )
        ref = reference_points.to(offsets.dtype)[:, :, None, :, None, :]
        locations = ref + offsets / normalizer[None, None, None, :, None, :]
        out = multi_scale_deformable_attention(value, spatial_shapes, locations, weights)
        return self.output_proj(out)
