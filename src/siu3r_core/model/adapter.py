"""ViT-Adapter (extractor-only variant) turning frozen ViT features into a 4-level feature pyramid.

A convolutional *spatial prior module* (SPM) reads the raw image and produces tokens at strides 8/16/32; a stack
of *extractors* lets those tokens gather information from selected ViT encoder blocks with deformable attention
(the ViT features themselves are never modified, so the encoder can stay frozen). The result is
``[f1, f2, f3, f4]`` at strides 4/8/16/32 with ``embed_dim`` channels each, one BatchNorm per level.

Module and attribute names reproduce the released ``adapter.*`` state-dict keys (without the ``adapter.`` prefix).
BatchNorms are plain ``nn.BatchNorm2d`` (the release used SyncBatchNorm; the keys are the same).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .deform_attn import MSDeformAttn, grid_reference_points

__all__ = ["AdapterConfig", "ViTAdapter"]


@dataclass(frozen=True)
class AdapterConfig:
    """Hyper-parameters of :class:`ViTAdapter`; defaults are the released SIU3R values.

    Attributes:
        embed_dim: channel width of the ViT tokens and of every output level.
        conv_inplane: base width of the spatial prior module (levels use 1x, 2x, 4x, 4x of it).
        n_points: deformable sampling points per head.
        num_heads: deformable-attention heads.
        interaction_indexes: encoder block indices read by the four interaction blocks.
        with_cffn: use the convolutional FFN after each extractor attention.
        cffn_ratio: hidden width of that FFN relative to ``embed_dim``.
        add_vit_feature: add the (resized) ViT features to the outputs.
        use_extra_extractor: give the last interaction block two extra extractors.
        patch_size: ViT patch size (the ViT grid is H/patch x W/patch).
        ln_eps: LayerNorm epsilon of the extractors.
    """

    embed_dim: int = 1024
    conv_inplane: int = 64
    n_points: int = 4
    num_heads: int = 16
    interaction_indexes: tuple[int, ...] = field(default=(5, 11, 17, 23))
    with_cffn: bool = True
    cffn_ratio: float = 0.25
    add_vit_feature: bool = True
    use_extra_extractor: bool = True
    patch_size: int = 16
    ln_eps: float = 1e-6

    @classmethod
    def tiny(cls) -> "AdapterConfig":
        """For the ``tiny`` backbone (6 encoder blocks of width 192)."""
        return cls(embed_dim=192, conv_inplane=16, n_points=4, num_heads=6, interaction_indexes=(1, 2, 4, 5))


class DWConv(nn.Module):
    """Depthwise 3x3 conv applied separately to the three token levels (strides 8/16/32)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)

    def forward(self, x: Tensor, shapes: Sequence[tuple[int, int]]) -> Tensor:
        """``x``: ``[B, N, C]`` with ``N = sum h*w`` over ``shapes``; returns the same shape."""
        b, _, c = x.shape
        parts = x.split([h * w for h, w in shapes], dim=1)
        outs = [
            self.dwconv(p.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
            for p, (h, w) in zip(parts, shapes)
        ]
        return torch.cat(outs, dim=1)


class ConvFFN(nn.Module):
    """Linear -> depthwise conv -> GELU -> Linear."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dwconv = DWConv(hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor, shapes: Sequence[tuple[int, int]]) -> Tensor:
        """``x``: ``[B, N, C]`` -> ``[B, N, C]``."""
        return self.fc2(self.act(self.dwconv(self.fc1(x), shapes)))


class Extractor(nn.Module):
    """Spatial-prior tokens (query) gather from ViT tokens (value) by deformable attention, then a ConvFFN."""

    def __init__(self, cfg: AdapterConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.query_norm = nn.LayerNorm(d, eps=cfg.ln_eps)
        self.feat_norm = nn.LayerNorm(d, eps=cfg.ln_eps)
        self.attn = MSDeformAttn(d_model=d, n_levels=1, n_heads=cfg.num_heads, n_points=cfg.n_points)
        self.with_cffn = cfg.with_cffn
        if cfg.with_cffn:
            self.ffn = ConvFFN(d, int(d * cfg.cffn_ratio))
            self.ffn_norm = nn.LayerNorm(d, eps=cfg.ln_eps)

    def forward(
        self,
        query: Tensor,
        reference_points: Tensor,
        feat: Tensor,
        feat_shape: tuple[int, int],
        query_shapes: Sequence[tuple[int, int]],
    ) -> Tensor:
        """``query``: ``[B, Nq, C]``; ``feat``: ``[B, h*w, C]`` ViT tokens; returns the updated ``[B, Nq, C]``."""
        query = query + self.attn(self.query_norm(query), reference_points, self.feat_norm(feat), [feat_shape])
        if self.with_cffn:
            query = query + self.ffn(self.ffn_norm(query), query_shapes)
        return query


class InteractionBlock(nn.Module):
    """One extractor (plus two extra ones in the last block)."""

    def __init__(self, cfg: AdapterConfig, extra_extractor: bool) -> None:
        super().__init__()
        self.extractor = Extractor(cfg)
        self.extra_extractors = nn.Sequential(*[Extractor(cfg) for _ in range(2)]) if extra_extractor else None

    def forward(
        self,
        x: Tensor,
        c: Tensor,
        reference_points: Tensor,
        feat_shape: tuple[int, int],
        query_shapes: Sequence[tuple[int, int]],
    ) -> Tensor:
        """``x``: ``[B, h*w, C]`` ViT tokens, ``c``: ``[B, Nq, C]`` prior tokens -> updated ``c``."""
        c = self.extractor(c, reference_points, x, feat_shape, query_shapes)
        if self.extra_extractors is not None:
            for ext in self.extra_extractors:
                c = ext(c, reference_points, x, feat_shape, query_shapes)
        return c


def _conv_bn_relu(cin: int, cout: int, stride: int) -> list[nn.Module]:
    return [
        nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]


class SpatialPriorModule(nn.Module):
    """ResNet-like stem: image -> c1..c4 at strides 4/8/16/32, each projected to ``embed_dim`` by a 1x1 conv."""

    def __init__(self, inplanes: int, embed_dim: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            *_conv_bn_relu(3, inplanes, 2),
            *_conv_bn_relu(inplanes, inplanes, 1),
            *_conv_bn_relu(inplanes, inplanes, 1),
            nn.MaxPool2d(kernel_size=3, stride=2, padding=1),
        )
        self.conv2 = nn.Sequential(*_conv_bn_relu(inplanes, 2 * inplanes, 2))
        self.conv3 = nn.Sequential(*_conv_bn_relu(2 * inplanes, 4 * inplanes, 2))
        self.conv4 = nn.Sequential(*_conv_bn_relu(4 * inplanes, 4 * inplanes, 2))
        self.fc1 = nn.Conv2d(inplanes, embed_dim, 1)
        self.fc2 = nn.Conv2d(2 * inplanes, embed_dim, 1)
        self.fc3 = nn.Conv2d(4 * inplanes, embed_dim, 1)
        self.fc4 = nn.Conv2d(4 * inplanes, embed_dim, 1)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``x``: ``[B, 3, H, W]`` -> four ``[B, embed_dim, H/s, W/s]`` maps, s = 4, 8, 16, 32."""
        c1 = self.stem(x)
        c2 = self.conv2(c1)
        c3 = self.conv3(c2)
        c4 = self.conv4(c3)
        return self.fc1(c1), self.fc2(c2), self.fc3(c3), self.fc4(c4)


class ViTAdapter(nn.Module):
    """Extractor-only ViT-Adapter (``CroCoViTAdapter`` of the release).

    Forward: ``(image [B,3,H,W] in [0,1], block_feats)`` -> ``[f1, f2, f3, f4]``, ``f_i``:
    ``[B, embed_dim, H/s_i, W/s_i]`` with ``s = 4, 8, 16, 32``. ``block_feats`` is the sequence of encoder block
    outputs ``[B, (H/p)*(W/p), embed_dim]`` (intrinsics token removed, before the final encoder norm), indexed by
    ``cfg.interaction_indexes``. H and W must be multiples of 32 (and of the patch size).
    """

    def __init__(self, cfg: AdapterConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or AdapterConfig()
        self.cfg = cfg
        d = cfg.embed_dim
        n = len(cfg.interaction_indexes)
        self.level_embed = nn.Parameter(torch.zeros(3, d))
        self.spm = SpatialPriorModule(cfg.conv_inplane, d)
        self.interactions = nn.Sequential(
            *[InteractionBlock(cfg, extra_extractor=cfg.use_extra_extractor and i == n - 1) for i in range(n)]
        )
        self.up = nn.ConvTranspose2d(d, d, 2, 2)
        self.norm1 = nn.BatchNorm2d(d)
        self.norm2 = nn.BatchNorm2d(d)
        self.norm3 = nn.BatchNorm2d(d)
        self.norm4 = nn.BatchNorm2d(d)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Fresh init of the release (trunc-normal linears, He-style convs, ring-init deformable offsets).

        A no-op on the meta device (nothing to initialise: the checkpoint's tensors are adopted)."""
        if self.level_embed.is_meta:
            return
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, (nn.LayerNorm, nn.BatchNorm2d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
                m.weight.normal_(0.0, (2.0 / fan_out) ** 0.5)
                if m.bias is not None:
                    m.bias.zero_()
        for m in self.modules():
            if isinstance(m, MSDeformAttn):
                m.reset_parameters()
        nn.init.normal_(self.level_embed)

    def forward(self, image: Tensor, block_feats: Sequence[Tensor]) -> list[Tensor]:
        """See the class docstring. Shapes: image ``[B,3,H,W]``; block_feats[i] ``[B, N, C]``."""
        b, _, h_img, w_img = image.shape
        p = self.cfg.patch_size
        if h_img % 32 or w_img % 32 or h_img % p or w_img % p:
            raise ValueError(f"image size {h_img}x{w_img} must be a multiple of 32 and of the patch size {p}")
        gh, gw = h_img // p, w_img // p
        d = self.cfg.embed_dim
        query_shapes = [(h_img // 8, w_img // 8), (h_img // 16, w_img // 16), (h_img // 32, w_img // 32)]
        ref = grid_reference_points(query_shapes, image.device)[:, :, None]  # [1, Nq, 1, 2]

        c1, c2, c3, c4 = self.spm(image)
        # tokens of the three prior levels, each tagged with its level embedding
        c = torch.cat(
            [lvl.flatten(2).transpose(1, 2) + self.level_embed[i] for i, lvl in enumerate((c2, c3, c4))], dim=1
        )
        vit_maps = []
        for i, block in enumerate(self.interactions):
            x = block_feats[self.cfg.interaction_indexes[i]]
            if x.shape[1] != gh * gw:
                raise ValueError(f"encoder features have {x.shape[1]} tokens, expected {gh * gw}")
            c = block(x, c, ref, (gh, gw), query_shapes)
            vit_maps.append(x.transpose(1, 2).reshape(b, d, gh, gw))

        n2, n3 = c2.shape[2] * c2.shape[3], c3.shape[2] * c3.shape[3]
        c2 = c[:, :n2].transpose(1, 2).reshape(b, d, *query_shapes[0])
        c3 = c[:, n2 : n2 + n3].transpose(1, 2).reshape(b, d, *query_shapes[1])
        c4 = c[:, n2 + n3 :].transpose(1, 2).reshape(b, d, *query_shapes[2])
        c1 = self.up(c2) + c1

        if self.cfg.add_vit_feature:
            x1, x2, x3, x4 = vit_maps
            # the ViT grid is stride p=16: x4 / x2 / x1 / x0.5 bring it to strides 4 / 8 / 16 / 32
            x1 = F.interpolate(x1, scale_factor=p / 4, mode="bilinear", align_corners=False)
            x2 = F.interpolate(x2, scale_factor=p / 8, mode="bilinear", align_corners=False)
            if p != 16:
                x3 = F.interpolate(x3, scale_factor=p / 16, mode="bilinear", align_corners=False)
            x4 = F.interpolate(x4, scale_factor=p / 32, mode="bilinear", align_corners=False)
            c1, c2, c3, c4 = c1 + x1, c2 + x2, c3 + x3, c4 + x4

        return [self.norm1(c1), self.norm2(c2), self.norm3(c3), self.norm4(c4)]
