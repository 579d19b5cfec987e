"""End-to-end equivalence with the authors' code (golden fixtures, synthetic weights).

The fixture's generator builds the multi-view state dict (its 1660 shared tensors are bit-identical to the
2-view dict, plus the unused ``backbone.mask_token``). It is wrapped like the release (Lightning-style dict,
``model.``-prefixed keys, a pickled config object of a class that does not exist here), saved, and loaded
through the public loader. The same model then runs the 2-view and the 3-view golden inputs.

Tolerance: max |ours - golden| / std(golden) per array (the fixture README suggests ~1e-4 on unit-scale
features, looser downstream of many layers); label maps may differ on at most 0.5% of pixels. The shipped
fixture keeps large arrays at fixed index sets (channel strides, seeded pixel / Gaussian subsets; see its
README): we compare our values at the same indices, and scale by ``g["std/<key>"]``, the std of the array the
kept one was cut from, so every array keeps exactly the tolerance it had against the full fixture.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = [pytest.mark.golden, pytest.mark.slow]

# relative tolerances (max abs diff / std of the golden array)
TIGHT = 1e-4  # backbone, adapter, heads, Gaussians
LOOSE = 1e-3  # Mask2Former transformer outputs (9 post-norm layers + thresholded attention masks)
LABEL_FRACTION = 0.005


def _save_release_like(sd: dict, path: Path) -> None:
    """torch.save a Lightning-style checkpoint with a config object of a class unknown to us."""
    mod_names = ("src", "src.config")
    saved = {n: sys.modules.get(n) for n in mod_names}
    pkg = types.ModuleType("src")
    cfg_mod = types.ModuleType("src.config")

    @dataclasses.dataclass
    class RootCfg:  # stands for the authors' pickled src.config.RootCfg
        name: str = "siu3r"
        seed: int = 0

    RootCfg.__module__ = "src.config"
    RootCfg.__qualname__ = "RootCfg"
    cfg_mod.RootCfg = RootCfg
    pkg.config = cfg_mod
    try:
        sys.modules.update({"src": pkg, "src.config": cfg_mod})
        ckpt = {
            "epoch": 100,
            "global_step": 1,
            "pytorch-lightning_version": "2.5.0",
            "state_dict": {"model." + k: v for k, v in sd.items()},
            "hyper_parameters": {"cfg": RootCfg()},
        }
        torch.save(ckpt, path)
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m


def write_release_like(path: str, generator: str, manifest: str, buffers: str) -> None:
    """Generate the fixture's weights (``generator`` = its make_state_dict.py) and save them release-style."""
    spec = importlib.util.spec_from_file_location("siu3r_fixture_make_state_dict", generator)
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    _save_release_like(gen.make_state_dict(manifest, buffers), Path(path))


def release_like_checkpoint(official_fixture, path: Path, timeout: int = 600) -> None:
    """``write_release_like`` in a child process (the 2.6 GB of freshly generated tensors would stay in this
    process's allocator arena after they are freed)."""
    files = [official_fixture.path(n) for n in ("make_state_dict.py", "manifest_multi.json", "buffers.npz")]
    code = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_golden; "
        "test_golden.write_release_like(*sys.argv[1:])"
    )
    subprocess.run([sys.executable, "-c", code, str(path), *map(str, files)], check=True, timeout=timeout)


@pytest.fixture(scope="module")
def golden_model(tmp_path_factory, official_fixture):
    from siu3r_core.checkpoints import load_model

    path = tmp_path_factory.mktemp("release") / "siu3r_release_like.ckpt"
    release_like_checkpoint(official_fixture, path)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    model, report = load_model(path, "cpu")
    yield model, report
    torch.set_num_threads(threads)
    path.unlink()


def _run(model, g):
    with torch.no_grad():
        out = model(
            torch.from_numpy(g["input_images"]), torch.from_numpy(g["input_intrinsics"]), return_intermediates=True
        )
    return g, out


def _check(g, name, ours, tol, errors):
    ref = g[name]
    ours = ours.detach().cpu().numpy()
    assert ours.shape == ref.shape, (name, ours.shape, ref.shape)
    rel = float(np.abs(ours.astype(np.float64) - ref).max() / max(float(g["std/" + name]), 1e-12))
    if not rel <= tol:
        errors.append(f"{name}: rel err {rel:.2e} > {tol:.0e}")


def _check_gaussians(g, out, gi, errors):
    """The per-Gaussian outputs at the fixture's Gaussian index set ``gi`` (v*H*W + y*W + x)."""
    _check(g, "gauss_means_at_idx", out.means[:, gi], TIGHT, errors)
    _check(g, "gauss_scales_at_idx", out.scales[:, gi], TIGHT, errors)
    _check(g, "gauss_rotations_at_idx", out.quats[:, gi][..., [1, 2, 3, 0]], TIGHT, errors)  # the reference's xyzw
    _check(g, "gauss_opacities_at_idx", out.opacities[:, gi], TIGHT, errors)
    _check(g, "gauss_covariances_at_idx", out.covariances[:, gi], LOOSE, errors)
    _check(g, "gauss_harmonics_at_idx", out.sh[:, gi].transpose(-1, -2), TIGHT, errors)


def _stats(x: torch.Tensor) -> torch.Tensor:
    return torch.stack([x.mean(), x.std(), x.abs().mean()])


def _check_labels(g, out, errors):
    from siu3r_core.postprocess import gaussian_labels, panoptic_postprocess, query_class_probs_per_gaussian

    h, w = out.image_size
    res = panoptic_postprocess(out.class_logits, out.mask_logits, target_size=(h, w), with_query_class_probs=True)
    sem, ins = gaussian_labels(res)
    for name, ours in (("seg_segmentation", res[0].segmentation), ("semantic_labels", sem), ("instance_labels", ins)):
        ref = g[name]
        frac = float((ours.numpy().reshape(ref.shape) != ref).mean())
        if frac > LABEL_FRACTION:
            errors.append(f"{name}: {frac:.3%} of pixels differ")
    segs = res[0].segments
    assert [s.id for s in segs] == g["segments_id"].tolist()
    assert [s.label_id for s in segs] == g["segments_label_id"].tolist()
    assert [s.was_fused for s in segs] == g["segments_was_fused"].tolist()
    np.testing.assert_allclose([s.score for s in segs], g["segments_score"], atol=1e-4)
    np.testing.assert_allclose(res[0].query_scores, g["query_scores"], atol=1e-4)
    probs = query_class_probs_per_gaussian(res[0])[torch.from_numpy(g["gauss_idx"])]
    _check(g, "seg_query_class_logits_at_idx", probs, LOOSE, errors)


def test_release_layout_loads(golden_model):
    model, report = golden_model
    assert report.format == "siu3r-lightning"
    assert "src.config" not in sys.modules  # the pickled config class was never imported
    assert report.missing == [] and report.unexpected == []
    assert report.ignored == ["backbone.mask_token"]
    assert all(k.startswith("text_referral.") for k in report.optional_missing)
    assert len(report.loaded) == 1660
    head = model.downstream_head1.dpt.scratch
    assert head.layer_rn[0].weight is head.layer1_rn.weight


def test_golden_two_views(golden_model, official_fixture):
    model, _ = golden_model
    g, out = _run(model, official_fixture.npz("golden.npz"))
    errors: list[str] = []
    bb = out.intermediates["backbone"]
    k = torch.from_numpy(g["input_intrinsics"])
    with torch.no_grad():
        _check(g, "intrinsic_embed", model.backbone.intrinsic_encoder(k.flatten(2)), TIGHT, errors)
        tokens, _ = model.backbone.patch_embed(torch.from_numpy(g["input_images"]).flatten(0, 1))
    _check(g, "patch_embed_tokens_ch8", tokens[..., ::8], TIGHT, errors)
    pix, gi = torch.from_numpy(g["pix_idx"]), torch.from_numpy(g["gauss_idx"])
    for v in (0, 1):
        _check(g, f"enc_out_view{v + 1}_ch8", bb.dec_tokens[0][:, v, :, ::8], TIGHT, errors)
        _check(g, f"dec_last_view{v + 1}_ch4", bb.dec_tokens[-1][:, v, :, ::4], TIGHT, errors)
        _check(g, f"pts3d_view{v + 1}_at_pix", out.pts3d[:, v].flatten(1, 2)[:, pix], TIGHT, errors)
        for lvl, step in zip(range(4), (64, 32, 16, 16)):
            f = out.intermediates["adapter"][lvl][:, v]
            _check(g, f"adapter_view{v + 1}_f{lvl + 1}_ch{step}", f[:, ::step], TIGHT, errors)
            _check(g, f"adapter_view{v + 1}_f{lvl + 1}_stats", _stats(f), TIGHT, errors)
    for i in (5, 11, 17, 23):
        _check(g, f"enc_block{i}_view1_ch16", bb.enc_blocks[i][:, 0, :, ::16], TIGHT, errors)
    for v in (0, 1):
        _check(g, f"gs_raw_view{v + 1}_at_pix", out.raw_gaussians[:, v, pix].transpose(1, 2), TIGHT, errors)
    _check_gaussians(g, out, gi, errors)
    dec = out.decoder
    _check(g, "pixdec_mask_features_ch32", dec.mask_features[:, :, ::32], TIGHT, errors)
    for i, step in zip(range(3), (4, 4, 8)):
        _check(g, f"pixdec_msf{i}_ch{step}", dec.multi_scale_features[i][:, :, ::step], TIGHT, errors)
    _check(g, "m2f_decoder_intermediate_states_ch4", dec.intermediate_states.transpose(1, 2)[..., ::4], LOOSE, errors)
    _check(g, "m2f_decoder_last_hidden_state", out.query_states, LOOSE, errors)
    _check(g, "class_queries_logits", out.class_logits, LOOSE, errors)
    _check(g, "masks_queries_logits", out.mask_logits, LOOSE, errors)
    _check_labels(g, out, errors)
    assert len(out.aux_outputs) == 9
    assert not errors, "\n".join(errors)


def test_golden_three_views(golden_model, official_fixture):
    model, _ = golden_model
    g, out = _run(model, official_fixture.npz("golden_3view.npz"))
    errors: list[str] = []
    bb = out.intermediates["backbone"]
    for v in range(3):
        _check(g, f"enc_out_view{v + 1}_ch8", bb.dec_tokens[0][:, v, :, ::8], TIGHT, errors)
        _check(g, f"dec_last_view{v + 1}_ch8", bb.dec_tokens[-1][:, v, :, ::8], TIGHT, errors)
        _check(g, f"dec_block1_view{v + 1}_ch8", bb.dec_tokens[1][:, v, :, ::8], TIGHT, errors)
        for lvl, step in zip(range(4), (128, 64, 64, 64)):
            f = out.intermediates["adapter"][lvl][:, v]
            _check(g, f"adapter_view{v + 1}_f{lvl + 1}_ch{step}", f[:, ::step], TIGHT, errors)
            _check(g, f"adapter_view{v + 1}_f{lvl + 1}_stats", _stats(f), TIGHT, errors)
    pix, gi = torch.from_numpy(g["pix_idx"]), torch.from_numpy(g["gauss_idx"])
    for v in range(3):
        _check(g, f"pts3d_view{v + 1}_at_pix", out.pts3d[:, v].flatten(1, 2)[:, pix], TIGHT, errors)
        _check(g, f"gs_raw_view{v + 1}_at_pix", out.raw_gaussians[:, v, pix].transpose(1, 2), TIGHT, errors)
    _check_gaussians(g, out, gi, errors)
    dec = out.decoder
    _check(g, "pixdec_mask_features_ch32", dec.mask_features[:, :, ::32], TIGHT, errors)
    for i in range(3):
        _check(g, f"pixdec_msf{i}_ch16", dec.multi_scale_features[i][:, :, ::16], TIGHT, errors)
    _check(g, "m2f_decoder_intermediate_states_ch4", dec.intermediate_states.transpose(1, 2)[..., ::4], LOOSE, errors)
    _check(g, "m2f_decoder_last_hidden_state", out.query_states, LOOSE, errors)
    _check(g, "class_queries_logits", out.class_logits, LOOSE, errors)
    _check(g, "masks_queries_logits", out.mask_logits, LOOSE, errors)
    _check_labels(g, out, errors)
    gs = out.gaussians(0)
    assert len(gs) == 3 * 256 * 256 and int(gs.source_view[-1]) == 2 and int(gs.source_pixel[-1]) == 65535
    assert not errors, "\n".join(errors)
