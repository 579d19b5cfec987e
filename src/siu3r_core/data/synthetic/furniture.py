"""Furniture builders: one function per kind, each returning parts in the object's local frame.

Local frame: origin on the floor under the footprint centre, x along the object's width, +y towards its back
(the wall, for wall objects), z up. Proportions follow common furniture sizes (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .primitives import Part
from .textures import COLORS, jitter


@dataclass
class Built:
    """Output of a builder: parts (local frame), footprint half extents (x, y), height and the colour name."""

    parts: list[Part]
    half_w: float
    half_d: float
    height: float
    color_name: str | None


def _box(x, y, z, hx, hy, hz, color, pattern="plain", seed=0, labelled=True) -> Part:
    return Part(
        "box",
        np.array([x, y, z], float),
        np.array([hx, hy, hz], float),
        0.0,
        np.asarray(color, float),
        pattern,
        seed,
        labelled,
    )


def _cyl(x, y, z, r, hz, color, pattern="plain", seed=0, labelled=True) -> Part:
    return Part(
        "cyl",
        np.array([x, y, z], float),
        np.array([r, r, hz], float),
        0.0,
        np.asarray(color, float),
        pattern,
        seed,
        labelled,
    )


def pick_color(rng: np.random.Generator, names: list[str]) -> tuple[str, np.ndarray]:
    name = names[int(rng.integers(len(names)))]
    return name, jitter(COLORS[name], rng)


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(1 << 30))


def bed(rng: np.random.Generator) -> Built:
    w, d = rng.uniform(1.3, 1.8), rng.uniform(1.95, 2.15)
    fname, frame = pick_color(rng, ["brown", "white", "black", "grey"])
    cname, cover = pick_color(rng, ["red", "blue", "green", "yellow", "pink", "purple", "teal", "orange", "beige"])
    hb = rng.uniform(0.9, 1.2)
    parts = [
        _box(0, 0, 0.17, w / 2, d / 2, 0.17, frame, "wood", _seed(rng)),
        _box(0, -0.03, 0.43, w / 2 - 0.02, d / 2 - 0.05, 0.09, cover, "fabric", _seed(rng)),
        _box(0, d / 2 - 0.04, hb / 2, w / 2 + 0.02, 0.04, hb / 2, frame, "wood", _seed(rng)),
        # pillows are not a ScanNet-20 class: rendered unlabelled
        _box(-w / 4, d / 2 - 0.3, 0.57, w / 4 - 0.06, 0.16, 0.06, COLORS["white"], "fabric", _seed(rng), False),
        _box(w / 4, d / 2 - 0.3, 0.57, w / 4 - 0.06, 0.16, 0.06, COLORS["white"], "fabric", _seed(rng), False),
    ]
    return Built(parts, w / 2 + 0.02, d / 2, hb, cname)


def chair(rng: np.random.Generator) -> Built:
    s = rng.uniform(0.42, 0.5)
    sh = rng.uniform(0.42, 0.48)
    back = rng.uniform(0.4, 0.55)
    cname, col = pick_color(rng, ["red", "blue", "green", "black", "yellow", "orange", "white", "teal", "brown"])
    leg = jitter(COLORS["black" if cname != "black" else "grey"], rng)
    r = 0.02
    parts = [_box(0, 0, sh, s / 2, s / 2, 0.03, col, "fabric", _seed(rng))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                _cyl(sx * (s / 2 - 0.04), sy * (s / 2 - 0.04), (sh - 0.03) / 2, r, (sh - 0.03) / 2, leg, "metal")
            )
    parts.append(_box(0, s / 2 - 0.025, sh + 0.03 + back / 2, s / 2, 0.025, back / 2, col, "fabric", _seed(rng)))
    return Built(parts, s / 2, s / 2, sh + 0.03 + back, cname)


def sofa(rng: np.random.Generator) -> Built:
    w, d = rng.uniform(1.6, 2.4), rng.uniform(0.85, 0.95)
    cname, col = pick_color(rng, ["grey", "blue", "red", "green", "brown", "beige", "purple", "teal"])
    arm_w, seat_h, back_h = 0.18, 0.45, rng.uniform(0.8, 0.95)
    parts = [
        _box(0, 0, seat_h / 2, w / 2 - arm_w, d / 2, seat_h / 2, col, "fabric", _seed(rng)),
        _box(0, d / 2 - 0.11, back_h / 2, w / 2 - arm_w, 0.11, back_h / 2, col * 0.92, "fabric", _seed(rng)),
        _box(-w / 2 + arm_w / 2, 0, 0.31, arm_w / 2, d / 2, 0.31, col * 0.95, "fabric", _seed(rng)),
        _box(w / 2 - arm_w / 2, 0, 0.31, arm_w / 2, d / 2, 0.31, col * 0.95, "fabric", _seed(rng)),
    ]
    return Built(parts, w / 2, d / 2, back_h, cname)


def table(rng: np.random.Generator, coffee: bool = False) -> Built:
    cname, col = pick_color(rng, ["brown", "white", "black", "beige"])
    h = rng.uniform(0.4, 0.48) if coffee else rng.uniform(0.72, 0.78)
    if rng.random() < 0.3 and not coffee:
        r = rng.uniform(0.45, 0.6)
        parts = [
            _cyl(0, 0, h - 0.02, r, 0.02, col, "wood", _seed(rng)),
            _cyl(0, 0, (h - 0.04) / 2, 0.05, (h - 0.04) / 2, col * 0.7, "metal"),
            _cyl(0, 0, 0.015, 0.28, 0.015, col * 0.7, "metal"),
        ]
        return Built(parts, r, r, h, cname)
    w = rng.uniform(0.8, 1.2) if coffee else rng.uniform(1.1, 1.7)
    d = rng.uniform(0.5, 0.7) if coffee else rng.uniform(0.75, 0.95)
    parts = [_box(0, 0, h - 0.025, w / 2, d / 2, 0.025, col, "wood", _seed(rng))]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                _box(
                    sx * (w / 2 - 0.05),
                    sy * (d / 2 - 0.05),
                    (h - 0.05) / 2,
                    0.03,
                    0.03,
                    (h - 0.05) / 2,
                    col * 0.8,
                    "wood",
                    _seed(rng),
                )
            )
    if coffee and rng.random() < 0.6:
        # a rug under the coffee table (floor mats are not in the 20 classes: unlabelled)
        _, rug = pick_color(rng, ["red", "blue", "green", "beige", "purple", "teal", "grey"])
        parts.append(
            _box(
                0,
                0,
                0.004,
                w / 2 + rng.uniform(0.3, 0.6),
                d / 2 + rng.uniform(0.3, 0.6),
                0.004,
                rug,
                "stripes",
                _seed(rng),
                False,
            )
        )
    return Built(parts, w / 2, d / 2, h, cname)


def desk(rng: np.random.Generator) -> Built:
    w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.75), rng.uniform(0.72, 0.78)
    cname, col = pick_color(rng, ["brown", "white", "black", "grey"])
    dw = rng.uniform(0.35, 0.45)
    parts = [
        _box(0, 0, h - 0.02, w / 2, d / 2, 0.02, col, "wood", _seed(rng)),
        _box(-w / 2 + 0.025, 0, (h - 0.04) / 2, 0.025, d / 2 - 0.02, (h - 0.04) / 2, col * 0.85, "wood", _seed(rng)),
        # drawer block on the right, slightly darker, with a handle line
        _box(w / 2 - dw / 2, 0, (h - 0.04) / 2, dw / 2, d / 2 - 0.02, (h - 0.04) / 2, col * 0.78, "wood", _seed(rng)),
        _box(w / 2 - dw / 2, -d / 2 + 0.01, h * 0.7, dw / 4, 0.015, 0.012, COLORS["grey"], "metal"),
    ]
    if rng.random() < 0.6:
        # a monitor: not a ScanNet-20 class, rendered unlabelled like the pillows
        sw = rng.uniform(0.25, 0.32)
        dark = np.asarray(COLORS["black"])
        parts += [
            _box(-0.1, 0.1, h + 0.01, 0.1, 0.08, 0.01, dark, "plain", 0, False),
            _box(-0.1, 0.12, h + 0.1, 0.02, 0.02, 0.09, dark, "metal", 0, False),
            _box(-0.1, 0.1, h + 0.19 + sw * 0.3, sw, 0.02, sw * 0.6, dark * 1.4, "glass", 0, False),
        ]
    return Built(parts, w / 2, d / 2, h, cname)


def cabinet(rng: np.random.Generator, tall: bool | None = None) -> Built:
    tall = rng.random() < 0.5 if tall is None else tall
    w = rng.uniform(0.8, 1.2) if tall else rng.uniform(0.45, 1.0)
    d = rng.uniform(0.45, 0.6)
    h = rng.uniform(1.7, 2.1) if tall else rng.uniform(0.5, 0.9)
    cname, col = pick_color(rng, ["brown", "white", "grey", "beige", "blue"])
    handle = jitter(COLORS["grey" if cname != "grey" else "black"], rng)
    parts = [
        _box(0, 0, h / 2, w / 2, d / 2, h / 2, col, "wood", _seed(rng)),
        _box(-0.04, -d / 2 - 0.01, h * 0.6, 0.012, 0.012, 0.08, handle, "metal"),
        _box(0.04, -d / 2 - 0.01, h * 0.6, 0.012, 0.012, 0.08, handle, "metal"),
        # the door gap: a thin dark line down the middle of the front
        _box(0, -d / 2 - 0.002, h / 2, 0.004, 0.002, h / 2 - 0.02, col * 0.4, "plain"),
    ]
    if not tall and rng.random() < 0.5:
        # a table lamp on low cabinets (unlabelled: lamps are not in the 20 classes)
        shade = jitter(COLORS[["white", "beige", "yellow"][int(rng.integers(3))]], rng)
        parts += [
            _cyl(0, 0, h + 0.01, 0.07, 0.01, COLORS["grey"], "metal", 0, False),
            _cyl(0, 0, h + 0.15, 0.012, 0.13, COLORS["grey"], "metal", 0, False),
            _cyl(0, 0, h + 0.33, 0.13, 0.09, shade, "fabric", int(rng.integers(1 << 30)), False),
        ]
    return Built(parts, w / 2, d / 2 + 0.02, h, cname)


def bookshelf(rng: np.random.Generator) -> Built:
    w, d, h = rng.uniform(0.8, 1.3), rng.uniform(0.3, 0.4), rng.uniform(1.6, 2.1)
    cname, col = pick_color(rng, ["brown", "white", "black"])
    t = 0.025
    parts = [
        _box(0, d / 2 - 0.01, h / 2, w / 2, 0.01, h / 2, col * 0.8, "wood", _seed(rng)),
        _box(-w / 2 + t / 2, 0, h / 2, t / 2, d / 2, h / 2, col, "wood", _seed(rng)),
        _box(w / 2 - t / 2, 0, h / 2, t / 2, d / 2, h / 2, col, "wood", _seed(rng)),
    ]
    n = int(rng.integers(4, 6))
    for i in range(n + 1):
        z = t / 2 + i * (h - t) / n
        parts.append(_box(0, 0, z, w / 2 - t, d / 2, t / 2, col, "wood", _seed(rng)))
        if i < n:
            bh = (h - t) / n * rng.uniform(0.55, 0.85)
            parts.append(
                _box(0, 0.02, z + t / 2 + bh / 2, w / 2 - t - 0.01, d / 2 - 0.05, bh / 2, col, "books", _seed(rng))
            )
    return Built(parts, w / 2, d / 2, h, cname)


def refrigerator(rng: np.random.Generator) -> Built:
    w, d, h = rng.uniform(0.6, 0.8), rng.uniform(0.65, 0.75), rng.uniform(1.7, 1.95)
    cname, col = pick_color(rng, ["white", "grey", "black"])
    parts = [
        _box(0, 0, h / 2, w / 2, d / 2, h / 2, col, "metal"),
        _box(0, -d / 2 - 0.002, h * 0.62, w / 2 - 0.01, 0.003, 0.006, col * 0.5, "plain"),
        _box(w / 2 - 0.06, -d / 2 - 0.02, h * 0.8, 0.012, 0.02, 0.15, COLORS["grey"], "metal"),
        _box(w / 2 - 0.06, -d / 2 - 0.02, h * 0.4, 0.012, 0.02, 0.15, COLORS["grey"], "metal"),
    ]
    return Built(parts, w / 2, d / 2 + 0.04, h, cname)


def counter(rng: np.random.Generator, length: float | None = None) -> Built:
    w = length or rng.uniform(1.4, 2.6)
    d, h = rng.uniform(0.58, 0.65), rng.uniform(0.88, 0.94)
    cname, top = pick_color(rng, ["white", "grey", "beige", "black"])
    body = jitter(COLORS[["brown", "white", "blue", "green"][int(rng.integers(4))]], rng)
    parts = [
        _box(0, 0.02, (h - 0.04) / 2, w / 2, d / 2 - 0.02, (h - 0.04) / 2, body, "wood", _seed(rng)),
        _box(0, 0, h - 0.02, w / 2 + 0.01, d / 2, 0.02, top, "noise", _seed(rng)),
    ]
    return Built(parts, w / 2 + 0.01, d / 2, h, cname)


def sink(rng: np.random.Generator, on_counter_height: float | None = None) -> Built:
    cname, col = pick_color(rng, ["white", "grey"])
    if on_counter_height is not None:
        # a basin rim sitting on a counter top
        h = on_counter_height
        parts = [
            _box(0, 0, h + 0.03, 0.28, 0.22, 0.03, col, "metal"),
            _box(0, 0, h + 0.061, 0.22, 0.16, 0.002, col * 0.55, "plain"),
            _cyl(0, 0.17, h + 0.15, 0.015, 0.12, COLORS["grey"], "metal"),
        ]
        return Built(parts, 0.28, 0.22, h + 0.27, cname)
    parts = [
        _cyl(0, 0, 0.4, 0.09, 0.4, col, "plain"),
        _box(0, 0, 0.85, 0.3, 0.23, 0.07, col, "metal"),
        _box(0, -0.02, 0.921, 0.23, 0.15, 0.002, col * 0.55, "plain"),
        _cyl(0, 0.17, 1.0, 0.015, 0.08, COLORS["grey"], "metal"),
    ]
    return Built(parts, 0.3, 0.23, 1.08, cname)


def toilet(rng: np.random.Generator) -> Built:
    col = jitter(COLORS["white"], rng, 0.03)
    parts = [
        _cyl(0, -0.12, 0.2, 0.19, 0.2, col, "plain"),
        _cyl(0, -0.12, 0.415, 0.2, 0.015, col * 0.95, "plain"),
        _box(0, 0.17, 0.58, 0.2, 0.09, 0.2, col, "plain"),
        _box(0, 0.17, 0.79, 0.21, 0.1, 0.015, col * 0.97, "plain"),
    ]
    return Built(parts, 0.21, 0.32, 0.8, "white")


def bathtub(rng: np.random.Generator) -> Built:
    w, d, h = rng.uniform(1.5, 1.75), rng.uniform(0.7, 0.8), rng.uniform(0.5, 0.6)
    col = jitter(COLORS["white"], rng, 0.03)
    water = jitter(COLORS["teal"], rng) * 0.5 + 0.45
    parts = [
        _box(0, 0, h / 2, w / 2, d / 2, h / 2, col, "plain"),
        _box(0, 0, h + 0.002, w / 2 - 0.07, d / 2 - 0.07, 0.002, water, "glass"),
    ]
    return Built(parts, w / 2, d / 2, h, "white")


def ottoman(rng: np.random.Generator) -> Built:
    cname, col = pick_color(rng, ["red", "blue", "green", "yellow", "orange", "purple", "teal", "pink"])
    if rng.random() < 0.5:
        r, h = rng.uniform(0.22, 0.32), rng.uniform(0.38, 0.46)
        return Built([_cyl(0, 0, h / 2, r, h / 2, col, "fabric", _seed(rng))], r, r, h, cname)
    s, h = rng.uniform(0.4, 0.6), rng.uniform(0.38, 0.46)
    return Built([_box(0, 0, h / 2, s / 2, s / 2, h / 2, col, "stripes", _seed(rng))], s / 2, s / 2, h, cname)


# ---------------------------------------------------------------- wall-mounted things (local y = 0 at the wall)
def door(rng: np.random.Generator) -> Built:
    w, h = rng.uniform(0.8, 0.95), rng.uniform(2.0, 2.1)
    cname, col = pick_color(rng, ["brown", "white", "beige"])
    parts = [
        _box(0, -0.02, h / 2, w / 2, 0.02, h / 2, col, "wood", _seed(rng)),
        _cyl(w / 2 - 0.08, -0.06, 1.0, 0.025, 0.025, COLORS["grey"], "metal"),
    ]
    return Built(parts, w / 2, 0.085, h, cname)


def window(rng: np.random.Generator, width: float | None = None) -> Built:
    w = width or rng.uniform(0.9, 1.6)
    z0, h = rng.uniform(0.85, 1.0), rng.uniform(1.1, 1.35)
    frame = jitter(COLORS["white"], rng, 0.03)
    glass = np.array([0.62, 0.78, 0.92])
    f = 0.05
    parts = [
        _box(0, -0.01, z0 + h / 2, w / 2 - f, 0.01, h / 2 - f, glass, "glass"),
        _box(0, -0.025, z0 + f / 2, w / 2, 0.025, f / 2, frame, "plain"),
        _box(0, -0.025, z0 + h - f / 2, w / 2, 0.025, f / 2, frame, "plain"),
        _box(-w / 2 + f / 2, -0.025, z0 + h / 2, f / 2, 0.025, h / 2, frame, "plain"),
        _box(w / 2 - f / 2, -0.025, z0 + h / 2, f / 2, 0.025, h / 2, frame, "plain"),
        _box(0, -0.02, z0 + h / 2, 0.015, 0.02, h / 2 - f, frame, "plain"),
    ]
    return Built(parts, w / 2, 0.05, z0 + h, None)


def picture(rng: np.random.Generator) -> Built:
    w, h = rng.uniform(0.4, 1.0), rng.uniform(0.35, 0.8)
    zc = rng.uniform(1.35, 1.7)
    cname, art = pick_color(rng, ["red", "orange", "yellow", "green", "teal", "blue", "purple", "pink"])
    frame = jitter(COLORS[["black", "brown", "white"][int(rng.integers(3))]], rng)
    parts = [
        _box(0, -0.015, zc, w / 2, 0.015, h / 2, frame, "plain"),
        _box(0, -0.031, zc, w / 2 - 0.04, 0.002, h / 2 - 0.04, art, "art", _seed(rng)),
    ]
    return Built(parts, w / 2, 0.04, zc + h / 2, cname)


def curtain(rng: np.random.Generator, height: float, color: tuple[str, np.ndarray] | None = None) -> Built:
    w = rng.uniform(0.35, 0.5)
    cname, col = color or pick_color(rng, ["red", "blue", "green", "beige", "purple", "yellow", "grey"])
    z0 = 0.1
    parts = [_box(0, -0.05, z0 + (height - z0) / 2, w / 2, 0.03, (height - z0) / 2, col, "folds", _seed(rng))]
    return Built(parts, w / 2, 0.09, height, cname)


def shower_curtain(rng: np.random.Generator, length: float, height: float) -> Built:
    cname, col = pick_color(rng, ["white", "blue", "teal", "pink", "yellow"])
    parts = [
        _box(0, 0, 0.35 + (height - 0.35) / 2, length / 2, 0.015, (height - 0.35) / 2, col, "folds", _seed(rng)),
        _box(0, 0, height + 0.02, length / 2, 0.012, 0.012, COLORS["grey"], "metal"),
    ]
    return Built(parts, length / 2, 0.02, height + 0.03, cname)
