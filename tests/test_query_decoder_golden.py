"""Golden equivalence of the segmentation half: encoder blocks -> ViT-adapter -> unified query decoder -> labels.

Weights come from the fixture generator (imported from the fixture directory, subsets of the official state
dict only), inputs and reference arrays from ``golden.npz`` (2 views) and ``golden_3view.npz`` (3 views). The
encoder is the backbone module of this package (only its encoder weights are loaded, the decoder is not built).
Tolerance: ``max |diff| <= 1e-4 * max(1, std(reference))`` as the fixture README suggests; label maps may differ
on at most 0.5 % of pixels (near-ties). The shipped fixture keeps large arrays at fixed index sets (see its
README); std(reference) is ``g["std/<key>"]``, the std of the array the kept one was cut from, so each array keeps
the tolerance it had against the full fixture.
"""

import numpy as np
import pytest
import torch

from siu3r_core.model.adapter import ViTAdapter
from siu3r_core.model.query_decoder import UnifiedQueryDecoder
from siu3r_core.postprocess import gaussian_labels, panoptic_postprocess, query_class_probs_per_gaussian

pytestmark = [pytest.mark.golden, pytest.mark.slow]

ENCODER_PREFIXES = (
    "backbone.patch_embed.",
    "backbone.enc_blocks.",
    "backbone.enc_norm.",
    "backbone.intrinsic_encoder.",
)


def _close(g, name: str, ours: np.ndarray, rel: float = 1e-4) -> None:
    ref = g[name]
    assert ours.shape == ref.shape, f"{name}: shape {ours.shape} vs {ref.shape}"
    tol = rel * max(1.0, float(g["std/" + name]))
    err = float(np.abs(ours.astype(np.float64) - ref).max())
    assert err <= tol, f"{name}: max |diff| {err:.3g} > {tol:.3g}"


@pytest.fixture(scope="module")
def models(official_fixture):
    gen = official_fixture.generator()
    entries = official_fixture.json("manifest.json")["entries"]
    with official_fixture.npz("buffers.npz") as z:
        real = {k: z[k] for k in z.files}

    def subset(prefixes: tuple[str, ...], strip: str) -> dict[str, torch.Tensor]:
        return {
            e["key"][len(strip) :]: gen.make_tensor(e["key"], e["shape"], e["dtype"], real)
            for e in entries
            if e["key"].startswith(prefixes)
        }

    from siu3r_core.model.backbone import CroCoBackbone
    from siu3r_core.model.configs import BackboneConfig

    torch.set_num_threads(2)
    encoder = CroCoBackbone(BackboneConfig(dec_depth=0)).eval()  # no decoder blocks: only the encoder runs
    res = encoder.load_state_dict(subset(ENCODER_PREFIXES, "backbone."), strict=False)
    assert not res.unexpected_keys
    assert all(k.startswith(("decoder_embed.", "dec_norm.")) for k in res.missing_keys), res.missing_keys
    adapter = ViTAdapter().eval()
    adapter.load_state_dict(subset(("adapter.",), "adapter."), strict=True)
    decoder = UnifiedQueryDecoder().eval()
    decoder.load_state_dict(subset(("mask2former.",), "mask2former."), strict=True)
    yield encoder, adapter, decoder
    torch.set_num_threads(1)


def _run(models, g):
    encoder, adapter, decoder = models
    images = torch.from_numpy(g["input_images"])
    intr = torch.from_numpy(g["input_intrinsics"])
    b, v = images.shape[:2]
    with torch.no_grad():
        _, blocks, _ = encoder.encode(images.flatten(0, 1), intr.flatten(0, 1))
        blocks = [t.view(b, v, *t.shape[1:]) for t in blocks]
        pyramids = [adapter(images[:, i], [t[:, i] for t in blocks]) for i in range(v)]
        del blocks
        out = decoder([torch.stack([p[lvl] for p in pyramids], 1) for lvl in range(4)])
        (pan,) = panoptic_postprocess(
            out.class_logits, out.mask_logits, target_size=(256, 256), with_query_class_probs=True
        )
    return g, pyramids, out, pan


@pytest.fixture(scope="module")
def two_view(models, official_fixture):
    return _run(models, official_fixture.npz("golden.npz"))


@pytest.fixture(scope="module")
def three_view(models, official_fixture):
    return _run(models, official_fixture.npz("golden_3view.npz"))


def _check_adapter(g, pyramids):
    for v, pyr in enumerate(pyramids):
        for lvl, f in enumerate(pyr):
            key = next(k for k in g.files if k.startswith(f"adapter_view{v + 1}_f{lvl + 1}_ch"))
            step = int(key.rsplit("_ch", 1)[1])
            _close(g, key, f[:, ::step].numpy())
            stats = torch.stack([f.mean(), f.std(), f.abs().mean()]).numpy()
            _close(g, f"adapter_view{v + 1}_f{lvl + 1}_stats", stats)


def _check_decoder(g, out, mask_step, msf_steps, inter_step):
    _close(g, f"pixdec_mask_features_ch{mask_step}", out.mask_features[:, :, ::mask_step].numpy())
    for i, step in enumerate(msf_steps):
        _close(g, f"pixdec_msf{i}_ch{step}", out.multi_scale_features[i][:, :, ::step].numpy())
    inter = out.intermediate_states.permute(0, 2, 1, 3)[..., ::inter_step].numpy()  # [L, Q, B, C] as the release
    _close(g, f"m2f_decoder_intermediate_states_ch{inter_step}", inter)
    _close(g, "m2f_decoder_last_hidden_state", out.query_states.numpy())
    _close(g, "class_queries_logits", out.class_logits.numpy())
    _close(g, "masks_queries_logits", out.mask_logits.numpy())


def _check_labels(g, pan):
    assert (pan.segmentation.numpy() != g["seg_segmentation"]).mean() <= 0.005
    np.testing.assert_array_equal([s.id for s in pan.segments], g["segments_id"])
    np.testing.assert_array_equal([s.label_id for s in pan.segments], g["segments_label_id"])
    np.testing.assert_array_equal([s.was_fused for s in pan.segments], g["segments_was_fused"])
    np.testing.assert_allclose([s.score for s in pan.segments], g["segments_score"], atol=5e-6)
    np.testing.assert_allclose(pan.query_scores, g["query_scores"], atol=5e-6)
    sem, ins = gaussian_labels([pan])
    assert (sem.numpy() != g["semantic_labels"]).mean() <= 0.005
    assert (ins.numpy() != g["instance_labels"]).mean() <= 0.005
    qc = query_class_probs_per_gaussian(pan)[torch.from_numpy(g["gauss_idx"])].numpy()
    _close(g, "seg_query_class_logits_at_idx", qc)


def test_encoder_blocks_read_by_the_adapter(models, official_fixture):
    """Guards the input of this chain (the encoder is another module's): blocks 5/11/17/23 of view 1."""
    encoder = models[0]
    g = official_fixture.npz("golden.npz")
    with torch.no_grad():
        _, blocks, _ = encoder.encode(
            torch.from_numpy(g["input_images"][0]), torch.from_numpy(g["input_intrinsics"][0])
        )
    for i in (5, 11, 17, 23):
        _close(g, f"enc_block{i}_view1_ch16", blocks[i][:1, :, ::16].numpy())


def test_adapter_two_views(two_view):
    g, pyramids, _, _ = two_view
    _check_adapter(g, pyramids)


def test_query_decoder_two_views(two_view):
    g, _, out, _ = two_view
    _check_decoder(g, out, mask_step=32, msf_steps=(4, 4, 8), inter_step=4)


def test_labels_two_views(two_view):
    g, _, _, pan = two_view
    _check_labels(g, pan)


def test_adapter_three_views(three_view):
    g, pyramids, _, _ = three_view
    _check_adapter(g, pyramids)


def test_query_decoder_three_views(three_view):
    g, _, out, _ = three_view
    _check_decoder(g, out, mask_step=32, msf_steps=(16, 16, 16), inter_step=4)


def test_labels_three_views(three_view):
    g, _, _, pan = three_view
    _check_labels(g, pan)
