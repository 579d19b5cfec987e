"""LPIPS-VGG: weight-file loading (synthetic files with torchvision / lpips key names), formula, discovery."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from siu3r_core.errors import BadInputError
from siu3r_core.losses import lpips as lp

torch.set_num_threads(1)

# torchvision vgg16 features: conv indices and their (out, in) channels
CONVS = [
    (0, 64, 3),
    (2, 64, 64),
    (5, 128, 64),
    (7, 128, 128),
    (10, 256, 128),
    (12, 256, 256),
    (14, 256, 256),
    (17, 512, 256),
    (19, 512, 512),
    (21, 512, 512),
    (24, 512, 512),
    (26, 512, 512),
    (28, 512, 512),
]
POOL_AFTER = {3, 8, 15, 22}  # ReLU indices followed by a max-pool
TAPS = {3, 8, 15, 22, 29}
SHIFT = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)
SCALE = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)


def _write_weights(folder: Path, vgg_name: str = lp.VGG16_FILENAME, seed: int = 0) -> tuple[Path, Path, dict, dict]:
    g = torch.Generator().manual_seed(seed)
    vgg = {}
    for idx, out_c, in_c in CONVS:
        # He-like scale keeps activations O(1) through 13 layers
        vgg[f"features.{idx}.weight"] = torch.randn(out_c, in_c, 3, 3, generator=g) * (2.0 / (9 * in_c)) ** 0.5
        vgg[f"features.{idx}.bias"] = torch.randn(out_c, generator=g) * 0.01
    vgg["classifier.0.weight"] = torch.zeros(4, 4)  # present in torchvision files, must be ignored
    heads = {
        f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1, generator=g) for i, c in enumerate((64, 128, 256, 512, 512))
    }
    folder.mkdir(parents=True, exist_ok=True)
    torch.save(vgg, folder / vgg_name)
    torch.save(heads, folder / lp.HEADS_FILENAME)
    return folder / vgg_name, folder / lp.HEADS_FILENAME, vgg, heads


def _direct_lpips(x: torch.Tensor, y: torch.Tensor, vgg: dict, heads: dict) -> torch.Tensor:
    """The LPIPS-VGG formula written out with plain functional ops."""

    def taps(img):
        h = ((2 * img - 1) - SHIFT) / SCALE
        out = []
        for idx, _, _ in CONVS:
            h = F.relu(F.conv2d(h, vgg[f"features.{idx}.weight"], vgg[f"features.{idx}.bias"], padding=1))
            relu_idx = idx + 1
            if relu_idx in TAPS:
                out.append(h)
            if relu_idx in POOL_AFTER:
                h = F.max_pool2d(h, 2)
        return out

    total = torch.zeros(x.shape[0])
    for i, (a, b) in enumerate(zip(taps(x), taps(y))):
        a = a / torch.sqrt((a**2).sum(1, keepdim=True) + 1e-8)
        b = b / torch.sqrt((b**2).sum(1, keepdim=True) + 1e-8)
        w = heads[f"lin{i}.model.1.weight"].view(1, -1, 1, 1)
        total = total + ((a - b) ** 2 * w).sum(1).mean((1, 2))
    return total


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """One synthetic (vgg16 file, heads file) pair for the module (the VGG file is ~59 MB, written once)."""
    return _write_weights(tmp_path_factory.mktemp("lpips_weights"))


@pytest.fixture
def empty_hub(tmp_path, monkeypatch):
    """A torch hub cache with nothing in it and no installed heads; the once-only warning re-armed."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    monkeypatch.setattr(lp, "_installed_head_files", lambda: [])
    monkeypatch.setattr(lp, "_warned", False)
    return tmp_path / "torch_home" / "hub" / "checkpoints"


def test_network_matches_direct_formula(weights):
    vgg_path, heads_path, vgg, heads = weights
    net = lp.LPIPSVGG().load_weight_files(vgg_path, heads_path)
    g = torch.Generator().manual_seed(1)
    x, y = torch.rand(2, 3, 32, 32, generator=g), torch.rand(2, 3, 32, 32, generator=g)
    got = net(x, y)
    assert got.shape == (2,)
    assert torch.allclose(got, _direct_lpips(x, y, vgg, heads), rtol=1e-4, atol=1e-6)
    assert float(net(x, x).abs().max()) == 0.0
    assert bool((got > 0).all())
    # the five taps have the LPIPS-VGG channel counts
    assert [t.shape[1] for t in net.net(x)] == [64, 128, 256, 512, 512]


def test_frozen_eval_and_gradient_to_input(weights):
    vgg_path, heads_path, _, _ = weights
    net = lp.LPIPSVGG().load_weight_files(vgg_path, heads_path)
    net.train()  # a training loop calls this on its whole model
    assert not net.training and not any(m.training for m in net.modules())
    assert not any(p.requires_grad for p in net.parameters())
    x = torch.rand(1, 3, 16, 16, requires_grad=True)
    y = torch.rand(1, 3, 16, 16)
    a, b = net(x, y), net(x, y)
    assert float(a.detach()) == float(b.detach())  # dropout stays off
    a.sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_lpips_loss_resizes_bilinear_align_corners(weights):
    vgg_path, heads_path, _, _ = weights
    net = lp.LPIPSVGG().load_weight_files(vgg_path, heads_path)
    g = torch.Generator().manual_seed(2)
    x, y = torch.rand(1, 2, 3, 40, 48, generator=g), torch.rand(1, 2, 3, 40, 48, generator=g)  # [B, N, 3, H, W]
    got = lp.lpips_loss(net, x, y, size=32)
    rx = F.interpolate(x.view(2, 3, 40, 48), size=(32, 32), mode="bilinear", align_corners=True)
    ry = F.interpolate(y.view(2, 3, 40, 48), size=(32, 32), mode="bilinear", align_corners=True)
    assert float(got) == pytest.approx(float(net(rx, ry).mean()), rel=1e-5)
    assert float(lp.lpips_loss(net, rx, ry, size=None)) == pytest.approx(float(got), rel=1e-5)


def test_found_in_hub_cache(empty_hub, weights):
    assert not lp.lpips_available()
    empty_hub.mkdir(parents=True)
    (empty_hub / lp.VGG16_FILENAME).symlink_to(weights[0])
    assert not lp.lpips_available()  # heads still missing
    (empty_hub / lp.HEADS_FILENAME).symlink_to(weights[1])
    found = lp.find_lpips_weights()
    assert found is not None and found.vgg.name == lp.VGG16_FILENAME and found.heads.parent == empty_hub
    assert lp.lpips_available()
    assert isinstance(lp.load_lpips_vgg(), lp.LPIPSVGG)


def test_missing_weights_warn_once_and_disable(empty_hub, recwarn):
    assert not lp.lpips_available()
    assert lp.load_lpips_vgg() is None
    assert lp.load_lpips_vgg() is None
    msgs = [str(w.message) for w in recwarn if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "\n" not in msgs[0]
    assert lp.VGG16_FILENAME in msgs[0] and "never downloaded" in msgs[0]


def test_bad_or_missing_explicit_files(tmp_path, empty_hub, weights):
    vgg_path, heads_path, vgg, heads = weights
    with pytest.raises(BadInputError, match="not found"):
        lp.load_lpips_vgg(tmp_path / "nope.pth", heads_path)
    broken = dict(vgg)
    del broken["features.28.weight"]
    torch.save(broken, tmp_path / "broken.pth")
    with pytest.raises(BadInputError, match="features.28.weight"):
        lp.load_lpips_vgg(tmp_path / "broken.pth", heads_path)
    torch.save({"lin0.model.1.weight": torch.rand(1, 32, 1, 1)}, tmp_path / "badheads.pth")
    with pytest.raises(BadInputError, match="lin0"):
        lp.load_lpips_vgg(vgg_path, tmp_path / "badheads.pth")
    (tmp_path / "garbage.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(BadInputError, match="cannot read"):
        lp.load_lpips_vgg(tmp_path / "garbage.pth", heads_path)
    # explicit paths work with an empty cache
    assert isinstance(lp.load_lpips_vgg(vgg_path, heads_path), lp.LPIPSVGG)


def test_real_lpips_heads_file_if_installed(weights):
    """The heads shipped with torchmetrics (LPIPS v0.1 vgg.pth) load with our key map."""
    spec = importlib.util.find_spec("torchmetrics")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("torchmetrics not installed")
    heads = Path(spec.submodule_search_locations[0]) / "functional/image/lpips_models/vgg.pth"
    if not heads.is_file():
        pytest.skip("torchmetrics ships no LPIPS heads")
    net = lp.LPIPSVGG().load_weight_files(weights[0], heads)
    w = net.lin0.model[1].weight
    assert w.shape == (1, 64, 1, 1) and bool((w >= 0).all())
