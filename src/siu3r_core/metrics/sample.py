"""In-memory predictions and ground truth of one evaluation sample (one pair of context views).

The eval loop (ours) or the prediction-directory reader (the authors' on-disk layout) fills these;
the scorer (``metrics.accumulate.Scorer``) consumes them. Every map is a CPU tensor.

Conventions:
- semantic ids are 1..K (``siu3r_core.classes``), 0 = void / unlabeled;
- instance ids are *global across the views of a set* (the same object has the same id in every
  view), 0 = none. PQ and mAP score a set of views as one canvas, so an object that carries two ids in
  two views is two segments (penalised); mIoU looks at semantic ids only (not penalised);
- rgb is float in [0, 1], depth in metres (prediction: model units, the LSQ fit absorbs the scale);
  a ground-truth depth of 0 means "no measurement".
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import torch


@dataclass
class ScoredSegment:
    """Score and class of one predicted instance, as the scorer needs it (one ``pred.json`` entry per id).

    Attributes:
        id: instance id as it appears in ``ViewSet.instance``.
        label: semantic id 1..K (not the model's 0-based index).
        score: confidence in [0, 1], used to rank detections for mAP.
    """

    id: int
    label: int
    score: float


@dataclass
class ViewSet:
    """V views of one sample (context views, or target views).

    Attributes:
        view_ids: frame ids, length V (order = order of the stacked maps).
        rgb: [V, H, W, 3] float32 in [0, 1], or None.
        depth: [V, H, W] float32 metres (0 = invalid in ground truth), or None.
        semantic: [V, H, W] int64 semantic ids 0..K, or None.
        instance: [V, H, W] int64 global instance ids (0 = none), or None.
        segments: predictions only: per-instance class and score for mAP. None means "no table": mAP
            then takes the class of each instance's first pixel and score 1.0 (as the authors' evaluator
            does without ``pred.json``).
        png_encoded: True when rgb/depth were read back from the authors' PNG encodings (uint8 RGB,
            16-bit millimetre depth); the ``official`` protocol then does not encode them a second time.
    """

    view_ids: list[int]
    rgb: torch.Tensor | None = None
    depth: torch.Tensor | None = None
    semantic: torch.Tensor | None = None
    instance: torch.Tensor | None = None
    segments: list[ScoredSegment] | None = None
    png_encoded: bool = False

    def __post_init__(self) -> None:
        self.view_ids = [int(v) for v in self.view_ids]
        v = len(self.view_ids)
        for name in ("rgb", "depth", "semantic", "instance"):
            t = getattr(self, name)
            if t is None:
                continue
            t = torch.as_tensor(t)
            if name in ("semantic", "instance"):
                t = t.to(torch.int64)
            elif not torch.is_floating_point(t):
                t = t.to(torch.float32)
            want = 4 if name == "rgb" else 3
            if t.dim() != want or t.shape[0] != v or (name == "rgb" and t.shape[-1] != 3):
                shape = "[V, H, W, 3]" if name == "rgb" else "[V, H, W]"
                raise ValueError(f"{name} must be {shape} with V={v}, got {tuple(t.shape)}")
            setattr(self, name, t)

    @property
    def num_views(self) -> int:
        return len(self.view_ids)

    def image_size(self) -> tuple[int, int] | None:
        """(H, W) of the first map present, or None."""
        for t in (self.rgb, self.depth, self.semantic, self.instance):
            if t is not None:
                return int(t.shape[1]), int(t.shape[2])
        return None

    def select(self, keep: Sequence[int]) -> "ViewSet":
        """The sub-set of views at positions ``keep`` (segments table kept whole)."""
        idx = torch.as_tensor(list(keep), dtype=torch.long)

        def pick(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.index_select(0, idx)

        return ViewSet(
            [self.view_ids[i] for i in keep],
            pick(self.rgb),
            pick(self.depth),
            pick(self.semantic),
            pick(self.instance),
            self.segments,
            self.png_encoded,
        )


@dataclass
class ReferralMasks:
    """One text query's predicted and ground-truth masks (for text-referred mIoU_t).

    Attributes:
        text: the sentence (for reports only).
        context_pred / context_gt: [Vc, H, W] bool masks of the referred object on the context views.
        target_pred / target_gt: [Vt, H, W] bool masks on the target views, or None.
        target_view_ids: frame ids of the target masks (the corrected protocol drops context frames).
    """

    text: str
    context_pred: torch.Tensor
    context_gt: torch.Tensor
    target_pred: torch.Tensor | None = None
    target_gt: torch.Tensor | None = None
    target_view_ids: list[int] | None = None


@dataclass
class Sample:
    """Everything one evaluation sample holds, for the prediction side or the ground-truth side.

    Attributes:
        scene: scan name, e.g. ``scene0000_00``.
        context_ids: frame ids of the context views (usually 2).
        context: segmentation (and optionally rgb/depth) at the context views.
        target: rgb / depth / segmentation at the target views. In the authors' protocol the target
            views include the context views; the corrected protocol scores only the others.
        text: text referrals (prediction and GT masks together; put them on the prediction sample).
    """

    scene: str
    context_ids: list[int]
    context: ViewSet
    target: ViewSet
    text: list[ReferralMasks] = field(default_factory=list)

    @property
    def key(self) -> str:
        """The authors' sample directory name: ``<scan>_context<id1>_<id2>``."""
        return sample_key(self.scene, self.context_ids)


def sample_key(scene: str, context_ids: Sequence[int]) -> str:
    """``<scan>_context<id1>_<id2>`` (the name of a sample directory in the authors' layout)."""
    return f"{scene}_context{'_'.join(str(int(i)) for i in context_ids)}"
