"""Where the input views' intrinsics come from: flags, a field of view, a file, EXIF, or the reference default.

Everything here is in **original-image pixels** (before the model's resize + centre crop), pixel-centre
convention (top-left pixel centre at (0.5, 0.5)).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import BadInputError, ParameterError
from .io.images import DEFAULT_NORMALIZED_FOCAL


@dataclass
class IntrinsicsSpec:
    """User-provided intrinsics; each list has one value (shared) or one per view."""

    fx: Sequence[float] | None = None
    fy: Sequence[float] | None = None
    cx: Sequence[float] | None = None
    cy: Sequence[float] | None = None
    fov_deg: float | None = None  # horizontal field of view
    file: str | Path | None = None

    def __post_init__(self) -> None:
        """Refuse sources that contradict each other instead of silently ignoring one of them."""
        given = [n for n in ("fx", "fy", "cx", "cy") if getattr(self, n)]
        if self.file is not None and (given or self.fov_deg is not None):
            others = given + (["fov_deg"] if self.fov_deg is not None else [])
            raise ParameterError(["file", *others], "{file} conflicts with " + ", ".join(_ref(o) for o in others)
                                 + ": give one source of intrinsics")
        focal = [g for g in given if g in ("fx", "fy")]
        if self.fov_deg is not None and focal:
            raise ParameterError(["fov_deg", *focal], "{fov_deg} conflicts with " + " and ".join(map(_ref, focal))
                                 + ": both set the focal length")


def _ref(param: str) -> str:
    """How a ParameterError message template names a parameter."""
    return "{" + param + "}"


def _per_view(values: Sequence[float] | None, n: int, name: str) -> list[float] | None:
    if values is None or len(values) == 0:
        return None
    if len(values) == 1:
        return [float(values[0])] * n
    if len(values) != n:
        raise ParameterError(name, f"{_ref(name)} was given {len(values)} times for {n} images (give 1 or {n})")
    return [float(v) for v in values]


def _from_file(path: Path, n: int) -> list[np.ndarray]:
    """cameras.json (ours), a JSON with fx/fy/cx/cy (one dict or a list), or COLMAP cameras.txt."""
    if not path.is_file():
        raise BadInputError(path, "no such intrinsics file")
    text = path.read_text()
    ks: list[np.ndarray] = []
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BadInputError(path, f"invalid JSON ({exc})") from None
        if isinstance(data, dict) and "views" in data:
            ks = [np.array(v["K_pixels"], dtype=np.float64) for v in data["views"]]
        else:
            items = data if isinstance(data, list) else [data]
            try:
                for it in items:
                    fx = float(it["fx"])
                    fy = float(it.get("fy", fx))
                    ks.append(np.array([[fx, 0, float(it["cx"])], [0, fy, float(it["cy"])], [0, 0, 1]]))
            except (KeyError, TypeError, ValueError) as exc:
                raise BadInputError(path, f"expected fx, fy, cx, cy ({exc})") from None
    else:
        for line in text.splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            p = line.split()
            try:
                model, vals = p[1], [float(x) for x in p[4:]]
            except (IndexError, ValueError):
                raise BadInputError(path, f"unreadable COLMAP camera line: {line!r}") from None
            if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
                fx = fy = vals[0]
                cx, cy = vals[1], vals[2]
            else:
                fx, fy, cx, cy = vals[:4]
            ks.append(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]))
    if not ks:
        raise BadInputError(path, "no camera found")
    if len(ks) == 1:
        ks = ks * n
    if len(ks) != n:
        raise BadInputError(path, f"{len(ks)} cameras for {n} images")
    return ks


def resolve_intrinsics(spec: IntrinsicsSpec, image_infos: Sequence[dict]) -> tuple[list[np.ndarray], list[str]]:
    """Pixel K per view for the original images, and a note per view saying where it came from."""
    n = len(image_infos)
    sizes = [(int(i["width"]), int(i["height"])) for i in image_infos]
    if spec.file is not None:
        ks = _from_file(Path(spec.file), n)
        notes = [f"intrinsics from {spec.file}"] * n
    else:
        fx, fy = _per_view(spec.fx, n, "fx"), _per_view(spec.fy, n, "fy")
        cx, cy = _per_view(spec.cx, n, "cx"), _per_view(spec.cy, n, "cy")
        ks, notes = [], []
        for v, (w, h) in enumerate(sizes):
            if fx is not None or fy is not None:
                f_x = fx[v] if fx is not None else fy[v]
                f_y = fy[v] if fy is not None else f_x
                note = "intrinsics from --fx/--fy"
            elif spec.fov_deg is not None:
                if not 1.0 < spec.fov_deg < 179.0:
                    raise ParameterError("fov_deg", "{fov_deg} must be between 1 and 179 degrees, "
                                                    f"got {spec.fov_deg}")
                f_x = f_y = 0.5 * w / math.tan(math.radians(spec.fov_deg) / 2)
                note = f"intrinsics from --fov {spec.fov_deg:g}"
            elif image_infos[v].get("focal_35mm"):
                f_x = f_y = float(image_infos[v]["focal_35mm"]) * max(w, h) / 36.0
                note = f"intrinsics from EXIF ({image_infos[v]['focal_35mm']:g} mm 35mm-equivalent)"
            else:
                f_x = f_y = DEFAULT_NORMALIZED_FOCAL * min(w, h)
                note = "intrinsics: default field of view (no --fx/--fov/EXIF given)"
            c_x = cx[v] if cx is not None else w / 2.0
            c_y = cy[v] if cy is not None else h / 2.0
            ks.append(np.array([[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]], dtype=np.float64))
            notes.append(note)
    check_intrinsics(ks, image_infos)
    return ks, notes


def check_intrinsics(ks: Sequence[np.ndarray], image_infos: Sequence[dict]) -> None:
    """Refuse a K (pixel units of the image ``image_infos[v]`` describes: path, width, height) that no camera has:
    non-positive or non-finite focal, an absurd field of view or aspect, a principal point far off the image."""
    sizes = [(int(i["width"]), int(i["height"])) for i in image_infos]
    for v, (k, (w, h)) in enumerate(zip(ks, sizes)):
        f_x, f_y, c_x, c_y = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        if not (np.isfinite(k).all() and f_x > 0 and f_y > 0):
            raise BadInputError(image_infos[v]["path"], f"focal length must be positive and finite (fx={f_x}, fy={f_y})")
        hfov = 2 * math.degrees(math.atan(w / (2 * f_x)))
        if not 5.0 <= hfov <= 170.0 or not 0.2 < f_x / f_y < 5.0:
            raise BadInputError(image_infos[v]["path"], f"absurd intrinsics: fx={f_x:g}, fy={f_y:g} give a "
                                                        f"{hfov:.1f} degree field of view for a {w}x{h} image")
        if not (-0.5 * w <= c_x <= 1.5 * w and -0.5 * h <= c_y <= 1.5 * h):
            raise BadInputError(image_infos[v]["path"], f"principal point ({c_x:g}, {c_y:g}) is far outside the "
                                                        f"{w}x{h} image")


def as_intrinsics_list(K, n: int) -> list[np.ndarray]:
    """[3, 3] (shared) or [n, 3, 3] pixel intrinsics (array, tensor or nested lists) -> n float64 [3, 3]."""
    try:
        k = np.asarray(K.detach().cpu() if hasattr(K, "detach") else K, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadInputError(None, f"K: not a numeric array ({exc})") from None
    if k.shape == (3, 3):
        k = np.broadcast_to(k, (n, 3, 3))
    if k.shape != (n, 3, 3):
        raise BadInputError(None, f"K must be [3, 3] or [{n}, 3, 3] pixel intrinsics for {n} images "
                                  f"(got shape {list(k.shape)})")
    return [np.array(m) for m in k]
