"""Plain-PyTorch tile compositor: the reference twin of the fast kernels (any device, autograd).

Every pixel of a 16x16 tile evaluates every Gaussian binned to that tile (dense [tiles, pixels, K] tensors),
then transmittance comes from a cumulative product. Simple and device-agnostic, but memory heavy: the tiles are
processed in chunks of at most ``max_pairs`` (pixel, Gaussian) pairs so the forward temporaries stay bounded,
and with ``checkpoint=True`` (what ``rasterize`` uses off the CPU) each chunk is recomputed in the backward
instead of keeping its intermediates.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .projection import ALPHA_MAX, ALPHA_MIN, SIGMA_CUTOFF, T_MIN
from .tiles import TileBins


def blend_weights(sigma: Tensor, opacity: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Front-to-back compositing weights along the last axis (Gaussians sorted by depth).

    Rules (3DGS): alpha = min(0.99, o exp(-sigma)); a pair outside the 3-sigma ellipse or with alpha < 1/255 is
    skipped; a pixel stops before the first Gaussian that would bring its transmittance below 1e-4.

    Args:
        sigma: [..., K] 0.5 d^T conic d.
        opacity: [..., K] (broadcastable).
        valid: [..., K] bool, False for padding.
    Returns:
        weights [..., K] (alpha_i T_i) and final transmittance [...].
    """
    alpha = torch.clamp_max(opacity * torch.exp(-sigma), ALPHA_MAX)
    ok = valid & (sigma <= SIGMA_CUTOFF) & (sigma >= 0) & (alpha >= ALPHA_MIN)
    alpha = torch.where(ok, alpha, torch.zeros_like(alpha))
    one_minus = 1.0 - alpha
    t_after = torch.cumprod(one_minus, -1)
    # transmittance is non-increasing, so "included" is a prefix: everything before the first stop
    include = (t_after >= T_MIN).detach()
    t_before = torch.cat([torch.ones_like(t_after[..., :1]), t_after[..., :-1]], -1)
    weights = alpha * t_before * include
    t_final = torch.prod(torch.where(include, one_minus, torch.ones_like(one_minus)), -1)
    return weights, t_final


def _composite_chunk(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    channels: Tensor,
    background: Tensor,
    g: Tensor,
    valid: Tensor,
    px: Tensor,
    py: Tensor,
) -> tuple[Tensor, Tensor]:
    """One chunk of T tiles: g [T, K] Gaussian ids (valid [T, K]), pixel centres px, py [T, P].

    Returns:
        out [T, P, C] and final transmittance [T, P].
    """
    dtype = channels.dtype
    m, con = means2d[g], conics[g]  # [T, K, 2], [T, K, 3]
    dx = m[:, None, :, 0] - px[:, :, None].to(dtype)  # [T, P, K]
    dy = m[:, None, :, 1] - py[:, :, None].to(dtype)
    sigma = 0.5 * (con[:, None, :, 0] * dx * dx + con[:, None, :, 2] * dy * dy) + con[:, None, :, 1] * dx * dy
    w, t_final = blend_weights(sigma, opacities[g][:, None, :], valid[:, None, :])
    return torch.einsum("tpk,tkc->tpc", w, channels[g]) + t_final[..., None] * background, t_final


def composite_torch(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    channels: Tensor,
    background: Tensor,
    bins: TileBins,
    width: int,
    height: int,
    max_pairs: int = 1 << 22,
    checkpoint: bool = False,
) -> tuple[Tensor, Tensor]:
    """Alpha-composite C channels of M projected Gaussians.

    Args:
        means2d: [M, 2] pixel coordinates (pixel centres at integer + 0.5).
        conics: [M, 3] inverse 2D covariances (a, b, c).
        opacities: [M].
        channels: [M, C] values to blend (colour, depth, features...).
        background: [C] added with the final transmittance.
        bins: depth-sorted tile lists.
        width, height: image size.
        max_pairs: chunk size in (pixel, Gaussian) pairs.
        checkpoint: recompute each chunk in the backward instead of keeping its [T, P, K] intermediates
            (memory bounded by one chunk, about one extra forward of time).
    Returns:
        out [H, W, C] = sum_i w_i c_i + T bg, and final transmittance T [H, W].
    """
    ts = bins.tile_size
    device, dtype = channels.device, channels.dtype
    n_ch = channels.shape[1]
    n_pix = ts * ts
    counts = (bins.starts[1:] - bins.starts[:-1]).cpu()
    local = torch.arange(n_pix, device=device)
    tile_ids = torch.arange(bins.num_tiles, device=device)
    use_ckpt = (
        checkpoint
        and torch.is_grad_enabled()
        and any(t.requires_grad for t in (means2d, conics, opacities, channels, background))
    )
    outs, trans = [], []
    t0 = 0
    while t0 < bins.num_tiles:
        # grow the chunk while the padded pair count stays under budget
        t1, k_max = t0 + 1, int(counts[t0])
        while t1 < bins.num_tiles and (t1 + 1 - t0) * n_pix * max(k_max, int(counts[t1])) <= max_pairs:
            k_max = max(k_max, int(counts[t1]))
            t1 += 1
        tiles = tile_ids[t0:t1]
        px = ((tiles % bins.tiles_x) * ts)[:, None] + (local % ts)[None] + 0.5  # [T, P]
        py = ((tiles // bins.tiles_x) * ts)[:, None] + (local // ts)[None] + 0.5
        if k_max == 0:
            outs.append(background.expand(len(tiles), n_pix, n_ch))
            trans.append(torch.ones(len(tiles), n_pix, device=device, dtype=dtype))
            t0 = t1
            continue
        k = torch.arange(k_max, device=device)
        pos = bins.starts[t0:t1, None] + k[None]
        valid = k[None] < (bins.starts[t0 + 1 : t1 + 1] - bins.starts[t0:t1])[:, None]  # [T, K]
        g = bins.ids[torch.where(valid, pos, torch.zeros_like(pos)).clamp_max(max(len(bins.ids) - 1, 0))]
        args = (means2d, conics, opacities, channels, background, g, valid, px, py)
        if use_ckpt:
            out, t_final = torch.utils.checkpoint.checkpoint(_composite_chunk, *args, use_reentrant=False)
        else:
            out, t_final = _composite_chunk(*args)
        outs.append(out)
        trans.append(t_final)
        t0 = t1
    tiles_out = torch.cat(outs, 0).reshape(bins.tiles_y, bins.tiles_x, ts, ts, n_ch)
    image = tiles_out.permute(0, 2, 1, 3, 4).reshape(bins.tiles_y * ts, bins.tiles_x * ts, n_ch)
    t_img = torch.cat(trans, 0).reshape(bins.tiles_y, bins.tiles_x, ts, ts).permute(0, 2, 1, 3)
    t_img = t_img.reshape(bins.tiles_y * ts, bins.tiles_x * ts)
    return image[:height, :width], t_img[:height, :width]
