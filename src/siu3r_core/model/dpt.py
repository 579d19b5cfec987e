"""DPT dense-prediction heads on the decoder tokens: pts3d regression and Gaussian parameters.

Both heads share one trunk (module names equal the authors' keys under ``<head>.dpt.``):

* ``act_postprocess[0..3]``: four token maps (hooks into the backbone's token list) reshaped to the patch
  grid, 1x1 conv to ``layer_dims[i]``, then resampled to strides 4 / 8 / 16 / 32 of the image
  (ConvT k4 s4, ConvT k2 s2, identity, conv3x3 s2);
* ``scratch.layer{1..4}_rn``: 3x3 convs (no bias) to ``feature_dim``; ``scratch.layer_rn`` is a ModuleList
  holding the *same* four modules (tied keys, as in the release);
* ``scratch.refinenet{4..1}``: RefineNet fusion blocks (two residual conv units, x2 bilinear upsampling with
  align_corners, 1x1 out-conv), coarse to fine, giving a stride-2 map.

Heads:

* :class:`PointHead` (``downstream_head*``): conv3x3 -> x2 bilinear -> conv3x3 -> ReLU -> conv1x1 (3 ch), then
  the "exp" depth mode: pts = xyz / |xyz| * expm1(|xyz|). Output [B, H, W, 3] in view 0's camera frame.
* :class:`GaussianParamHead` (``gaussian_param_head*``): the stride-2 map is upsampled x2 (bilinear,
  align_corners) and added to ``input_merger`` (conv7x7 + ReLU of the view's RGB), then conv3x3 (no bias) ->
  ReLU -> Dropout(0.1) -> conv1x1 to the raw Gaussian channels. Output [B, C_raw, H, W].
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def _fast_path(x: torch.Tensor) -> bool:
    """Inference under bf16 autocast on a channels-last 4D input (the model's fast mode)."""
    dev = x.device.type
    return (
        not torch.is_grad_enabled()
        and x.dim() == 4
        and torch.is_autocast_enabled(dev)
        and torch.get_autocast_dtype(dev) == torch.bfloat16
        and x.is_contiguous(memory_format=torch.channels_last)
    )


class _CachedBF16Weight:
    """Mixin: a cached bfloat16 channels-last copy of ``weight`` (and bias), rebuilt when the weight changes."""

    def _fast_weight(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        key = (self.weight.data_ptr(), self.weight._version, self.weight.device)
        cache = self.__dict__.get("_fast_cache")
        if cache is None or cache[0] != key:
            w = self.weight.detach().to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
            b = None if self.bias is None else self.bias.detach().to(torch.bfloat16)
            cache = (key, w, b)
            self.__dict__["_fast_cache"] = cache
        return cache[1], cache[2]


class Conv2d(_CachedBF16Weight, nn.Conv2d):
    """``nn.Conv2d`` with a fast-mode path (same parameters and state-dict keys).

    Under bf16 autocast, without autograd, on a channels-last input it convolves in bf16 NHWC with a cached
    weight copy, so the layout stays NHWC (oneDNN's fast bf16 path) and the weight is not re-cast on every call.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if _fast_path(x):
            w, b = self._fast_weight()
            with torch.autocast(x.device.type, enabled=False):
                out = self._conv_forward(x.to(torch.bfloat16), w, b)
            # oneDNN sometimes answers NCHW (e.g. 1x1 kernels with bias); keep the chain NHWC
            return out.contiguous(memory_format=torch.channels_last)
        if self._narrow_pointwise(x):
            # a 1x1 convolution to few channels (the heads' last layers: 83 or 3 outputs at full resolution) is
            # a plain matrix product on NCHW data; oneDNN's convolution is 2-8x slower for that shape on CPU
            b, c, h, w = x.shape
            out = torch.matmul(self.weight.view(self.out_channels, c), x.reshape(b, c, h * w))
            if self.bias is not None:
                out = out + self.bias[:, None]
            return out.view(b, self.out_channels, h, w)
        return super().forward(x)

    def _narrow_pointwise(self, x: torch.Tensor) -> bool:
        return (
            self.kernel_size == (1, 1)
            and self.stride == (1, 1)
            and self.padding == (0, 0)
            and self.groups == 1
            and self.dilation == (1, 1)
            and x.dim() == 4
            and x.device.type == "cpu"
            and 2 * self.out_channels <= self.in_channels
            and x.is_contiguous()
            and not torch.is_autocast_enabled("cpu")
        )


class ConvTranspose2d(_CachedBF16Weight, nn.ConvTranspose2d):
    """``nn.ConvTranspose2d`` with the same fast-mode path as :class:`Conv2d`."""

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if _fast_path(x) and output_size is None:
            w, b = self._fast_weight()
            with torch.autocast(x.device.type, enabled=False):
                out = F.conv_transpose2d(
                    x.to(torch.bfloat16),
                    w,
                    b,
                    self.stride,
                    self.padding,
                    self.output_padding,
                    self.groups,
                    self.dilation,
                )
            return out.contiguous(memory_format=torch.channels_last)
        return super().forward(x, output_size)


def _upsample2x(x: torch.Tensor) -> torch.Tensor:
    """x2 bilinear upsampling (align_corners=True) that keeps a channels-last input channels-last."""
    out = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
    if not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last):
        out = out.contiguous(memory_format=torch.channels_last)
    return out


class ResidualConvUnit(nn.Module):
    """x + conv2(relu(conv1(relu(x))))."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = Conv2d(features, features, 3, padding=1)
        self.conv2 = Conv2d(features, features, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv1(F.relu(x))
        # in place on fresh conv outputs (neither conv's backward needs its output): fewer full-size buffers
        out = self.conv2(out.relu_())
        return out.add_(x)


class FusionBlock(nn.Module):
    """RefineNet fusion: (x [+ rcu1(skip)]) -> rcu2 -> x2 bilinear (align_corners) -> 1x1 out_conv."""

    def __init__(self, features: int):
        super().__init__()
        self.out_conv = Conv2d(features, features, 1)
        self.resConfUnit1 = ResidualConvUnit(features)  # noqa: N815 (official key name)
        self.resConfUnit2 = ResidualConvUnit(features)  # noqa: N815

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None) -> torch.Tensor:
        if skip is not None:
            x = self.resConfUnit1(skip).add_(x)
        x = self.resConfUnit2(x)
        return self.out_conv(_upsample2x(x))


class _Scratch(nn.Module):
    def __init__(self, layer_dims: Sequence[int], features: int):
        super().__init__()
        self.layer1_rn = Conv2d(layer_dims[0], features, 3, padding=1, bias=False)
        self.layer2_rn = Conv2d(layer_dims[1], features, 3, padding=1, bias=False)
        self.layer3_rn = Conv2d(layer_dims[2], features, 3, padding=1, bias=False)
        self.layer4_rn = Conv2d(layer_dims[3], features, 3, padding=1, bias=False)
        # the release stores these four convs a second time under layer_rn.{0..3} (same tensors)
        self.layer_rn = nn.ModuleList([self.layer1_rn, self.layer2_rn, self.layer3_rn, self.layer4_rn])
        self.refinenet1 = FusionBlock(features)
        self.refinenet2 = FusionBlock(features)
        self.refinenet3 = FusionBlock(features)
        self.refinenet4 = FusionBlock(features)


def _act_postprocess(dims_in: Sequence[int], layer_dims: Sequence[int]) -> nn.ModuleList:
    d = layer_dims
    return nn.ModuleList(
        [
            nn.Sequential(Conv2d(dims_in[0], d[0], 1), ConvTranspose2d(d[0], d[0], 4, stride=4)),
            nn.Sequential(Conv2d(dims_in[1], d[1], 1), ConvTranspose2d(d[1], d[1], 2, stride=2)),
            nn.Sequential(Conv2d(dims_in[2], d[2], 1)),
            nn.Sequential(Conv2d(dims_in[3], d[3], 1), Conv2d(d[3], d[3], 3, stride=2, padding=1)),
        ]
    )


class DPTTrunk(nn.Module):
    """Shared reassemble + fusion trunk. Subclasses add ``head`` (and the Gaussian head its image path)."""

    def __init__(self, hooks: Sequence[int], dims_in: Sequence[int], layer_dims: Sequence[int], feature_dim: int):
        super().__init__()
        self.hooks = tuple(hooks)
        self.scratch = _Scratch(layer_dims, feature_dim)

    def fuse(
        self,
        tokens: Sequence[torch.Tensor],
        grid: tuple[int, int],
        memory_format: torch.memory_format = torch.contiguous_format,
    ) -> torch.Tensor:
        """Token list (entries [B, N, C_i], N = rows*cols, read at ``self.hooks``) -> fused map at stride 2.

        Returns [B, feature_dim, 8*rows, 8*cols], i.e. [B, F, H/2, W/2] for patch-16 tokens of an H x W image.
        ``memory_format=torch.channels_last`` runs the convolutions in NHWC (much faster for bf16 on CPU).
        """
        rows, cols = grid
        maps = []
        for i, hook in enumerate(self.hooks):
            t = tokens[hook]
            b, n, c = t.shape
            x = t.transpose(1, 2).reshape(b, c, rows, cols).contiguous(memory_format=memory_format)
            x = self.act_postprocess[i](x)
            maps.append(self.scratch.layer_rn[i](x))
        s = self.scratch
        path4 = s.refinenet4(maps[3])[:, :, : maps[2].shape[2], : maps[2].shape[3]]
        path3 = s.refinenet3(path4, maps[2])
        path2 = s.refinenet2(path3, maps[1])
        return s.refinenet1(path2, maps[0])


class _Interpolate(nn.Module):
    """x2 bilinear upsampling (align_corners=True); no parameters (keeps the official head indices)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _upsample2x(x)


class _PointDPT(DPTTrunk):
    def __init__(self, hooks, dims_in, layer_dims, feature_dim, last_dim, out_channels):
        super().__init__(hooks, dims_in, layer_dims, feature_dim)
        self.head = nn.Sequential(
            Conv2d(feature_dim, feature_dim // 2, 3, padding=1),
            _Interpolate(),
            Conv2d(feature_dim // 2, last_dim, 3, padding=1),
            nn.ReLU(True),
            Conv2d(last_dim, out_channels, 1),
        )
        self.act_postprocess = _act_postprocess(dims_in, layer_dims)


class _GaussianDPT(DPTTrunk):
    def __init__(self, hooks, dims_in, layer_dims, feature_dim, out_channels):
        super().__init__(hooks, dims_in, layer_dims, feature_dim)
        self.head = nn.Sequential(
            Conv2d(feature_dim, feature_dim, 3, padding=1, bias=False),
            nn.Identity(),
            nn.ReLU(True),
            nn.Dropout(0.1),
            Conv2d(feature_dim, out_channels, 1),
        )
        self.act_postprocess = _act_postprocess(dims_in, layer_dims)
        self.input_merger = nn.Sequential(Conv2d(3, feature_dim, 7, padding=3), nn.ReLU())


def exp_depth(xyz: torch.Tensor) -> torch.Tensor:
    """DUSt3R 'exp' depth mode on [..., 3]: direction times expm1(norm)."""
    d = xyz.norm(dim=-1, keepdim=True)
    return xyz / d.clip(min=1e-8) * d.expm1()


class PointHead(nn.Module):
    """pts3d DPT head: token list -> points [B, H, W, 3] (view 0's camera frame, OpenCV axes)."""

    def __init__(
        self,
        hooks: Sequence[int],
        dims_in: Sequence[int],
        layer_dims: Sequence[int] = (96, 192, 384, 768),
        feature_dim: int = 256,
        last_dim: int = 128,
        out_channels: int = 3,
    ):
        super().__init__()
        self.dpt = _PointDPT(hooks, dims_in, layer_dims, feature_dim, last_dim, out_channels)

    def raw(
        self,
        tokens: Sequence[torch.Tensor],
        grid: tuple[int, int],
        memory_format: torch.memory_format = torch.contiguous_format,
    ) -> torch.Tensor:
        """Head output before the depth activation, [B, 3, H, W]."""
        return self.dpt.head(self.dpt.fuse(tokens, grid, memory_format))

    def forward(
        self,
        tokens: Sequence[torch.Tensor],
        grid: tuple[int, int],
        memory_format: torch.memory_format = torch.contiguous_format,
    ) -> torch.Tensor:
        """tokens: list of [B, N, C_i] (hooked by index); grid: (rows, cols) -> pts3d [B, H, W, 3]."""
        return exp_depth(self.raw(tokens, grid, memory_format).permute(0, 2, 3, 1).float())


class GaussianParamHead(nn.Module):
    """Gaussian-parameter DPT head: token list + RGB image -> raw channels [B, C_raw, H, W]."""

    def __init__(
        self,
        hooks: Sequence[int],
        dims_in: Sequence[int],
        layer_dims: Sequence[int] = (96, 192, 384, 768),
        feature_dim: int = 256,
        out_channels: int = 83,
    ):
        super().__init__()
        self.dpt = _GaussianDPT(hooks, dims_in, layer_dims, feature_dim, out_channels)

    def forward(
        self,
        tokens: Sequence[torch.Tensor],
        image: torch.Tensor,
        grid: tuple[int, int],
        memory_format: torch.memory_format = torch.contiguous_format,
    ) -> torch.Tensor:
        """tokens: list of [B, N, C_i]; image: [B, 3, H, W] in [0, 1] -> raw params [B, C_raw, H, W]."""
        d = self.dpt
        x = _upsample2x(d.fuse(tokens, grid, memory_format))
        x = x.add_(d.input_merger(image.contiguous(memory_format=memory_format)).to(x.dtype))
        return d.head(x)
