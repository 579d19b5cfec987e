"""Pictures of labels: stable colours per instance and per class, colour overlays on photos, legend panels (cv2).

What the bundle writer, ``infer``'s overlays, eval's figures, the viewer and exports colour labels with; the data
they draw lives in ``scene``.
"""

from __future__ import annotations

import numpy as np

from .classes import SCANNET20, ClassTable
from .scene import InstanceInfo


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
        cv2.putText(
            canvas, label, (w + 2 * pad + row_h, y + int(row_h * 0.75)), font, fscale, (0, 0, 0), thick, cv2.LINE_AA
        )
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


def instance_legend(
    instance: np.ndarray,
    semantic: np.ndarray | None,
    instances: list[InstanceInfo],
    class_table: ClassTable = SCANNET20,
) -> list[tuple[str, tuple]]:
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
