"""The one labelled render: colour, depth and labels from a single rasterizer pass per view, identical to what
separate passes give, and the pass count of an infer and an eval pair."""

import importlib
import json

import torch

from siu3r_core.render import render
from siu3r_core.render.labelled import id_channels, render_labelled
from siu3r_core.types import Cameras, Gaussians

rasterize_module = importlib.import_module("siu3r_core.render.rasterize")  # the package re-exports the function


def _scene(n: int = 600, seed: int = 0) -> tuple[Gaussians, Cameras]:
    gen = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=gen) * torch.tensor([2.0, 2.0, 1.0]) - torch.tensor([1.0, 1.0, -2.0])
    g = Gaussians(
        means=means,
        scales=torch.rand(n, 3, generator=gen) * 0.08 + 0.02,
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=gen), dim=-1),
        opacities=torch.rand(n, generator=gen) * 0.8 + 0.1,
        sh=torch.rand(n, 1, 3, generator=gen) - 0.5,
    )
    g.instance_label = torch.randint(0, 6, (n,), generator=gen, dtype=torch.int32)
    g.semantic_label = torch.where(g.instance_label > 0, g.instance_label + 2, 0).to(torch.int32)
    poses = torch.eye(4).repeat(3, 1, 1)
    poses[1, 0, 3], poses[2, 1, 3] = 0.2, -0.15
    k = torch.tensor([[0.9, 0.0, 0.5], [0.0, 0.9, 0.5], [0.0, 0.0, 1.0]])
    return g, Cameras(poses, k.expand(3, 3, 3).clone(), 48, 40)


def test_one_pass_equals_separate_passes():
    g, cams = _scene()
    channels = id_channels(g.semantic_label, g.instance_label)
    one = render_labelled(g, cams, channels)
    rgb_only = render(g, cams)
    feats_only = render(g, cams, features=channels.features, render_rgb=False)
    assert torch.equal(one.rgb, rgb_only.rgb) and torch.equal(one.depth, rgb_only.depth)
    assert torch.equal(one.alpha, rgb_only.alpha)
    seg = channels.decode(feats_only.features, feats_only.alpha)
    assert torch.equal(one.semantic, seg.semantic) and torch.equal(one.instance, seg.instance)
    assert one.instance.unique().numel() > 3  # the scene really is labelled in these views
    # extra channels ride along in the same pass and come back as blended
    extra = torch.rand(len(g), 2, generator=torch.Generator().manual_seed(9))
    both = render_labelled(g, cams, channels, extra=extra)
    alone = render(g, cams, features=extra, render_rgb=False)
    assert torch.equal(both.extra, alone.features) and torch.equal(both.instance, one.instance)
    assert torch.equal(both.rgb, one.rgb)
    # the semantic map is each instance's class (instance + 2 here), never a mix
    ins = one.instance
    assert torch.equal(one.semantic[ins > 0], ins[ins > 0] + 2)


def test_outputs_do_not_hold_the_wide_feature_buffer():
    # the PyTorch rasterizer composites colour and features into one buffer: rgb must not stay a view of it
    g, cams = _scene(n=200, seed=2)
    r = render_labelled(g, cams[:1], id_channels(g.semantic_label, g.instance_label), backend="torch")
    assert r.rgb.untyped_storage().nbytes() == r.rgb.numel() * r.rgb.element_size()


def test_no_camera_is_one_clear_error():
    import pytest

    from siu3r_core.errors import BadInputError

    g, cams = _scene(n=50)
    with pytest.raises(BadInputError, match="cameras: no camera to render"):
        render_labelled(g, cams[[]])


def test_chunked_cameras_give_the_same_images():
    g, cams = _scene(seed=1)
    channels = id_channels(g.semantic_label, g.instance_label)
    whole = render_labelled(g, cams, channels)
    per_view = render_labelled(g, cams, channels, max_feature_bytes=1)  # one camera per chunk
    for a, b in [(whole.rgb, per_view.rgb), (whole.depth, per_view.depth), (whole.instance, per_view.instance)]:
        assert torch.equal(a, b)


class _PassCounter:
    """Counts rasterizer calls and the cameras they render (one pass per camera)."""

    def __init__(self, monkeypatch):
        self.calls, self.views = 0, 0
        real = rasterize_module.rasterize

        def counting(*args, **kwargs):
            self.calls += 1
            self.views += args[5].shape[0]  # viewmats [C, 4, 4]
            return real(*args, **kwargs)

        monkeypatch.setattr(rasterize_module, "rasterize", counting)


def test_infer_renders_context_views_once(monkeypatch, tiny_checkpoint):
    from siu3r_core.lifting import LiftingConfig
    from siu3r_core.predictor import Predictor

    pred = Predictor(tiny_checkpoint, "cpu", lifting=LiftingConfig(class_threshold=0.0))
    gen = torch.Generator().manual_seed(3)
    images = (torch.rand(2, 64, 64, 3, generator=gen) * 255).to(torch.uint8).numpy()
    k = [[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]]
    counter = _PassCounter(monkeypatch)
    p = pred.predict_views(images, k, orbit_views=5)
    assert len(p.lift_result.kept_queries) > 0
    # aggregation + context colour/depth in one call over the 2 views, the 5-view orbit in one more
    assert (counter.calls, counter.views) == (2, 7)
    assert len(p.orbit) == 5 and p.orbit[0].semantic.shape == (64, 64)


def test_eval_pair_costs_two_rasterizer_calls(monkeypatch, synthetic_data, tiny_checkpoint):
    from siu3r_core.data import layout
    from siu3r_core.evaluate import predict_pair
    from siu3r_core.predictor import Predictor

    pair = json.loads((synthetic_data / layout.VAL_PAIR_FILE).read_text())[0]
    pred = Predictor(tiny_checkpoint, "cpu")
    counter = _PassCounter(monkeypatch)
    sample, _ = predict_pair(pred, synthetic_data / "val" / pair["scan"], pair["context_ids"], pair["target_ids"])
    # the lifting's pass over the context views, then one pass per target view (targets include the contexts)
    n_targets = len(set(pair["target_ids"]) | set(pair["context_ids"]))
    assert (counter.calls, counter.views) == (2, len(pair["context_ids"]) + n_targets)
    assert sample.target.semantic.shape[0] == n_targets


def test_text_module_mask_rides_in_the_lifting_pass(monkeypatch, tmp_path):
    import dataclasses

    from siu3r_core.checkpoints import save_native
    from siu3r_core.lifting import LiftingConfig
    from siu3r_core.model.configs import tiny
    from siu3r_core.model.siu3r import SIU3R
    from siu3r_core.predictor import Predictor

    torch.manual_seed(1)
    model = SIU3R(dataclasses.replace(tiny(), image_size=(64, 64)))
    ckpt = tmp_path / "tiny_text.safetensors"
    save_native(model, ckpt, provenance={"text_module_trained": True})
    pred = Predictor(ckpt, "cpu", lifting=LiftingConfig(class_threshold=0.0))
    assert pred.text_module_trained
    images = (torch.rand(2, 64, 64, 3, generator=torch.Generator().manual_seed(4)) * 255).to(torch.uint8).numpy()
    counter = _PassCounter(monkeypatch)
    p = pred.predict_views(images, [[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]], texts=["the chair", "a table"])
    assert (counter.calls, counter.views) == (1, 2)  # labels, colour, depth and both text masks: one pass
    extra = p.lift_result.context_render.extra
    assert extra.shape == (2, 64, 64, 2)
    for k, sel in enumerate(p.texts):
        assert sel.method == "text_module"
        assert torch.equal(sel.masks, extra[..., k] >= pred.lifting.text_mask_threshold)
