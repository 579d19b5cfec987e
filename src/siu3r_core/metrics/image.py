"""Image metrics: PSNR and SSIM through torchmetrics (the authors' arguments), LPIPS when weights exist.

All functions score one image pair at a time, as the authors' evaluator does, so the reported numbers
are means over images.
"""

from __future__ import annotations

import importlib
from typing import Callable

import torch

LpipsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``lpips(pred, gt)``: [1, 3, H, W] float images in [0, 1] -> distance (scalar or [1] tensor)."""


def authors_rgb_uint8(rgb: torch.Tensor) -> torch.Tensor:
    """The authors' RGB quantisation ``(x * 255).astype(uint8)``: truncation, not rounding, clamped to 0..255.

    Args:
        rgb: [..., 3] float in [0, 1].
    Returns:
        same shape, uint8 (what their evaluator writes into ``rgb/`` and ``rgb_gt/``).
    """
    x = rgb.to(torch.float32) * 255  # float32 product, like numpy's float32 * 255
    return x.clamp(0, 255).to(torch.uint8)


def encode_rgb_uint8(rgb: torch.Tensor) -> torch.Tensor:
    """The authors' RGB PNG round trip: ``(x * 255).astype(uint8) / 255`` (truncation, not rounding).

    Values are clamped to [0, 255] first (out-of-range float->uint8 casts are undefined in numpy).
    Args:
        rgb: [..., 3] float in [0, 1].
    Returns:
        same shape, float32 multiples of 1/255.
    """
    return authors_rgb_uint8(rgb).to(torch.float32) / 255.0


def _to_nchw(img: torch.Tensor) -> torch.Tensor:
    """[H, W, 3] -> [1, 3, H, W] float32."""
    return img.to(torch.float32).permute(2, 0, 1).unsqueeze(0).contiguous()


def psnr(pred: torch.Tensor, gt: torch.Tensor, range_is_gt_max: bool) -> float:
    """PSNR of one image pair with torchmetrics ``PeakSignalNoiseRatio``.

    Args:
        pred, gt: [H, W, 3] float in [0, 1].
        range_is_gt_max: the authors' ``data_range=None`` behaviour (torchmetrics 1.7: state min/max start at
            0, so the peak is max(gt)); False uses the true range 1.0.
    """
    from torchmetrics.image import PeakSignalNoiseRatio

    g = _to_nchw(gt)
    # torchmetrics >= 1.8 needs an explicit range; max(gt) as a float32 scalar is what 1.7.3 computed
    data_range = float(torch.maximum(g.max(), torch.zeros((), dtype=g.dtype))) if range_is_gt_max else 1.0
    metric = PeakSignalNoiseRatio(data_range=data_range, sync_on_compute=False)
    metric.update(_to_nchw(pred), g)
    return float(metric.compute().item())


def ssim(pred: torch.Tensor, gt: torch.Tensor, range_from_data: bool) -> float:
    """SSIM of one image pair with torchmetrics defaults (Gaussian kernel 11, sigma 1.5, k1 0.01, k2 0.03).

    ``range_from_data``: the authors' ``data_range=None`` (max of the pred and gt value ranges);
    False uses 1.0.
    """
    from torchmetrics.image import StructuralSimilarityIndexMeasure

    metric = StructuralSimilarityIndexMeasure(data_range=None if range_from_data else 1.0, sync_on_compute=False)
    metric.update(_to_nchw(pred), _to_nchw(gt))
    return float(metric.compute().item())


def lpips_score(fn: LpipsFn, pred: torch.Tensor, gt: torch.Tensor) -> float:
    """LPIPS distance of one [H, W, 3] pair through ``fn`` (inputs in [0, 1], i.e. ``normalize=True``)."""
    with torch.no_grad():
        out = fn(_to_nchw(pred), _to_nchw(gt))
    return float(torch.as_tensor(out).reshape(-1)[0].item())


def load_lpips_scorer(
    vgg_path: str | None = None, heads_path: str | None = None, device: str = "cpu"
) -> tuple[LpipsFn | None, str]:
    """Build the training issue's LPIPS-VGG (``siu3r_core.losses.lpips``), imported lazily.

    Args:
        vgg_path, heads_path: torchvision ``vgg16-397923af.pth`` and LPIPS ``vgg.pth`` heads; None = look in
            the torch hub cache (never downloads).
    Returns:
        (fn, status): the network or None, and ``"ok"`` or a one-line reason why LPIPS is unavailable.
        LPIPS is never silently replaced by 0: without a network the scorer reports it as unavailable.
    """
    try:
        mod = importlib.import_module("siu3r_core.losses.lpips")
    except Exception as exc:  # absent module or a failing import: both mean "unavailable"
        return None, f"unavailable: siu3r_core.losses.lpips cannot be imported ({type(exc).__name__}: {exc})"
    try:
        if hasattr(mod, "lpips_available") and not mod.lpips_available(vgg_path, heads_path):
            return None, "unavailable: LPIPS-VGG weights not found (vgg16-397923af.pth and LPIPS vgg.pth heads)"
        net = mod.load_lpips_vgg(vgg_path, heads_path, device=device, warn=False)
    except Exception as exc:  # unreadable or malformed weight files
        return None, f"unavailable: {type(exc).__name__}: {exc}"
    if net is None:
        return None, "unavailable: LPIPS-VGG weights not found"

    def fn(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        return net(pred.to(device), gt.to(device), normalize=True)

    return fn, "ok"
