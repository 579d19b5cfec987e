"""The ``tiny`` configuration: shapes of every output, backward pass, output conventions, V = 2 and 3."""

from __future__ import annotations

import pytest
import torch

from siu3r_core.model import SIU3R, ModelOutput, get_config, tiny
from siu3r_core.types import Gaussians, quat_to_rotmat

H = W = 64


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return SIU3R(tiny())


def _inputs(v: int, b: int = 1):
    g = torch.Generator().manual_seed(v)
    images = torch.rand(b, v, 3, H, W, generator=g)
    k = torch.tensor([[1.1, 0, 0.5], [0, 1.1, 0.5], [0, 0, 1.0]]).expand(b, v, 3, 3).clone()
    return images, k


@pytest.mark.parametrize("views", [2, 3])
def test_forward_backward_shapes(model, views):
    cfg = model.cfg
    q, k_cls = cfg.query_decoder.num_queries, cfg.num_classes + 1
    model.train()
    images, k = _inputs(views, b=2)
    text = torch.randn(2, 3, cfg.text_referral.text_dim)
    out = model(images, k, text_embeddings=text)
    n = views * H * W
    assert isinstance(out, ModelOutput)
    assert out.means.shape == (2, n, 3) and out.scales.shape == (2, n, 3)
    assert out.quats.shape == (2, n, 4) and out.opacities.shape == (2, n)
    assert out.sh.shape == (2, n, 25, 3) and out.covariances.shape == (2, n, 3, 3)
    assert out.pts3d.shape == (2, views, H, W, 3)
    assert out.class_logits.shape == (2, q, k_cls)
    assert out.mask_logits.shape == (2, q, views, H // 4, W // 4)
    assert out.query_states.shape == (2, q, cfg.query_decoder.hidden_dim)
    assert len(out.aux_outputs) == cfg.query_decoder.decoder_layers - 1
    assert out.aux_outputs[0][1].shape == out.mask_logits.shape
    assert out.text_logits.shape == (2, 3, q)
    loss = (
        out.means.square().mean()
        + out.opacities.mean()
        + out.sh.abs().mean()
        + out.class_logits.square().mean()
        + out.mask_logits.sigmoid().mean()
        + out.text_logits.square().mean()
        + sum(c.square().mean() + m.square().mean() for c, m in out.aux_outputs)
    )
    model.zero_grad()
    loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    # the encoder is frozen (release recipe); everything on the prediction paths learns
    assert grads["backbone.enc_blocks.0.attn.qkv.weight"] is None
    for name in (
        "backbone.dec_blocks.0.attn.qkv.weight",
        "backbone.dec_blocks2.0.cross_attn.projk.weight",
        "backbone.intrinsic_encoder.weight",
        "downstream_head1.dpt.head.4.weight",
        "downstream_head2.dpt.head.4.weight",
        "gaussian_param_head1.dpt.input_merger.0.weight",
        "gaussian_param_head2.dpt.head.4.weight",
        "adapter.level_embed",
        "mask2former.class_predictor.weight",
        "text_referral.text_proj.weight",
    ):
        assert grads[name] is not None and torch.isfinite(grads[name]).all() and grads[name].abs().sum() > 0, name
    model.eval()


def test_output_conventions(model):
    images, k = _inputs(2)
    with torch.no_grad():
        out = model(images, k)
    raw = out.raw_gaussians.reshape(1, -1, out.raw_gaussians.shape[-1])
    # channel order opacity 1, scale 3, rotation 4 (xyzw), SH 75 channel-major
    torch.testing.assert_close(out.opacities, raw[..., 0].sigmoid())
    torch.testing.assert_close(out.scales, (0.001 * torch.nn.functional.softplus(raw[..., 1:4])).clamp_max(0.3))
    torch.testing.assert_close(out.quats, raw[..., [7, 4, 5, 6]])  # wxyz from raw xyzw
    mask = model.gaussian_adapter.sh_mask
    torch.testing.assert_close(out.sh, (raw[..., 8:].reshape(1, -1, 3, 25) * mask).transpose(-1, -2))
    torch.testing.assert_close(out.means, out.pts3d.reshape(1, -1, 3))
    # covariance = R S^2 R^T with our (wxyz) quaternion convention
    r = quat_to_rotmat(out.quats[0, :50])
    cov = r @ torch.diag_embed(out.scales[0, :50].square()) @ r.transpose(-1, -2)
    torch.testing.assert_close(out.covariances[0, :50], cov, rtol=1e-4, atol=1e-12)
    assert (out.opacities > 0).all() and (out.opacities < 1).all() and (out.scales > 0).all()
    g = out.gaussians(0)
    assert isinstance(g, Gaussians) and len(g) == 2 * H * W
    assert g.source_view[H * W].item() == 1 and g.source_pixel[H * W + W + 3].item() == W + 3
    assert out.text_logits is None


def test_view0_is_the_reference_branch(model):
    """Swapping views 1 and 2 of a 3-view input permutes their geometry; view 0 is unchanged.

    (The query decoder is not permutation invariant: its 3D position code includes the frame index.)
    """
    model.eval()  # inference (the Gaussian head's dropout is off); the shared model may come from a train() test
    images, k = _inputs(3)
    swapped = images[:, [0, 2, 1]]
    with torch.no_grad():
        a, b = model(images, k), model(swapped, k)
    torch.testing.assert_close(a.pts3d[:, 0], b.pts3d[:, 0], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(a.pts3d[:, 1], b.pts3d[:, 2], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(a.raw_gaussians[:, 2], b.raw_gaussians[:, 1], atol=1e-4, rtol=1e-4)


def test_rejects_bad_inputs(model):
    images, k = _inputs(2)
    with pytest.raises(ValueError):
        model(images[:, :1], k[:, :1])
    with pytest.raises(ValueError):
        model(images, k[:, :1])
    with pytest.raises(ValueError):
        model(images[:, :, :2], k)


def test_configs_by_name_and_json_round_trip():
    cfg = get_config("tiny")
    assert cfg == tiny()
    from siu3r_core.model.configs import SIU3RConfig

    assert SIU3RConfig.from_dict(cfg.to_dict()) == cfg
    assert SIU3RConfig.from_dict(get_config("large").to_dict()) == get_config("large")
    with pytest.raises(ValueError):
        get_config("huge")
    n = sum(p.numel() for p in SIU3R(cfg).parameters())
    assert 1_000_000 < n < 20_000_000


def test_fast_mode_is_float32_and_close(model):
    images, k = _inputs(2)
    text = torch.randn(1, 2, model.cfg.text_referral.text_dim)
    with torch.no_grad():
        exact = model(images, k, text_embeddings=text)
        fast = model(images, k, text_embeddings=text, fast=True)
    for name in (
        "means",
        "scales",
        "quats",
        "opacities",
        "sh",
        "covariances",
        "class_logits",
        "mask_logits",
        "query_states",
        "text_logits",
    ):
        t = getattr(fast, name)
        assert t.dtype == torch.float32 and torch.isfinite(t).all(), name
    assert fast.aux_outputs[0][0].dtype == torch.float32
    rel = (fast.means - exact.means).norm() / exact.means.norm()
    assert 0 < rel < 0.05
    assert torch.corrcoef(torch.stack([fast.class_logits.flatten(), exact.class_logits.flatten()]))[0, 1] > 0.85
    assert not hasattr(model, "fast")  # fast mode is chosen per call, not a hidden model state


def test_dpt_conv_fast_path_and_weight_cache():
    from siu3r_core.model.dpt import Conv2d

    torch.manual_seed(5)
    conv = Conv2d(8, 4, 3, padding=1)
    x = torch.randn(2, 8, 6, 6).contiguous(memory_format=torch.channels_last)
    ref = torch.nn.functional.conv2d(x, conv.weight, conv.bias, padding=1)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x)
    assert out.dtype == torch.bfloat16 and out.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out.float(), ref, atol=0.1, rtol=0.05)
    with torch.no_grad():
        conv.weight.mul_(2)  # the cached bf16 copy must follow weight updates
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        out2 = conv(x)
    torch.testing.assert_close(out2.float(), 2 * ref - conv.bias[None, :, None, None], atol=0.2, rtol=0.05)
    # outside the fast mode it is a plain float32 convolution
    with torch.no_grad():
        torch.testing.assert_close(conv(x), torch.nn.functional.conv2d(x, conv.weight, conv.bias, padding=1))


def test_non_square_images(model):
    with torch.no_grad():
        out = model(torch.rand(1, 2, 3, 64, 96), torch.eye(3).expand(1, 2, 3, 3))
    assert out.pts3d.shape == (1, 2, 64, 96, 3)
    assert out.mask_logits.shape[-2:] == (16, 24)
    assert out.gaussians(0).source_pixel.max().item() == 64 * 96 - 1
