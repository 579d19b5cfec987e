"""Optional CUDA backend: ``gsplat.rasterization`` (``pip install siu3r[cuda]``), imported lazily.

Differences from the torch / numba backends, all inside gsplat's CUDA kernels: alpha is clamped at 0.999
(not 0.99), and every pixel of a tile the Gaussian's radius box touches is evaluated (no exact 3-sigma ellipse
test), so images agree to about 1e-2, not to float precision.
"""

from __future__ import annotations

import importlib.util

import torch
from torch import Tensor


def gsplat_available() -> bool:
    """True when the ``gsplat`` package can be imported (does not import it)."""
    return importlib.util.find_spec("gsplat") is not None


def rasterize_gsplat(
    means: Tensor,
    quats: Tensor | None,
    scales: Tensor | None,
    covars: Tensor | None,
    opacities: Tensor,
    colors: Tensor | None,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    features: Tensor | None,
    background: Tensor | None,
    feature_background: Tensor | None,
    near: float,
    far: float,
    eps2d: float,
) -> tuple[Tensor | None, Tensor, Tensor, Tensor | None]:
    """One ``gsplat.rasterization`` call with colours and features stacked as channels, mode "RGB+D".

    Args:
        colors: [C, N, 3] post-activation colours per camera (SH already evaluated by the caller) or None.
        features: [N, D] or None.
        background, feature_background: [3] / [D] or None.
        Other arguments as in ``rasterize``.
    Returns:
        rgb [C, H, W, 3] or None, accumulated depth [C, H, W], alpha [C, H, W], features [C, H, W, D] or None.
    """
    import gsplat

    n_cam, n = viewmats.shape[0], means.shape[0]
    parts, bgs = [], []
    if colors is not None:
        parts.append(colors)
        bgs.append(background if background is not None else colors.new_zeros(3))
    if features is not None:
        parts.append(features[None].expand(n_cam, n, features.shape[1]))
        bgs.append(feature_background if feature_background is not None else features.new_zeros(features.shape[1]))
    if not parts:  # depth / alpha only: gsplat still needs one colour channel
        parts.append(means.new_zeros(n_cam, n, 1))
        bgs.append(means.new_zeros(1))
    stacked = torch.cat(parts, -1)
    backgrounds = torch.cat(bgs, -1)[None].expand(n_cam, -1).contiguous()
    if covars is not None:
        quats = scales = None
    out, alphas, _meta = gsplat.rasterization(
        means,
        quats,
        scales,
        opacities,
        stacked,
        viewmats,
        Ks,
        width,
        height,
        near_plane=near,
        far_plane=far,
        eps2d=eps2d,
        sh_degree=None,
        backgrounds=backgrounds,
        render_mode="RGB+D",
        covars=covars,
        rasterize_mode="classic",
    )
    pos = 0
    rgb = feats = None
    if colors is not None:
        rgb, pos = out[..., 0:3], 3
    if features is not None:
        feats = out[..., pos : pos + features.shape[1]]
    return rgb, out[..., -1], alphas[..., 0], feats
