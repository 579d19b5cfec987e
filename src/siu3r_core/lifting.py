"""The paper's Algorithm 1: pixel-aligned 2D-to-3D lifting with Multi-View Mask Aggregation (paper "R->U").

Given the unified queries of one sample (one class distribution per query, one mask per query and view):

1. keep queries whose max class probability exceeds ``tau_c`` and is not the no-object class;
2. Z = class probability x mask probability, per kept query, class, view and pixel ([V, Qk, K+1, H, W]);
3. put each pixel's Z vector on the Gaussian predicted at that pixel (the Gaussians are pixel-aligned) and
   rasterize Z into any set of views: the context views (aggregation across views) or novel views;
4. decode each rendered pixel: per class the best query; the class with the largest value wins; pixels whose
   best value is below ``tau`` (0.3) or whose winner is no-object are unlabeled; stuff classes form one segment
   per class, things one segment per query;
5. each Gaussian takes the decoded labels of its own source pixel in its own view.

The 2D-only decoding (no aggregation, the paper's "w/o R->U" ablation and what the authors' ``inference.py``
writes) is the official panoptic post-processing of ``siu3r_core.postprocess``.

Instance ids are compact and the same in every view: stuff classes that occur among the kept queries first (in
class order), then the kept thing queries in decreasing score.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from .classes import SCANNET20, ClassTable
from .infer_options import LiftingConfig
from .postprocess import panoptic_postprocess
from .render.labelled import (  # noqa: F401 - ViewSegmentation re-exported (its old home)
    LabelChannels,
    LabelledViews,
    ViewSegmentation,
    decode_unlabelled,
    id_channels,
    render_labelled,
)
from .types import Cameras, Gaussians


@dataclass
class SegmentInfo:
    id: int
    class_id: int  # semantic id (1-based)
    is_thing: bool
    score: float
    queries: list[int]  # producing query indices (several for a fused stuff class)


@dataclass
class LiftResult:
    method: str  # "aggregation" | "2d"
    kept_queries: torch.Tensor  # [Qk] long
    query_scores: torch.Tensor  # [Qk]
    query_classes: torch.Tensor  # [Qk] model class index
    segments: list[SegmentInfo]
    context: ViewSegmentation
    gaussian_semantic: torch.Tensor  # [N] int32
    gaussian_instance: torch.Tensor  # [N] int32
    gaussian_z: torch.Tensor | None  # [N, Qk*(K+1)] the lifted Z, renderable into novel views
    query_to_instance: dict[int, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # colour and depth of the context views from the aggregation's own render pass (None in 2D-only mode)
    context_render: LabelledViews | None = None


def kept_queries(class_logits: torch.Tensor, threshold: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Queries whose max softmax probability (no-object included) is a real class above ``threshold``.

    Args:
        class_logits: [Q, K+1].
    Returns:
        (indices [Qk] in decreasing score, scores [Qk], classes [Qk]).
    """
    probs = class_logits.softmax(-1)
    scores, labels = probs.max(-1)
    no_object = class_logits.shape[-1] - 1
    keep = (labels != no_object) & (scores > threshold)
    idx = torch.nonzero(keep).flatten()
    order = torch.argsort(scores[idx], descending=True, stable=True)
    idx = idx[order]
    return idx, scores[idx], labels[idx]


def query_class_maps(
    class_logits: torch.Tensor, mask_logits: torch.Tensor, queries: torch.Tensor, size: tuple[int, int]
) -> torch.Tensor:
    """Z for the given queries: class probability x mask probability.

    Args:
        class_logits: [Q, K+1]; mask_logits: [Q, V, h, w]; queries: [Qk]; size: output (H, W).
    Returns:
        [V, Qk, K+1, H, W].
    """
    probs = class_logits.softmax(-1)[queries]  # [Qk, K+1]
    masks = mask_logits[queries]  # [Qk, V, h, w]
    if masks.shape[-2:] != tuple(size):
        masks = F.interpolate(masks, size=size, mode="bilinear", align_corners=False)
    m = masks.sigmoid().transpose(0, 1)  # [V, Qk, H, W]
    return probs[None, :, :, None, None] * m[:, :, None]


def instance_ids(query_classes: torch.Tensor, class_table: ClassTable) -> tuple[dict[int, int], dict[int, int]]:
    """Compact ids: stuff classes first (class order), then thing queries in the given order.

    Returns (kept-query position -> instance id for things, stuff semantic id -> instance id).
    """
    stuff = sorted({int(c) + 1 for c in query_classes.tolist() if not class_table.by_id(int(c) + 1).is_thing})
    stuff_ids = {sid: i + 1 for i, sid in enumerate(stuff)}
    next_id = len(stuff_ids) + 1
    thing_ids = {}
    for pos, c in enumerate(query_classes.tolist()):
        if class_table.by_id(int(c) + 1).is_thing:
            thing_ids[pos] = next_id
            next_id += 1
    return thing_ids, stuff_ids


def decode_rendered(
    z: torch.Tensor,
    num_classes: int,
    thing_ids: dict[int, int],
    stuff_ids: dict[int, int],
    class_table: ClassTable,
    pixel_threshold: float,
) -> ViewSegmentation:
    """Decode rendered Z maps.

    Args:
        z: [V, H, W, Qk, K+1] rendered (alpha-blended, not normalised) Z.
    """
    v, h, w, qk, c = z.shape
    if qk == 0:
        zeros = torch.zeros(v, h, w, dtype=torch.int32)
        return ViewSegmentation(zeros, zeros.clone())
    best, arg = z.max(dim=3)  # [V, H, W, K+1] best query per class
    val, cls = best.max(dim=-1)  # winning class (no-object = index K)
    query = torch.gather(arg, -1, cls[..., None])[..., 0]
    labelled = (cls != num_classes) & (val >= pixel_threshold)
    semantic = torch.where(labelled, cls + 1, torch.zeros_like(cls)).to(torch.int32)
    thing_lut = torch.zeros(qk, dtype=torch.int32)
    for pos, iid in thing_ids.items():
        thing_lut[pos] = iid
    stuff_lut = torch.zeros(num_classes + 2, dtype=torch.int32)
    is_thing = torch.zeros(num_classes + 2, dtype=torch.bool)
    for info in class_table.classes:
        is_thing[info.id] = info.is_thing
        if info.id in stuff_ids:
            stuff_lut[info.id] = stuff_ids[info.id]
    sem_l = semantic.long()
    instance = torch.where(is_thing[sem_l], thing_lut[query], stuff_lut[sem_l])
    instance = torch.where(labelled, instance, torch.zeros_like(instance)).to(torch.int32)
    # a stuff class that no kept query predicted has no segment: leave it unlabeled
    semantic = torch.where((instance == 0) & labelled, torch.zeros_like(semantic), semantic)
    return ViewSegmentation(semantic, instance)


def _gaussians_from_views(seg: ViewSegmentation) -> tuple[torch.Tensor, torch.Tensor]:
    """Each pixel-aligned Gaussian (index v*H*W + y*W + x) takes the labels of its source pixel."""
    return seg.semantic.reshape(-1).clone(), seg.instance.reshape(-1).clone()


def lift(
    class_logits: torch.Tensor,
    mask_logits: torch.Tensor,
    gaussians: Gaussians,
    cameras: Cameras,
    class_table: ClassTable = SCANNET20,
    config: LiftingConfig | None = None,
    extra: torch.Tensor | None = None,
) -> LiftResult:
    """Algorithm 1 for one sample.

    Args:
        class_logits: [Q, K+1]; mask_logits: [Q, V, h, w].
        gaussians: the sample's pixel-aligned Gaussians, N = V*H*W, view-major then row-major pixels.
        cameras: the V context cameras (poses in the Gaussians' frame).
        extra: optional [N, E] per-Gaussian channels aggregated in the same pass (``query_mask`` of each text);
            rendered into ``context_render.extra`` (aggregation mode only).
    """
    config = config or LiftingConfig()
    v = mask_logits.shape[1]
    h, w = int(cameras.heights[0]), int(cameras.widths[0])
    if len(gaussians) != v * h * w:
        raise ValueError(f"{len(gaussians)} Gaussians are not pixel-aligned with {v} views of {w}x{h}")
    num_classes = class_logits.shape[-1] - 1
    class_logits, mask_logits = class_logits.detach().float().cpu(), mask_logits.detach().float().cpu()
    idx, scores, classes = kept_queries(class_logits, config.class_threshold)
    if not config.aggregation:
        return _lift_2d(class_logits, mask_logits, (h, w), idx, scores, classes, class_table, config)

    thing_ids, stuff_ids = instance_ids(classes, class_table)
    z = query_class_maps(class_logits, mask_logits, idx, (h, w))  # [V, Qk, K+1, H, W]
    qk = len(idx)
    gz = z.permute(0, 3, 4, 1, 2).reshape(v * h * w, qk * (num_classes + 1))
    del z  # one copy of Z at a time (the render may join it with the extra channels)
    notes = []
    if qk == 0:
        notes.append(f"no query passed the class threshold {config.class_threshold}: nothing is labelled")
    # one pass renders Z (the aggregation) together with the colour and depth of the context views
    views = render_labelled(
        gaussians,
        cameras,
        aggregated_channels(gz, num_classes, thing_ids, stuff_ids, class_table, config.pixel_threshold),
        extra=extra,
    )
    seg = ViewSegmentation(views.semantic, views.instance)
    sem_g, ins_g = _gaussians_from_views(seg)
    segments = _segments(seg, idx, scores, classes, thing_ids, stuff_ids, class_table)
    q2i = {int(idx[p]): i for p, i in thing_ids.items()}
    for pos, c in enumerate(classes.tolist()):
        if (c + 1) in stuff_ids:
            q2i[int(idx[pos])] = stuff_ids[c + 1]
    return LiftResult(
        "aggregation", idx, scores, classes, segments, seg, sem_g, ins_g, gz, q2i, notes, context_render=views
    )


def aggregated_channels(
    gz: torch.Tensor,
    num_classes: int,
    thing_ids: dict[int, int],
    stuff_ids: dict[int, int],
    class_table: ClassTable,
    pixel_threshold: float,
) -> LabelChannels:
    """Per-Gaussian Z [N, Qk*(K+1)] as render channels, decoded by :func:`decode_rendered` (context or novel
    views). Without kept queries (Qk = 0) one zero channel stands in and every pixel decodes unlabeled."""
    k1 = num_classes + 1
    qk = gz.shape[1] // k1
    if qk == 0:
        return LabelChannels(gz.new_zeros(gz.shape[0], 1), decode_unlabelled)

    def decode(feats: torch.Tensor, alpha: torch.Tensor) -> ViewSegmentation:
        c, h, w, _ = feats.shape
        return decode_rendered(
            feats.reshape(c, h, w, qk, k1), num_classes, thing_ids, stuff_ids, class_table, pixel_threshold
        )

    return LabelChannels(gz, decode)


def scene_channels(
    result: LiftResult, class_table: ClassTable = SCANNET20, config: LiftingConfig | None = None
) -> LabelChannels:
    """The channels that label any view of a lifted scene: the lifted Z (aggregation mode), or the per-Gaussian
    labels as one-hot features (2D-only mode)."""
    config = config or LiftingConfig()
    num_classes = class_table.num_classes
    if result.gaussian_z is not None and len(result.kept_queries):
        thing_ids, stuff_ids = instance_ids(result.query_classes, class_table)
        # a thing query that won no pixel of the lifted views is not an instance of the scene: it must not
        # surface in other views either (its id would be in no table), so its Z columns are left out
        present = {s.id for s in result.segments}
        k1 = num_classes + 1
        qk = result.gaussian_z.shape[1] // k1
        keep = [pos for pos in range(qk) if pos not in thing_ids or thing_ids[pos] in present]
        gz = result.gaussian_z
        if len(keep) < qk:
            gz = gz.reshape(gz.shape[0], qk, k1)[:, keep].reshape(gz.shape[0], len(keep) * k1)
            thing_ids = {new: thing_ids[old] for new, old in enumerate(keep) if old in thing_ids}
        return aggregated_channels(gz, num_classes, thing_ids, stuff_ids, class_table, config.pixel_threshold)
    return id_channels(result.gaussian_semantic, result.gaussian_instance)


def _segments(seg: ViewSegmentation, idx, scores, classes, thing_ids, stuff_ids, class_table) -> list[SegmentInfo]:
    present = set(torch.unique(seg.instance).tolist()) - {0}
    out = []
    for sid, iid in stuff_ids.items():
        qs = [pos for pos, c in enumerate(classes.tolist()) if c + 1 == sid]
        if iid in present:
            out.append(SegmentInfo(iid, sid, False, float(max(scores[p] for p in qs)), [int(idx[p]) for p in qs]))
    for pos, iid in thing_ids.items():
        if iid not in present:
            continue
        sem = seg.semantic[seg.instance == iid]
        cls_id = int(torch.mode(sem).values) if sem.numel() else int(classes[pos]) + 1
        out.append(SegmentInfo(iid, cls_id, True, float(scores[pos]), [int(idx[pos])]))
    return sorted(out, key=lambda s: s.id)


def _lift_2d(class_logits, mask_logits, size, idx, scores, classes, class_table, config) -> LiftResult:
    """The 2D-only decoding: the official panoptic post-processing on all views jointly."""
    stuff = [c.id - 1 for c in class_table.classes if not c.is_thing]
    res = panoptic_postprocess(
        class_logits[None],
        mask_logits[None],
        threshold=config.class_threshold,
        mask_threshold=config.mask_threshold,
        overlap_threshold=config.overlap_threshold,
        label_ids_to_fuse=stuff,
        target_size=size,
    )[0]
    segmap = res.segmentation.clamp_min(0)
    semantic = torch.zeros_like(segmap)
    segments: dict[int, SegmentInfo] = {}
    q2i = {}
    for s in res.segments:
        semantic[segmap == s.id] = s.label_id + 1
        q2i[s.query] = s.id
        if s.id in segments:
            segments[s.id].queries.append(s.query)
            segments[s.id].score = max(segments[s.id].score, s.score)
        else:
            segments[s.id] = SegmentInfo(
                s.id, s.label_id + 1, class_table.by_id(s.label_id + 1).is_thing, float(s.score), [s.query]
            )
    seg = ViewSegmentation(semantic.to(torch.int32), segmap.to(torch.int32))
    sem_g, ins_g = _gaussians_from_views(seg)
    notes = [] if res.segments else ["no segment passed the 2D post-processing thresholds"]
    return LiftResult(
        "2d", idx, scores, classes, sorted(segments.values(), key=lambda s: s.id), seg, sem_g, ins_g, None, q2i, notes
    )
