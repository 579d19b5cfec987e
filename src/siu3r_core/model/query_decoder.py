"""Unified query decoder: a video Mask2Former that treats the V input views as the frames of one clip.

Input: the adapter pyramid of every view stacked on a view axis, four maps ``[B, V, C_in, h_s, w_s]`` at strides
4/8/16/32. Stages:

1. **Pixel decoder** (per view; views folded into the batch): the three coarse levels are projected to ``hidden``
   channels, refined by a deformable-attention encoder (post-norm), and the stride-4 level is recovered by one FPN
   step; a 1x1 conv gives the per-pixel mask embeddings ``[B, V, hidden, H/4, W/4]``.
2. **Masked-attention transformer decoder** (joint over views): ``Q`` learned queries attend, level by level
   (8^2 -> 16^2 -> 32^2 for 256^2 inputs), to the keys of *all* views at once, restricted to the foreground of the
   previous mask prediction; then query self-attention and an FFN (post-norm). One query therefore describes the
   same instance in every view.
3. **Heads**: a linear class head with a no-object class (``K + 1`` logits) and a 3-layer MLP whose output is
   dotted with the mask embeddings, giving ``[B, Q, V, H/4, W/4]`` mask logits. The prediction before the first
   layer and after each layer is kept for the auxiliary losses.

Module names reproduce the released ``mask2former.*`` state-dict keys (without that prefix), including the
persistent buffer ``criterion.empty_weight`` (class weights of the classification loss).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .deform_attn import MSDeformAttn, grid_reference_points

__all__ = ["QueryDecoderConfig", "QueryDecoderOutput", "UnifiedQueryDecoder"]


@dataclass(frozen=True)
class QueryDecoderConfig:
    """Hyper-parameters of :class:`UnifiedQueryDecoder`; defaults are the released SIU3R values.

    Attributes:
        in_channels: channels of every adapter level.
        hidden_dim: width of the pixel decoder, queries and mask embeddings.
        num_queries: number of unified queries Q.
        num_labels: number of real classes K (the class head has K + 1 outputs, the last = no object).
        encoder_layers: deformable encoder layers of the pixel decoder.
        encoder_ffn_dim: FFN width of those layers.
        decoder_layers: number of predictions (the decoder has ``decoder_layers - 1`` layers, plus the initial one).
        num_heads: attention heads everywhere (deformable and standard).
        decoder_ffn_dim: FFN width of the transformer decoder.
        enc_n_points: deformable sampling points per head and level.
        gn_groups: GroupNorm groups in the pixel decoder.
        no_object_weight: classification-loss weight of the no-object class (``criterion.empty_weight``).
        common_stride: stride of the mask embeddings (4).
    """

    in_channels: int = 1024
    hidden_dim: int = 256
    num_queries: int = 100
    num_labels: int = 20
    encoder_layers: int = 6
    encoder_ffn_dim: int = 1024
    decoder_layers: int = 10
    num_heads: int = 8
    decoder_ffn_dim: int = 2048
    enc_n_points: int = 4
    gn_groups: int = 32
    no_object_weight: float = 0.1
    common_stride: int = 4

    @classmethod
    def tiny(cls) -> "QueryDecoderConfig":
        """Small variant for CPU training: width 64, 32 queries, 2 encoder + 3 decoder layers."""
        return cls(
            in_channels=192,
            hidden_dim=64,
            num_queries=32,
            encoder_layers=2,
            encoder_ffn_dim=128,
            decoder_layers=4,
            num_heads=4,
            decoder_ffn_dim=128,
            gn_groups=8,
        )


@dataclass
class QueryDecoderOutput:
    """Outputs of :class:`UnifiedQueryDecoder` (``L = decoder_layers`` predictions).

    Attributes:
        class_logits: ``[B, Q, K+1]`` of the last prediction (index K = no object).
        mask_logits: ``[B, Q, V, H/4, W/4]`` of the last prediction.
        query_states: ``[B, Q, hidden]`` query states after the last decoder layer (before the final LayerNorm);
            the text-referral module reads these.
        aux_class_logits: the ``L - 1`` earlier class predictions, each ``[B, Q, K+1]``.
        aux_mask_logits: the ``L - 1`` earlier mask predictions, each ``[B, Q, V, H/4, W/4]``.
        intermediate_states: ``[L, B, Q, hidden]`` LayerNorm-ed query states that produced each prediction.
        mask_features: ``[B, V, hidden, H/4, W/4]`` per-pixel mask embeddings.
        multi_scale_features: the pixel-decoder outputs fed to the transformer decoder, coarse to fine, each
            ``[B, V, hidden, h, w]``.
    """

    class_logits: Tensor
    mask_logits: Tensor
    query_states: Tensor
    aux_class_logits: list[Tensor]
    aux_mask_logits: list[Tensor]
    intermediate_states: Tensor
    mask_features: Tensor
    multi_scale_features: tuple[Tensor, ...]


# ----------------------------------------------------------------------------------------------- position codes


def _sine_pos_2d(b: int, h: int, w: int, num_feats: int, device: torch.device, temperature: float = 10000.0) -> Tensor:
    """Normalised 2D sine embedding (DETR), ``[b, 2*num_feats, h, w]`` (y features first, then x)."""
    scale, eps = 2 * math.pi, 1e-6
    ones = torch.ones((b, h, w), dtype=torch.float32, device=device)
    y = ones.cumsum(1)
    x = ones.cumsum(2)
    y = y / (y[:, -1:, :] + eps) * scale
    x = x / (x[:, :, -1:] + eps) * scale
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    px = x[..., None] / dim_t
    py = y[..., None] / dim_t
    px = torch.stack((px[..., 0::2].sin(), px[..., 1::2].cos()), dim=4).flatten(3)
    py = torch.stack((py[..., 0::2].sin(), py[..., 1::2].cos()), dim=4).flatten(3)
    return torch.cat((py, px), dim=3).permute(0, 3, 1, 2)


def _sine_pos_3d(
    b: int, t: int, h: int, w: int, num_feats: int, device: torch.device, temperature: float = 10000.0
) -> Tensor:
    """Normalised video sine embedding: 2D (y, x) code plus a frame code, ``[b, t, 2*num_feats, h, w]``."""
    scale, eps = 2 * math.pi, 1e-6
    ones = torch.ones((b, t, h, w), dtype=torch.float32, device=device)
    y = ones.cumsum(2)
    x = ones.cumsum(3)
    z = ones.cumsum(1)
    y = y / (y[:, :, -1:, :] + eps) * scale
    x = x / (x[:, :, :, -1:] + eps) * scale
    z = z / (z[:, -1:, :, :] + eps) * scale
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    dim_tz = torch.arange(2 * num_feats, dtype=torch.float32, device=device)
    dim_tz = temperature ** (2 * torch.div(dim_tz, 2, rounding_mode="floor") / (2 * num_feats))
    px = x[..., None] / dim_t
    py = y[..., None] / dim_t
    pz = z[..., None] / dim_tz
    px = torch.stack((px[..., 0::2].sin(), px[..., 1::2].cos()), dim=5).flatten(4)
    py = torch.stack((py[..., 0::2].sin(), py[..., 1::2].cos()), dim=5).flatten(4)
    pz = torch.stack((pz[..., 0::2].sin(), pz[..., 1::2].cos()), dim=5).flatten(4)
    return (torch.cat((py, px), dim=4) + pz).permute(0, 1, 4, 2, 3)


# ------------------------------------------------------------------------------------------------ pixel decoder


class PixelDecoderEncoderLayer(nn.Module):
    """Deformable self-attention over the flattened levels + FFN, post-norm."""

    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.self_attn = MSDeformAttn(d_model=d, n_levels=3, n_heads=cfg.num_heads, n_points=cfg.enc_n_points)
        self.self_attn_layer_norm = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, cfg.encoder_ffn_dim)
        self.fc2 = nn.Linear(cfg.encoder_ffn_dim, d)
        self.final_layer_norm = nn.LayerNorm(d)

    def forward(self, x: Tensor, pos: Tensor, ref: Tensor, shapes: Sequence[tuple[int, int]]) -> Tensor:
        """``x``, ``pos``: ``[N, S, d]``; ``ref``: ``[1, S, 3, 2]`` -> ``[N, S, d]``."""
        x = self.self_attn_layer_norm(x + self.self_attn(x + pos, ref, x, shapes))
        return self.final_layer_norm(x + self.fc2(F.relu(self.fc1(x))))


class PixelDecoderEncoder(nn.Module):
    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList([PixelDecoderEncoderLayer(cfg) for _ in range(cfg.encoder_layers)])

    def forward(self, x: Tensor, pos: Tensor, shapes: Sequence[tuple[int, int]]) -> Tensor:
        """``x``, ``pos``: ``[N, S, d]`` -> ``[N, S, d]``."""
        # every token's reference point is its own pixel centre, used on all levels (no padding here)
        ref = grid_reference_points(shapes, x.device)[:, :, None].expand(-1, -1, len(shapes), -1)
        for layer in self.layers:
            x = layer(x, pos, ref, shapes)
        return x


class PixelDecoder(nn.Module):
    """Deformable-attention pixel decoder (Mask2Former's MSDeformAttnPixelDecoder), frames folded into batch."""

    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.cfg = cfg
        self.num_feature_levels = 3
        self.level_embed = nn.Parameter(torch.zeros(3, d))
        self.input_projections = nn.ModuleList(
            [nn.Sequential(nn.Conv2d(cfg.in_channels, d, 1), nn.GroupNorm(cfg.gn_groups, d)) for _ in range(3)]
        )
        self.encoder = PixelDecoderEncoder(cfg)
        self.mask_projection = nn.Conv2d(d, d, 1)
        # strides 4/8/16/32 in, deformable levels at 8/16/32: one FPN level per halving down to common_stride
        self.num_fpn_levels = int(math.log2(8) - math.log2(cfg.common_stride))
        for i in range(self.num_fpn_levels):
            self.add_module(
                f"adapter_{i + 1}",
                nn.Sequential(nn.Conv2d(cfg.in_channels, d, 1, bias=False), nn.GroupNorm(cfg.gn_groups, d)),
            )
            self.add_module(
                f"layer_{i + 1}",
                nn.Sequential(nn.Conv2d(d, d, 3, padding=1, bias=False), nn.GroupNorm(cfg.gn_groups, d), nn.ReLU()),
            )

    def forward(self, features: Sequence[Tensor]) -> tuple[Tensor, tuple[Tensor, ...]]:
        """Args: ``features`` = 4 maps ``[B, V, C_in, h, w]`` (strides 4, 8, 16, 32).

        Returns: ``mask_features [B, V, d, H/4, W/4]`` and the 3 encoder outputs ``[B, V, d, h, w]``, coarse first.
        """
        b, v = features[0].shape[:2]
        flat = [f.reshape(b * v, *f.shape[2:]) for f in features]
        coarse = flat[::-1][: self.num_feature_levels]  # stride 32, 16, 8
        embeds, pos = [], []
        shapes: list[tuple[int, int]] = []
        for lvl, x in enumerate(coarse):
            e = self.input_projections[lvl](x)
            h, w = e.shape[-2:]
            shapes.append((h, w))
            embeds.append(e.flatten(2).transpose(1, 2))
            p = _sine_pos_2d(b * v, h, w, self.cfg.hidden_dim // 2, x.device).to(e.dtype)
            pos.append(p.flatten(2).transpose(1, 2) + self.level_embed[lvl].view(1, 1, -1))
        out = self.encoder(torch.cat(embeds, 1), torch.cat(pos, 1), shapes)
        maps = [
            s.transpose(1, 2).reshape(b * v, -1, h, w)
            for s, (h, w) in zip(out.split([h * w for h, w in shapes], dim=1), shapes)
        ]
        # FPN from stride 8 down to the common stride, finest adapter level last
        for i, feat in enumerate(flat[: self.num_fpn_levels][::-1]):
            idx = self.num_fpn_levels - i
            lateral = getattr(self, f"adapter_{idx}")(feat)
            up = F.interpolate(maps[-1], size=lateral.shape[-2:], mode="bilinear", align_corners=False)
            maps.append(getattr(self, f"layer_{idx}")(lateral + up))
        mask_features = self.mask_projection(maps[-1])
        multi_scale = tuple(m.view(b, v, *m.shape[1:]) for m in maps[: self.num_feature_levels])
        return mask_features.view(b, v, *mask_features.shape[1:]), multi_scale


# ------------------------------------------------------------------------------------------ transformer decoder


class QuerySelfAttention(nn.Module):
    """Multi-head self-attention with positional codes added to queries and keys (not values)."""

    def __init__(self, d: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.head_dim = d // num_heads
        self.scaling = self.head_dim**-0.5
        self.k_proj = nn.Linear(d, d)
        self.v_proj = nn.Linear(d, d)
        self.q_proj = nn.Linear(d, d)
        self.out_proj = nn.Linear(d, d)

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        """``x``, ``pos``: ``[Q, B, d]`` (sequence first) -> ``[Q, B, d]``."""
        x = x.permute(1, 0, 2)
        pos = pos.permute(1, 0, 2)
        b, n, d = x.shape
        xp = x + pos

        def heads(t: Tensor) -> Tensor:
            return t.view(b, n, self.num_heads, self.head_dim).transpose(1, 2).reshape(b * self.num_heads, n, -1)

        q = heads(self.q_proj(xp) * self.scaling)
        k = heads(self.k_proj(xp))
        v = heads(self.v_proj(x))
        attn = torch.softmax(torch.bmm(q, k.transpose(1, 2)), dim=-1)
        out = torch.bmm(attn, v).view(b, self.num_heads, n, self.head_dim).transpose(1, 2).reshape(b, n, d)
        return self.out_proj(out).permute(1, 0, 2)


class MaskedAttentionDecoderLayer(nn.Module):
    """Masked cross-attention -> self-attention -> FFN, each followed by residual + LayerNorm (post-norm)."""

    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.self_attn = QuerySelfAttention(d, cfg.num_heads)
        self.self_attn_layer_norm = nn.LayerNorm(d)
        self.cross_attn = nn.MultiheadAttention(d, cfg.num_heads, dropout=0.0)
        self.cross_attn_layer_norm = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, cfg.decoder_ffn_dim)
        self.fc2 = nn.Linear(cfg.decoder_ffn_dim, d)
        self.final_layer_norm = nn.LayerNorm(d)

    def forward(self, x: Tensor, query_pos: Tensor, memory: Tensor, memory_pos: Tensor, attn_mask: Tensor) -> Tensor:
        """``x``, ``query_pos``: ``[Q, B, d]``; ``memory``, ``memory_pos``: ``[S, B, d]``;
        ``attn_mask``: ``[B*heads, Q, S]`` bool (True = not allowed). Returns ``[Q, B, d]``."""
        attn, _ = self.cross_attn(
            query=x + query_pos, key=memory + memory_pos, value=memory, attn_mask=attn_mask
        )  # need_weights left on: that path's arithmetic is the reference's
        x = self.cross_attn_layer_norm(x + attn)
        x = self.self_attn_layer_norm(x + self.self_attn(x, query_pos))
        return self.final_layer_norm(x + self.fc2(F.relu(self.fc1(x))))


class _PredictionBlock(nn.Module):
    """Linear + activation, registered as children ``0`` and ``1`` (for the released key names)."""

    def __init__(self, din: int, dout: int, act: nn.Module) -> None:
        super().__init__()
        self.add_module("0", nn.Linear(din, dout))
        self.add_module("1", act)

    def forward(self, x: Tensor) -> Tensor:
        return self._modules["1"](self._modules["0"](x))


class MaskPredictor(nn.Module):
    """3-layer MLP on the query states, dotted with the mask embeddings; also builds the next attention mask."""

    def __init__(self, d: int, num_heads: int, num_layers: int = 3) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.mask_embedder = nn.Sequential(
            *[_PredictionBlock(d, d, nn.ReLU() if i < num_layers - 1 else nn.Identity()) for i in range(num_layers)]
        )

    def forward(self, states: Tensor, mask_features: Tensor, target_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
        """``states``: ``[Q, B, d]``; ``mask_features``: ``[B, V, d, H, W]``.

        Returns: mask logits ``[B, Q, V, H, W]`` and the attention mask ``[B*heads, Q, V*h*w]`` (bool, True =
        blocked) at ``target_size = (h, w)``: pixels whose resized mask probability is below 0.5.
        """
        emb = self.mask_embedder(states.transpose(0, 1))
        logits = torch.einsum("bqc,btchw->bqthw", emb, mask_features)
        b, q, t = logits.shape[:3]
        small = F.interpolate(logits.flatten(0, 1), size=target_size, mode="bilinear", align_corners=False)
        small = small.view(b, q, t * target_size[0] * target_size[1])
        # sigmoid(x) < 0.5  <=>  x < 0; computed on the sigmoid as the reference does to keep ties identical
        blocked = small.sigmoid().unsqueeze(1).expand(-1, self.num_heads, -1, -1).flatten(0, 1) < 0.5
        return logits, blocked.detach()


class MaskedAttentionDecoder(nn.Module):
    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        self.num_feature_levels = 3
        self.layers = nn.ModuleList([MaskedAttentionDecoderLayer(cfg) for _ in range(cfg.decoder_layers - 1)])
        self.layernorm = nn.LayerNorm(cfg.hidden_dim)
        self.mask_predictor = MaskPredictor(cfg.hidden_dim, cfg.num_heads)

    def forward(
        self,
        queries: Tensor,
        query_pos: Tensor,
        memories: Sequence[Tensor],
        memory_pos: Sequence[Tensor],
        sizes: Sequence[tuple[int, int]],
        mask_features: Tensor,
    ) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        """``queries``, ``query_pos``: ``[Q, B, d]``; ``memories[l]``, ``memory_pos[l]``: ``[V*h_l*w_l, B, d]``.

        Returns: last states ``[Q, B, d]``, the normalised states of every prediction (``[Q, B, d]`` each) and the
        mask logits of every prediction (``[B, Q, V, H, W]`` each).
        """
        normed = self.layernorm(queries)
        logits, mask = self.mask_predictor(normed, mask_features, sizes[0])
        states, all_logits = [normed], [logits]
        x = queries
        for i, layer in enumerate(self.layers):
            lvl = i % self.num_feature_levels
            # a query whose mask is empty everywhere may attend to all pixels (avoids an all -inf softmax row)
            mask = mask & ~mask.all(dim=-1, keepdim=True)
            x = layer(x, query_pos, memories[lvl], memory_pos[lvl], mask)
            normed = self.layernorm(x)
            logits, mask = self.mask_predictor(normed, mask_features, sizes[(i + 1) % self.num_feature_levels])
            states.append(normed)
            all_logits.append(logits)
        return x, states, all_logits


def _embedding(n: int, d: int) -> nn.Embedding:
    """``nn.Embedding(n, d)``; built under ``torch.device("meta")`` it skips its random init, whose meta
    ``normal_`` imports torch._dynamo (over a second of start-up, for values a checkpoint replaces anyway)."""
    if torch.empty(0).is_meta:
        return nn.Embedding(n, d, _weight=torch.empty(n, d))
    return nn.Embedding(n, d)


class TransformerModule(nn.Module):
    """Learned queries + the masked-attention decoder over all views' multi-scale features."""

    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.hidden_dim = d
        self.queries_embedder = _embedding(cfg.num_queries, d)
        self.queries_features = _embedding(cfg.num_queries, d)
        self.decoder = MaskedAttentionDecoder(cfg)
        self.level_embed = _embedding(3, d)

    def forward(
        self, multi_scale: Sequence[Tensor], mask_features: Tensor
    ) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        """``multi_scale``: 3 maps ``[B, V, d, h, w]``; ``mask_features``: ``[B, V, d, H, W]``.
        Returns what :meth:`MaskedAttentionDecoder.forward` returns."""
        b, v = mask_features.shape[:2]
        memories, memory_pos, sizes = [], [], []
        for i, feat in enumerate(multi_scale):
            h, w = feat.shape[-2:]
            sizes.append((h, w))
            pos = _sine_pos_3d(b, v, h, w, self.hidden_dim // 2, feat.device).to(feat.dtype)
            mem = feat.flatten(3) + self.level_embed.weight[i][None, None, :, None]
            # [B, V, d, hw] -> [V*hw, B, d] (view-major, then pixels), matching the mask layout [B, Q, V*h*w]
            memories.append(mem.permute(1, 3, 0, 2).flatten(0, 1))
            memory_pos.append(pos.flatten(3).permute(1, 3, 0, 2).flatten(0, 1))
        queries = self.queries_features.weight.unsqueeze(1).repeat(1, b, 1)
        query_pos = self.queries_embedder.weight.unsqueeze(1).repeat(1, b, 1)
        return self.decoder(queries, query_pos, memories, memory_pos, sizes, mask_features)


class _Mask2FormerCore(nn.Module):
    """Holds the pixel decoder and the transformer module (the released ``mask2former.model.*`` subtree)."""

    def __init__(self, cfg: QueryDecoderConfig) -> None:
        super().__init__()
        self.pixel_decoder = PixelDecoder(cfg)
        self.transformer_module = TransformerModule(cfg)


class _CriterionBuffers(nn.Module):
    """Persistent loss constants kept under ``criterion.*`` so that released checkpoints load strictly."""

    def __init__(self, num_labels: int, no_object_weight: float) -> None:
        super().__init__()
        weight = torch.ones(num_labels + 1)
        weight[-1] = no_object_weight
        self.register_buffer("empty_weight", weight)


class UnifiedQueryDecoder(nn.Module):
    """Video Mask2Former over V views (the released ``VideoMask2FormerForVideoSegmentation``, inference part).

    Forward: 4 adapter levels ``[B, V, C_in, H/s, W/s]`` (s = 4, 8, 16, 32) -> :class:`QueryDecoderOutput`.
    The losses (Hungarian matching, CE with ``criterion.empty_weight``, point-sampled BCE + dice) live elsewhere;
    this module only predicts.
    """

    def __init__(self, cfg: QueryDecoderConfig | None = None) -> None:
        super().__init__()
        cfg = cfg or QueryDecoderConfig()
        self.cfg = cfg
        self.model = _Mask2FormerCore(cfg)
        self.class_predictor = nn.Linear(cfg.hidden_dim, cfg.num_labels + 1)
        self.criterion = _CriterionBuffers(cfg.num_labels, cfg.no_object_weight)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self, std: float = 0.02) -> None:
        """Fresh init (HF Mask2Former style, with the deformable ring init and an initialised level embedding).

        A no-op on the meta device (nothing to initialise: the checkpoint's tensors are adopted)."""
        if self.class_predictor.weight.is_meta:
            return
        in_layers = {
            id(sub) for m in self.modules() if isinstance(m, MaskedAttentionDecoderLayer) for sub in m.modules()
        }
        for m in self.modules():
            if isinstance(m, MaskedAttentionDecoderLayer):
                for p in m.parameters():
                    if p.dim() > 1:
                        nn.init.xavier_uniform_(p)
            elif isinstance(m, (nn.Linear, nn.Conv2d)) and id(m) not in in_layers:
                m.weight.normal_(0.0, std)
                if m.bias is not None:
                    m.bias.zero_()
            elif isinstance(m, nn.Embedding):
                m.weight.normal_(0.0, std)
        for m in self.modules():
            if isinstance(m, MSDeformAttn):
                m.reset_parameters()
        # the release leaves this one uninitialised (torch.Tensor(3, d)); zeros-plus-noise is a sane start
        nn.init.normal_(self.model.pixel_decoder.level_embed)
        # learned queries start like nn.Embedding's default
        nn.init.normal_(self.model.transformer_module.queries_features.weight)
        nn.init.normal_(self.model.transformer_module.queries_embedder.weight)

    def forward(self, features: Sequence[Tensor]) -> QueryDecoderOutput:
        """See the class docstring; ``features[i]``: ``[B, V, C_in, h_i, w_i]`` at stride ``4 * 2**i``."""
        if len(features) != 4:
            raise ValueError(f"expected 4 feature levels, got {len(features)}")
        mask_features, multi_scale = self.model.pixel_decoder(features)
        last, states, masks = self.model.transformer_module(multi_scale, mask_features)
        classes = [self.class_predictor(s.transpose(0, 1)) for s in states]
        return QueryDecoderOutput(
            class_logits=classes[-1],
            mask_logits=masks[-1],
            query_states=last.transpose(0, 1),
            aux_class_logits=classes[:-1],
            aux_mask_logits=masks[:-1],
            intermediate_states=torch.stack([s.transpose(0, 1) for s in states]),
            mask_features=mask_features,
            multi_scale_features=multi_scale,
        )
