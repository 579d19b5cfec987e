"""Backbone unit tests: 2D RoPE, encoder layout, and the N-view decoder against a naive re-statement."""

from __future__ import annotations

import math

import pytest
import torch

from siu3r_core.model.backbone import CroCoBackbone, token_positions
from siu3r_core.model.configs import BackboneConfig
from siu3r_core.model.rope import RoPE2D

SMALL = BackboneConfig(enc_depth=2, enc_dim=32, enc_heads=2, dec_depth=2, dec_dim=24, dec_heads=2, patch_size=8)


def naive_rope(tokens: torch.Tensor, pos: torch.Tensor, base: float = 100.0) -> torch.Tensor:
    """Per-channel-pair rotation written out in float64: half 1 by y, half 2 by x, pairs (j, j + D/4)."""
    b, h, n, d = tokens.shape
    half, q = d // 2, d // 4
    out = tokens.double().clone()
    for part, coord in ((0, pos[..., 0]), (1, pos[..., 1])):
        for j in range(q):
            theta = coord.double() / base ** (2 * j / half)  # [B, N]
            c, s = torch.cos(theta)[:, None], torch.sin(theta)[:, None]
            a = tokens[..., part * half + j].double()
            bb = tokens[..., part * half + j + q].double()
            out[..., part * half + j] = a * c - bb * s
            out[..., part * half + j + q] = bb * c + a * s
    return out.float()


def test_rope_matches_rotation_formula():
    torch.manual_seed(0)
    x = torch.randn(2, 3, 10, 16)
    pos = torch.randint(0, 17, (2, 10, 2))
    got = RoPE2D(100.0)(x, pos)
    torch.testing.assert_close(got, naive_rope(x, pos), atol=2e-5, rtol=1e-5)
    # a rotation keeps every channel pair's norm
    torch.testing.assert_close(got.norm(dim=-1), x.norm(dim=-1), atol=1e-4, rtol=1e-5)


def test_rope_relative_property():
    """q.k after RoPE depends only on the position difference."""
    torch.manual_seed(1)
    q, k = torch.randn(1, 1, 1, 8), torch.randn(1, 1, 1, 8)
    rope = RoPE2D(100.0)

    def score(pq, pk):
        return (rope(q, torch.tensor([[pq]])) * rope(k, torch.tensor([[pk]]))).sum()

    torch.testing.assert_close(score((3, 5), (1, 2)), score((7, 9), (5, 6)), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(score((3, 5), (1, 2)), score((3, 5), (2, 2)))


def test_token_positions_put_intrinsics_token_below_grid():
    pos = token_positions(4, 6)
    assert pos.shape == (1, 25, 2)
    assert pos[0, -1].tolist() == [4, 0]
    assert pos[0, 7].tolist() == [1, 1]


def _attn(x_q, x_kv, pq, pk, w_q, w_k, w_v, w_o, heads):
    """Reference attention with explicit softmax (the authors' formulation) and the naive RoPE."""
    b, n, c = x_q.shape
    d = c // heads

    def split(t):
        return t.reshape(b, t.shape[1], heads, d).transpose(1, 2)

    q = naive_rope(split(w_q(x_q)), pq)
    k = naive_rope(split(w_k(x_kv)), pk)
    v = split(w_v(x_kv))
    a = ((q @ k.transpose(-1, -2)) / math.sqrt(d)).softmax(-1)
    return w_o((a @ v).transpose(1, 2).reshape(b, n, c))


def _self(blk_attn, x, pos, heads):
    c = x.shape[-1]
    w = blk_attn.qkv.weight
    bias = blk_attn.qkv.bias

    def lin(i):
        return lambda t: torch.nn.functional.linear(t, w[i * c : (i + 1) * c], bias[i * c : (i + 1) * c])

    return _attn(x, x, pos, pos, lin(0), lin(1), lin(2), blk_attn.proj, heads)


def _naive_decoder_block(blk, x, mem, pos, mem_pos, heads):
    x = x + _self(blk.attn, blk.norm1(x), pos, heads)
    y = blk.norm_y(mem)
    ca = blk.cross_attn
    x = x + _attn(blk.norm2(x), y, pos, mem_pos, ca.projq, ca.projk, ca.projv, ca.proj, heads)
    return x + blk.mlp(blk.norm3(x))


def _naive_forward(bb: CroCoBackbone, images, intrinsics):
    """Straight re-statement of the N-view routing: view 0 on branch 1, others on branch 2, memory = others."""
    cfg = bb.cfg
    b, v = images.shape[:2]
    x, _ = bb.patch_embed(images.flatten(0, 1))
    rows, cols = images.shape[-2] // cfg.patch_size, images.shape[-1] // cfg.patch_size
    x = torch.cat((x, bb.intrinsic_encoder(intrinsics.reshape(-1, 1, 9))), 1)
    pos = token_positions(rows, cols).expand(x.shape[0], -1, -1)
    for blk in bb.enc_blocks:
        x = x + _self(blk.attn, blk.norm1(x), pos, cfg.enc_heads)
        x = x + blk.mlp(blk.norm2(x))
    x = bb.enc_norm(x).reshape(b, v, *x.shape[1:])
    f = [bb.decoder_embed(x[:, i]) for i in range(v)]
    p1 = pos[:b]
    for blk1, blk2 in zip(bb.dec_blocks, bb.dec_blocks2):
        new = []
        for i in range(v):
            mem = torch.cat([f[j] for j in range(v) if j != i], 1)
            mem_pos = torch.cat([p1] * (v - 1), 1)
            blk = blk1 if i == 0 else blk2
            new.append(_naive_decoder_block(blk, f[i], mem, p1, mem_pos, cfg.dec_heads))
        f = new
    return x[:, :, :-1], torch.stack([bb.dec_norm(t) for t in f], 1)[:, :, :-1]


@pytest.mark.parametrize("views", [2, 3, 4])
def test_n_view_decoder_matches_naive_routing(views):
    torch.manual_seed(views)
    bb = CroCoBackbone(SMALL).eval()
    images = torch.rand(2, views, 3, 16, 24)
    k = torch.eye(3).expand(2, views, 3, 3).clone()
    k[..., 0, 0] = torch.rand(2, views) + 0.5
    with torch.no_grad():
        out = bb(images, k)
        enc_ref, dec_ref = _naive_forward(bb, images, k)
    assert len(out.enc_blocks) == SMALL.enc_depth and len(out.dec_tokens) == SMALL.dec_depth + 1
    assert out.grid == (2, 3)
    assert out.enc_blocks[0].shape == (2, views, 6, 32)
    assert out.dec_tokens[-1].shape == (2, views, 6, 24)
    torch.testing.assert_close(out.dec_tokens[0], enc_ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.dec_tokens[-1], dec_ref, atol=1e-4, rtol=1e-4)


def test_views_interact_only_through_decoder():
    """Encoder outputs of a view ignore the others; decoder outputs of view 0 depend on view 1."""
    torch.manual_seed(3)
    bb = CroCoBackbone(SMALL).eval()
    images = torch.rand(1, 2, 3, 16, 16)
    k = torch.eye(3).expand(1, 2, 3, 3)
    changed = images.clone()
    changed[:, 1] = torch.rand(1, 3, 16, 16)
    with torch.no_grad():
        a, b = bb(images, k), bb(changed, k)
    torch.testing.assert_close(a.enc_blocks[-1][:, 0], b.enc_blocks[-1][:, 0])
    assert not torch.allclose(a.dec_tokens[-1][:, 0], b.dec_tokens[-1][:, 0], atol=1e-4)


def test_intrinsics_change_features():
    torch.manual_seed(4)
    bb = CroCoBackbone(SMALL).eval()
    images = torch.rand(1, 2, 3, 16, 16)
    k1 = torch.eye(3).expand(1, 2, 3, 3).clone()
    k2 = k1.clone()
    k2[..., 0, 0] = 2.0
    with torch.no_grad():
        a, b = bb(images, k1), bb(images, k2)
    assert not torch.allclose(a.enc_blocks[0], b.enc_blocks[0])


def test_encode_returns_block_outputs_per_view():
    bb = CroCoBackbone(SMALL).eval()
    x = torch.rand(3, 3, 16, 16)
    k = torch.eye(3).expand(3, 3, 3)
    with torch.no_grad():
        tokens, blocks, pos = bb.encode(x, k)
        single, blocks1, _ = bb.encode(x[1:2], k[1:2])
    assert tokens.shape == (3, 5, 32) and pos.shape == (3, 5, 2) and len(blocks) == 2
    assert blocks[0].shape == (3, 4, 32)
    torch.testing.assert_close(blocks[1][1:2], blocks1[1], atol=1e-5, rtol=1e-5)


def test_state_dict_names_follow_release_layout():
    keys = list(CroCoBackbone(SMALL).state_dict())
    assert keys[0] == "patch_embed.proj.weight"
    assert "dec_blocks2.1.cross_attn.projv.bias" in keys and "dec_blocks.0.norm_y.weight" in keys
    assert keys[-1] == "intrinsic_encoder.bias"


def test_rejects_bad_sizes():
    bb = CroCoBackbone(SMALL)
    with pytest.raises(ValueError):
        bb(torch.rand(1, 2, 3, 15, 16), torch.eye(3).expand(1, 2, 3, 3))
    with pytest.raises(ValueError):
        bb(torch.rand(1, 1, 3, 16, 16), torch.eye(3).expand(1, 1, 3, 3))
