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
            "id": self.id, "class_id": self.class_id, "class_name": self.class_name,
            "type": "thing" if self.is_thing else "stuff", "score": round(float(self.score), 6),
            "num_gaussians": self.num_gaussians, "centroid": self.centroid,
            "bbox_min": self.bbox_min, "bbox_max": self.bbox_max,
        }

    @classmethod
    def from_json(cls, d: dict) -> "InstanceInfo":
        return cls(int(d["id"]), int(d["class_id"]), str(d["class_name"]), d.get("type", "thing") == "thing",
                   float(d.get("score", 1.0)), int(d.get("num_gaussians", 0)), list(d.get("centroid", [0, 0, 0])),
                   list(d.get("bbox_min", [0, 0, 0])), list(d.get("bbox_max", [0, 0, 0])))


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
        d = {"text": self.text, "instance_id": self.instance_id, "score": round(float(self.score), 6),
             "method": self.method, "mask_files": self.mask_files}
        if self.instance_ids:  # written only for relational answers: older bundles and readers stay as they were
            d["instance_ids"] = [int(i) for i in self.instance_ids]
        if self.relation:
            d["relation"] = self.relation
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TextQuery":
        return cls(str(d["text"]), int(d["instance_id"]), float(d.get("score", 0.0)), str(d.get("method", "")),
                   list(d.get("mask_files", [])), [int(i) for i in d.get("instance_ids", [])],
                   str(d.get("relation", "")))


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
    finite = (torch.isfinite(g.means).all(1) & torch.isfinite(g.scales).all(1) & torch.isfinite(g.quats).all(1)
              & torch.isfinite(g.opacities) & torch.isfinite(g.sh).flatten(1).all(1) & (g.scales > 0).all(1))
    return finite & (g.opacities.double() >= MIN_OPACITY)


def summarize_instances(gaussians: Gaussians, class_table: ClassTable = SCANNET20,
                        scores: dict[int, float] | None = None) -> list[InstanceInfo]:
    """Instances from per-Gaussian labels: class (majority vote), Gaussian count, centroid, axis-aligned box.

    The box uses the 2nd-98th percentile of the means per axis, so a few stray Gaussians do not inflate it.
    """
    if gaussians.instance_label is None:
        return []
    ins = gaussians.instance_label.cpu().numpy()
    sem = (gaussians.semantic_label.cpu().numpy() if gaussians.semantic_label is not None
           else np.zeros_like(ins))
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
        out.append(InstanceInfo(
            int(iid), cid, name, thing, float((scores or {}).get(int(iid), 1.0)), int(sel.sum()),
            [round(float(x), 6) for x in pts.mean(0)], [round(float(x), 6) for x in lo],
            [round(float(x), 6) for x in hi],
        ))
    return out


def instance_colors(ids: np.ndarray) -> np.ndarray:
    """Stable, well-spread colour per instance id ([...] int -> [..., 3] uint8; 0 -> black)."""
    ids = np.asarray(ids, dtype=np.int64)
    h = (ids * 0.61803398875) % 1.0
    s = 0.55 + 0.4 * ((ids * 0.3819660113) % 1.0)
    v = np.full_like(h, 0.95)
    i = np.floor(h * 6).astype(np.int64) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    rgb = (np.stack([r, g, b], -1) * 255).astype(np.uint8)
    rgb[ids <= 0] = 0
    return rgb


def semantic_colors(semantic: np.ndarray, class_table: ClassTable = SCANNET20) -> np.ndarray:
    """[...] semantic ids -> [..., 3] uint8 palette colours (unknown ids -> black)."""
    pal = np.array(class_table.palette(), dtype=np.uint8)
    sem = np.asarray(semantic, dtype=np.int64)
    return pal[np.clip(sem, 0, len(pal) - 1)] * (sem[..., None] <= class_table.num_classes)


def overlay(rgb: np.ndarray, colors: np.ndarray, mask: np.ndarray | None = None, alpha: float = 0.5) -> np.ndarray:
    """Blend label colours over an image: [H,W,3] float rgb in [0, 1] (or uint8), [H,W,3] uint8 colours ->
    [H,W,3] uint8."""
    if rgb.dtype == np.uint8:  # photo-sized overlays: stay in 8 bits (a 12 MP float64 blend takes seconds)
        import cv2

        out8 = cv2.addWeighted(np.ascontiguousarray(rgb), 1 - alpha, np.ascontiguousarray(colors, np.uint8), alpha, 0)
        return out8 if mask is None else np.where(mask[..., None], out8, rgb)
    base = np.clip(rgb, 0, 1) * 255.0
    col = colors.astype(np.float64)
    out = (1 - alpha) * base + alpha * col
    if mask is not None:
        out = np.where(mask[..., None], out, base)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def with_legend(image: np.ndarray, entries: list[tuple[str, tuple[int, int, int]]], title: str = "") -> np.ndarray:
    """Append a legend panel on the right of an overlay: one colour swatch + label per entry.

    The image keeps its pixels at the top-left (columns 0..W-1 still line up with the photo); the canvas grows
    to the right, and downwards only if the legend is taller than the image.

    Args:
        image: [H, W, 3] uint8. entries: (label, RGB colour) pairs, drawn in order.
    Returns:
        [max(H, legend height), W + panel width, 3] uint8.
    """
    import cv2

    h, w = image.shape[:2]
    rows = ([title] if title else []) + [label for label, _ in entries]
    row_h = max(14, int(round(h / 24)))
    font, fscale, thick = cv2.FONT_HERSHEY_SIMPLEX, row_h / 32.0, max(1, row_h // 18)
    text_w = max([cv2.getTextSize(t, font, fscale, thick)[0][0] for t in rows] + [row_h])
    pad = max(3, row_h // 4)
    panel_w = pad * 3 + row_h + text_w
    canvas_h = max(h, pad * 2 + row_h * max(1, len(rows)))
    canvas = np.full((canvas_h, w + panel_w, 3), 255, np.uint8)
    canvas[:h, :w] = image
    y = pad
    if title:
        cv2.putText(canvas, title, (w + pad, y + int(row_h * 0.75)), font, fscale, (0, 0, 0), thick, cv2.LINE_AA)
        y += row_h
    for label, color in entries:
        sw = row_h - 2
        canvas[y + 1 : y + 1 + sw, w + pad : w + pad + sw] = np.asarray(color, np.uint8)
        cv2.putText(canvas, label, (w + 2 * pad + row_h, y + int(row_h * 0.75)), font, fscale, (0, 0, 0), thick,
                    cv2.LINE_AA)
        y += row_h
    return canvas


def semantic_legend(semantic: np.ndarray, class_table: ClassTable = SCANNET20) -> list[tuple[str, tuple]]:
    """Legend entries ("<id> <class>", colour) for the semantic ids present in a map (0 left out)."""
    pal = class_table.palette()
    out = []
    for cid in np.unique(np.asarray(semantic)):
        if 0 < cid <= class_table.num_classes:
            out.append((f"{int(cid)} {class_table.by_id(int(cid)).name}", tuple(int(c) for c in pal[int(cid)])))
    return out


def instance_legend(instance: np.ndarray, semantic: np.ndarray | None, instances: list[InstanceInfo],
                    class_table: ClassTable = SCANNET20) -> list[tuple[str, tuple]]:
    """Legend entries ("#<id> <class>", colour) for the instance ids present in a map (0 left out).

    The class is the scene's instance table entry, else the majority semantic id under the instance."""
    names = {i.id: i.class_name for i in instances}
    ins = np.asarray(instance)
    out = []
    for iid in np.unique(ins):
        if iid <= 0:
            continue
        name = names.get(int(iid))
        if name is None and semantic is not None:
            vals, counts = np.unique(np.asarray(semantic)[ins == iid], return_counts=True)
            cid = int(vals[np.argmax(counts)])
            name = class_table.by_id(cid).name if 0 < cid <= class_table.num_classes else "unlabeled"
        out.append((f"#{int(iid)} {name or 'unlabeled'}", tuple(int(c) for c in instance_colors(np.array(iid)))))
    return out
