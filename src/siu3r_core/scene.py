"""An understood scene: labelled Gaussians, cameras, instances, text matches, per-view maps, provenance.

This is what ``infer`` produces, what a scene bundle stores (``io.bundle``) and what ``export`` / ``edit`` /
``eval`` read. Format documentation: docs/FORMAT.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .classes import SCANNET20, ClassTable
from .framing import ImageFrame
from .provenance import Provenance
from .types import Cameras, Gaussians


@dataclass
class InstanceInfo:
    """One segment of the scene (a thing instance or a fused stuff class).

    ``id`` is the value of ``instance_label`` on its Gaussians and in the instance maps (global across views).
    """

    id: int
    class_id: int  # semantic id, 1-based
    class_name: str
    is_thing: bool
    score: float
    num_gaussians: int
    centroid: list[float]
    bbox_min: list[float]
    bbox_max: list[float]

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "class_id": self.class_id,
            "class_name": self.class_name,
            "type": "thing" if self.is_thing else "stuff",
            "score": round(float(self.score), 6),
            "num_gaussians": self.num_gaussians,
            "centroid": self.centroid,
            "bbox_min": self.bbox_min,
            "bbox_max": self.bbox_max,
        }

    @classmethod
    def from_json(cls, d: dict) -> "InstanceInfo":
        return cls(
            int(d["id"]),
            int(d["class_id"]),
            str(d["class_name"]),
            d.get("type", "thing") == "thing",
            float(d.get("score", 1.0)),
            int(d.get("num_gaussians", 0)),
            list(d.get("centroid", [0, 0, 0])),
            list(d.get("bbox_min", [0, 0, 0])),
            list(d.get("bbox_max", [0, 0, 0])),
        )


@dataclass
class TextQuery:
    """A referring sentence and the instance it selected."""

    text: str
    instance_id: int  # 0 = nothing selected
    score: float
    method: str  # "text_module" | "class_name_fallback" | "relations" | "text_module+relations"
    mask_files: list[str] = field(default_factory=list)
    instance_ids: list[int] = field(default_factory=list)  # a relational answer's every instance ("both chairs")
    relation: str = ""  # the 3D relation that decided ("next to cabinet #6 (0.28 m)")

    @property
    def ids(self) -> list[int]:
        """Every instance the sentence selected (empty = no match)."""
        return list(self.instance_ids) or ([self.instance_id] if self.instance_id > 0 else [])

    def to_json(self) -> dict:
        d = {
            "text": self.text,
            "instance_id": self.instance_id,
            "score": round(float(self.score), 6),
            "method": self.method,
            "mask_files": self.mask_files,
        }
        if self.instance_ids:  # written only for relational answers: older bundles and readers stay as they were
            d["instance_ids"] = [int(i) for i in self.instance_ids]
        if self.relation:
            d["relation"] = self.relation
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TextQuery":
        return cls(
            str(d["text"]),
            int(d["instance_id"]),
            float(d.get("score", 0.0)),
            str(d.get("method", "")),
            list(d.get("mask_files", [])),
            [int(i) for i in d.get("instance_ids", [])],
            str(d.get("relation", "")),
        )


@dataclass
class ViewMaps:
    """Per-view 2D outputs of one camera (context or novel view).

    Attributes:
        name: file stem, e.g. "view0".
        rgb: [H, W, 3] float32 in [0, 1].
        depth: [H, W] float32 metres (0 = no surface).
        semantic: [H, W] int32 semantic id (0 = unlabeled).
        instance: [H, W] int32 global instance id (0 = none).
        text_masks: text -> [H, W] bool.
        photo: optional [H0, W0, 3] uint8, the user's original image (the base of original-frame overlays).
    """

    name: str
    rgb: np.ndarray
    depth: np.ndarray | None = None
    semantic: np.ndarray | None = None
    instance: np.ndarray | None = None
    text_masks: dict[str, np.ndarray] = field(default_factory=dict)
    photo: np.ndarray | None = None


@dataclass
class Scene:
    """An understood scene.

    ``frames`` (one per camera, optional) say where each model view sits in the user's original image;
    ``output_frame`` = "original" makes the bundle writer put the per-view maps of those views (and of their
    ``<name>_render`` twins) back into that frame, "model" keeps the model's resolution.
    """

    gaussians: Gaussians
    cameras: Cameras
    class_table: ClassTable = SCANNET20
    instances: list[InstanceInfo] = field(default_factory=list)
    text_queries: list[TextQuery] = field(default_factory=list)
    views: list[ViewMaps] = field(default_factory=list)
    view_names: list[str] = field(default_factory=list)
    provenance: Provenance = field(default_factory=Provenance)  # a dict (scene.json's object) is converted
    edit_history: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    frames: list[ImageFrame] = field(default_factory=list)
    output_frame: str = "model"
    # [N] bool: the Gaussians written to scene.ply (None = those :func:`renderable_mask` keeps). ``infer`` sets it
    # once, because its Gaussians stay pixel-aligned in memory (evaluation and orbits index them per pixel).
    keep: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.provenance, Provenance):
            self.provenance = Provenance.from_json(self.provenance)

    @property
    def keep_mask(self) -> torch.Tensor:
        return self.keep if self.keep is not None else renderable_mask(self.gaussians)

    @property
    def num_gaussians(self) -> int:
        """The Gaussian count users see (``info``, scene.json, ``--json``'s "gaussians"): those kept in scene.ply,
        after dropping NaN/Inf and invisible ones. ``len(scene.gaussians)`` may be larger: see ``num_predicted``."""
        return int(self.keep_mask.sum())

    @property
    def num_predicted(self) -> int:
        """Every Gaussian in memory, ``len(self.gaussians)``: after ``infer`` one per pixel of every view, kept or
        not (reported as "gaussians_predicted"); for a scene read from a bundle it equals ``num_gaussians``."""
        return len(self.gaussians)

    @property
    def kept_gaussians(self) -> Gaussians:
        """The Gaussians of scene.ply."""
        keep = self.keep_mask
        return self.gaussians if bool(keep.all()) else self.gaussians.filter(keep)

    def instance(self, instance_id: int) -> InstanceInfo | None:
        for inst in self.instances:
            if inst.id == instance_id:
                return inst
        return None


def renderable_mask(gaussians: Gaussians) -> torch.Tensor:
    """[N] bool: Gaussians a PLY writer keeps (finite parameters, positive scales, opacity >= 1/255)."""
    from .io.ply import MIN_OPACITY

    g = gaussians.detach().to("cpu")
    finite = (
        torch.isfinite(g.means).all(1)
        & torch.isfinite(g.scales).all(1)
        & torch.isfinite(g.quats).all(1)
        & torch.isfinite(g.opacities)
        & torch.isfinite(g.sh).flatten(1).all(1)
        & (g.scales > 0).all(1)
    )
    return finite & (g.opacities.double() >= MIN_OPACITY)


def summarize_instances(
    gaussians: Gaussians, class_table: ClassTable = SCANNET20, scores: dict[int, float] | None = None
) -> list[InstanceInfo]:
    """Instances from per-Gaussian labels: class (majority vote), Gaussian count, centroid, axis-aligned box.

    The box uses the 2nd-98th percentile of the means per axis, so a few stray Gaussians do not inflate it.
    """
    if gaussians.instance_label is None:
        return []
    ins = gaussians.instance_label.cpu().numpy()
    sem = gaussians.semantic_label.cpu().numpy() if gaussians.semantic_label is not None else np.zeros_like(ins)
    means = gaussians.means.detach().cpu().numpy().astype(np.float64)
    out = []
    for iid in np.unique(ins):
        if iid <= 0:
            continue
        sel = ins == iid
        classes, counts = np.unique(sem[sel], return_counts=True)
        cid = int(classes[np.argmax(counts)])
        if cid <= 0 or cid > class_table.num_classes:
            name, thing = "unlabeled", True
        else:
            info = class_table.by_id(cid)
            name, thing = info.name, info.is_thing
        pts = means[sel]
        lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
        out.append(
            InstanceInfo(
                int(iid),
                cid,
                name,
                thing,
                float((scores or {}).get(int(iid), 1.0)),
                int(sel.sum()),
                [round(float(x), 6) for x in pts.mean(0)],
                [round(float(x), 6) for x in lo],
                [round(float(x), 6) for x in hi],
            )
        )
    return out
