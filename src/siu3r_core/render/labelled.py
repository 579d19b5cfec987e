"""One labelled render: colour, depth and labels of a scene in any cameras from a single rasterizer pass per view.

The labels travel as per-Gaussian feature channels (``LabelChannels``: the lifted Z of Algorithm 1, or a one-hot of
integer instance ids) blended with the same weights as the colour, so RGB, depth and segmentation always agree
and a view is projected, sorted and composited once. ``lifting`` builds the lifted-Z channels and their decoder,
``id_channels`` here those of integer labels; infer (context views, orbit), eval (novel views), edit (a bundle's
views before/after, refill holes) and meshing all render through here, and ``view_maps`` turns a render into the
scene's per-view maps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import BadInputError
from ..scene import Scene, ViewMaps
from ..types import Cameras, Gaussians
from .rasterize import render

# the feature image of one chunk of cameras stays under this many bytes (Z has Qk*(K+1) channels: ~400 at 256x256
# is 100 MB per view, so an orbit of 24 views is rendered a few views at a time)
MAX_FEATURE_BYTES = 256 * 2**20


@dataclass
class ViewSegmentation:
    """Decoded maps of a set of views: semantic [V,H,W] int32 (semantic id), instance [V,H,W] int32."""

    semantic: Tensor
    instance: Tensor


@dataclass
class LabelChannels:
    """Per-Gaussian label features and how their rendered image decodes.

    Attributes:
        features: [N, D] float, one row per Gaussian.
        decode: (features [C, H, W, D], alpha [C, H, W]) -> ``ViewSegmentation`` (``semantic`` and ``instance``,
            both [C, H, W] int32, 0 = unlabeled).
    """

    features: Tensor
    decode: Callable[[Tensor, Tensor], ViewSegmentation]


@dataclass
class LabelledViews:
    """C rendered views.

    Attributes:
        rgb: [C, H, W, 3] float in [0, 1]-ish (None when rendered with ``rgb=False``).
        depth: [C, H, W] expected camera depth (0 where nothing is seen).
        alpha: [C, H, W] accumulated opacity.
        semantic, instance: [C, H, W] int32, or None without label channels.
        extra: [C, H, W, E] the ``extra`` channels as blended (not normalised), or None.
    """

    rgb: Tensor | None
    depth: Tensor
    alpha: Tensor
    semantic: Tensor | None = None
    instance: Tensor | None = None
    extra: Tensor | None = None


def render_labelled(
    gaussians: Gaussians,
    cameras: Cameras,
    labels: LabelChannels | None = None,
    *,
    extra: Tensor | None = None,
    rgb: bool = True,
    backend: str = "auto",
    max_feature_bytes: int = MAX_FEATURE_BYTES,
) -> LabelledViews:
    """Render ``gaussians`` into ``cameras`` (one image size), with labels decoded from ``labels`` when given
    and ``extra`` [N, E] per-Gaussian channels (e.g. a text query's lifted mask) blended alongside.

    One rasterizer pass per camera produces everything; cameras are processed in chunks whose feature image stays
    under ``max_feature_bytes``. No gradients (an inference render). Outputs are on the CPU.
    """
    n_cams = len(cameras)
    if n_cams == 0:
        raise BadInputError(None, "cameras: no camera to render")
    h, w = int(cameras.heights[0]), int(cameras.widths[0])
    tables = [t.detach().float() for t in (None if labels is None else labels.features, extra) if t is not None]
    feats = None if not tables else (tables[0] if len(tables) == 1 else torch.cat(tables, 1))
    feats = None if feats is None else feats.to(gaussians.device)
    n_label = 0 if labels is None else labels.features.shape[1]
    per_cam = h * w * (0 if feats is None else feats.shape[1]) * 4
    step = n_cams if per_cam == 0 else max(1, min(n_cams, max_feature_bytes // per_cam))
    g = gaussians.detach()
    cams = cameras.to(gaussians.device)
    parts: dict[str, list[Tensor]] = {k: [] for k in ("rgb", "depth", "alpha", "semantic", "instance", "extra")}
    with torch.no_grad():
        for s in range(0, n_cams, step):
            out = render(g, cams[s : s + step], features=feats, render_rgb=rgb, backend=backend)
            if rgb:
                parts["rgb"].append(out.rgb.cpu().contiguous())  # the torch path's rgb is a view of a wide buffer
            parts["depth"].append(out.depth.cpu())
            alpha = out.alpha.cpu()
            parts["alpha"].append(alpha)
            image = None if feats is None else out.features.float().cpu()
            if labels is not None:
                seg = labels.decode(image[..., :n_label], alpha)
                parts["semantic"].append(seg.semantic)
                parts["instance"].append(seg.instance)
            if extra is not None:
                parts["extra"].append(image[..., n_label:].clone())  # not a view of the wide label image
            del out, image

    def cat(key: str) -> Tensor | None:
        items = parts[key]
        if not items:
            return None
        return items[0] if len(items) == 1 else torch.cat(items)

    return LabelledViews(cat("rgb"), cat("depth"), cat("alpha"), cat("semantic"), cat("instance"), cat("extra"))


def decode_unlabelled(feats: Tensor, alpha: Tensor) -> ViewSegmentation:
    """The decoder of channels that label nothing: every pixel of alpha [C, H, W] unlabeled."""
    z = torch.zeros(alpha.shape, dtype=torch.int32)
    return ViewSegmentation(z, z.clone())


def id_channels(semantic: Tensor, instance: Tensor, min_alpha: float = 0.5) -> LabelChannels:
    """Integer per-Gaussian labels as render channels: one-hot per instance id, the largest blended weight wins
    a pixel, pixels with alpha below ``min_alpha`` stay unlabeled, an instance keeps its Gaussians' modal class.

    Args:
        semantic, instance: [N] int (0 = unlabeled).
    """
    ids = torch.unique(instance)
    ids = ids[ids > 0]
    if len(ids) == 0:
        return LabelChannels(torch.zeros(instance.shape[0], 1), decode_unlabelled)
    onehot = (instance[:, None] == ids[None]).float()
    lut = torch.zeros(int(ids.max()) + 1, dtype=torch.int32)
    for i in ids.tolist():
        lut[i] = int(torch.mode(semantic[instance == i]).values)

    def decode(feats: Tensor, alpha: Tensor) -> ViewSegmentation:
        arg = feats.argmax(-1)
        covered = alpha >= min_alpha  # background stays unlabeled
        inst = torch.where(covered, ids[arg].to(torch.int32), torch.zeros_like(arg, dtype=torch.int32))
        return ViewSegmentation(lut[inst.long()], inst)

    return LabelChannels(onehot, decode)


def render_labels(
    semantic: Tensor, instance: Tensor, gaussians: Gaussians, cameras: Cameras, min_alpha: float = 0.5
) -> ViewSegmentation:
    """Labels alone of per-Gaussian integer labels rendered into views (see :func:`id_channels`)."""
    views = render_labelled(gaussians, cameras, id_channels(semantic, instance, min_alpha), rgb=False)
    return ViewSegmentation(views.semantic, views.instance)


def view_maps(
    views: LabelledViews, names: Sequence[str], labels: bool = True, seen: Sequence[np.ndarray] | None = None
) -> list[ViewMaps]:
    """One ``ViewMaps`` per rendered camera: colour, depth and (``labels`` and rendered) labels as numpy arrays.

    Args:
        views: a render of C cameras; names: C file stems.
        seen: optional C [H, W] bool: depth is 0 (unknown) where False (letterbox bands).
    """
    out = []
    for i, name in enumerate(names):
        depth = views.depth[i].numpy()
        if seen is not None:
            depth = np.where(seen[i], depth, 0.0).astype(np.float32)
        sem = None if not labels or views.semantic is None else views.semantic[i].numpy()
        ins = None if not labels or views.instance is None else views.instance[i].numpy()
        out.append(ViewMaps(name, views.rgb[i].numpy(), depth, sem, ins))
    return out


def render_scene_views(scene: Scene) -> list[ViewMaps]:
    """The labelled render of a scene (a bundle's) in its own cameras: colour, depth and, when its Gaussians are
    labelled, labels of every view (one rasterizer pass per view), named as its views."""
    g, cams = scene.gaussians, scene.cameras
    labelled = g.instance_label is not None and g.semantic_label is not None and len(g)
    return view_maps(
        render_labelled(g, cams, id_channels(g.semantic_label, g.instance_label) if labelled else None),
        scene.view_names,
    )
