"""Raw ScanNet scene -> processed layout (256x256 crops, panoptic PNGs, iou.pt) and validation pairs.

Geometry of the crop (pixel (x, y) has its centre at (x + 0.5, y + 0.5)): the colour image is resized so that its
shorter side is ``size`` (per-axis scale sx = W'/W, sy = H'/H, so K rows scale exactly), then centre-cropped
(cx, cy shift by the crop offset). Depth and label images are resampled by nearest neighbour *through the camera
model*: each output pixel's ray is looked up in the depth (label) image with that image's own intrinsics. With
ScanNet's registered depth at another resolution this is the exact nearest sample; when all images share the
colour camera it reduces to resize + crop.
Frames are renumbered 0..N-1 (``frames.json`` maps them to raw frame indices) so ``iou.pt`` stays compact while
keeping the authors' "indexed by frame id" convention.
"""

from __future__ import annotations

import shutil
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from ..classes import PANOPTIC_ID_DIVISOR
from ..errors import BadInputError, ParameterError
from ..prepare_options import ScannetPrepareOptions
from . import layout
from .pairs import pairwise_iou, sample_val_pairs
from .scannet_raw import ExportedFrames, LabelSource, SensReader, map_labels, read_label_table

LABEL_TABLE_NAME = "scannetv2-labels.combined.tsv"


def crop_geometry(width: int, height: int, size: int) -> tuple[int, int, int, int]:
    """(resized W, resized H, left, top) for shorter-side-to-``size`` then centre crop."""
    s = size / min(width, height)
    w2, h2 = max(size, int(round(width * s))), max(size, int(round(height * s)))
    return w2, h2, (w2 - size) // 2, (h2 - size) // 2


def crop_intrinsics(k: np.ndarray, width: int, height: int, size: int) -> np.ndarray:
    """[3,3] pixel K of the raw colour image -> K of the size x size crop."""
    w2, h2, left, top = crop_geometry(width, height, size)
    out = np.eye(3)
    sx, sy = w2 / width, h2 / height
    out[0, 0], out[0, 2] = k[0, 0] * sx, k[0, 2] * sx - left
    out[1, 1], out[1, 2] = k[1, 1] * sy, k[1, 2] * sy - top
    return out


def resize_crop_color(rgb: np.ndarray, size: int) -> np.ndarray:
    """Shorter side to ``size`` (area filter when shrinking, Lanczos when enlarging), centre crop."""
    h, w = rgb.shape[:2]
    w2, h2, left, top = crop_geometry(w, h, size)
    interp = cv2.INTER_AREA if w2 < w else cv2.INTER_LANCZOS4
    out = cv2.resize(rgb, (w2, h2), interpolation=interp) if (w2, h2) != (w, h) else rgb
    return np.ascontiguousarray(out[top : top + size, left : left + size])


def sample_nearest(img: np.ndarray, k_src: np.ndarray, k_dst: np.ndarray, size: int) -> np.ndarray:
    """Resample ``img`` (camera K_src) onto the size x size output camera K_dst, nearest neighbour, same pose."""
    h, w = img.shape[:2]
    xs = (np.arange(size) + 0.5 - k_dst[0, 2]) / k_dst[0, 0]
    ys = (np.arange(size) + 0.5 - k_dst[1, 2]) / k_dst[1, 1]
    u = np.floor(xs * k_src[0, 0] + k_src[0, 2]).astype(np.int64)
    v = np.floor(ys * k_src[1, 1] + k_src[1, 2]).astype(np.int64)
    ok_u, ok_v = (u >= 0) & (u < w), (v >= 0) & (v < h)
    out = img[np.clip(v, 0, h - 1)[:, None], np.clip(u, 0, w - 1)[None, :]]
    out = np.where(ok_v[:, None] & ok_u[None, :], out, 0)
    return out


@dataclass
class SceneSummary:
    scene: str
    frames_written: int = 0
    frames_skipped_pose: int = 0
    frames_skipped_other: int = 0
    seconds: float = 0.0
    skipped_existing: bool = False
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return dict(self.__dict__)


def _scale_k(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    out = np.asarray(k, float)[:3, :3].copy()
    out[0] *= sx
    out[1] *= sy
    out[2] = [0, 0, 1]
    return out


def panoptic_from_labels(semantic: np.ndarray, raw_instance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Semantic (0..20) and raw instance (object id + 1) -> (semantic, instance) as written.

    The instance id is the raw ScanNet value (so ScanRefer's object_id + 1 is the panoptic instance). Unlabelled
    pixels get instance 0; a thing pixel without an instance becomes unlabelled (it cannot form a segment).
    """
    sem = semantic.astype(np.int64).copy()
    ins = raw_instance.astype(np.int64).copy()
    ins[sem == 0] = 0
    orphan = (ins == 0) & (sem > 2)
    sem[orphan] = 0
    if ins.max(initial=0) >= PANOPTIC_ID_DIVISOR:
        raise ValueError(
            f"instance ids >= {PANOPTIC_ID_DIVISOR} cannot be encoded as {PANOPTIC_ID_DIVISOR}*semantic + instance"
        )
    return sem, ins


def find_label_table(raw_dir: Path, explicit: Path | None) -> Path:
    if explicit is not None:
        return explicit
    for d in (raw_dir, raw_dir.parent, raw_dir / ".."):
        if (d / LABEL_TABLE_NAME).is_file():
            return d / LABEL_TABLE_NAME
    raise ParameterError("labels", "label table not found (pass {labels})", raw_dir / LABEL_TABLE_NAME)


def prepare_scene(
    raw_scene_dir: str | Path,
    out_scene_dir: str | Path,
    label_table: dict[int, int],
    size: int = 256,
    frame_skip: int = 10,
    iou_stride: int = 4,
    warn: Callable[[str], None] | None = None,
) -> SceneSummary:
    """Convert one raw scene (``.sens`` or exported folders + label zips) into the processed layout.

    Never touches the raw files. Frames with a non-finite pose are skipped (and counted). Resumable: a scene
    whose output carries the completion marker is skipped; a partial output of ours is rebuilt.
    """
    raw_scene_dir, out_scene_dir = Path(raw_scene_dir), Path(out_scene_dir)
    scene = raw_scene_dir.name
    summary = SceneSummary(scene)
    t0 = time.perf_counter()
    if layout.SceneDir(out_scene_dir).is_complete():
        done = layout.read_json(out_scene_dir / layout.DONE_FILE)
        settings = {"size": size, "frame_skip": frame_skip}
        if {k: done.get(k) for k in settings} != settings:
            raise ParameterError(
                "out",
                f"already prepared with {dict((k, done.get(k)) for k in settings)}, not "
                f"{settings}; choose another {{out}}",
                out_scene_dir,
            )
        summary.skipped_existing = True
        summary.frames_written = int(done.get("frames_written", 0))
        return summary
    if out_scene_dir.exists():  # our own unfinished output from an interrupted run
        shutil.rmtree(out_scene_dir)
    if not raw_scene_dir.is_dir():
        raise BadInputError(raw_scene_dir, "scene folder not found")
    sens_path = raw_scene_dir / f"{scene}.sens"
    labels = LabelSource(raw_scene_dir, scene)
    writer = layout.FrameWriter(out_scene_dir)
    depths, poses, raw_ids = [], [], []
    k_out = None
    try:
        if sens_path.is_file():
            reader = SensReader(sens_path)
            hdr = reader.header
            k_color, k_depth = hdr.intrinsic_color[:3, :3], hdr.intrinsic_depth[:3, :3]
            cw, chh = hdr.color_width, hdr.color_height

            def frames():
                for fr in reader.frames(every=frame_skip):
                    yield (
                        fr.index,
                        fr.camera_to_world,
                        lambda fr=fr: reader.decode_color(fr),
                        lambda fr=fr: reader.decode_depth(fr),
                    )
        else:
            exp = ExportedFrames(raw_scene_dir)
            k_color = exp.k_color[:3, :3]
            k_depth = exp.k_depth[:3, :3] if exp.k_depth is not None else None
            first = exp.color(exp.ids[0]) if exp.ids else None
            if first is None:
                raise BadInputError(raw_scene_dir / "color", "no frames")
            chh, cw = first.shape[:2]

            def frames():
                for i in exp.ids:
                    if i % frame_skip:
                        continue
                    yield i, exp.pose(i), lambda i=i: exp.color(i), lambda i=i: exp.depth(i)

        k_out = crop_intrinsics(k_color, cw, chh, size)
        writer.write_intrinsics(k_out)
        for raw_index, pose, get_color, get_depth in frames():
            if not np.isfinite(pose).all() or abs(np.linalg.det(pose[:3, :3]) - 1) > 1e-2:
                summary.frames_skipped_pose += 1
                continue
            try:
                rgb = get_color()
                if rgb.shape[:2] != (chh, cw):
                    raise BadInputError(sens_path, f"frame {raw_index}: colour size {rgb.shape[:2]} differs")
                dep = get_depth()
                lab = labels.read("label-filt", raw_index)
                ins = labels.read("instance-filt", raw_index)
            except BadInputError as exc:
                summary.frames_skipped_other += 1
                summary.warnings.append(str(exc))
                if warn:
                    warn(f"{scene}: skipping frame {raw_index}: {exc}")
                continue
            kd = k_depth if k_depth is not None else _scale_k(k_color, dep.shape[1] / cw, dep.shape[0] / chh)
            depth_out = sample_nearest(dep, kd, k_out, size)
            k_lab = _scale_k(k_color, lab.shape[1] / cw, lab.shape[0] / chh)
            k_ins = _scale_k(k_color, ins.shape[1] / cw, ins.shape[0] / chh)
            sem = map_labels(sample_nearest(lab, k_lab, k_out, size), label_table)
            inst = sample_nearest(ins, k_ins, k_out, size)
            try:
                sem, inst = panoptic_from_labels(sem, inst)
            except ValueError as exc:
                raise BadInputError(
                    raw_scene_dir / f"{scene}_2d-instance-filt.zip", f"frame {raw_index}: {exc}"
                ) from exc
            fid = len(raw_ids)
            writer.write_frame(fid, resize_crop_color(rgb, size), depth_out, pose, sem, inst)
            # the IoU uses the depth exactly as stored (mm quantised)
            depths.append(layout.depth_to_png_units(depth_out).astype(np.float32) / layout.DEPTH_SCALE)
            poses.append(pose)
            raw_ids.append(int(raw_index))
    finally:
        labels.close()
    if not raw_ids:
        raise BadInputError(raw_scene_dir, "no usable frames (all poses invalid or frames unreadable)")
    iou = pairwise_iou(np.stack(depths), k_out, np.stack(poses), stride=iou_stride)
    layout.save_iou(out_scene_dir / layout.IOU_FILE, iou)
    layout.write_json(out_scene_dir / layout.FRAMES_FILE, {"raw_frame_index": raw_ids, "frame_skip": frame_skip})
    summary.frames_written = len(raw_ids)
    summary.seconds = round(time.perf_counter() - t0, 3)
    layout.SceneDir(out_scene_dir).mark_complete({**summary.to_json(), "size": size, "frame_skip": frame_skip})
    return summary


def write_val_pairs(
    out_root: str | Path,
    split: str = "val",
    pairs_per_scene: int = 6,
    seed: int = 0,
    num_extra_targets: int = 4,
    min_gap: int = 10,
    max_gap: int = 100,
) -> list[dict]:
    """(Re)build ``val_pair.json`` from every complete scene of ``split``; deterministic per seed."""
    out_root = Path(out_root)
    pairs: list[dict] = []
    for name in layout.list_scenes(out_root, split):
        sd = layout.SceneDir(out_root / split / name)
        if not (sd.path / layout.IOU_FILE).is_file():
            continue
        rng = np.random.default_rng([seed, _stable_id(name)])
        pairs += sample_val_pairs(
            name,
            sd.iou().numpy(),
            sd.frame_ids(),
            rng,
            pairs_per_scene,
            num_extra_targets=num_extra_targets,
            min_gap=min_gap,
            max_gap=max_gap,
        )
    layout.write_json(out_root / layout.VAL_PAIR_FILE, pairs)
    return pairs


def _stable_id(name: str) -> int:
    """A process-independent integer for a scene name (Python's hash() is salted)."""
    return zlib.crc32(name.encode("utf-8"))


def discover_scenes(raw_dir: Path, split: str, scenes: list[str] | None) -> tuple[Path, list[str]]:
    """The folder holding scene dirs (``raw_dir/scans`` or ``raw_dir``) and the scene names to convert."""
    scans = raw_dir / "scans" if (raw_dir / "scans").is_dir() else raw_dir
    if not scans.is_dir():
        raise BadInputError(raw_dir, "raw ScanNet folder not found")
    if scenes:
        missing = [s for s in scenes if not (scans / s).is_dir()]
        if missing:
            raise BadInputError(scans / missing[0], "scene folder not found")
        return scans, list(scenes)
    split_file = next(
        (
            p
            for p in (raw_dir / f"scannetv2_{split}.txt", raw_dir / "Tasks" / "Benchmark" / f"scannetv2_{split}.txt")
            if p.is_file()
        ),
        None,
    )
    if split_file is not None:
        names = [ln.strip() for ln in split_file.read_text().splitlines() if ln.strip()]
        return scans, [n for n in names if (scans / n).is_dir()]
    names = sorted(p.name for p in scans.iterdir() if p.is_dir() and p.name.startswith("scene"))
    if not names:
        raise BadInputError(scans, "no scene folders found")
    return scans, names


def _prepare_job(args: tuple) -> dict:
    """One scene in a worker process; a bad scene's error travels back with the result (``BadInputError`` is
    picklable) and is raised in the parent, so the first bad scene stops the run with its own message."""
    raw_scene, out_scene, table, size, frame_skip = args
    try:
        return prepare_scene(raw_scene, out_scene, table, size=size, frame_skip=frame_skip).to_json()
    except BadInputError as exc:
        return {"error": exc}


def prepare_scannet(
    raw_dir: str | Path,
    out: str | Path,
    options: ScannetPrepareOptions | None = None,
    on_scene: Callable[[int, int, dict], None] | None = None,
) -> dict:
    """``siu3r prepare scannet`` as one call: the raw scenes of ``raw_dir`` (a ScanNet release or its ``scans/``)
    into ``out/<split>/``, ``options.workers`` scenes at a time, then ``val_pair.json`` for the val split.

    Checked before any scene is read: ``out`` is never the raw data nor inside it and can be written. Scenes that
    are already complete are skipped (``skipped_existing``). ``on_scene(done, total, summary)`` after each scene.
    Returns ``{"out", "split", "scenes": [summary...], "val_pairs": count | None}``.
    """
    from concurrent.futures import ProcessPoolExecutor

    from ..io.atomic import check_output_writable
    from ..io.ownership import check_not_input

    options = options or ScannetPrepareOptions()
    raw_dir, out = Path(raw_dir), Path(out)
    check_not_input(out, [raw_dir, options.labels], may_hold_inputs=True)  # scenes go to OUT, never to raw data
    check_output_writable(out)
    if not raw_dir.exists():
        raise BadInputError(raw_dir, "raw ScanNet folder not found")
    scans, names = discover_scenes(raw_dir, options.split, list(options.scenes) or None)
    table = read_label_table(find_label_table(raw_dir, options.labels))
    jobs = [(scans / n, out / options.split / n, table, options.size, options.frame_skip) for n in names]
    summaries: list[dict] = []

    def done(summary: dict) -> None:
        if "error" in summary:
            raise summary["error"]
        summaries.append(summary)
        if on_scene is not None:
            on_scene(len(summaries), len(jobs), summary)

    if options.workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=options.workers) as pool:
            for summary in pool.map(_prepare_job, jobs):
                done(summary)
    else:
        for job in jobs:
            done(_prepare_job(job))
    pairs = write_val_pairs(out, "val", options.pairs_per_scene, options.seed) if options.split == "val" else None
    return {
        "out": str(out),
        "split": options.split,
        "scenes": summaries,
        "val_pairs": None if pairs is None else len(pairs),
    }
