"""ViT-adapter and deformable attention: key layout, sampling arithmetic, shapes and gradients."""

import pytest
import torch

from siu3r_core.model.adapter import AdapterConfig, ViTAdapter
from siu3r_core.model.deform_attn import MSDeformAttn, grid_reference_points, multi_scale_deformable_attention


def test_large_adapter_state_dict_matches_release_keys_in_order(official_fixture):
    sd = ViTAdapter(AdapterConfig()).state_dict()
    entries = official_fixture.json("manifest.json")["entries"]
    ref = [(e["key"][len("adapter.") :], e["shape"]) for e in entries if e["key"].startswith("adapter.")]
    assert [(k, list(v.shape)) for k, v in sd.items()] == ref
    assert sum(v.numel() for k, v in sd.items() if "running" not in k and "num_batches" not in k) == 22_948_800


def _naive_bilinear(img: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """img [C, h, w]; (x, y) in [0,1] image coordinates; zero outside; pixel centres at (i+0.5)/w."""
    c, h, w = img.shape
    px, py = x * w - 0.5, y * h - 0.5
    x0, y0 = int(torch.floor(torch.tensor(px))), int(torch.floor(torch.tensor(py)))
    out = torch.zeros(c, dtype=img.dtype)
    for yy in (y0, y0 + 1):
        for xx in (x0, x0 + 1):
            wgt = (1 - abs(px - xx)) * (1 - abs(py - yy))
            if 0 <= xx < w and 0 <= yy < h:
                out += wgt * img[:, yy, xx]
    return out


def test_deformable_sampling_matches_a_naive_bilinear_loop():
    g = torch.Generator().manual_seed(0)
    shapes = [(3, 5), (2, 2)]
    b, nh, dh, nq, npnt = 2, 2, 3, 4, 3
    s = sum(h * w for h, w in shapes)
    value = torch.randn(b, s, nh, dh, generator=g, dtype=torch.float64)
    loc = torch.rand(b, nq, nh, len(shapes), npnt, 2, generator=g, dtype=torch.float64) * 1.4 - 0.2  # some outside
    wts = torch.softmax(torch.randn(b, nq, nh, len(shapes) * npnt, generator=g, dtype=torch.float64), -1)
    wts = wts.view(b, nq, nh, len(shapes), npnt)
    out = multi_scale_deformable_attention(value, shapes, loc, wts)
    assert out.shape == (b, nq, nh * dh)
    starts = [0, shapes[0][0] * shapes[0][1]]
    ref = torch.zeros(b, nq, nh, dh, dtype=torch.float64)
    for bi in range(b):
        for qi in range(nq):
            for hi in range(nh):
                for li, (h, w) in enumerate(shapes):
                    img = value[bi, starts[li] : starts[li] + h * w, hi].T.reshape(dh, h, w)
                    for pi in range(npnt):
                        x, y = loc[bi, qi, hi, li, pi].tolist()
                        ref[bi, qi, hi] += wts[bi, qi, hi, li, pi] * _naive_bilinear(img, x, y)
    torch.testing.assert_close(out, ref.reshape(b, nq, nh * dh), rtol=1e-10, atol=1e-10)


def test_zero_offsets_at_pixel_centres_read_the_projected_value():
    torch.manual_seed(0)
    attn = MSDeformAttn(d_model=8, n_levels=1, n_heads=2, n_points=1).double()
    with torch.no_grad():
        attn.sampling_offsets.bias.zero_()  # sample exactly at the reference point
    feat = torch.randn(1, 12, 8, dtype=torch.float64)
    ref = grid_reference_points([(3, 4)])[:, :, None].double()  # every query on its own pixel centre
    out = attn(torch.randn(1, 12, 8, dtype=torch.float64), ref, feat, [(3, 4)])
    # the reference points are float32, hence the 1e-6 tolerance
    torch.testing.assert_close(out, attn.output_proj(attn.value_proj(feat)), rtol=1e-6, atol=1e-6)


def test_ring_init_of_sampling_offsets():
    attn = MSDeformAttn(d_model=16, n_levels=2, n_heads=4, n_points=3)
    bias = attn.sampling_offsets.bias.view(4, 2, 3, 2)
    # head 0 points along +x with radius = point index + 1; head 1 along +y
    torch.testing.assert_close(bias[0, :, :, 0], torch.tensor([[1.0, 2.0, 3.0]] * 2))
    torch.testing.assert_close(bias[1, :, :, 1], torch.tensor([[1.0, 2.0, 3.0]] * 2))
    assert (attn.attention_weights.weight == 0).all()


def test_tiny_adapter_shapes_backward_and_view_independence():
    torch.manual_seed(0)
    cfg = AdapterConfig.tiny()
    ad = ViTAdapter(cfg)
    img = torch.rand(2, 3, 64, 96)
    feats = [torch.randn(2, 4 * 6, cfg.embed_dim, requires_grad=True) for _ in range(6)]
    out = ad(img, feats)
    assert [tuple(o.shape) for o in out] == [(2, 192, 16, 24), (2, 192, 8, 12), (2, 192, 4, 6), (2, 192, 2, 3)]
    sum(o.square().mean() for o in out).backward()
    assert all(p.grad is not None for p in ad.parameters() if p.requires_grad)
    assert feats[0].grad is None or feats[0].grad.abs().sum() == 0  # block 0 is not an interaction index
    assert feats[1].grad.abs().sum() > 0
    # in eval mode each image's pyramid depends only on that image (batch entries are independent)
    ad.eval()
    with torch.no_grad():
        both = ad(img, feats)
        one = ad(img[1:], [f[1:] for f in feats])
    for a, b in zip(both, one):
        torch.testing.assert_close(a[1:], b, rtol=1e-4, atol=1e-4)


def test_adapter_rejects_sizes_not_multiple_of_32():
    ad = ViTAdapter(AdapterConfig.tiny())
    with pytest.raises(ValueError):
        ad(torch.rand(1, 3, 48, 64), [torch.randn(1, 12, 192)] * 6)
