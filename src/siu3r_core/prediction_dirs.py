"""The authors' prediction layout (reference §7): the sample directories their evaluator writes and reads,
and scoring such a directory; ground truth of a pair read from the processed dataset through ``SceneDir``.

One directory per sample ``<root>/<scan>_context<id1>_<id2>/``:

- ``rgb/<scan>_<tid>.png``, ``rgb_gt/<scan>_<tid>.png``: uint8 RGB, ``(x * 255).astype(uint8)``;
- ``depth/<scan>_<tid>.png``, ``depth_gt/...``: 16-bit PNG of ``int32(depth * DEPTH_SCALE)`` clipped to
  0..65535 (predicted depth is in the renderer's x10 units);
- ``{context,target}_seg_{pred,gt}/<scan>_{pred,gt}<vid>.png``: RGB-encoded ids
  ``id = R + 256 G + 65536 B = PANOPTIC_ID_DIVISOR * semantic + instance``; ``{context,target}_seg_pred/pred.json``
  is a list of ``{"id", "label_id" (1-based class), "score", ...}``.

Images and depth exist for all target views (contexts included). Pixels are decoded and encoded by
:mod:`siu3r_core.io.images`; the authors' quantisations are :func:`.metrics.image.authors_rgb_uint8` and
:func:`.metrics.depth.authors_depth_units`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from .classes import PANOPTIC_ID_DIVISOR
from .data.layout import SceneDir, read_val_pairs
from .errors import BadInputError, ParameterError
from .io.atomic import write_bytes_atomic, write_text_atomic
from .io.images import DEPTH_SCALE, encode_png, ids_to_rgb, read_depth_png, read_rgb8, rgb_to_ids, split_panoptic
from .metrics.depth import authors_depth_units
from .metrics.image import authors_rgb_uint8
from .metrics.sample import Sample, ScoredSegment, ViewSet, sample_key

_DIR_RE = re.compile(r"^(?P<scan>.+)_context(?P<ids>\d+(?:_\d+)*)$")


def _read_rgb(path: Path, where: str) -> np.ndarray:
    return read_rgb8(path, f"sample {where}")


def _read_depth(path: Path, where: str) -> np.ndarray:
    """[H, W] integer millimetres from a 16-bit (or 8-bit) single-channel PNG."""
    return read_depth_png(path, f"sample {where}", uint16_only=False)


def _read_pair(
    read: Callable[[Path, str], np.ndarray],
    pred_path: Path,
    gt_path: Path,
    what: str,
    where: str,
    preds: list,
    gts: list,
) -> None:
    """Read a predicted image and its ground truth (same size, else BadInputError) onto ``preds`` / ``gts``."""
    pr, gr = read(pred_path, where), read(gt_path, where)
    if pr.shape != gr.shape:
        raise BadInputError(
            gt_path, f"size {gr.shape[1::-1]} differs from the {what}'s {pr.shape[1::-1]} (sample {where})"
        )
    preds.append(pr)
    gts.append(gr)


def _read_ids(path: Path, where: str) -> np.ndarray:
    """[H, W] int64 ids of an RGB-encoded id PNG."""
    return rgb_to_ids(_read_rgb(path, where))


# ---------------------------------------------------------------------------- authors' layout
@dataclass
class SampleDir:
    """One sample directory of the authors' layout."""

    path: Path
    scene: str
    context_ids: list[int]

    @property
    def key(self) -> str:
        return sample_key(self.scene, self.context_ids)


def list_sample_dirs(root: str | Path) -> list[SampleDir]:
    """Sample directories under ``root`` (sorted by name, like the authors' evaluator)."""
    root = Path(root)
    if not root.is_dir():
        raise BadInputError(root, "prediction directory does not exist")
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        m = _DIR_RE.match(d.name)
        if m:
            out.append(SampleDir(d, m.group("scan"), [int(x) for x in m.group("ids").split("_")]))
    return out


def _view_id(name: str, scene: str, marker: str, where: Path) -> int:
    stem = Path(name).stem
    prefix = f"{scene}_{marker}"
    if not stem.startswith(prefix) or not stem[len(prefix) :].isdigit():
        raise BadInputError(where / name, f"unexpected file name (want {prefix}<frame id>.png)")
    return int(stem[len(prefix) :])


def _read_seg_set(sd: SampleDir, mode: str) -> tuple[ViewSet, ViewSet] | None:
    pred_dir, gt_dir = sd.path / f"{mode}_seg_pred", sd.path / f"{mode}_seg_gt"
    if not pred_dir.is_dir():
        return None
    items = sorted(p.name for p in pred_dir.glob("*.png"))
    if not items:
        return None
    ids, p_sem, p_inst, g_sem, g_inst = [], [], [], [], []
    for name in items:
        vid = _view_id(name, sd.scene, "pred", pred_dir)
        pid = _read_ids(pred_dir / name, sd.key)
        gt_name = f"{sd.scene}_gt{vid}.png"
        gpath = gt_dir / gt_name
        if not gpath.is_file():
            raise BadInputError(gpath, f"missing ground truth for {mode} view {vid} of sample {sd.key}")
        gid = _read_ids(gpath, sd.key)
        if pid.shape != gid.shape:
            raise BadInputError(
                gpath, f"size {gid.shape[::-1]} differs from the prediction's {pid.shape[::-1]} (sample {sd.key})"
            )
        ids.append(vid)
        for sems, insts, ids_ in ((p_sem, p_inst, pid), (g_sem, g_inst, gid)):
            sem, inst = split_panoptic(ids_)
            sems.append(sem)
            insts.append(inst)
    segments = None
    pj = pred_dir / "pred.json"
    if pj.is_file():
        try:
            raw = json.loads(pj.read_text())
            segments = [ScoredSegment(int(e["id"]), int(e["label_id"]), float(e["score"])) for e in raw]
        except (ValueError, KeyError, TypeError) as exc:
            raise BadInputError(pj, f"malformed pred.json ({exc}) (sample {sd.key})") from None
    stack = lambda xs: torch.from_numpy(np.stack(xs))  # noqa: E731
    pred = ViewSet(ids, semantic=stack(p_sem), instance=stack(p_inst), segments=segments)
    gt = ViewSet(ids, semantic=stack(g_sem), instance=stack(g_inst))
    return pred, gt


def read_sample_dir(sd: SampleDir) -> tuple[Sample, Sample]:
    """(prediction, ground truth) of one sample directory of the authors' layout.

    RGB is uint8 / 255 and depth is the PNG value / DEPTH_SCALE, as float32 (``png_encoded=True``).
    Raises BadInputError naming the sample on missing GT files or size mismatches.
    """
    where = sd.key
    rgb_dir, depth_dir = sd.path / "rgb", sd.path / "depth"
    target_ids: list[int] = []
    p_rgb, g_rgb, p_d, g_d = [], [], [], []
    names = sorted(p.name for p in rgb_dir.glob("*.png")) if rgb_dir.is_dir() else []
    if not names and depth_dir.is_dir():
        names = sorted(p.name for p in depth_dir.glob("*.png"))
    for name in names:
        vid = _view_id(name, sd.scene, "", sd.path)
        target_ids.append(vid)
        if rgb_dir.is_dir():
            _read_pair(_read_rgb, rgb_dir / name, sd.path / "rgb_gt" / name, "rendering", where, p_rgb, g_rgb)
        if depth_dir.is_dir():
            _read_pair(_read_depth, depth_dir / name, sd.path / "depth_gt" / name, "prediction", where, p_d, g_d)

    def rgb_t(xs):
        return torch.from_numpy(np.stack(xs)).to(torch.float32) / 255.0 if xs else None

    def depth_t(xs):
        return torch.from_numpy(np.stack(xs).astype(np.float32)) / DEPTH_SCALE if xs else None

    p_target = ViewSet(target_ids, rgb=rgb_t(p_rgb), depth=depth_t(p_d), png_encoded=True)
    g_target = ViewSet(target_ids, rgb=rgb_t(g_rgb), depth=depth_t(g_d), png_encoded=True)
    ctx = _read_seg_set(sd, "context")
    tgt = _read_seg_set(sd, "target")
    p_ctx, g_ctx = ctx if ctx else (ViewSet(sd.context_ids), ViewSet(sd.context_ids))
    if tgt:
        ps, gs = tgt
        if not target_ids:
            p_target, g_target = ViewSet(ps.view_ids, png_encoded=True), ViewSet(gs.view_ids, png_encoded=True)
        if ps.view_ids != p_target.view_ids:
            if sorted(ps.view_ids) != sorted(p_target.view_ids):
                raise BadInputError(
                    sd.path / "target_seg_pred",
                    f"target views {sorted(ps.view_ids)} differ from the rendered views {sorted(p_target.view_ids)} (sample {where})",
                )
            order = [ps.view_ids.index(v) for v in p_target.view_ids]
            ps, gs = ps.select(order), gs.select(order)
        p_target.semantic, p_target.instance, p_target.segments = ps.semantic, ps.instance, ps.segments
        g_target.semantic, g_target.instance = gs.semantic, gs.instance
    pred = Sample(sd.scene, sd.context_ids, p_ctx, p_target)
    gt = Sample(sd.scene, sd.context_ids, g_ctx, g_target)
    return pred, gt


def write_sample_dir(root: str | Path, pred: Sample, gt: Sample, render_scale: float = 10.0) -> Path:
    """Write one sample in the authors' layout (their encodings: uint8 truncation, x DEPTH_SCALE 16-bit depth
    saturating, RGB-encoded ids, ``pred.json`` with 1-based ``label_id``). Returns the sample directory.

    ``render_scale``: predicted depth is multiplied by it first (the authors' renderer works in x10 units).
    """
    d = Path(root) / gt.key
    name = gt.scene

    def rgb_u8(x: torch.Tensor) -> np.ndarray:
        return authors_rgb_uint8(x).numpy()

    def depth_u16(x: torch.Tensor, scale: float) -> np.ndarray:
        return authors_depth_units(x, scale).numpy().astype(np.uint16)

    t_p, t_g = pred.target, gt.target
    for i, vid in enumerate(t_g.view_ids):
        j = t_p.view_ids.index(vid)
        if t_p.rgb is not None and t_g.rgb is not None:
            write_bytes_atomic(d / "rgb" / f"{name}_{vid}.png", encode_png(rgb_u8(t_p.rgb[j])))
            write_bytes_atomic(d / "rgb_gt" / f"{name}_{vid}.png", encode_png(rgb_u8(t_g.rgb[i])))
        if t_p.depth is not None and t_g.depth is not None:
            write_bytes_atomic(d / "depth" / f"{name}_{vid}.png", encode_png(depth_u16(t_p.depth[j], render_scale)))
            write_bytes_atomic(d / "depth_gt" / f"{name}_{vid}.png", encode_png(depth_u16(t_g.depth[i], 1.0)))
    for mode, p_set, g_set in (("context", pred.context, gt.context), ("target", pred.target, gt.target)):
        if p_set.semantic is None or g_set.semantic is None:
            continue
        for i, vid in enumerate(g_set.view_ids):
            j = p_set.view_ids.index(vid)
            pid = (PANOPTIC_ID_DIVISOR * p_set.semantic[j] + p_set.instance[j]).numpy()
            gid = (PANOPTIC_ID_DIVISOR * g_set.semantic[i] + g_set.instance[i]).numpy()
            write_bytes_atomic(d / f"{mode}_seg_pred" / f"{name}_pred{vid}.png", encode_png(ids_to_rgb(pid)))
            write_bytes_atomic(d / f"{mode}_seg_gt" / f"{name}_gt{vid}.png", encode_png(ids_to_rgb(gid)))
        if p_set.segments is not None:
            table = [{"id": s.id, "label_id": s.label, "score": s.score} for s in p_set.segments]
            write_text_atomic(d / f"{mode}_seg_pred" / "pred.json", json.dumps(table, indent=4))
    return d


# ------------------------------------------------------------------ ground truth (processed layout)
def read_processed_views(
    scene_dir: str | Path, frame_ids: Sequence[int], rgb: bool = True, depth: bool = True, seg: bool = True
) -> ViewSet:
    """Ground truth of some frames of a processed scene (read through :class:`~siu3r_core.data.layout.SceneDir`).

    Pixels with instance 0 are void (semantic 0), as in the authors' GT (segments come from instance masks).
    """
    scene_dir = Path(scene_dir)
    where = scene_dir.name
    if not scene_dir.is_dir():
        raise BadInputError(scene_dir, "scene directory does not exist")
    scene = SceneDir(scene_dir)
    rgbs, depths, sems, insts = [], [], [], []
    size = None

    def check(shape: tuple[int, int], path: Path) -> None:
        nonlocal size
        if size is None:
            size = shape
        elif shape != size:
            raise BadInputError(
                path, f"size {shape[::-1]} differs from {size[::-1]} of the other views (scene {where})"
            )

    for fid in frame_ids:
        if rgb:
            img = scene.color(fid)
            check(img.shape[:2], scene.color_path(fid))
            rgbs.append(img)
        if depth:
            dm = scene.depth(fid)
            check(dm.shape[:2], scene.depth_path(fid))
            depths.append(dm)
        if seg:
            s, i = scene.panoptic(fid)
            check(s.shape[:2], scene.panoptic_path(fid))
            sems.append(np.where(i == 0, 0, s))  # void where no instance (reference §5.4)
            insts.append(i)
    return ViewSet(
        list(frame_ids),
        rgb=torch.from_numpy(np.stack(rgbs)).to(torch.float32) / 255.0 if rgbs else None,
        depth=torch.from_numpy(np.stack(depths)) if depths else None,
        semantic=torch.from_numpy(np.stack(sems)) if sems else None,
        instance=torch.from_numpy(np.stack(insts)) if insts else None,
    )


def load_gt_sample(scene_dir: str | Path, context_ids: Sequence[int], target_ids: Sequence[int]) -> Sample:
    """Ground-truth ``Sample`` of one pair from the processed layout (``val_pair.json`` entry: the scene
    directory, ``context_ids``, ``target_ids``). Target views not listed get the contexts prepended, so
    ``target`` always holds every view the protocols may need."""
    scene_dir = Path(scene_dir)
    ctx = [int(i) for i in context_ids]
    tgt = [int(i) for i in target_ids] or list(ctx)
    tgt = [c for c in ctx if c not in tgt] + tgt
    target = read_processed_views(scene_dir, tgt)
    context = target.select([tgt.index(c) for c in ctx])
    return Sample(scene_dir.name, ctx, context, target)


# ----------------------------------------------------------------------------------- coverage
@dataclass
class Coverage:
    """Which samples of the split a prediction set covers."""

    expected: int
    found: int
    missing: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"expected": self.expected, "found": self.found, "missing": self.missing, "extra": self.extra}


def check_coverage(dirs: Sequence[SampleDir], pairs: Sequence[dict] | None, allow_missing: bool) -> Coverage:
    """Compare the sample directories with the split's pairs; error on missing samples unless ``allow_missing``."""
    found = {d.key for d in dirs}
    if pairs is None:
        return Coverage(len(found), len(found))
    want = [sample_key(p["scan"], p["context_ids"]) for p in pairs]
    missing = [k for k in want if k not in found]
    extra = sorted(found - set(want))
    cov = Coverage(len(want), len(want) - len(missing), missing, extra)
    if missing and not allow_missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise ParameterError(
            "allow_missing",
            f"the predictions cover {cov.found}/{cov.expected} samples of the "
            f"split; missing: {', '.join(missing[:3])}{more} (pass "
            "{allow_missing} to score the rest)",
        )
    return cov


# ------------------------------------------------------------------------------------ scoring
def score_prediction_dir(
    root: str | Path,
    protocols: Sequence[str] = ("official",),
    pairs: Sequence[dict] | str | Path | None = None,
    allow_missing: bool = False,
    limit: int | None = None,
    lpips=None,
    lpips_status: str | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Score a prediction directory in the authors' layout.

    Returns ``{"results": {protocol: results dict}, "rows": {protocol: per-sample rows},
    "coverage": {...}}``. Only samples listed in ``pairs`` are scored when pairs are given.
    Note: the PNG encodings (uint8 truncation, 16-bit depth saturation) are already in the files, so the
    corrected protocol cannot undo them here; it fixes the other quirks.
    """
    from .metrics.accumulate import MultiScorer

    dirs = list_sample_dirs(root)
    if isinstance(pairs, (str, Path)):
        pairs = read_val_pairs(pairs)
    cov = check_coverage(dirs, pairs, allow_missing)
    if pairs is not None:
        want = {sample_key(p["scan"], p["context_ids"]) for p in pairs}
        dirs = [d for d in dirs if d.key in want]
    if not dirs:
        raise BadInputError(root, "no sample directories (<scan>_context<id1>_<id2>) to score")
    if limit is not None:
        dirs = dirs[: max(0, int(limit))]
    scorer = MultiScorer(protocols, lpips=lpips, lpips_status=lpips_status)
    want_targets = {sample_key(p["scan"], p["context_ids"]): p.get("target_ids") for p in pairs or []}
    for i, sd in enumerate(dirs):
        pred, gt = read_sample_dir(sd)
        expected = want_targets.get(sd.key)
        if expected and sorted(expected) != sorted(gt.target.view_ids):
            raise BadInputError(
                sd.path,
                f"sample {sd.key} has target views {sorted(gt.target.view_ids)}, the split lists {sorted(expected)}",
            )
        scorer.update(pred, gt)
        if progress is not None:
            progress(i + 1, len(dirs), sd.key)
    return {
        "results": scorer.compute(),
        "rows": {name: s.rows() for name, s in scorer.scorers.items()},
        "coverage": cov.to_json(),
    }
