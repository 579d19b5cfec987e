"""LPIPS-VGG perceptual distance with our own VGG16 feature network (no torchvision, never a download).

Semantics are those of LPIPS v0.1 with the VGG backbone (as torchmetrics' ``LearnedPerceptualImagePatchSimilarity
("vgg", normalize=True)`` computes it, which the authors train with):

1. images in [0, 1] are mapped to [-1, 1], then shifted/scaled per channel by LPIPS' ScalingLayer constants;
2. VGG16 ``features`` are tapped after relu1_2, relu2_2, relu3_3, relu4_3 and relu5_3;
3. each tap is unit-normalised over channels (``f / sqrt(sum_c f^2 + 1e-8)``), the two images' taps are
   subtracted and squared;
4. a 1x1 linear head (non-negative channel weights, no bias) maps each to one channel, which is averaged over
   space; the five layer values are summed.

Weights come from standard files the user already has: torchvision's ``vgg16-397923af.pth`` (keys
``features.N.weight/bias``) and LPIPS' ``vgg.pth`` heads (keys ``lin0.model.1.weight`` ...), given by path or
found in the torch hub cache (``$TORCH_HOME/hub/checkpoints`` or ``~/.cache/torch/hub/checkpoints``). The small
heads file is also picked up from an installed ``lpips`` or ``torchmetrics`` package. Without weights, LPIPS is
disabled with a one-line warning.
"""

from __future__ import annotations

import importlib.util
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import BadInputError

__all__ = [
    "HEADS_FILENAME",
    "LPIPSVGG",
    "LPIPSWeights",
    "VGG16Features",
    "VGG16_FILENAME",
    "find_lpips_weights",
    "load_lpips_vgg",
    "lpips_available",
    "lpips_loss",
]

VGG16_FILENAME = "vgg16-397923af.pth"
HEADS_FILENAME = "vgg.pth"

# torchvision's vgg16 ``features`` up to relu5_3: ints are 3x3 convs (output channels), "M" 2x2 max-pools.
_VGG16_LAYOUT: tuple[int | str, ...] = (
    64,
    64,
    "M",
    128,
    128,
    "M",
    256,
    256,
    256,
    "M",
    512,
    512,
    512,
    "M",
    512,
    512,
    512,
)
# indices in ``features`` of the ReLUs LPIPS taps (relu1_2, relu2_2, relu3_3, relu4_3, relu5_3)
_TAP_INDICES = (3, 8, 15, 22, 29)
TAP_CHANNELS = (64, 128, 256, 512, 512)
# LPIPS ScalingLayer constants, applied to inputs in [-1, 1]
_SHIFT = (-0.030, -0.088, -0.188)
_SCALE = (0.458, 0.448, 0.450)
_NORM_EPS = 1e-8

_warned = False


class VGG16Features(nn.Module):
    """VGG16 convolutional trunk with torchvision's module indices, so ``features.N.*`` keys load unchanged."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = 3
        for item in _VGG16_LAYOUT:
            if item == "M":
                layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            else:
                layers += [nn.Conv2d(in_ch, int(item), kernel_size=3, padding=1), nn.ReLU(inplace=False)]
                in_ch = int(item)
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x: [N, 3, H, W] scaled input -> the five tapped activations [N, C_l, H / 2^l, W / 2^l]."""
        taps = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in _TAP_INDICES:
                taps.append(x)
        return taps


class _LinearHead(nn.Module):
    """LPIPS "NetLinLayer": dropout then a bias-free 1x1 conv to one channel (``model.1.weight`` [1, C, 1, 1])."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Dropout(), nn.Conv2d(channels, 1, kernel_size=1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x)


class LPIPSVGG(nn.Module):
    """LPIPS-VGG network. Frozen and always in eval mode (dropout off); gradients flow to the input images only.

    State-dict keys: ``net.features.N.{weight,bias}`` (VGG16) and ``lin{0..4}.model.1.weight`` (heads).
    """

    def __init__(self) -> None:
        super().__init__()
        self.net = VGG16Features()
        self.lin0, self.lin1, self.lin2, self.lin3, self.lin4 = (_LinearHead(c) for c in TAP_CHANNELS)
        self.register_buffer("shift", torch.tensor(_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(_SCALE).view(1, 3, 1, 1), persistent=False)
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> "LPIPSVGG":
        # A training loop's model.train() must not switch the heads' dropout on.
        return super().train(False)

    @property
    def heads(self) -> list[_LinearHead]:
        return [self.lin0, self.lin1, self.lin2, self.lin3, self.lin4]

    def forward(self, x: torch.Tensor, y: torch.Tensor, normalize: bool = True) -> torch.Tensor:
        """Per-image LPIPS distance.

        Args:
            x, y: [N, 3, H, W] images, in [0, 1] if ``normalize`` else in [-1, 1].
            normalize: map [0, 1] inputs to [-1, 1] first.

        Returns:
            [N] distances.
        """
        if normalize:
            x, y = 2.0 * x - 1.0, 2.0 * y - 1.0
        fx = self.net((x - self.shift) / self.scale)
        fy = self.net((y - self.shift) / self.scale)
        total = x.new_zeros(x.shape[0])
        for head, a, b in zip(self.heads, fx, fy):
            a = a / torch.sqrt(a.square().sum(dim=1, keepdim=True) + _NORM_EPS)
            b = b / torch.sqrt(b.square().sum(dim=1, keepdim=True) + _NORM_EPS)
            total = total + head((a - b).square()).mean(dim=(1, 2, 3))
        return total

    def load_weight_files(self, vgg_path: str | Path, heads_path: str | Path) -> "LPIPSVGG":
        """Load a torchvision VGG16 state dict and LPIPS linear heads (both via ``torch.load(weights_only=True)``).

        Raises:
            BadInputError: unreadable file, or missing / wrongly shaped keys.
        """
        self.net.load_state_dict(_vgg_state(_read_state(vgg_path), vgg_path, self.net))
        heads = _read_state(heads_path)
        for i, head in enumerate(self.heads):
            head.model[1].weight.data.copy_(_head_weight(heads, i, TAP_CHANNELS[i], heads_path))
        return self


def _read_state(path: str | Path) -> Mapping[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise BadInputError(path, "weight file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle, zip and torch errors all mean "not a usable weight file"
        raise BadInputError(path, f"cannot read as a PyTorch state dict ({type(exc).__name__}: {exc})") from None
    if isinstance(state, Mapping) and "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping):
        raise BadInputError(path, f"expected a state dict, found {type(state).__name__}")
    return state


def _vgg_state(state: Mapping[str, torch.Tensor], path: str | Path, net: VGG16Features) -> dict[str, torch.Tensor]:
    """Pick the ``features.N.*`` tensors our trunk needs (the classifier and conv/pool after relu5_3 are unused)."""
    out: dict[str, torch.Tensor] = {}
    own = net.state_dict()
    for key, ref in own.items():  # keys look like "features.0.weight"
        if key not in state:
            raise BadInputError(path, f"not a torchvision VGG16 state dict: missing key {key!r}")
        value = state[key]
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != tuple(ref.shape):
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise BadInputError(path, f"key {key!r} has shape {shape}, expected {tuple(ref.shape)} (VGG16)")
        out[key] = value.float()
    return out


def _head_weight(state: Mapping[str, torch.Tensor], i: int, channels: int, path: str | Path) -> torch.Tensor:
    # v0.1 heads carry dropout at model.0 (weight at model.1); heads saved without dropout use model.0.
    for key in (f"lin{i}.model.1.weight", f"lin{i}.model.0.weight"):
        if key in state:
            value = state[key]
            if not isinstance(value, torch.Tensor) or tuple(value.shape) != (1, channels, 1, 1):
                raise BadInputError(path, f"key {key!r} must have shape (1, {channels}, 1, 1) (LPIPS VGG head)")
            return value.float()
    raise BadInputError(path, f"not an LPIPS VGG heads file: missing key 'lin{i}.model.1.weight'")


@dataclass(frozen=True)
class LPIPSWeights:
    """Paths of the two weight files LPIPS-VGG needs."""

    vgg: Path
    heads: Path


def hub_checkpoint_dir() -> Path:
    """The torch hub cache folder (``$TORCH_HOME/hub/checkpoints``, default ``~/.cache/torch/hub/checkpoints``)."""
    return Path(torch.hub.get_dir()) / "checkpoints"


def _installed_head_files() -> list[Path]:
    """Heads shipped inside installed packages (located without importing them)."""
    found = []
    for package, rel in (("lpips", "weights/v0.1/vgg.pth"), ("torchmetrics", "functional/image/lpips_models/vgg.pth")):
        try:
            spec = importlib.util.find_spec(package)
        except (ImportError, ValueError):
            spec = None
        for loc in (spec.submodule_search_locations or []) if spec is not None else []:
            found.append(Path(loc) / rel)
    return found


def _find_vgg() -> Path | None:
    cache = hub_checkpoint_dir()
    exact = cache / VGG16_FILENAME
    if exact.is_file():
        return exact
    # torchvision names the file vgg16-<hash>.pth; a different hash is still the same layout
    others = sorted(p for p in cache.glob("vgg16-*.pth") if p.is_file())
    return others[0] if others else None


def _find_heads() -> Path | None:
    for cand in [hub_checkpoint_dir() / HEADS_FILENAME, *_installed_head_files()]:
        if cand.is_file():
            return cand
    return None


def find_lpips_weights(vgg_path: str | Path | None = None, heads_path: str | Path | None = None) -> LPIPSWeights | None:
    """Locate the VGG16 and head files: explicit paths first, then the hub cache (and installed heads).

    Raises:
        BadInputError: an explicitly given path does not exist.

    Returns:
        The two paths, or None when either cannot be found (no download is ever attempted).
    """
    for given in (vgg_path, heads_path):
        if given is not None and not Path(given).is_file():
            raise BadInputError(given, "LPIPS weight file not found")
    vgg = Path(vgg_path) if vgg_path is not None else _find_vgg()
    heads = Path(heads_path) if heads_path is not None else _find_heads()
    if vgg is None or heads is None:
        return None
    return LPIPSWeights(vgg=vgg, heads=heads)


def lpips_available(vgg_path: str | Path | None = None, heads_path: str | Path | None = None) -> bool:
    """Whether LPIPS can run: both weight files are found (it does not load them)."""
    return find_lpips_weights(vgg_path, heads_path) is not None


def load_lpips_vgg(
    vgg_path: str | Path | None = None,
    heads_path: str | Path | None = None,
    device: torch.device | str | None = None,
    warn: bool = True,
) -> LPIPSVGG | None:
    """Build LPIPS-VGG from weight files, or return None (one-line warning, once per process) if none are found.

    Raises:
        BadInputError: a given or found file is unreadable or is not the expected layout.
    """
    global _warned
    weights = find_lpips_weights(vgg_path, heads_path)
    if weights is None:
        if warn and not _warned:
            _warned = True
            missing = VGG16_FILENAME if vgg_path is None and _find_vgg() is None else HEADS_FILENAME
            warnings.warn(
                f"LPIPS term disabled: {missing} not found (give its path or put it in {hub_checkpoint_dir()}); "
                "weights are never downloaded",
                RuntimeWarning,
                stacklevel=2,
            )
        return None
    net = LPIPSVGG().load_weight_files(weights.vgg, weights.heads)
    return net.to(device) if device is not None else net


def lpips_loss(
    net: LPIPSVGG,
    rendered: torch.Tensor,
    target: torch.Tensor,
    size: int | tuple[int, int] | None = 128,
) -> torch.Tensor:
    """Mean LPIPS over images, both first resized bilinearly (``align_corners=True``, as the authors do).

    Args:
        net: a loaded :class:`LPIPSVGG`.
        rendered: [..., 3, H, W] in [0, 1].
        target: same shape, in [0, 1].
        size: output size (int = square); 128 matches the reference at 256x256 input; None = no resize.

    Returns:
        Scalar, differentiable w.r.t. ``rendered``.
    """
    if rendered.shape != target.shape:
        raise ValueError(f"rendered {tuple(rendered.shape)} and target {tuple(target.shape)} differ in shape")
    x = rendered.reshape(-1, *rendered.shape[-3:]).float()
    y = target.reshape(-1, *target.shape[-3:]).to(x)
    if size is not None:
        hw = (size, size) if isinstance(size, int) else tuple(size)
        if tuple(x.shape[-2:]) != hw:
            x = F.interpolate(x, size=hw, mode="bilinear", align_corners=True)
            y = F.interpolate(y, size=hw, mode="bilinear", align_corners=True)
    return net(x, y, normalize=True).mean()
