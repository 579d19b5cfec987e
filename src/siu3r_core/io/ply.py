"""3D Gaussian PLY files (INRIA 3DGS layout) with per-Gaussian labels.

Stored fields (binary little endian, one ``vertex`` element):
``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3 [semantic_label instance_label]``
- ``f_rest_*`` is channel-major: all R coefficients of bands 1..d, then all G, then all B;
- ``opacity`` is the logit of the activated opacity; ``scale_*`` the log of the activated scale;
- ``rot_0..3`` is the quaternion w, x, y, z;
- ``semantic_label`` / ``instance_label`` are int32 (the authors' names, so their viewer reads ours).

The reader also accepts the authors' exporter output, which stores opacity as a probability and may carry
``seg_query_class_logits_*``: it is detected, converted, and reported through ``PlyReadInfo.warnings``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from ..errors import BadInputError
from ..sh import MAX_SH_DEGREE, num_sh_coeffs
from ..types import Gaussians
from .atomic import atomic_path

MIN_OPACITY = 1.0 / 255.0
OUR_COMMENT = "siu3r 3dgs opacity:logit scale:log rot:wxyz"

_OPACITY_EPS = 1e-6
REQUIRED = (
    "x",
    "y",
    "z",
    "f_dc_0",
    "f_dc_1",
    "f_dc_2",
    "opacity",
    "scale_0",
    "scale_1",
    "scale_2",
    "rot_0",
    "rot_1",
    "rot_2",
    "rot_3",
)


@dataclass
class PlyWriteInfo:
    written: int
    dropped_nonfinite: int
    dropped_transparent: int
    sh_degree: int


@dataclass
class PlyReadInfo:
    count: int
    sh_degree: int
    opacity_stored_as: str  # "logit" | "probability"
    has_labels: bool
    extra_properties: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p.astype(np.float64), _OPACITY_EPS, 1 - _OPACITY_EPS)
    return np.log(p / (1 - p))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x.astype(np.float64)))


def write_ply(
    path: str | Path,
    gaussians: Gaussians,
    *,
    max_sh_degree: int | None = 3,
    drop_nonfinite: bool = True,
    min_opacity: float | None = MIN_OPACITY,
    include_labels: bool = True,
) -> PlyWriteInfo:
    """Write ``gaussians`` as a standard 3DGS PLY, atomically.

    Args:
        max_sh_degree: cap on the SH degree written (3 suits common viewers); None keeps all bands.
        drop_nonfinite: drop Gaussians with any NaN/Inf parameter.
        min_opacity: drop Gaussians below this opacity (1/255 contributes nothing); None keeps all.
        include_labels: write ``semantic_label`` / ``instance_label`` when present.
    """
    g = gaussians.detach().to("cpu")
    degree = g.sh_degree if max_sh_degree is None else min(g.sh_degree, max_sh_degree)
    if degree != g.sh_degree:
        g = g.with_sh_degree(degree)
    n_total = len(g)
    means = g.means.numpy().astype(np.float32)
    scales = g.scales.numpy().astype(np.float64)
    quats = g.quats.numpy().astype(np.float32)
    opac = g.opacities.numpy().astype(np.float64)
    sh = g.sh.numpy().astype(np.float32)  # [N, K, 3]

    keep = np.ones(n_total, dtype=bool)
    dropped_nonfinite = 0
    if drop_nonfinite:
        finite = (
            np.isfinite(means).all(1)
            & np.isfinite(scales).all(1)
            & np.isfinite(quats).all(1)
            & np.isfinite(opac)
            & np.isfinite(sh).all((1, 2))
            & (scales > 0).all(1)
        )
        dropped_nonfinite = int((~finite).sum())
        keep &= finite
    dropped_transparent = 0
    if min_opacity is not None:
        transparent = keep & ~(opac >= min_opacity)
        dropped_transparent = int(transparent.sum())
        keep &= ~transparent

    n = int(keep.sum())
    k_rest = num_sh_coeffs(degree) - 1
    props = [(name, "f4") for name in ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")]
    props += [(f"f_rest_{i}", "f4") for i in range(3 * k_rest)]
    props += [("opacity", "f4")] + [(f"scale_{i}", "f4") for i in range(3)] + [(f"rot_{i}", "f4") for i in range(4)]
    labels = include_labels and (g.semantic_label is not None or g.instance_label is not None)
    if labels:
        props += [("semantic_label", "i4"), ("instance_label", "i4")]
    arr = np.zeros(n, dtype=props)
    arr["x"], arr["y"], arr["z"] = means[keep].T
    dc = sh[keep, 0, :]
    for c in range(3):
        arr[f"f_dc_{c}"] = dc[:, c]
    if k_rest:
        rest = sh[keep, 1:, :].transpose(0, 2, 1).reshape(n, 3 * k_rest)  # channel-major
        for i in range(3 * k_rest):
            arr[f"f_rest_{i}"] = rest[:, i]
    arr["opacity"] = logit(opac[keep]).astype(np.float32)
    log_scales = np.log(scales[keep]).astype(np.float32)
    for i in range(3):
        arr[f"scale_{i}"] = log_scales[:, i]
        # rot_0..3 = w, x, y, z
    for i in range(4):
        arr[f"rot_{i}"] = quats[keep, i]
    if labels:
        zeros = np.zeros(n_total, dtype=np.int32)
        sem = g.semantic_label.numpy().astype(np.int32) if g.semantic_label is not None else zeros
        ins = g.instance_label.numpy().astype(np.int32) if g.instance_label is not None else zeros
        arr["semantic_label"] = sem[keep]
        arr["instance_label"] = ins[keep]

    with atomic_path(path) as tmp:
        PlyData(
            [PlyElement.describe(arr, "vertex")], byte_order="<", comments=[OUR_COMMENT, f"sh_degree {degree}"]
        ).write(str(tmp))
    return PlyWriteInfo(n, dropped_nonfinite, dropped_transparent, degree)


def _read_vertices(path: Path) -> tuple[PlyData, np.ndarray]:
    """The parsed file and a private copy of its ``vertex`` records (a structured array, one row per vertex).

    A binary file is memory-mapped and copied: plyfile's non-mapped binary read parses every vertex in Python
    (seconds for a few 100k Gaussians). plyfile maps only after checking that the file holds all the records
    it announces, so a truncated file is an error here, never a SIGBUS; the copy is made at once, so nothing
    keeps the mapping open afterwards.
    """
    ply = PlyData.read(str(path), mmap="r")
    if "vertex" not in [e.name for e in ply.elements]:
        raise BadInputError(path, "PLY has no 'vertex' element")
    return ply, np.array(ply["vertex"].data)


def read_ply(
    path: str | Path, *, drop_nonfinite: bool = True, opacity_convention: str = "auto"
) -> tuple[Gaussians, PlyReadInfo]:
    """Read a 3DGS PLY (ours, the authors', or any standard one) into activated ``Gaussians``.

    Args:
        opacity_convention: "auto" (our files say so in a header comment; the authors' files are recognised
            by their ``seg_query_class_logits_*`` columns or by all opacities lying in [0, 1]), "logit" or
            "probability".

    Raises:
        BadInputError: missing file, not a PLY, truncated, missing required properties, or (with
            ``drop_nonfinite=False``) non-finite values.
    """
    path = Path(path)
    if not path.exists():
        raise BadInputError(path, "no such file")
    if path.is_dir():
        raise BadInputError(path, "is a directory, expected a .ply file")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic[:3] != b"ply":
        raise BadInputError(path, "not a PLY file (missing 'ply' header)")
    try:
        ply, v = _read_vertices(path)
    except BadInputError:
        raise
    except Exception as exc:  # plyfile raises several types for truncation / bad headers
        raise BadInputError(path, f"unreadable or truncated PLY ({type(exc).__name__}: {exc})") from None
    names = list(v.dtype.names or ())
    missing = [p for p in REQUIRED if p not in names]
    if missing:
        raise BadInputError(path, f"not a Gaussian PLY: missing properties {', '.join(missing)}")
    n = len(v)
    warnings: list[str] = []

    rest_names = sorted((p for p in names if p.startswith("f_rest_")), key=lambda s: int(s.split("_")[-1]))
    if len(rest_names) % 3:
        raise BadInputError(path, f"{len(rest_names)} f_rest properties is not a multiple of 3")
    k = 1 + len(rest_names) // 3
    degree = int(round(math.sqrt(k))) - 1
    if (degree + 1) ** 2 != k or degree > MAX_SH_DEGREE:
        raise BadInputError(path, f"{len(rest_names)} f_rest properties do not form SH bands of degree <= 4")
    sh = np.zeros((n, k, 3), dtype=np.float32)
    for c in range(3):
        sh[:, 0, c] = v[f"f_dc_{c}"]
    if k > 1:
        rest = np.stack([v[p] for p in rest_names], 1).astype(np.float32).reshape(n, 3, k - 1)
        sh[:, 1:, :] = rest.transpose(0, 2, 1)

    means = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
    scales = np.exp(np.stack([v[f"scale_{i}"] for i in range(3)], 1).astype(np.float64)).astype(np.float32)
    quats = np.stack([v[f"rot_{i}"] for i in range(4)], 1).astype(np.float32)
    raw_opacity = np.asarray(v["opacity"], dtype=np.float64)

    extra = [p for p in names if p.startswith("seg_query_class_logits_")]
    finite_op = raw_opacity[np.isfinite(raw_opacity)]
    # The authors' exporter stores sigmoid(raw) in [0, 1]. A logit file almost always has values outside it.
    if opacity_convention not in ("auto", "logit", "probability"):
        raise ValueError(f"opacity_convention must be auto, logit or probability, not {opacity_convention!r}")
    if opacity_convention != "auto":
        looks_like_probability = opacity_convention == "probability"
    elif any(c.startswith("siu3r ") and "opacity:logit" in c for c in ply.comments):
        looks_like_probability = False
    else:
        looks_like_probability = bool(extra) or (
            finite_op.size >= 16 and finite_op.min() >= 0.0 and finite_op.max() <= 1.0
        )
    if looks_like_probability and opacity_convention == "auto":
        opacities = np.clip(raw_opacity, 0.0, 1.0).astype(np.float32)
        warnings.append("opacity stored as a probability (the authors' exporter); converted (standard is a logit)")
    elif looks_like_probability:
        opacities = np.clip(raw_opacity, 0.0, 1.0).astype(np.float32)
    else:
        opacities = _sigmoid(raw_opacity).astype(np.float32)
    if extra:
        warnings.append(f"ignored {len(extra)} seg_query_class_logits_* properties")

    has_labels = "semantic_label" in names or "instance_label" in names
    sem = np.asarray(v["semantic_label"], dtype=np.int32) if "semantic_label" in names else None
    ins = np.asarray(v["instance_label"], dtype=np.int32) if "instance_label" in names else None
    if has_labels and sem is None:
        sem = np.zeros(n, np.int32)
    if has_labels and ins is None:
        ins = np.zeros(n, np.int32)

    finite = (
        np.isfinite(means).all(1)
        & np.isfinite(scales).all(1)
        & np.isfinite(quats).all(1)
        & np.isfinite(opacities)
        & np.isfinite(sh).all((1, 2))
    )
    bad = int((~finite).sum())
    if bad:
        if not drop_nonfinite:
            raise BadInputError(path, f"{bad} Gaussians have NaN/Inf values")
        warnings.append(f"dropped {bad} Gaussians with NaN/Inf values")
        means, scales, quats, opacities, sh = (
            means[finite],
            scales[finite],
            quats[finite],
            opacities[finite],
            sh[finite],
        )
        sem = sem[finite] if sem is not None else None
        ins = ins[finite] if ins is not None else None
    g = Gaussians(
        torch.from_numpy(np.ascontiguousarray(means)),
        torch.from_numpy(np.ascontiguousarray(quats)),
        torch.from_numpy(np.ascontiguousarray(scales)),
        torch.from_numpy(np.ascontiguousarray(opacities)),
        torch.from_numpy(np.ascontiguousarray(sh)),
        semantic_label=None if sem is None else torch.from_numpy(sem),
        instance_label=None if ins is None else torch.from_numpy(ins),
    )
    info = PlyReadInfo(
        len(g),
        degree,
        "probability" if looks_like_probability else "logit",
        has_labels,
        [
            p
            for p in names
            if p not in REQUIRED
            and not p.startswith("f_rest_")
            and p not in ("nx", "ny", "nz", "semantic_label", "instance_label")
        ],
        warnings,
    )
    return g, info


def write_point_cloud_ply(
    path: str | Path, points: np.ndarray, colors: np.ndarray, labels: dict[str, np.ndarray] | None = None
) -> None:
    """Plain coloured point cloud (x y z red green blue [+ int labels]), readable by any mesh tool."""
    n = len(points)
    props = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    labels = labels or {}
    props += [(k, "i4") for k in labels]
    arr = np.zeros(n, dtype=props)
    arr["x"], arr["y"], arr["z"] = np.asarray(points, np.float32).T
    c = np.asarray(colors)
    c = np.clip(np.round(c * 255.0), 0, 255).astype(np.uint8) if c.dtype.kind == "f" else c.astype(np.uint8)
    arr["red"], arr["green"], arr["blue"] = c.T
    for k, val in labels.items():
        arr[k] = val
    with atomic_path(path) as tmp:
        # the comment tells a later --overwrite this file is ours (io/ownership.py)
        PlyData([PlyElement.describe(arr, "vertex")], byte_order="<", comments=["siu3r point cloud"]).write(str(tmp))
