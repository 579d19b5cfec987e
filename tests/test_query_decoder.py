"""Unified query decoder: release key layout, shapes for V = 2 / 3, auxiliary outputs, masked attention."""

import numpy as np
import pytest
import torch

from siu3r_core.model.query_decoder import MaskPredictor, QueryDecoderConfig, UnifiedQueryDecoder


def test_large_decoder_state_dict_matches_release_keys_and_buffer(official_fixture):
    entries = official_fixture.json("manifest.json")["entries"]
    ref = [(e["key"][len("mask2former.") :], e["shape"]) for e in entries if e["key"].startswith("mask2former.")]
    m = UnifiedQueryDecoder(QueryDecoderConfig())
    sd = m.state_dict()
    assert [(k, list(v.shape)) for k, v in sd.items()] == ref
    assert sum(p.numel() for p in m.parameters()) == 20_565_461
    buffers = official_fixture.npz("buffers.npz")
    np.testing.assert_array_equal(sd["criterion.empty_weight"].numpy(), buffers["mask2former.criterion.empty_weight"])


def _features(b: int, v: int, c: int, size: int, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, v, c, size // s, size // s, generator=g) for s in (4, 8, 16, 32)]


@pytest.mark.parametrize("views", [2, 3])
def test_tiny_forward_backward_shapes(views):
    torch.manual_seed(0)
    cfg = QueryDecoderConfig.tiny()
    m = UnifiedQueryDecoder(cfg)
    feats = [f.requires_grad_() for f in _features(2, views, cfg.in_channels, 128)]
    out = m(feats)
    q, k = cfg.num_queries, cfg.num_labels + 1
    assert out.class_logits.shape == (2, q, k)
    assert out.mask_logits.shape == (2, q, views, 32, 32)
    assert out.query_states.shape == (2, q, cfg.hidden_dim)
    assert len(out.aux_class_logits) == len(out.aux_mask_logits) == cfg.decoder_layers - 1
    assert all(a.shape == (2, q, k) for a in out.aux_class_logits)
    assert all(a.shape == (2, q, views, 32, 32) for a in out.aux_mask_logits)
    assert out.intermediate_states.shape == (cfg.decoder_layers, 2, q, cfg.hidden_dim)
    assert out.mask_features.shape == (2, views, cfg.hidden_dim, 32, 32)
    assert [tuple(f.shape[-2:]) for f in out.multi_scale_features] == [(4, 4), (8, 8), (16, 16)]
    # the last class prediction is the class head applied to the last normalised state
    torch.testing.assert_close(out.class_logits, m.class_predictor(out.intermediate_states[-1]))
    loss = out.class_logits.logsumexp(-1).mean() + out.mask_logits.sigmoid().mean()
    loss = loss + sum(a.mean() for a in out.aux_mask_logits) + out.query_states.square().mean()
    loss.backward()
    missing = [n for n, p in m.named_parameters() if p.grad is None]
    assert missing == []
    assert all(f.grad is not None and f.grad.abs().sum() > 0 for f in feats)


def test_views_interact_through_the_shared_queries():
    """Changing view 1 changes the class logits (queries see all views) and view 0's masks."""
    torch.manual_seed(0)
    m = UnifiedQueryDecoder(QueryDecoderConfig.tiny()).eval()
    feats = _features(1, 2, 192, 64)
    other = [f.clone() for f in feats]
    for f in other:
        f[:, 1] = torch.randn_like(f[:, 1])
    with torch.no_grad():
        a, b = m(feats), m(other)
    assert not torch.allclose(a.class_logits, b.class_logits)
    assert not torch.allclose(a.mask_logits[:, :, 0], b.mask_logits[:, :, 0])
    # the pixel decoder is per view: view 0's mask embeddings do not change
    torch.testing.assert_close(a.mask_features[:, 0], b.mask_features[:, 0])


def test_attention_mask_blocks_background_pixels_per_view():
    torch.manual_seed(0)
    mp = MaskPredictor(8, num_heads=2)
    states = torch.randn(3, 1, 8)  # [Q, B, d]
    feats = torch.randn(1, 2, 8, 4, 4)  # [B, V, d, H, W]
    logits, blocked = mp(states, feats, (4, 4))
    assert logits.shape == (1, 3, 2, 4, 4) and blocked.shape == (2, 3, 32)
    expected = logits.flatten(2) < 0  # sigmoid < 0.5, view-major then pixels
    assert torch.equal(blocked[0], expected[0]) and torch.equal(blocked[1], expected[0])
