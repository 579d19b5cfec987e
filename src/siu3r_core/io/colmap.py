"""COLMAP text model export/import (PINHOLE cameras).

``cameras.txt``: ``CAMERA_ID PINHOLE W H fx fy cx cy``; ``images.txt``: ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME``
(world-to-camera rotation as a quaternion and translation) followed by its ``POINTS2D[]`` line (``X Y POINT3D_ID``);
``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR TRACK[]`` with the track as ``IMAGE_ID POINT2D_IDX`` pairs.

Tracks: siu3r's Gaussians are pixel-aligned (each one was predicted from a pixel of an input view), so each point
is observed where it projects in the views that see it: in front of the camera, inside the image and, where the
bundle has that view's depth map, within ``DEPTH_TOLERANCE`` (relative) of the depth there. A point no view passes
that test for keeps the in-image view whose depth disagrees least (its source view). gsplat's COLMAP parser (depth
loss) and pycolmap need these tracks; the ERROR column is the reprojection error, 0 by construction.

Pixel coordinates: siu3r and COLMAP both put the centre of the top-left pixel at (0.5, 0.5), so principal points are
written unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..errors import BadInputError
from ..types import Cameras, quat_to_rotmat, rigid_inverse, rotmat_to_quat
from .atomic import write_text_atomic

DEPTH_TOLERANCE = 0.05


@dataclass
class Observations:
    """2D observations of 3D points, sorted by (view, point).

    Attributes:
        point: [M] int64 index of the observed point.
        view: [M] int64 index of the observing view.
        xy: [M, 2] float64 pixel coordinates (COLMAP's: the top-left pixel's centre is (0.5, 0.5)).
    """

    point: np.ndarray
    view: np.ndarray
    xy: np.ndarray


def _project(points: np.ndarray, cameras: Cameras, v: int) -> tuple[np.ndarray, np.ndarray]:
    """[N, 3] world points -> ([N, 2] pixels, [N] depth along the optical axis) in view ``v``."""
    w2c = cameras.world_to_camera()[v].double().numpy()
    k = cameras.pixel_intrinsics()[v].double().numpy()
    pc = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k[0, 0] * pc[:, 0] / z + k[0, 2], k[1, 1] * pc[:, 1] / z + k[1, 2]], 1)
    return uv, z


def point_observations(
    points: np.ndarray,
    cameras: Cameras,
    depths: Sequence[np.ndarray | None] | None = None,
    tolerance: float = DEPTH_TOLERANCE,
) -> Observations:
    """Where each point is seen (see the module docstring). ``points`` [N, 3] in the world frame; ``depths`` one
    [H', W'] depth map (0 = none) or None per view, at any resolution."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    n, nv = len(pts), len(cameras)
    seen = np.zeros((nv, n), bool)
    residual = np.full((nv, n), np.inf)
    uvs = np.zeros((nv, n, 2))
    for v in range(nv):
        uv, z = _project(pts, cameras, v)
        w, h = int(cameras.widths[v]), int(cameras.heights[v])
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        inside &= np.isfinite(uv).all(1)
        uvs[v] = np.where(inside[:, None], uv, 0.0)
        d = depths[v] if depths is not None and v < len(depths) else None
        if d is None:
            seen[v] = inside
            residual[v] = np.where(inside, 0.0, np.inf)
            continue
        d = np.asarray(d, np.float64)
        iy = np.clip((uvs[v, :, 1] * d.shape[0] / h).astype(np.int64), 0, d.shape[0] - 1)
        ix = np.clip((uvs[v, :, 0] * d.shape[1] / w).astype(np.int64), 0, d.shape[1] - 1)
        dz = d[iy, ix]
        rel = np.where(inside & (dz > 0), np.abs(z - dz) / np.maximum(dz, 1e-12), np.inf)
        residual[v] = np.where(inside & ~(dz > 0), 1e6, rel)  # in the image but no depth there: a last resort
        seen[v] = rel <= tolerance
    orphan = ~seen.any(0) & np.isfinite(residual).any(0)
    if orphan.any():
        best = np.argmin(residual[:, orphan], 0)
        seen[best, np.nonzero(orphan)[0]] = True
    view, point = np.nonzero(seen)  # row-major: sorted by view, then point
    return Observations(point.astype(np.int64), view.astype(np.int64), uvs[view, point])


def write_colmap_text(
    out_dir: str | Path,
    cameras: Cameras,
    names: Sequence[str],
    points: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    observations: Observations | None = None,
) -> list[Path]:
    """Write cameras.txt, images.txt, points3D.txt into ``out_dir``. Returns the files written.

    ``observations`` (from ``point_observations``) fill the images' POINTS2D lines and the points' tracks; without
    them both are empty.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    k = cameras.pixel_intrinsics().double()
    w2c = cameras.world_to_camera().double()
    cam_lines = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(cameras)}",
    ]
    img_lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        f"# Number of images: {len(cameras)}",
    ]
    obs = observations
    n_points = 0 if points is None else len(points)
    if obs is None:
        obs = Observations(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)))
    # POINT2D_IDX of each observation: its rank among its image's observations (obs is sorted by view)
    starts = np.searchsorted(obs.view, np.arange(len(cameras)))
    idx2d = np.arange(len(obs.view)) - starts[obs.view] if len(obs.view) else np.zeros(0, np.int64)
    for i in range(len(cameras)):
        fx, fy, cx, cy = (float(k[i, 0, 0]), float(k[i, 1, 1]), float(k[i, 0, 2]), float(k[i, 1, 2]))
        cam_lines.append(
            f"{i + 1} PINHOLE {int(cameras.widths[i])} {int(cameras.heights[i])} "
            f"{fx:.10g} {fy:.10g} {cx:.10g} {cy:.10g}"
        )
        q = rotmat_to_quat(w2c[i, :3, :3])
        t = w2c[i, :3, 3]
        img_lines.append(
            f"{i + 1} " + " ".join(f"{float(x):.12g}" for x in [*q.tolist(), *t.tolist()]) + f" {i + 1} {names[i]}"
        )
        mine = obs.view == i
        img_lines.append(" ".join(f"{x:.6f} {y:.6f} {p + 1}" for (x, y), p in zip(obs.xy[mine], obs.point[mine])))
    pts_lines = [
        "# 3D point list with one line of data per point:",
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
    ]
    if points is not None:
        cols = np.zeros((n_points, 3), np.uint8) if colors is None else np.asarray(colors)
        if cols.dtype.kind == "f":
            cols = np.clip(np.round(cols * 255), 0, 255).astype(np.uint8)
        order = np.argsort(obs.point, kind="stable")
        bounds = np.searchsorted(obs.point[order], np.arange(n_points + 1))
        for j, (p, c) in enumerate(zip(np.asarray(points, np.float64), cols)):
            sel = order[bounds[j] : bounds[j + 1]]
            track = "".join(f" {v + 1} {ix}" for v, ix in zip(obs.view[sel], idx2d[sel]))
            pts_lines.append(f"{j + 1} {p[0]:.7g} {p[1]:.7g} {p[2]:.7g} {c[0]} {c[1]} {c[2]} 0{track}")
    files = [out_dir / "cameras.txt", out_dir / "images.txt", out_dir / "points3D.txt"]
    for f, lines in zip(files, (cam_lines, img_lines, pts_lines)):
        write_text_atomic(f, "\n".join(lines) + "\n")
    return files


def read_colmap_text(model_dir: str | Path) -> tuple[Cameras, list[str]]:
    """Read a PINHOLE/SIMPLE_PINHOLE COLMAP text model's cameras and images (sorted by image id)."""
    model_dir = Path(model_dir)
    cams: dict[int, tuple[int, int, list[float]]] = {}
    try:
        for line in (model_dir / "cameras.txt").read_text().splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            parts = line.split()
            cid, model, w, h = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
            params = [float(x) for x in parts[4:]]
            if model == "SIMPLE_PINHOLE":
                params = [params[0], params[0], params[1], params[2]]
            elif model not in ("PINHOLE",):
                params = (
                    params[:4] if model in ("OPENCV", "FULL_OPENCV") else [params[0], params[0], params[1], params[2]]
                )
            cams[cid] = (w, h, params)
        rows = []
        lines = [ln for ln in (model_dir / "images.txt").read_text().splitlines() if not ln.startswith("#")]
        for j in range(0, len(lines), 2):
            if not lines[j].strip():
                continue
            parts = lines[j].split()
            rows.append((int(parts[0]), [float(x) for x in parts[1:8]], int(parts[8]), " ".join(parts[9:])))
    except FileNotFoundError as exc:
        raise BadInputError(exc.filename, "missing COLMAP file") from None
    except (ValueError, IndexError) as exc:
        raise BadInputError(model_dir, f"malformed COLMAP text model ({exc})") from None
    rows.sort()
    ext, ks, ws, hs, names = [], [], [], [], []
    for _, qt, cid, name in rows:
        w, h, (fx, fy, cx, cy) = cams[cid]
        w2c = torch.eye(4, dtype=torch.float64)
        w2c[:3, :3] = quat_to_rotmat(torch.tensor(qt[:4], dtype=torch.float64))
        w2c[:3, 3] = torch.tensor(qt[4:7], dtype=torch.float64)
        ext.append(rigid_inverse(w2c))
        ks.append(torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64))
        ws.append(w)
        hs.append(h)
        names.append(name)
    cams_out = Cameras.from_pixel_intrinsics(torch.stack(ext).float(), torch.stack(ks).float(), ws, hs)
    return cams_out, names
