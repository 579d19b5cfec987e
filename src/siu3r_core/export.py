"""Exporters from a scene bundle to standard formats. Every exporter has the same signature:

``exporter(scene, bundle_dir, out, options) -> ExportResult``, ``options`` the format's dataclass
(``export_options.py``, where each format's options are declared).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .drawing import instance_colors, semantic_colors
from .errors import BadInputError, ParameterError
from .export_options import (
    FORMAT_OPTIONS,
    ColmapOptions,
    InstanceMeshesOptions,
    InstancesOptions,
    MeshOptions,
    NerfstudioOptions,
    PlyDcOptions,
    PlyOptions,
    PointsOptions,
    format_options,
)
from .io.atomic import atomic_directory, atomic_path, write_text_atomic
from .io.colmap import point_observations, write_colmap_text
from .io.nerfstudio import write_transforms_json
from .io.ownership import COLMAP_EXPORT, INSTANCES_EXPORT, KINDS, NERFSTUDIO_EXPORT, check_output, mark_glb
from .io.ply import write_ply, write_point_cloud_ply
from .scene import Scene

MAX_POINTS3D = 200_000
SPARSE_MIN_OPACITY = 0.5  # COLMAP / nerfstudio points: only confident surfaces (docs/FORMAT.md)


@dataclass
class ExportResult:
    format: str
    out: Path
    files: list[Path] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"format": self.format, "out": str(self.out), "files": [str(f) for f in self.files], **self.summary}


def opencv_to_gltf(points: np.ndarray) -> np.ndarray:
    """[N, 3] points from the bundle's OpenCV axes (x right, y down, z forward) to glTF's (+Y up, +Z towards the
    viewer): a 180 degree turn about x, (x, y, z) -> (x, -y, -z)."""
    return np.asarray(points) * np.array([1.0, -1.0, -1.0], dtype=np.asarray(points).dtype)


def _export_ply(scene: Scene, bundle: Path, out: Path, opts: PlyOptions) -> ExportResult:
    info = write_ply(out, scene.gaussians, max_sh_degree=opts.sh_degree, include_labels=opts.labels)
    return ExportResult(
        "ply",
        out,
        [out],
        {
            "gaussians": info.written,
            "sh_degree": info.sh_degree,
            "dropped_nonfinite": info.dropped_nonfinite,
            "dropped_transparent": info.dropped_transparent,
        },
    )


def _export_ply_dc(scene: Scene, bundle: Path, out: Path, opts: PlyDcOptions) -> ExportResult:
    res = _export_ply(scene, bundle, out, PlyOptions(sh_degree=0, labels=opts.labels))
    res.format = "ply-dc"
    return res


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_") or "unnamed"


def _export_instances(scene: Scene, bundle: Path, out: Path, opts: InstancesOptions) -> ExportResult:
    g = scene.gaussians
    if g.instance_label is None:
        raise BadInputError(bundle, "the scene has no instance labels; nothing to split")
    ids = g.instance_label.cpu().numpy()
    by_id = {i.id: i for i in scene.instances}
    index = []
    files: list[Path] = []
    with atomic_directory(out, overwrite=True, kind=INSTANCES_EXPORT, inputs=[bundle]) as tmp:
        for iid in np.unique(ids):
            sel = np.nonzero(ids == iid)[0]
            if iid <= 0:
                fname, cls, kind = "unlabeled.ply", "unlabeled", "none"
            else:
                inst = by_id.get(int(iid))
                cls = inst.class_name if inst else "unknown"
                kind = ("thing" if inst.is_thing else "stuff") if inst else "thing"
                fname = f"stuff_{_slug(cls)}.ply" if kind == "stuff" else f"instance_{int(iid):03d}_{_slug(cls)}.ply"
            info = write_ply(
                tmp / fname, g.filter(torch.from_numpy(sel)), max_sh_degree=opts.sh_degree, include_labels=opts.labels
            )
            index.append(
                {"file": fname, "instance_id": int(iid), "class_name": cls, "type": kind, "gaussians": info.written}
            )
            files.append(out / fname)
        write_text_atomic(tmp / "index.json", json.dumps({"parts": index}, indent=1))
    files.append(out / "index.json")
    return ExportResult("instances", out, files, {"parts": len(index)})


def _point_colors(scene: Scene, color_by: str) -> np.ndarray:
    g = scene.gaussians
    if color_by == "rgb":
        return np.clip(g.colors_dc.detach().cpu().numpy(), 0, 1)
    if color_by == "semantic":
        if g.semantic_label is None:
            raise ParameterError("color_by", "{color_by} semantic: the scene has no semantic labels")
        return semantic_colors(g.semantic_label.cpu().numpy(), scene.class_table).astype(np.float64) / 255.0
    if color_by == "instance":
        if g.instance_label is None:
            raise ParameterError("color_by", "{color_by} instance: the scene has no instance labels")
        return instance_colors(g.instance_label.cpu().numpy()).astype(np.float64) / 255.0
    raise ParameterError("color_by", f"{{color_by}} must be rgb, semantic or instance, not {color_by!r}")


def _export_points(scene: Scene, bundle: Path, out: Path, opts: PointsOptions) -> ExportResult:
    color_by, min_opacity, labels = opts.color_by, opts.min_opacity, opts.labels
    g = scene.gaussians
    colors = _point_colors(scene, color_by)
    keep = g.opacities.detach().cpu().numpy() >= min_opacity
    pts = g.means.detach().cpu().numpy()[keep]
    cols = colors[keep]
    suffix = out.suffix.lower()
    if suffix == ".glb":
        import trimesh
        from trimesh.exchange.gltf import export_glb

        if len(pts) == 0:
            raise BadInputError(
                bundle,
                f"no point to export (no Gaussian has opacity >= {min_opacity:g}); a .glb "
                "point cloud needs at least one: write .ply for an empty cloud",
            )
        pc = trimesh.PointCloud(
            opencv_to_gltf(pts),
            colors=np.concatenate([np.round(cols * 255), np.full((len(cols), 1), 255)], 1).astype(np.uint8),
        )
        data = export_glb(trimesh.Scene(pc), tree_postprocessor=mark_glb)
        with atomic_path(out) as tmp:
            tmp.write_bytes(data)
    elif suffix == ".ply":
        columns = {}
        if labels and g.semantic_label is not None:
            columns["semantic_label"] = g.semantic_label.cpu().numpy()[keep]
        if labels and g.instance_label is not None:
            columns["instance_label"] = g.instance_label.cpu().numpy()[keep]
        write_point_cloud_ply(out, pts, cols, columns)
    else:
        raise BadInputError(out, "points export writes .ply or .glb; choose one of those extensions")
    return ExportResult("points", out, [out], {"points": int(len(pts)), "color_by": color_by})


def _camera_images(scene: Scene, bundle: Path, tmp: Path) -> list[str]:
    """Copy each view's RGB into images/ and return the relative paths (empty names if a view has no image)."""
    (tmp / "images").mkdir(exist_ok=True)
    rel = []
    for name in scene.view_names:
        src = bundle / "views" / f"{name}_rgb.png"
        if src.is_file():
            shutil.copyfile(src, tmp / "images" / f"{name}.png")
        rel.append(f"images/{name}.png")
    return rel


def _sparse_points(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    g = scene.gaussians
    op = g.opacities.detach().cpu().numpy()
    idx = np.nonzero(op >= SPARSE_MIN_OPACITY)[0]
    if len(idx) > MAX_POINTS3D:
        idx = idx[np.linspace(0, len(idx) - 1, MAX_POINTS3D).astype(np.int64)]
    return g.means.detach().cpu().numpy()[idx], np.clip(g.colors_dc.detach().cpu().numpy()[idx], 0, 1)


def _export_colmap(scene: Scene, bundle: Path, out: Path, opts: ColmapOptions) -> ExportResult:
    with atomic_directory(out, overwrite=True, kind=COLMAP_EXPORT, inputs=[bundle]) as tmp:
        rel = _camera_images(scene, bundle, tmp)
        pts, cols = _sparse_points(scene)
        depth_by_name = {v.name: v.depth for v in scene.views}
        obs = point_observations(pts, scene.cameras, [depth_by_name.get(n) for n in scene.view_names])
        # a COLMAP point is one some image observes: drop those outside every view (none, for predicted scenes)
        seen = np.unique(obs.point)
        unobserved = len(pts) - len(seen)
        if unobserved:
            remap = np.full(len(pts), -1, np.int64)
            remap[seen] = np.arange(len(seen))
            pts, cols = pts[seen], cols[seen]
            obs.point = remap[obs.point]
        (tmp / "sparse" / "0").mkdir(parents=True)
        write_colmap_text(tmp / "sparse" / "0", scene.cameras, [Path(r).name for r in rel], pts, cols, obs)
    files = [out / "sparse" / "0" / f for f in ("cameras.txt", "images.txt", "points3D.txt")]
    return ExportResult(
        "colmap",
        out,
        files,
        {
            "cameras": len(scene.cameras),
            "points3D": int(len(pts)),
            "observations": int(len(obs.point)),
            "dropped_unobserved": int(unobserved),
        },
    )


def _export_nerfstudio(scene: Scene, bundle: Path, out: Path, opts: NerfstudioOptions) -> ExportResult:
    with atomic_directory(out, overwrite=True, kind=NERFSTUDIO_EXPORT, inputs=[bundle]) as tmp:
        rel = _camera_images(scene, bundle, tmp)
        pts, cols = _sparse_points(scene)
        write_point_cloud_ply(tmp / "points3D.ply", pts, cols)
        write_transforms_json(tmp / "transforms.json", scene.cameras, rel, ply_file_path="points3D.ply")
    return ExportResult(
        "nerfstudio",
        out,
        [out / "transforms.json", out / "points3D.ply"],
        {"cameras": len(scene.cameras), "points3D": int(len(pts))},
    )


def _mesh_options(
    views: int | None = None,
    voxel_size: float | None = None,
    trunc: float | None = None,
    min_component: float | None = None,
    max_memory_bytes: int | None = None,
):
    from .meshing import MeshOptions

    o = MeshOptions()
    return MeshOptions(
        o.views if views is None else int(views),
        voxel_size,
        trunc,
        o.min_component if min_component is None else float(min_component),
        max_memory_bytes,
    )


def mesh(
    scene: Scene,
    *,
    views: int | None = None,
    voxel_size: float | None = None,
    trunc: float | None = None,
    min_component: float | None = None,
    max_memory_bytes: int | None = None,
):
    """The scene's labelled triangle mesh as a ``trimesh.Trimesh`` (bundle frame, OpenCV axes): vertex colours,
    ``vertex_attributes["semantic_label"]`` / ``["instance_label"]`` (int32) and ``metadata["siu3r"]`` (voxel
    size, truncation, views fused). Options: see ``siu3r_core.meshing.MeshOptions`` (None = the default)."""
    from .meshing import scene_mesh

    fused = scene_mesh(scene, _mesh_options(views, voxel_size, trunc, min_component, max_memory_bytes))
    out = fused.to_trimesh()
    out.metadata["siu3r"] = _fused_summary(fused)
    return out


def instance_meshes(
    scene: Scene,
    *,
    views: int | None = None,
    voxel_size: float | None = None,
    trunc: float | None = None,
    min_component: float | None = None,
    max_memory_bytes: int | None = None,
) -> tuple[list[tuple[dict, object]], list[dict]]:
    """One ``trimesh.Trimesh`` per thing instance and per stuff class, each fused from its own Gaussians only.

    Returns ``(parts, skipped)``: parts are (entry, mesh) with entry as in ``index.json`` (docs/FORMAT.md) less
    the file name; skipped are {"key", "instance_ids", "reason"} of segments that gave no mesh (too few Gaussians,
    no surface). Raises ``BadInputError`` when the scene has no instance labels or no segment gives a mesh."""
    from .meshing import scene_segments, segment_mesh

    if scene.gaussians.instance_label is None:
        raise BadInputError(None, "the scene has no instance labels; there is no segment to mesh")
    segments = scene_segments(scene)
    if not segments:
        raise BadInputError(None, "no Gaussian carries an instance label; there is no segment to mesh")
    options = _mesh_options(views, voxel_size, trunc, min_component, max_memory_bytes)
    parts, skipped = [], []
    for seg in segments:
        try:
            fused = segment_mesh(scene, seg, options)
        except ParameterError:
            raise  # an option is wrong for every segment
        except BadInputError as exc:
            skipped.append({"key": seg.key, "instance_ids": seg.instance_ids, "reason": exc.reason})
            continue
        m = fused.to_trimesh()
        watertight = bool(m.is_watertight)
        entry = {
            "id": seg.instance_ids[0],
            "instance_ids": seg.instance_ids,
            "class_id": seg.class_id,
            "class_name": seg.class_name,
            "type": "thing" if seg.is_thing else "stuff",
            "vertices": int(len(m.vertices)),
            "faces": int(len(m.faces)),
            "bbox_min": _rounded(m.bounds[0]),
            "bbox_max": _rounded(m.bounds[1]),
            "centroid": _rounded(m.centroid),
            "surface_area": round(float(m.area), 6),
            "watertight": watertight,
            "volume": round(float(abs(m.volume)), 6) if watertight else None,
            **_fused_summary(fused),
        }
        m.metadata["siu3r"] = entry
        parts.append((entry, m))
    if not parts:
        reasons = "; ".join(f"{s['key']}: {s['reason']}" for s in skipped[:3])
        raise BadInputError(None, f"no segment gives a mesh ({reasons})")
    return parts, skipped


def _rounded(v) -> list[float]:
    return [round(float(x), 6) for x in v]


def _fused_summary(fused) -> dict:
    return {
        "voxel_size": round(fused.voxel_size, 6),
        "trunc": round(fused.trunc, 6),
        "views_fused": fused.views,
        "removed_components": fused.removed_components,
    }


def _export_mesh(scene: Scene, bundle: Path, out: Path, opts: MeshOptions) -> ExportResult:
    from .io.mesh_files import MESH_SUFFIXES, write_mesh
    from .meshing import scene_mesh

    if out.suffix.lower() not in MESH_SUFFIXES:
        raise BadInputError(out, f"a mesh is written as {', '.join(MESH_SUFFIXES)}; choose one of those extensions")
    fused = scene_mesh(scene, _mesh_options(opts.views, opts.voxel_size, opts.trunc, opts.min_component))
    write_mesh(out, fused.vertices, fused.faces, fused.colors, fused.semantic, fused.instance, scene.class_table)
    return ExportResult(
        "mesh",
        out,
        [out],
        {
            "vertices": int(len(fused.vertices)),
            "faces": int(len(fused.faces)),
            **_fused_summary(fused),
            "notes": fused.notes,
        },
    )


def _export_instance_meshes(scene: Scene, bundle: Path, out: Path, opts: InstanceMeshesOptions) -> ExportResult:
    from .io.mesh_files import write_mesh_ply

    if out.suffix.lower() in (".ply", ".glb", ".obj"):
        raise BadInputError(
            out, "instance-meshes writes a directory (one PLY per segment and index.json), not a mesh file"
        )
    parts, skipped = instance_meshes(
        scene, views=opts.views, voxel_size=opts.voxel_size, trunc=opts.trunc, min_component=opts.min_component
    )
    files: list[Path] = []
    index = []
    with atomic_directory(out, overwrite=True) as tmp:
        for entry, m in parts:
            fname = f"{entry_key(entry)}.ply"
            rgb = np.asarray(m.visual.vertex_colors)[:, :3]
            write_mesh_ply(
                tmp / fname,
                m.vertices,
                m.faces,
                rgb,
                m.vertex_attributes["semantic_label"],
                m.vertex_attributes["instance_label"],
            )
            index.append({"file": fname, **entry})
            files.append(out / fname)
        write_text_atomic(
            tmp / "index.json",
            json.dumps({"frame": "bundle (OpenCV axes, view 0)", "parts": index, "skipped": skipped}, indent=1),
        )
    files.append(out / "index.json")
    return ExportResult("instance-meshes", out, files, {"parts": len(index), "skipped": len(skipped)})


def entry_key(entry: dict) -> str:
    """The file stem of an ``instance_meshes`` entry: instance_003_chair, stuff_wall."""
    slug = _slug(entry["class_name"])
    return f"instance_{entry['id']:03d}_{slug}" if entry["type"] == "thing" else f"stuff_{slug}"


EXPORTERS: dict[str, Callable[..., ExportResult]] = {  # the keys: export_options.FORMAT_OPTIONS
    "ply": _export_ply,
    "ply-dc": _export_ply_dc,
    "instances": _export_instances,
    "points": _export_points,
    "colmap": _export_colmap,
    "nerfstudio": _export_nerfstudio,
    "mesh": _export_mesh,
    "instance-meshes": _export_instance_meshes,
}


def check_export_output(bundle: str | Path, fmt: str, out: str | Path, overwrite: bool = False) -> None:
    """Refuse ``out`` before the bundle is read: an existing path that is not a previous ``fmt`` export (with
    ``overwrite``), or the bundle itself, a path holding it or one inside it."""
    check_output(out, overwrite, KINDS[fmt], inputs=[bundle])
    if fmt == "points" and Path(out).suffix.lower() not in (".ply", ".glb"):
        raise BadInputError(out, "points export writes .ply or .glb; choose one of those extensions")


def export_scene(
    scene: Scene, bundle: str | Path, fmt: str, out: str | Path, overwrite: bool = False, options=None, **given
) -> ExportResult:
    """Export a loaded bundle ``scene`` (read from ``bundle``) as ``fmt`` to ``out``. ``overwrite`` replaces only
    a previous export of the same format, never the bundle or a path holding it.

    ``options``: the format's options (``FORMAT_OPTIONS[fmt]``, e.g. ``PointsOptions(color_by="semantic")``);
    or give them by name (``color_by="semantic"``): an option the format does not take is a ``ParameterError``."""
    if options is None:
        options = format_options(fmt, **given)
    elif given or not isinstance(options, FORMAT_OPTIONS[fmt]):
        raise TypeError(f"export_scene: give options as one {FORMAT_OPTIONS[fmt].__name__} or as keywords, not both")
    out = Path(out)
    check_export_output(bundle, fmt, out, overwrite)
    return EXPORTERS[fmt](scene, Path(bundle), out, options)
