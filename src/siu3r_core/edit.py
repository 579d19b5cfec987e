"""3D editing of an understood scene bundle: remove, recolor, move, extract, duplicate (+ refill after remove).

Every Gaussian carries an instance id and a class, so a selection is exact. Edits never touch the input bundle:
the result is a new bundle with updated instances, an edit history entry and re-rendered views (plus
before/after PNGs side by side).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .edit_options import (
    INPAINT_METHODS,
    OPERATION_OPTIONS,
    OPERATIONS,
    PIVOTS,
    DuplicateOptions,
    MoveOptions,
    RecolorOptions,
    RemoveOptions,
    SelectionOptions,
)
from .errors import BadInputError, ParameterError
from .io.bundle import read_bundle, write_bundle
from .io.images import float_to_uint8
from .io.ownership import check_output
from .options import check_choice
from .scene import Scene, renderable_mask, summarize_instances
from .sh import SH_C0
from .types import Gaussians


@dataclass
class Selection:
    mask: torch.Tensor  # [N] bool
    ids: list[int]
    how: str
    note: str = ""


def _require_labels(scene: Scene, bundle: Path) -> None:
    if scene.gaussians.instance_label is None or not bool((scene.gaussians.instance_label > 0).any()):
        raise BadInputError(bundle, "the scene has no instance labels to select from")


def select(
    scene: Scene,
    bundle: Path,
    ids: Sequence[int] = (),
    class_name: str | None = None,
    text: str | None = None,
    encoder=None,
) -> Selection:
    """Gaussians of the given instance ids, of a class, or of the instance a sentence refers to."""
    _require_labels(scene, bundle)
    given = sum(bool(x) for x in (list(ids), class_name, text))
    if given != 1:
        raise ParameterError(["ids", "class_name", "text"], "select with exactly one of {ids}, {class_name} or {text}")
    labels = scene.gaussians.instance_label
    valid = sorted(int(i) for i in torch.unique(labels).tolist() if i > 0)
    names = {i.id: i.class_name for i in scene.instances}
    if ids:
        unknown = [i for i in ids if i not in valid]
        if unknown:
            listing = ", ".join(f"{i} ({names.get(i, '?')})" for i in valid)
            raise BadInputError(bundle, f"unknown instance id(s) {unknown}; valid ids: {listing}")
        chosen, how, note = sorted(set(int(i) for i in ids)), "id", ""
    elif class_name:
        info = scene.class_table.by_name(class_name)
        if info is None:
            raise BadInputError(None, f"unknown class {class_name!r}; classes: {', '.join(scene.class_table.names)}")
        chosen = [i.id for i in scene.instances if i.class_id == info.id and i.id in valid]
        if not chosen:
            present = sorted({i.class_name for i in scene.instances})
            raise BadInputError(bundle, f"no {class_name} in this scene (present: {', '.join(present)})")
        how, note = "class", ""
    else:
        chosen, note = _select_text(scene, bundle, text, encoder)
        how = "text"
    mask = torch.isin(labels, torch.tensor(chosen, dtype=labels.dtype))
    if not bool(mask.any()):
        raise BadInputError(bundle, "the selection is empty")
    return Selection(mask, chosen, how, note)


def _select_text(scene: Scene, bundle: Path, text: str, encoder) -> tuple[list[int], str]:
    for q in scene.text_queries:  # the bundle already answered this sentence at inference time
        if q.text.strip().lower() == text.strip().lower() and q.instance_id > 0:
            return q.ids, f"matched by the stored text query ({q.method}{', ' + q.relation if q.relation else ''})"
    if not scene.instances:
        raise BadInputError(bundle, f"text {text!r} matches nothing: the scene has no instances")
    if encoder is None:
        from .text import get_text_encoder

        encoder = get_text_encoder("minilm")
    from .text.class_match import match_class
    from .text.referral import resolve_in_scene

    ref = resolve_in_scene(scene, text, encoder)  # a relational sentence ("the chair on the right"), in 3D
    if ref is not None:
        if not ref.matched:
            raise BadInputError(bundle, f"text {text!r}: no match: {ref.reason}")
        return ref.instance_ids, ref.note
    cid, _, note = match_class(text, encoder, scene.class_table, {i.class_id for i in scene.instances})
    if cid is None:
        raise BadInputError(bundle, f"text {text!r}: {note}")
    best = max((i for i in scene.instances if i.class_id == cid), key=lambda i: i.score)
    return [best.id], note


# ---------------------------------------------------------------------------------------------------- operations
def remove(g: Gaussians, sel: Selection) -> Gaussians:
    return g.filter(~sel.mask)


def extract(g: Gaussians, sel: Selection) -> Gaussians:
    return g.filter(sel.mask)


def parse_hex_color(text: str) -> np.ndarray:
    t = text.strip().lstrip("#")
    if len(t) != 6 or any(c not in "0123456789abcdefABCDEF" for c in t):
        raise ParameterError("color", f"{{color}} must look like #RRGGBB, got {text!r}")
    return np.array([int(t[i : i + 2], 16) for i in (0, 2, 4)], dtype=np.float64) / 255.0


def hue_rotation_matrix(degrees: float) -> torch.Tensor:
    """Rotation of RGB about the grey axis by ``degrees`` (a linear map, so it applies to every SH band)."""
    a = math.radians(degrees)
    k = np.ones(3) / math.sqrt(3.0)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    r = np.eye(3) + math.sin(a) * kx + (1 - math.cos(a)) * kx @ kx
    return torch.tensor(r)


def recolor(g: Gaussians, sel: Selection, color: str | None = None, hue_shift: float | None = None) -> Gaussians:
    """New colour keeping the shading (per-Gaussian brightness relative to the object's mean), or a hue shift.

    ``--color``: DC set to target x shading; higher bands scaled per channel by target / mean colour.
    ``--hue-shift``: every band rotated about the grey axis (exactly consistent across view directions).
    """
    if (color is None) == (hue_shift is None):
        raise ParameterError(["color", "hue_shift"], "recolor needs exactly one of {color} or {hue_shift}")
    sh = g.sh.clone().double()
    idx = torch.nonzero(sel.mask).flatten()
    if hue_shift is not None:
        m = hue_rotation_matrix(hue_shift)
        sh[idx] = sh[idx] @ m.T
    else:
        target = torch.tensor(parse_hex_color(color))
        rgb = (sh[idx, 0] * SH_C0 + 0.5).clamp(0, 1)
        lum = rgb @ torch.tensor([0.2126, 0.7152, 0.0722], dtype=torch.float64)
        shade = (lum / lum.mean().clamp_min(1e-6)).clamp(0, 3)[:, None]
        new_rgb = (target[None] * shade).clamp(0, 1)
        sh[idx, 0] = (new_rgb - 0.5) / SH_C0
        if sh.shape[1] > 1:
            factor = target / rgb.mean(0).clamp_min(0.05)
            sh[idx, 1:] = sh[idx, 1:] * factor[None, None].clamp(0, 4)
    return replace(g, sh=sh.to(g.sh.dtype))


def euler_rotation(rx: float, ry: float, rz: float) -> torch.Tensor:
    """R = Rz @ Ry @ Rx from degrees (applied x first), in the scene frame."""
    x, y, z = (math.radians(v) for v in (rx, ry, rz))
    rxm = torch.tensor([[1, 0, 0], [0, math.cos(x), -math.sin(x)], [0, math.sin(x), math.cos(x)]], dtype=torch.float64)
    rym = torch.tensor([[math.cos(y), 0, math.sin(y)], [0, 1, 0], [-math.sin(y), 0, math.cos(y)]], dtype=torch.float64)
    rzm = torch.tensor([[math.cos(z), -math.sin(z), 0], [math.sin(z), math.cos(z), 0], [0, 0, 1]], dtype=torch.float64)
    return rzm @ rym @ rxm


def floor_plane(scene: Scene) -> tuple[np.ndarray, float] | None:
    """Least-squares plane n.x + d = 0 through the floor segment's Gaussians (RANSAC-trimmed); n points up
    (towards the cameras)."""
    info = scene.class_table.by_name("floor")
    g = scene.gaussians
    if info is None or g.semantic_label is None:
        return None
    pts = g.means[g.semantic_label == info.id].detach().double().numpy()
    if len(pts) < 50:
        return None
    rng = np.random.default_rng(0)
    best, best_in = None, -1
    scale = np.median(np.linalg.norm(pts - np.median(pts, 0), axis=1)) + 1e-9
    for _ in range(200):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        inl = np.abs((pts - a) @ n) < 0.02 * scale + 1e-3
        if inl.sum() > best_in:
            best, best_in = inl, int(inl.sum())
    sub = pts[best]
    c = sub.mean(0)
    n = np.linalg.svd(sub - c)[2][-1]
    cams = scene.cameras.centers().double().numpy()
    if np.mean((cams - c) @ n) < 0:
        n = -n
    return n, float(-n @ c)


def move(
    scene: Scene,
    sel: Selection,
    translate: Sequence[float] = (0, 0, 0),
    rotate_deg: Sequence[float] = (0, 0, 0),
    around: str = "centroid",
    snap_to_floor: bool = False,
    rotate_sh: bool = True,
) -> tuple[Gaussians, list[str]]:
    """Rigid transform of the selection (SH rotated exactly); optionally rest it on the floor plane."""
    g = scene.gaussians
    notes = []
    check_choice("around", around, PIVOTS)
    part = g.filter(sel.mask)
    r = euler_rotation(*rotate_deg).to(part.means.dtype)
    pivot = part.means.double().mean(0).to(part.means.dtype) if around == "centroid" else torch.zeros(3)
    t = torch.as_tensor(translate, dtype=part.means.dtype)
    moved = part.transformed(r, pivot + t - r @ pivot, rotate_sh=rotate_sh)
    if snap_to_floor:
        plane = floor_plane(scene)
        if plane is None:
            raise ParameterError("snap_to_floor", "{snap_to_floor}: the scene has no floor segment to rest on")
        n, d = plane
        heights = moved.means.double().numpy() @ n + d
        low = float(np.percentile(heights, 1))
        shift = torch.tensor(-low * n, dtype=moved.means.dtype)
        moved = replace(moved, means=moved.means + shift)
        notes.append(f"snapped to the floor plane (moved {abs(low):.3f} along its normal)")
    _check_finite_positions(moved.means, ["translate", "rotate_deg"] if any(rotate_deg) else ["translate"])
    means = g.means.clone()
    quats, sh = g.quats.clone(), g.sh.clone()
    means[sel.mask], quats[sel.mask], sh[sel.mask] = moved.means, moved.quats, moved.sh
    return replace(g, means=means, quats=quats, sh=sh), notes


def _check_finite_positions(means: torch.Tensor, params: list[str]) -> None:
    """Refuse a move whose result does not fit float32 (the PLY's type): inf/NaN positions would be dropped on
    write, deleting the object while the edit reports success."""
    if not torch.isfinite(means).all():
        named = " / ".join("{" + p + "}" for p in params)
        raise ParameterError(
            params,
            f"{named}: the moved Gaussians' positions are not finite in float32 (largest "
            "magnitude 3.4e38); give a smaller move",
        )


def duplicate(g: Gaussians, sel: Selection, translate: Sequence[float]) -> tuple[Gaussians, dict[int, int]]:
    """Copies of the selected instances, translated, each with a fresh instance id."""
    part = g.filter(sel.mask)
    t = torch.as_tensor(translate, dtype=part.means.dtype)
    part = replace(part, means=part.means + t)
    _check_finite_positions(part.means, ["translate"])
    next_id = int(g.instance_label.max()) + 1
    mapping = {}
    new_labels = part.instance_label.clone()
    for old in sorted(set(part.instance_label.tolist())):
        mapping[old] = next_id
        new_labels[part.instance_label == old] = next_id
        next_id += 1
    part = replace(part, instance_label=new_labels)
    return Gaussians.concat([g, part]), mapping


# ---------------------------------------------------------------------------------------------------- bundle I/O
@dataclass
class EditResult:
    scene: Scene
    out: Path
    selected: list[int]
    gaussians_before: int
    gaussians_after: int
    notes: list[str] = field(default_factory=list)
    holes: list[dict] = field(default_factory=list)

    def to_json(self, op: str) -> dict:
        """The edit's summary as ``siu3r edit OP --json`` prints it."""
        return {
            "op": op,
            "out": str(self.out),
            "selected_ids": self.selected,
            "gaussians_before": self.gaussians_before,
            "gaussians_after": self.gaussians_after,
            "instances": [i.to_json() for i in self.scene.instances],
            "notes": self.notes,
            "holes": self.holes,
        }


def history_entry(op: str, sel: Selection, params: dict, **extra) -> dict:
    """One ``scene.json`` ``edit_history`` record: the operation, what it selected, its parameters, when."""
    return {
        "op": op,
        "selection": {"how": sel.how, "ids": sel.ids, "gaussians": int(sel.mask.sum())},
        "params": params,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "note": sel.note,
        **extra,
    }


def finish(
    scene: Scene,
    new_g: Gaussians,
    op: str,
    params: dict,
    sel: Selection,
    out: Path,
    overwrite: bool,
    notes: list[str] | None = None,
    extra: dict[str, bytes] | None = None,
) -> EditResult:
    """Write the edited bundle: instances recomputed, history appended, views re-rendered, before/after PNGs."""
    from .io.images import encode_png

    scores = {i.id: i.score for i in scene.instances}
    edited = Scene(
        gaussians=new_g,
        cameras=scene.cameras,
        class_table=scene.class_table,
        instances=summarize_instances(new_g.filter(renderable_mask(new_g)), scene.class_table, scores),
        text_queries=[],
        view_names=list(scene.view_names),
        provenance=scene.provenance.copy(),
        edit_history=list(scene.edit_history) + [history_entry(op, sel, params)],
        notes=list(scene.notes) + list(notes or []),
        frames=list(scene.frames),
        output_frame=scene.output_frame,
    )
    from .render.labelled import render_scene_views

    before = render_scene_views(scene) if len(scene.cameras) else []
    edited.views = render_scene_views(edited) if len(new_g) else []
    files = dict(extra or {})
    for b, a in zip(before, edited.views):
        files[f"views/{a.name}_before_after.png"] = encode_png(
            np.concatenate([float_to_uint8(b.rgb), float_to_uint8(a.rgb)], 1)
        )
    write_bundle(edited, out, overwrite=overwrite, extra_files=files)
    shown = ([sel.note] if sel.note else []) + list(notes or [])  # how a --text selection was matched, too
    return EditResult(edited, out, sel.ids, scene.num_gaussians, edited.num_gaussians, shown)


def default_out(bundle: Path, op: str) -> Path:
    """A new sibling directory: <bundle>_<op>, <bundle>_<op>2, ..."""
    bundle = bundle.resolve()
    base = bundle.with_name(f"{bundle.name}_{op}")
    cand, k = base, 2
    while cand.exists():
        cand = bundle.with_name(f"{bundle.name}_{op}{k}")
        k += 1
    return cand


def refill_images(
    scene: Scene, sel: Selection, bundle: Path, radius: int = 5, inpaint: str = "telea"
) -> tuple[list[np.ndarray], list[dict]]:
    """The paper's appendix recipe, steps 1-3: render the edited scene into the input views, find the holes the
    removed object leaves, and fill them in the input images with an off-the-shelf inpainting method."""
    import cv2

    from .io.images import read_image_raw
    from .render.labelled import render_labels

    g = scene.gaussians
    seg = render_labels(g.semantic_label, g.instance_label, g, scene.cameras)
    check_choice("inpaint", inpaint, INPAINT_METHODS)
    methods = {"telea": cv2.INPAINT_TELEA, "ns": cv2.INPAINT_NS}
    filled, holes = [], []
    for i, name in enumerate(scene.view_names):
        p = bundle / "views" / f"{name}_rgb.png"
        if not p.is_file():
            raise ParameterError("refill", "the bundle has no input image for this view (needed by {refill})", p)
        img = read_image_raw(p)[..., :3]
        hole = np.isin(seg.instance[i].numpy(), sel.ids).astype(np.uint8)
        if hole.shape != img.shape[:2]:
            hole = cv2.resize(hole, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
        hole = cv2.dilate(hole, np.ones((5, 5), np.uint8))
        out = cv2.inpaint(np.ascontiguousarray(img[:, :, ::-1]), hole * 255, radius, methods[inpaint])[:, :, ::-1]
        filled.append(np.ascontiguousarray(out))
        holes.append({"view": name, "hole_pixels": int(hole.sum()), "hole_fraction": round(float(hole.mean()), 5)})
    return filled, holes


def refill_checkpoint(scene: Scene, checkpoint: str | Path | None = None) -> Path:
    """The model ``refill`` loads: ``checkpoint`` (a file or a ``siu3r models`` name), else the one that made the
    bundle (``scene.provenance["checkpoint"]``), else ``$SIU3R_CHECKPOINT``; a ``ParameterError`` if it is not
    a file here."""
    from .download import resolve_checkpoint

    ckpt = resolve_checkpoint(checkpoint, use_env=False) or scene.provenance.checkpoint or resolve_checkpoint(None)
    if not ckpt or not Path(ckpt).is_file():
        raise ParameterError(
            ["refill", "checkpoint"],
            f"{{refill}} needs the model: pass {{checkpoint}} (the bundle's {ckpt!r} is not available)",
        )
    return Path(ckpt)


def refill(
    scene: Scene,
    sel: Selection,
    bundle: Path,
    out: Path,
    predictor=None,
    *,
    checkpoint: str | Path | None = None,
    device: str = "cpu",
    inpaint: str = "telea",
    overwrite: bool = False,
    method: str | None = None,
) -> EditResult:
    """Remove the selection and rebuild the scene from its inpainted input views (the paper's appendix recipe).

    The holes the selection leaves in each view are inpainted (``refill_images``), then the model runs again on
    those images in memory (``Predictor.predict_views`` with the bundle's pixel K and poses) and the result is
    written to ``out`` with the history of ``scene`` plus this edit, and ``refill/<view>_filled.png``.

    Args:
        predictor: a loaded ``Predictor``; None = load ``refill_checkpoint(scene, checkpoint)`` on ``device``.
        inpaint: OpenCV inpainting, "telea" or "ns" (``method``: its former name, deprecated).
    """
    from .io.images import encode_png
    from .predictor import Predictor

    if method is not None:
        import warnings

        warnings.warn("refill(method=...) is now refill(inpaint=...)", DeprecationWarning, stacklevel=2)
        inpaint = method
    check_choice("inpaint", inpaint, INPAINT_METHODS)
    ckpt = refill_checkpoint(scene, checkpoint) if predictor is None else None  # before any work
    filled, holes = refill_images(scene, sel, bundle, inpaint=inpaint)
    if predictor is None:
        predictor = Predictor(ckpt, device)
    framed = len(scene.frames) == len(scene.view_names) > 0
    # the views are the model's (bands of an earlier crop="pad" run included): bands stay empty, and the rebuilt
    # bundle keeps the frames that tie its maps to the user's photos
    masks = np.stack([f.image_mask_in_model() for f in scene.frames]) if framed else None
    pred = predictor.predict_views(
        filled, scene.cameras.pixel_intrinsics(), poses=scene.cameras.extrinsics, scene_masks=masks
    )
    rebuilt = pred.scene
    if framed:
        rebuilt.frames, rebuilt.output_frame = list(scene.frames), scene.output_frame
        for key in ("crop", "input_sizes"):
            if key in scene.provenance:
                setattr(rebuilt.provenance, key, getattr(scene.provenance, key))
    params = {"refill": True, "inpaint": inpaint}
    rebuilt.edit_history = list(scene.edit_history) + [history_entry("remove", sel, params, holes=holes)]
    rebuilt.provenance.refilled_from = str(bundle)
    extra = {f"refill/{name}_filled.png": encode_png(img) for name, img in zip(scene.view_names, filled)}
    write_bundle(rebuilt, out, overwrite=overwrite, extra_files=extra)
    return EditResult(
        rebuilt,
        out,
        sel.ids,
        scene.num_gaussians,
        rebuilt.num_gaussians,
        ["rebuilt by re-running inference on the inpainted input views"],
        holes,
    )


def run(
    op: str,
    bundle: str | Path,
    selection: SelectionOptions,
    options=None,
    *,
    out: str | Path | None = None,
    overwrite: bool = False,
    device: str = "cpu",
    predictor=None,
) -> EditResult:
    """``siu3r edit OP`` as one call: the edit ``op`` (one of ``OPERATIONS``) of the instances ``selection`` picks
    in ``bundle``, written to ``out`` (default ``default_out(bundle, op)``), never over the input bundle.

    Everything that can be refused is checked before the bundle is read: ``options`` (an instance of
    ``OPERATION_OPTIONS[op]``, None = its defaults), the colour, and the output (``check_output``: only a previous
    bundle is replaced, and only with ``overwrite``). ``device`` and ``predictor`` serve ``remove`` with
    ``refill`` (see ``refill``).
    """
    if op not in OPERATION_OPTIONS:
        raise ValueError(f"unknown edit operation {op!r} (one of {', '.join(OPERATIONS)})")
    cls = OPERATION_OPTIONS[op]
    options = cls() if options is None else options
    if not isinstance(options, cls):
        raise TypeError(f"edit {op} takes {cls.__name__}, not {type(options).__name__}")
    if isinstance(options, RecolorOptions) and options.color is not None:
        parse_hex_color(options.color)
    bundle = Path(bundle)
    target = default_out(bundle, op) if out is None else Path(out)
    check_output(target, overwrite, "bundle", inputs=[bundle])
    scene = read_bundle(bundle)
    sel = select(scene, bundle, list(selection.ids), selection.class_name, selection.text)
    if isinstance(options, RemoveOptions):
        if options.refill:
            return refill(
                scene,
                sel,
                bundle,
                target,
                predictor,
                checkpoint=options.checkpoint,
                device=device,
                inpaint=options.inpaint,
                overwrite=overwrite,
            )
        return finish(scene, remove(scene.gaussians, sel), op, {}, sel, target, overwrite)
    if isinstance(options, RecolorOptions):
        g = recolor(scene.gaussians, sel, options.color, options.hue_shift)
        return finish(scene, g, op, {"color": options.color, "hue_shift": options.hue_shift}, sel, target, overwrite)
    if isinstance(options, MoveOptions):
        g, notes = move(scene, sel, options.translate, options.rotate_deg, options.around, options.snap_to_floor)
        params = {
            "translate": list(options.translate),
            "rotate_deg": list(options.rotate_deg),
            "around": options.around,
            "snap_to_floor": options.snap_to_floor,
        }
        return finish(scene, g, op, params, sel, target, overwrite, notes)
    if isinstance(options, DuplicateOptions):
        g, mapping = duplicate(scene.gaussians, sel, options.translate)
        return finish(
            scene,
            g,
            op,
            {"translate": list(options.translate), "new_ids": mapping},
            sel,
            target,
            overwrite,
            [f"copy of {k} is instance {v}" for k, v in mapping.items()],
        )
    return finish(scene, extract(scene.gaussians, sel), op, {}, sel, target, overwrite)
