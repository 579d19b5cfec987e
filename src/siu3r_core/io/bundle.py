"""Scene bundle directories: the on-disk form of a ``Scene`` (documented in docs/FORMAT.md).

```
BUNDLE/
  scene.ply          labelled 3DGS PLY: the scene's Gaussians (NaN/Inf and opacity < 1/255 dropped), SH degree <= 3
  scene_full.ply     only for SH degree > 3: every predicted Gaussian, unfiltered, at full degree
  scene.json         format version, class table, instances, text queries, provenance, edit history
  cameras.json       every view's size, normalised + pixel intrinsics, camera-to-world (OpenCV); from infer also
                     each view's original image size, K and the model-from-original pixel map
  views/<name>_rgb.png (the model's view), _depth.png (uint16 mm), _depth.npy (float32 m), _depth_vis.png,
       _semantic.png (uint8 ids), _instance.png (uint16 ids), _panoptic.png (RGB, id = 1000*semantic + instance),
       _semantic_overlay.png, _instance_overlay.png (with legends), _text<k>.png (text masks)
```
With ``output_frame`` "original" the maps (not the RGB) are at the original image size and framing.
The directory is written under a temporary name and renamed into place when complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..classes import ClassTable
from ..drawing import instance_colors, instance_legend, overlay, semantic_colors, semantic_legend, with_legend
from ..errors import BadInputError
from ..framing import ImageFrame
from ..scene import InstanceInfo, Scene, TextQuery, ViewMaps
from ..types import Cameras
from . import images as im
from .atomic import atomic_directory, write_text_atomic
from .ownership import BUNDLE
from .ply import read_ply, write_ply

FORMAT_NAME = "siu3r-scene"
# 2: every Gaussian count (scene.json total and per instance) is that of scene.ply, after filtering. Version-1
# bundles counted before filtering; they are still read (counts taken from scene.ply).
FORMAT_VERSION = 2
VIEWER_SH_DEGREE = 3


def scene_json(scene: Scene) -> dict:
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "num_gaussians": scene.num_gaussians,
        "sh_degree": scene.gaussians.sh_degree,
        "frame": "camera frame of view 0 (OpenCV axes); units follow the model's depth (metres for ScanNet-trained)",
        "classes": scene.class_table.to_json(),
        "instances": [i.to_json() for i in scene.instances],
        "text_queries": [t.to_json() for t in scene.text_queries],
        "views": scene.view_names or [v.name for v in scene.views],
        "provenance": scene.provenance.to_json(),
        "edit_history": scene.edit_history,
        "notes": scene.notes,
    }


def _view_frame(v: ViewMaps, scene: Scene) -> ImageFrame | None:
    """The original-image frame a view's maps are written in (None: the model's resolution, as computed).

    Input views ``<name>`` and their renders ``<name>_render`` share the frame of camera ``<name>``; novel views
    (orbits) have none."""
    if scene.output_frame != "original" or not scene.frames:
        return None
    base = v.name[: -len("_render")] if v.name.endswith("_render") else v.name
    names = scene.view_names
    if base not in names or names.index(base) >= len(scene.frames):
        return None
    return scene.frames[names.index(base)]


def _at_model_size(a: np.ndarray | None, frame: ImageFrame | None) -> bool:
    return frame is not None and a is not None and np.asarray(a).shape[:2] == (frame.model_height, frame.model_width)


def _overlay_base(v: ViewMaps, frame: ImageFrame | None, mapped: bool) -> tuple[np.ndarray, bool]:
    """uint8 [H, W, 3] image under an overlay: the user's photo when the maps were put in its frame (pixels the
    model never saw dimmed), else the view's RGB. Returns (image, whether anything is dimmed)."""
    if not mapped:
        return im.float_to_uint8(v.rgb), False
    shape = (frame.original_height, frame.original_width)
    if v.photo is not None and v.photo.shape[:2] == shape:
        base = np.asarray(v.photo, dtype=np.uint8)
    else:
        base = frame.image_to_original(im.float_to_uint8(v.rgb))
    seen = frame.seen_mask()
    if seen.all():
        return base, False
    return np.where(seen[..., None], base, (base // 5) * 2), True


UNSEEN_LEGEND = ("dimmed: outside the model's crop (0 = unknown)", (102, 102, 102))


# views are written in parallel: PNG encoding and the photo-frame maps are numpy / OpenCV work that releases the
# GIL, and on 12 MP photos they are most of a bundle's write time (each view writes only its own files)
MAX_WRITE_THREADS = 4


def _write_views(views: list[ViewMaps], out: Path, scene: Scene) -> None:
    """Every view's images. Maps of views with an original frame are written there (nearest-neighbour gathers
    of model-frame maps: colours and panoptic codes are computed at model size, then gathered, which equals
    computing them on the gathered ids and costs far less on a 12 MP photo)."""
    vdir = out / "views"
    vdir.mkdir(exist_ok=True)
    workers = max(1, min(len(views), MAX_WRITE_THREADS, os.cpu_count() or 1))
    if workers == 1:
        for v in views:
            _write_view(v, vdir, scene)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="siu3r-write") as pool:
        for done in [pool.submit(_write_view, v, vdir, scene) for v in views]:
            done.result()  # the first failure is raised (the bundle's temporary directory is then discarded)


def _write_view(v: ViewMaps, vdir: Path, scene: Scene) -> None:
    """One view's files under ``vdir``."""
    table = scene.class_table
    frame = _view_frame(v, scene)
    # the RGB stays the model's view: it is the image cameras.json's K_pixels describe (export, edit use it)
    im.write_png(vdir / f"{v.name}_rgb.png", im.float_to_uint8(v.rgb))
    if v.depth is not None:
        depth = np.asarray(v.depth, dtype=np.float32)
        vis_range = im.depth_vis_range(depth)
        if _at_model_size(depth, frame):
            depth = frame.depth_to_original(depth)
        im.write_png(vdir / f"{v.name}_depth.png", im.depth_to_uint16_mm(depth))
        np.save(vdir / f"{v.name}_depth.npy", depth)
        im.write_png(vdir / f"{v.name}_depth_vis.png", im.colorize_depth(depth, vis_range))
    sem = None if v.semantic is None else np.asarray(v.semantic)
    ins = None if v.instance is None else np.asarray(v.instance)
    if sem is not None:
        mapped = _at_model_size(sem, frame)
        put = frame.labels_to_original if mapped else (lambda a: a)
        shown = frame.sampled_in_model(sem) if mapped else sem
        im.write_png(vdir / f"{v.name}_semantic.png", put(sem.astype(np.uint8)))
        base, dimmed = _overlay_base(v, frame, mapped)
        legend = semantic_legend(shown, table) + ([UNSEEN_LEGEND] if dimmed else [])
        im.write_png(
            vdir / f"{v.name}_semantic_overlay.png",
            with_legend(overlay(base, put(semantic_colors(sem, table)), mask=put(sem > 0)), legend, "classes"),
        )
    if ins is not None:
        mapped = _at_model_size(ins, frame)
        put = frame.labels_to_original if mapped else (lambda a: a)
        shown = frame.sampled_in_model(ins) if mapped else ins
        shown_sem = None if sem is None or sem.shape != ins.shape else (frame.sampled_in_model(sem) if mapped else sem)
        im.write_png(vdir / f"{v.name}_instance.png", put(ins.astype(np.uint16)))
        base, dimmed = _overlay_base(v, frame, mapped)
        legend = instance_legend(shown, shown_sem, scene.instances, table) + ([UNSEEN_LEGEND] if dimmed else [])
        im.write_png(
            vdir / f"{v.name}_instance_overlay.png",
            with_legend(overlay(base, put(instance_colors(ins)), mask=put(ins > 0)), legend, "instances"),
        )
    if sem is not None and ins is not None and sem.shape == ins.shape:
        put = frame.labels_to_original if _at_model_size(sem, frame) else (lambda a: a)
        im.write_png(vdir / f"{v.name}_panoptic.png", put(im.encode_panoptic(sem, ins)))
    for k, mask in enumerate(v.text_masks.values()):
        m = (np.asarray(mask) > 0).astype(np.uint8) * 255
        im.write_png(vdir / f"{v.name}_text{k}.png", frame.labels_to_original(m) if _at_model_size(m, frame) else m)


def _cameras_json(scene: Scene, names: list[str]) -> dict:
    """cameras.json: the model-frame cameras, plus (when known) each view's original image and frame map."""
    data = scene.cameras.to_json(names)
    if scene.frames and len(scene.frames) == len(data["views"]):
        for view, frame in zip(data["views"], scene.frames):
            view["original"] = frame.to_json()
        data["output_frame"] = scene.output_frame
    else:
        data["output_frame"] = "model"
    return data


def write_bundle(
    scene: Scene,
    out_dir: str | Path,
    overwrite: bool = False,
    extra_files: dict[str, bytes] | None = None,
    inputs: Sequence[str | Path | None] = (),
) -> Path:
    """Write ``scene`` as a bundle at ``out_dir`` (atomically: temp dir + rename). Returns the path.

    ``overwrite`` replaces only a previous bundle, never one of ``inputs`` (the files the scene was made from) nor
    a path holding one (:func:`~siu3r_core.io.ownership.check_output`)."""
    out_dir = Path(out_dir)
    with atomic_directory(out_dir, overwrite=overwrite, kind=BUNDLE, inputs=inputs) as tmp:
        g = scene.gaussians
        info = write_ply(tmp / "scene.ply", scene.kept_gaussians, max_sh_degree=VIEWER_SH_DEGREE)
        if info.written != scene.num_gaussians:  # the writer dropped more: keep every count equal to the file's
            raise RuntimeError(f"scene.ply holds {info.written} Gaussians, the scene says {scene.num_gaussians}")
        if g.sh_degree > VIEWER_SH_DEGREE:
            write_ply(tmp / "scene_full.ply", g, max_sh_degree=None, drop_nonfinite=False, min_opacity=None)
        names = scene.view_names or [v.name for v in scene.views] or [f"view{i}" for i in range(len(scene.cameras))]
        cam_json = _cameras_json(scene, names)
        pose_notes = scene.provenance.pose_estimation or []
        if len(pose_notes) == len(cam_json["views"]):  # the same words as scene.json, next to the poses
            for view, note in zip(cam_json["views"], pose_notes):
                view["pose_estimation"] = note
        write_text_atomic(tmp / "cameras.json", json.dumps(cam_json, indent=1))
        _write_views(scene.views, tmp, scene)
        for rel, data in (extra_files or {}).items():
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        write_text_atomic(tmp / "scene.json", json.dumps(scene_json(scene), indent=1))
    return out_dir


def read_scene_json(bundle: str | Path) -> dict:
    bundle = Path(bundle)
    if not bundle.exists():
        raise BadInputError(bundle, "no such scene directory")
    if not bundle.is_dir():
        raise BadInputError(bundle, "is not a directory (expected a scene bundle)")
    path = bundle / "scene.json"
    if not path.is_file():
        raise BadInputError(bundle, "not a scene bundle: scene.json is missing")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BadInputError(path, f"invalid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise BadInputError(path, f"not a {FORMAT_NAME} file")
    if int(data.get("format_version", 0)) > FORMAT_VERSION:
        raise BadInputError(
            path, f"format version {data['format_version']} is newer than this siu3r understands ({FORMAT_VERSION})"
        )
    return data


def read_bundle(bundle: str | Path, load_views: bool = True) -> Scene:
    """Read a bundle back into a ``Scene``: the Gaussians of scene.ply (at full SH degree from scene_full.ply when
    present), checked against scene.json's count.

    Raises:
        BadInputError: a missing, truncated or inconsistent file.
    """
    bundle = Path(bundle)
    meta = read_scene_json(bundle)
    gaussians, ply_info = read_ply(bundle / "scene.ply")
    expected = meta.get("num_gaussians")
    cleaned = any("NaN/Inf" in w for w in ply_info.warnings)  # dropped on read, with a warning: not damage
    legacy = int(meta.get("format_version", 1)) < 2  # counted before the filter that scene.ply applies
    recount = False
    if isinstance(expected, int) and expected != len(gaussians) and not cleaned:
        if not (legacy and len(gaussians) < expected):
            raise BadInputError(
                bundle / "scene.ply",
                f"holds {len(gaussians)} Gaussians but scene.json says {expected} (a damaged bundle)",
            )
        recount = True
    full = bundle / "scene_full.ply"
    if full.is_file():
        from ..scene import renderable_mask

        full_g, _ = read_ply(full)
        if full_g.sh_degree > gaussians.sh_degree:
            full_g = full_g.filter(renderable_mask(full_g))  # the unfiltered set -> the scene.ply set
            if len(full_g) != len(gaussians):
                raise BadInputError(
                    full,
                    f"does not match scene.ply ({len(full_g)} renderable Gaussians, scene.ply has {len(gaussians)})",
                )
            gaussians = full_g
    cam_path = bundle / "cameras.json"
    if not cam_path.is_file():
        raise BadInputError(bundle, "not a scene bundle: cameras.json is missing")
    try:
        cam_json = json.loads(cam_path.read_text())
        cameras = Cameras.from_json(cam_json)
        frames = _frames_from_json(cam_json)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise BadInputError(cam_path, f"malformed cameras file ({exc})") from None
    names = [v.get("name", f"view{i}") for i, v in enumerate(cam_json["views"])]
    try:
        table = ClassTable.from_json(meta["classes"])
    except (KeyError, ValueError) as exc:
        raise BadInputError(bundle / "scene.json", f"bad class table ({exc})") from None
    views = []
    output_frame = str(cam_json.get("output_frame", "model")) if frames else "model"
    frame_by_name = dict(zip(names, frames)) if output_frame == "original" else {}
    if load_views:
        vdir = bundle / "views"
        for name in meta.get("views", names):
            rgb_p = vdir / f"{name}_rgb.png"
            if not rgb_p.is_file():
                continue
            v = ViewMaps(name, im.read_image_raw(rgb_p).astype(np.float32) / 255.0)
            if (vdir / f"{name}_depth.npy").is_file():
                v.depth = np.load(vdir / f"{name}_depth.npy", allow_pickle=False)
            if (vdir / f"{name}_semantic.png").is_file():
                v.semantic = im.read_image_raw(vdir / f"{name}_semantic.png").astype(np.int32)
            if (vdir / f"{name}_instance.png").is_file():
                v.instance = im.read_image_raw(vdir / f"{name}_instance.png").astype(np.int32)
            frame = frame_by_name.get(name)
            if frame is not None:  # maps on disk are in the photo's frame; in memory every map is the model's
                for attr in ("depth", "semantic", "instance"):
                    m = getattr(v, attr)
                    if m is not None and m.shape[:2] == (frame.original_height, frame.original_width):
                        setattr(v, attr, frame.original_to_model(m))
            views.append(v)
    instances = [InstanceInfo.from_json(d) for d in meta.get("instances", [])]
    if recount and gaussians.instance_label is not None:  # a version-1 bundle: counts of what scene.ply holds
        ids, counts = np.unique(gaussians.instance_label.cpu().numpy(), return_counts=True)
        per_id = dict(zip(ids.tolist(), counts.tolist()))
        for inst in instances:
            inst.num_gaussians = int(per_id.get(inst.id, 0))
    return Scene(
        gaussians=gaussians,
        cameras=cameras,
        class_table=table,
        instances=instances,
        text_queries=[TextQuery.from_json(d) for d in meta.get("text_queries", [])],
        views=views,
        view_names=names,
        provenance=meta.get("provenance", {}),
        edit_history=meta.get("edit_history", []),
        notes=meta.get("notes", []),
        frames=frames,
        output_frame=output_frame,
    )


def _frames_from_json(cam_json: dict) -> list[ImageFrame]:
    """Each view's original-image frame from cameras.json ([] for bundles that record none)."""
    views = cam_json["views"]
    if not views or not all("original" in v for v in views):
        return []
    return [ImageFrame.from_json(v["original"], v["width"], v["height"]) for v in views]
