"""gsplat backend: parity on CUDA (needs `pip install siu3r[cuda]`; skipped elsewhere) and, everywhere, the
wrapper's channel bookkeeping against a stand-in module."""

from __future__ import annotations

import pytest
import torch

from siu3r_core.render import rasterize
from siu3r_core.render.gsplat_backend import gsplat_available

needs_gsplat = pytest.mark.skipif(
    not (torch.cuda.is_available() and gsplat_available()), reason="gsplat backend needs CUDA and the gsplat package"
)


def _scene(n=2000, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g) * torch.tensor([0.8, 0.6, 0.3]) + torch.tensor([0.0, 0.0, 3.0])
    quats = torch.randn(n, 4, generator=g)
    scales = 0.01 + 0.04 * torch.rand(n, 3, generator=g)
    opac = 0.1 + 0.8 * torch.rand(n, generator=g)
    sh = 0.3 * torch.randn(n, 16, 3, generator=g)
    feats = torch.rand(n, 40, generator=g)
    viewmats = torch.eye(4)[None].repeat(2, 1, 1)
    viewmats[1, :3, 3] = torch.tensor([0.2, 0.0, 0.1])
    Ks = torch.tensor([[[80.0, 0, 33.0], [0, 80.0, 30.0], [0, 0, 1]]]).repeat(2, 1, 1)
    return means, quats, scales, opac, sh, feats, viewmats, Ks


@needs_gsplat
def test_gsplat_matches_cpu_backends():
    means, quats, scales, opac, sh, feats, viewmats, Ks = _scene()
    bg = torch.tensor([0.1, 0.2, 0.3])
    cpu = rasterize(means, quats, scales, opac, sh, viewmats, Ks, 64, 56, features=feats, background=bg)
    dev = [t.cuda() for t in (means, quats, scales, opac, sh, feats, viewmats, Ks, bg)]
    gpu = rasterize(*dev[:5], dev[6], dev[7], 64, 56, features=dev[5], background=dev[8])
    assert gpu.backend == "gsplat" and cpu.backend == "numba"
    # gsplat clamps alpha at 0.999 and evaluates whole tiles instead of the exact 3-sigma ellipse
    for key, tol in (("rgb", 2e-2), ("alpha", 2e-2), ("features", 2e-2), ("depth_acc", 6e-2)):
        diff = (getattr(gpu, key).cpu() - getattr(cpu, key)).abs()
        assert float(diff.mean()) < tol / 4, key
        assert float(diff.quantile(0.99)) < 4 * tol, key


@needs_gsplat
def test_gsplat_gradients_flow():
    means, quats, scales, opac, sh, feats, viewmats, Ks = (t.cuda() for t in _scene(500))
    means.requires_grad_()
    out = rasterize(means, quats, scales, opac, sh, viewmats, Ks, 64, 56, covars=None)
    out.rgb.sum().backward()
    assert torch.isfinite(means.grad).all() and float(means.grad.abs().sum()) > 0


class _FakeGsplat:
    """Stands in for ``gsplat`` on CPU: checks the call follows gsplat's documented signature and renders
    the stacked channels with the torch backend, so the wrapper's channel bookkeeping can be tested anywhere."""

    calls: list = []

    @staticmethod
    def rasterization(
        means,
        quats,
        scales,
        opacities,
        colors,
        viewmats,
        Ks,
        width,
        height,
        *,
        near_plane,
        far_plane,
        eps2d,
        sh_degree,
        backgrounds,
        render_mode,
        covars,
        rasterize_mode,
    ):
        _FakeGsplat.calls.append(
            dict(
                render_mode=render_mode,
                sh_degree=sh_degree,
                rasterize_mode=rasterize_mode,
                colors=tuple(colors.shape),
                backgrounds=tuple(backgrounds.shape),
            )
        )
        assert render_mode == "RGB+D" and sh_degree is None
        assert colors.shape[:2] == (viewmats.shape[0], means.shape[0])
        assert backgrounds.shape == (viewmats.shape[0], colors.shape[-1])
        assert (covars is None) == (quats is not None)
        outs, alphas = [], []
        for c in range(viewmats.shape[0]):
            r = rasterize(
                means,
                quats,
                scales,
                opacities,
                None,
                viewmats[c : c + 1],
                Ks[c : c + 1],
                width,
                height,
                covars=covars,
                features=colors[c],
                feature_background=backgrounds[c],
                near=near_plane,
                far=far_plane,
                eps2d=eps2d,
                render_rgb=False,
                backend="torch",
            )
            outs.append(torch.cat([r.features, r.depth_acc[..., None]], -1))
            alphas.append(r.alpha[..., None])
        return torch.cat(outs), torch.cat(alphas), {}


def test_gsplat_wrapper_bookkeeping_with_a_fake_module(monkeypatch):
    import sys

    from siu3r_core.render.gsplat_backend import rasterize_gsplat
    from siu3r_core.render.rasterize import _finish, _view_colors

    monkeypatch.setitem(sys.modules, "gsplat", _FakeGsplat)
    means, quats, scales, opac, sh, feats, viewmats, Ks = _scene(300)
    bg, fbg = torch.tensor([0.1, 0.2, 0.3]), torch.linspace(0, 1, 40)
    ref = rasterize(
        means,
        quats,
        scales,
        opac,
        sh,
        viewmats,
        Ks,
        64,
        56,
        features=feats,
        background=bg,
        feature_background=fbg,
        backend="numba",
    )
    colors = torch.stack([_view_colors(sh, means, v, None) for v in viewmats])
    got = _finish(
        *rasterize_gsplat(
            means, quats, scales, None, opac, colors, viewmats, Ks, 64, 56, feats, bg, fbg, 0.01, 1e10, 0.3
        ),
        "gsplat",
    )
    for key in ("rgb", "depth", "depth_acc", "alpha", "features"):
        torch.testing.assert_close(getattr(got, key), getattr(ref, key), atol=1e-5, rtol=1e-5)
    # depth / alpha only (no colour, no features): one dummy channel goes to gsplat
    got = rasterize_gsplat(
        means, None, None, _cov(quats, scales), opac, None, viewmats, Ks, 64, 56, None, None, None, 0.01, 1e10, 0.3
    )
    assert got[0] is None and got[3] is None and _FakeGsplat.calls[-1]["colors"] == (2, 300, 1)
    torch.testing.assert_close(got[2], ref.alpha, atol=1e-5, rtol=1e-5)


def _cov(quats, scales):
    from siu3r_core.render.projection import covariances_from_quat_scale

    return covariances_from_quat_scale(quats, scales)
