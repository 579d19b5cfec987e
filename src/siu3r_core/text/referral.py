"""Referring sentences resolved against the scene's instances in 3D ("the chair next to the cabinet").

``text.relations.parse_referral`` splits a sentence into the target phrase, binary relations to anchor phrases and
unary selectors; here the target and anchor classes are found with the text encoder (``text.class_match.match_class`` for
the target, the encoder's best class for an anchor) and the relations are evaluated on each instance's 3D extent:

- geometry: ``scene_geometry`` puts every instance's Gaussians into a gravity-aligned frame (right, up, forward):
  up is the floor segment's plane normal (towards the cameras) when the scene has a floor, else minus camera 0's
  y axis (OpenCV y points down); right is the speaking camera's x axis made horizontal. Each instance keeps its
  centroid and a 2nd-98th percentile box in that frame;
- binary relations (next to / near / far from / closest to / farthest from an anchor, left of / right of / in front
  of / behind it in the speaking camera's view, on / under / above / below it by support and height, between two
  anchors) filter the target class's instances; unary selectors (left-most, right-most, middle, nearest to /
  farthest from the camera, biggest, smallest, tallest, shortest, highest, lowest, "the second from the left")
  then pick among what is left; a count ("the two chairs") asks for that many;
- with a trained text module, its per-instance scores choose among the instances the relations leave;
- a sentence no instance satisfies (no anchor of its class, relations that contradict, an ordinal past the count)
  is a "no match" with the reason, never a silent pick.

Distances are in the scene's units (metres for a metric model); thresholds scale with the median object size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from ..classes import ClassTable
from .class_match import MIN_CLASS_SIMILARITY, match_class, rank_classes_by_text
from .relations import ParsedReferral, Relation, Selector, parse_referral
from .selection import TextSelection

NEAR_FRACTION = 0.5  # "next to": box gap at most this share of the median object size
SUPPORT_FRACTION = 0.25  # "on": bottom within this share of the median object size of the anchor's top
FLOOR_MIN_GAUSSIANS = 50
MAX_FLOOR_TILT_DEG = 40.0  # a floor normal farther than this from camera 0's up is not trusted
ORDINAL_NAMES = {1: "", 2: "second ", 3: "third ", 4: "fourth ", 5: "fifth ", 6: "sixth ", -1: "last "}
SELECTOR_TEXT = {
    "leftmost": "left-most",
    "rightmost": "right-most",
    "middle": "middle",
    "camera_nearest": "closest to camera",
    "camera_farthest": "farthest from camera",
    "biggest": "biggest",
    "smallest": "smallest",
    "tallest": "tallest",
    "shortest": "shortest",
    "highest": "highest",
    "lowest": "lowest",
}
ORDINAL_TEXT = {
    "leftmost": "from the left",
    "rightmost": "from the right",
    "camera_nearest": "from the camera",
    "camera_farthest": "from the back",
}
RELATION_TEXT = {
    "near": "next to",
    "closest": "closest to",
    "far": "far from",
    "farthest": "farthest from",
    "left_of": "left of",
    "right_of": "right of",
    "in_front_of": "in front of",
    "behind": "behind",
    "on": "on",
    "under": "under",
    "below": "below",
    "above": "above",
    "between": "between",
}


@dataclass
class Object3D:
    """One instance in the gravity-aligned frame: ``centroid`` [3] in the scene frame; ``lo`` / ``hi`` [3] its
    box along (right, up, forward) of ``SceneGeometry.basis``."""

    id: int
    class_id: int
    class_name: str
    is_thing: bool
    score: float
    centroid: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @property
    def size(self) -> float:
        return float(np.linalg.norm(self.hi - self.lo))

    @property
    def volume(self) -> float:
        return float(np.prod(np.maximum(self.hi - self.lo, 0.0)))

    @property
    def height(self) -> float:
        return float(self.hi[1] - self.lo[1])


@dataclass
class SceneGeometry:
    """The instances and cameras a sentence is resolved against.

    ``basis`` [3, 3] rows: right, up, forward (scene frame -> gravity-aligned coordinates ``basis @ p``);
    ``cameras`` [V, 4, 4] camera-to-scene (OpenCV); ``up_source`` says where up came from.
    """

    objects: list[Object3D]
    basis: np.ndarray
    cameras: np.ndarray
    up_source: str = "camera 0's y axis"

    @property
    def up(self) -> np.ndarray:
        return self.basis[1]

    @property
    def scale(self) -> float:
        """Median size (box diagonal) of the thing instances: the unit of the relations' thresholds."""
        sizes = [o.size for o in self.objects if o.is_thing and o.size > 0]
        return float(np.median(sizes)) if sizes else 1.0


@dataclass
class Referral:
    """The answer to one sentence. ``instance_ids`` empty = no match (``reason`` says why); ``relation`` the
    relation(s) that decided ("next to cabinet #6 (0.28 m)"); ``note`` the one line for the user."""

    text: str
    parsed: ParsedReferral
    instance_ids: list[int]
    class_id: int | None
    relation: str
    note: str
    reason: str = ""
    used_module: bool = False
    candidates: list[int] = field(default_factory=list)

    @property
    def matched(self) -> bool:
        return bool(self.instance_ids)


# ------------------------------------------------------------------------------------------------- geometry
def upright_basis(up: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """[3, 3] rows right, up, forward: the camera's x axis with its up component removed, ``up``, up x right."""
    up = up / np.linalg.norm(up)
    right = c2w[:3, 0] - (c2w[:3, 0] @ up) * up
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down: the camera's y axis gives the heading
        right = np.cross(c2w[:3, 1], up)
    right = right / np.linalg.norm(right)
    return np.stack([right, up, np.cross(up, right)])


def estimate_up(floor_points: np.ndarray | None, cameras: np.ndarray) -> tuple[np.ndarray, str]:
    """Gravity's opposite in the scene frame: the floor's plane normal (least squares on the points nearest a
    first fit, oriented towards the cameras) when it is within MAX_FLOOR_TILT_DEG of camera 0's up, else camera
    0's up (minus its y axis).

    Args:
        floor_points: [M, 3] floor Gaussians' means or None; cameras: [V, 4, 4] camera-to-scene.
    """
    cam_up = -cameras[0, :3, 1] / np.linalg.norm(cameras[0, :3, 1])
    if floor_points is None or len(floor_points) < FLOOR_MIN_GAUSSIANS:
        return cam_up, "camera 0's y axis (no floor segment)"
    pts = floor_points.astype(np.float64)
    n = cam_up
    for _ in range(2):  # refit on the 70% of points nearest the plane: stray Gaussians do not tilt it
        c = np.median(pts, 0)
        n = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][-1]
        res = np.abs((pts - c) @ n)
        pts = pts[res <= np.quantile(res, 0.7)]
        if len(pts) < FLOOR_MIN_GAUSSIANS:
            break
    if np.mean((cameras[:, :3, 3] - pts.mean(0)) @ n) < 0:
        n = -n
    tilt = math.degrees(math.acos(float(np.clip(n @ cam_up, -1, 1))))
    if tilt > MAX_FLOOR_TILT_DEG:
        return cam_up, f"camera 0's y axis (the floor's normal is {tilt:.0f} degrees off it)"
    return n / np.linalg.norm(n), "the floor's plane normal"


def scene_geometry(
    means: np.ndarray,
    instance: np.ndarray,
    semantic: np.ndarray,
    class_table: ClassTable,
    cameras: np.ndarray,
    scores: dict[int, float] | None = None,
    view: int = 0,
) -> SceneGeometry:
    """Instances of per-Gaussian labels in the gravity-aligned frame of camera ``view``.

    Args:
        means: [N, 3] Gaussian centres (scene frame); instance, semantic: [N] int labels (0 = none);
        cameras: [V, 4, 4] camera-to-scene; scores: instance id -> confidence.
    """
    means = np.asarray(means, np.float64)
    instance, semantic = np.asarray(instance), np.asarray(semantic)
    cameras = np.asarray(cameras, np.float64)
    floor = class_table.by_name("floor")
    floor_pts = means[semantic == floor.id] if floor is not None else None
    up, source = estimate_up(floor_pts, cameras)
    basis = upright_basis(up, cameras[min(view, len(cameras) - 1)])
    order = np.argsort(instance, kind="stable")
    ids, starts = np.unique(instance[order], return_index=True)
    bounds = list(starts[1:]) + [len(order)]
    objects = []
    for iid, s, e in zip(ids.tolist(), starts.tolist(), bounds):
        if iid <= 0:
            continue
        idx = order[s:e]
        pts = means[idx]
        cls, counts = np.unique(semantic[idx], return_counts=True)
        cid = int(cls[np.argmax(counts)])
        info = class_table.by_id(cid) if 0 < cid <= class_table.num_classes else None
        g = pts @ basis.T
        objects.append(
            Object3D(
                int(iid),
                cid,
                info.name if info else "unlabeled",
                info.is_thing if info else True,
                float((scores or {}).get(int(iid), 1.0)),
                pts.mean(0),
                np.percentile(g, 2, axis=0),
                np.percentile(g, 98, axis=0),
            )
        )
    return SceneGeometry(objects, basis, cameras, source)


def _box_gap(a: Object3D, b: Object3D, axes=(0, 1, 2)) -> float:
    d = [max(0.0, a.lo[i] - b.hi[i], b.lo[i] - a.hi[i]) for i in axes]
    return float(np.linalg.norm(d))


def _horizontal_gap(a: Object3D, b: Object3D) -> float:
    return _box_gap(a, b, (0, 2))


def _center(o: Object3D) -> np.ndarray:
    return (o.lo + o.hi) / 2


def _in_footprint(c: Object3D, a: Object3D, margin: float) -> bool:
    """The centre of ``c`` lies over ``a``'s footprint grown by ``margin``."""
    p = _center(c)
    return all(a.lo[i] - margin <= p[i] <= a.hi[i] + margin for i in (0, 2))


class _View:
    """A camera's horizontal view: bearing (radians, + = right) and forward distance of scene points."""

    def __init__(self, geo: SceneGeometry, view: int):
        c2w = geo.cameras[view]
        self.index = view
        self.origin = c2w[:3, 3]
        b = upright_basis(geo.up, c2w)
        self.right, self.forward = b[0], b[2]

    def bearing(self, o: Object3D) -> float:
        d = o.centroid - self.origin
        return math.atan2(float(d @ self.right), float(d @ self.forward))

    def depth(self, o: Object3D) -> float:
        return float((o.centroid - self.origin) @ self.forward)

    def distance(self, o: Object3D) -> float:
        return float(np.linalg.norm(o.centroid - self.origin))


# ------------------------------------------------------------------------------------------------- relations
@dataclass
class _Eval:
    ok: bool
    value: float  # larger = a better example of the relation
    detail: str


def _thin(o: Object3D) -> bool:
    """A vertical surface (wall, window, door, picture): much thinner horizontally than it is tall."""
    return min(o.hi[0] - o.lo[0], o.hi[2] - o.lo[2]) < 0.25 * max(o.height, 1e-9)


def _evaluate(kind: str, c: Object3D, a: Object3D, view: _View, scale: float) -> _Eval:
    """How well instance ``c`` stands in relation ``kind`` to anchor ``a``."""
    gap = _box_gap(c, a)
    near = NEAR_FRACTION * scale
    tag = f"{a.class_name} #{a.id}"
    if kind in ("near", "closest"):
        return _Eval(gap <= near, -gap, f"{tag} ({gap:.2f} m)")
    if kind in ("far", "farthest"):
        return _Eval(gap > near, gap, f"{tag} ({gap:.2f} m)")
    if kind in ("left_of", "right_of"):
        d = view.bearing(c) - view.bearing(a)
        ok = d < -0.02 if kind == "left_of" else d > 0.02
        return _Eval(ok, -gap, f"{tag} (view {view.index}, {abs(math.degrees(d)):.0f} degrees)")
    if kind in ("in_front_of", "behind"):
        d = view.depth(c) - view.depth(a)
        ok = d < 0 and c.lo[2] < a.hi[2] if kind == "in_front_of" else d > 0
        return _Eval(ok, -gap, f"{tag} (view {view.index}, {abs(d):.2f} m)")
    tol = SUPPORT_FRACTION * scale
    if kind == "on":
        if _thin(a):  # on a wall / window: attached to it
            return _Eval(gap <= tol, -gap, f"{tag} ({gap:.2f} m)")
        lift = c.lo[1] - a.hi[1]
        ok = abs(lift) <= tol and _in_footprint(c, a, tol) and _center(c)[1] > a.hi[1] - tol
        return _Eval(ok, -abs(lift) - _horizontal_gap(c, a), f"{tag} (support gap {abs(lift):.2f} m)")
    if kind == "under":
        ok = _in_footprint(c, a, tol) and _center(c)[1] < a.hi[1] - tol and c.hi[1] <= a.hi[1] + tol
        return _Eval(ok, -_horizontal_gap(c, a), tag)
    if kind == "below":
        ok = c.hi[1] <= a.lo[1] + tol and _horizontal_gap(c, a) <= near
        return _Eval(ok, -gap, f"{tag} ({a.lo[1] - c.hi[1]:.2f} m lower)")
    if kind == "above":
        ok = c.lo[1] >= a.hi[1] - tol and _horizontal_gap(c, a) <= near
        return _Eval(ok, -gap, f"{tag} ({c.lo[1] - a.hi[1]:.2f} m higher)")
    raise ValueError(f"unknown relation {kind!r}")


def _between(c: Object3D, a: Object3D, b: Object3D) -> _Eval:
    """``c``'s centre projects inside the segment between the anchors' centres (footprint plane) and lies within
    half its length of it."""
    p, q, r = (_center(o)[[0, 2]] for o in (c, a, b))
    seg = r - q
    length = float(np.linalg.norm(seg))
    if length < 1e-9:
        return _Eval(False, -math.inf, "")
    t = float((p - q) @ seg) / length**2
    off = float(np.linalg.norm(p - (q + t * seg)))
    ok = 0.0 < t < 1.0 and off <= 0.5 * length
    return _Eval(ok, -off, f"{a.class_name} #{a.id} and {b.class_name} #{b.id} ({off:.2f} m off the line)")


def _selector_key(kind: str, view: _View):
    """Sort key putting the selector's best instance first."""
    return {
        "leftmost": lambda o: view.bearing(o),
        "rightmost": lambda o: -view.bearing(o),
        "camera_nearest": lambda o: view.distance(o),
        "camera_farthest": lambda o: -view.distance(o),
        "biggest": lambda o: -o.volume,
        "smallest": lambda o: o.volume,
        "tallest": lambda o: -o.height,
        "shortest": lambda o: o.height,
        "highest": lambda o: -_center(o)[1],
        "lowest": lambda o: _center(o)[1],
    }[kind]


def _select(sel: Selector, objs: list[Object3D], n: int, view: _View, noun: str) -> tuple[list[Object3D], str]:
    """The ``n`` instances a selector picks (rank r: the r-th in its order)."""
    if sel.kind == "middle":
        bearings = sorted(view.bearing(o) for o in objs)
        mid = bearings[len(bearings) // 2] if len(bearings) % 2 else sum(bearings[len(bearings) // 2 - 1 :][:2]) / 2
        ordered = sorted(objs, key=lambda o: abs(view.bearing(o) - mid))
    else:
        ordered = sorted(objs, key=_selector_key(sel.kind, view))
    if sel.rank == 1:
        picked = ordered[:n]
        what = SELECTOR_TEXT[sel.kind]
    else:
        k = sel.rank - 1 if sel.rank > 0 else len(ordered) - 1
        picked = ordered[k : k + n]
        what = f"{ORDINAL_NAMES.get(sel.rank, f'{sel.rank}th ')}{ORDINAL_TEXT.get(sel.kind, SELECTOR_TEXT[sel.kind])}"
    extra = ""
    if sel.kind == "camera_nearest" and sel.rank == 1:
        extra = f" {view.index} ({view.distance(picked[0]):.2f} m)"
    elif sel.kind == "camera_farthest" and sel.rank == 1:
        extra = f" {view.index} ({view.distance(picked[0]):.2f} m)"
    elif sel.kind in ("leftmost", "rightmost", "middle"):
        extra = f" in view {view.index}"
    return picked, f"{what}{extra} of {len(objs)} {noun}"


# ------------------------------------------------------------------------------------------------- resolution
def anchor_class(phrase: str, encoder, class_table: ClassTable, present: set[int]) -> tuple[int | None, str]:
    """The class an anchor phrase names: the encoder's best class (it must be one of the scene's, or the
    sentence cannot be resolved: no silent second choice)."""
    order, sims = rank_classes_by_text(phrase, encoder, class_table)
    best, sim = order[0] + 1, float(sims[order[0]])
    name = class_table.by_id(best).name
    if sim < MIN_CLASS_SIMILARITY:
        return None, f"\"{phrase}\" names no known class (closest '{name}', similarity {sim:.2f})"
    if best not in present:
        return None, f'no {name} in this scene (the anchor "{phrase}")'
    return best, ""


def _no_match(text: str, parsed: ParsedReferral, cid: int | None, reason: str) -> Referral:
    return Referral(text, parsed, [], cid, "", f'text "{text}": no match: {reason}', reason)


def resolve_referral(
    text: str,
    geo: SceneGeometry,
    encoder,
    class_table: ClassTable,
    module_scores: dict[int, float] | None = None,
    parsed: ParsedReferral | None = None,
) -> Referral | None:
    """The instance(s) a relational sentence refers to, or None for a plain sentence (no relation, selector or
    count: the caller's class-name / text-module path answers it as before).

    Args:
        geo: the scene's instances and cameras (``scene_geometry``).
        encoder: the text encoder (``text.get_text_encoder``) that names the target and anchor classes.
        module_scores: instance id -> a trained text module's score of this sentence (it chooses among the
            instances the relations leave); None without a module.
    """
    parsed = parsed or parse_referral(text)
    if parsed.plain:
        return None
    objs = geo.objects
    present = {o.class_id for o in objs}
    if parsed.view is not None and not 0 <= parsed.view < len(geo.cameras):
        return _no_match(
            text,
            parsed,
            None,
            f"the sentence speaks from view {parsed.view}; the scene has views 0-{len(geo.cameras) - 1}",
        )
    view = _View(geo, parsed.view or 0)
    # the target: the class the head phrase names; "the one next to the bed" is any thing
    by_module = False
    if parsed.head:
        cid, _, cnote = match_class(parsed.head, encoder, class_table, present)
        top = rank_classes_by_text(parsed.head, encoder, class_table)[0][0] + 1
        if cid is not None and cid != top:  # never a silent second class ("the curtains" are not the window)
            cid, cnote = None, f"no {class_table.by_id(top).name} in this scene"
        if cid is None and module_scores:  # a trained module knows nouns the encoder's class names miss
            best = max((o for o in objs if o.id in module_scores), key=lambda o: module_scores[o.id], default=None)
            cid = best.class_id if best is not None else None
            by_module = cid is not None
        if cid is None:
            return _no_match(text, parsed, None, cnote.removeprefix("no match: "))
        cands = [o for o in objs if o.class_id == cid]
        noun = class_table.by_id(cid).name
    else:
        cid, noun = None, "objects"
        cands = [o for o in objs if o.is_thing]
    everyone = cands
    total = len(cands)
    plural = noun if noun.endswith("s") else noun + "s"
    reasons: list[str] = []
    decided: dict[int, list[str]] = {o.id: [] for o in cands}
    values: dict[int, float] = {}
    for k, rel in enumerate(parsed.relations):
        anchor_sets = []
        for phrase in rel.anchors:
            acid, why = anchor_class(phrase, encoder, class_table, present)
            if acid is None:
                return _no_match(text, parsed, cid, why)
            anchor_sets.append([o for o in objs if o.class_id == acid])
        kept = _apply_relation(rel, cands, anchor_sets, view, geo.scale, decided, values if k == 0 else None)
        if not kept:
            # with earlier relations: a contradiction if this one alone holds for some instance of the class
            alone = k > 0 and _apply_relation(
                rel, everyone, anchor_sets, view, geo.scale, {o.id: [] for o in everyone}, None
            )
            reasons.append(_why_not(rel, everyone if k > 0 else cands, noun, plural, bool(alone)))
            break
        cands = kept
    if reasons:
        return _no_match(text, parsed, cid, reasons[0])
    n = len(cands) if parsed.count == -1 else (parsed.count or 1)
    if n > len(cands):
        where = f" that are {' and '.join(r.phrase for r in parsed.relations)}" if parsed.relations else ""
        return _no_match(text, parsed, cid, f"the sentence names {n} {plural}; this scene has {len(cands)}{where}")
    chosen, used_module = None, False
    sel_notes = []
    for sel in parsed.selectors:
        if sel.rank != 1 and abs(sel.rank) > len(cands):
            return _no_match(
                text,
                parsed,
                cid,
                f'"{sel.phrase}": this scene has {len(cands)} {plural}'
                + (" that satisfy the relations" if parsed.relations else ""),
            )
        # relations that leave no choice: the selector must agree with them among all the class's instances
        settled = bool(parsed.relations) and len(cands) <= n
        pool = everyone if settled else cands
        picked, how = _select(sel, pool, n, view, plural if len(pool) != 1 else noun)
        ids = sorted(o.id for o in picked)
        if settled:
            mine = sorted(o.id for o in cands)
            if not set(mine) <= set(ids):
                rel = " and ".join(r.phrase for r in parsed.relations)
                return _no_match(
                    text,
                    parsed,
                    cid,
                    f"contradicting relations: the {noun} {rel} is {_ids(mine)}, the {how} is {_ids(ids)}",
                )
            ids = mine
        if chosen is not None and ids != chosen:
            return _no_match(
                text,
                parsed,
                cid,
                f"contradicting relations: the {sel_notes[0]} is {_ids(chosen)}, the {how} is {_ids(ids)}",
            )
        chosen = ids
        sel_notes.append(how)
    if chosen is None:
        ranked = sorted(
            cands,
            key=lambda o: (
                -(module_scores or {}).get(o.id, 0.0) if module_scores else 0.0,
                -values.get(o.id, 0.0),
                -o.score,
                o.id,
            ),
        )
        used_module = bool(module_scores) and len(cands) > n
        chosen = sorted(o.id for o in ranked[:n])
    parts = [f"class {noun} from the text module ({cnote.removeprefix('no match: ')})"] if by_module else []
    for iid in chosen[:1]:
        parts += decided.get(iid, [])
    parts += sel_notes
    if parsed.count is not None and not parsed.selectors:
        parts.append(f"{'all ' if parsed.count == -1 else ''}{len(chosen)} of {total} {plural}")
    if used_module:
        parts.append(f"text module chose among {len(cands)} {plural} ({module_scores.get(chosen[0], 0.0):.2f})")
    relation = "; ".join(parts)
    names = {o.id: o.class_name for o in objs}
    label = (
        f"instance {chosen[0]}: {names[chosen[0]]}"
        if len(chosen) == 1
        else f"instances {', '.join(str(i) for i in chosen)}: {', '.join(names[i] for i in chosen)}"
    )
    note = f'text "{text}" -> {label}, {relation}' if relation else f'text "{text}" -> {label}'
    return Referral(
        text, parsed, chosen, cid, relation, note, used_module=used_module, candidates=[o.id for o in cands]
    )


def _ids(ids: list[int]) -> str:
    return ", ".join(f"#{i}" for i in ids)


def _apply_relation(
    rel: Relation,
    cands: list[Object3D],
    anchor_sets: list[list[Object3D]],
    view: _View,
    scale: float,
    decided: dict[int, list[str]],
    values: dict[int, float] | None,
) -> list[Object3D]:
    """The candidates that satisfy ``rel`` (for "next to" / "far from": the best one when none is within the
    threshold; "closest to" / "farthest from": the best ones only); each keeps the decisive anchor's note."""
    best: dict[int, _Eval] = {}
    for c in cands:
        if rel.kind == "between":
            pool = [o for s in anchor_sets for o in s if o.id != c.id]
            if len(anchor_sets) >= 2:
                pairs = [
                    (a, b)
                    for a in anchor_sets[0]
                    for b in anchor_sets[1]
                    if a.id != c.id and b.id != c.id and a.id != b.id
                ]
            else:
                pairs = [(a, b) for i, a in enumerate(pool) for b in pool[i + 1 :]]
            evals = [_between(c, a, b) for a, b in pairs]
        else:
            evals = [_evaluate(rel.kind, c, a, view, scale) for a in anchor_sets[0] if a.id != c.id]
        if evals:
            best[c.id] = max(evals, key=lambda e: (e.ok, e.value))
    if not best:
        return []
    if rel.kind in ("closest", "farthest"):
        top = max(e.value for e in best.values())
        keep = [c for c in cands if c.id in best and best[c.id].value >= top - 1e-9]
    else:
        keep = [c for c in cands if c.id in best and best[c.id].ok]
        if not keep and rel.kind in ("near", "far"):  # "next to" still means the nearest one
            top = max(e.value for e in best.values())
            keep = [c for c in cands if c.id in best and best[c.id].value >= top - 1e-9]
    word = RELATION_TEXT[rel.kind]
    for c in keep:
        decided[c.id].append(f"{word} {best[c.id].detail}")
        if values is not None:
            values[c.id] = best[c.id].value
    return keep


def _why_not(rel: Relation, cands: list[Object3D], noun: str, plural: str, after_others: bool) -> str:
    what = f"{RELATION_TEXT[rel.kind]} {' and '.join(rel.anchors)}"
    if after_others:
        return f"contradicting relations: no {noun} that satisfies the others is {what}"
    if not cands:
        return f"no {noun} in this scene"
    return f"none of the {len(cands)} {plural if len(cands) != 1 else noun} is {what}"


def geometry_of_scene(scene, view: int = 0) -> SceneGeometry:
    """``scene_geometry`` of a ``Scene`` (its scene.ply Gaussians, labels and cameras)."""
    g = scene.kept_gaussians
    scores = {i.id: i.score for i in scene.instances}
    return scene_geometry(
        g.means.detach().cpu().numpy(),
        g.instance_label.cpu().numpy(),
        g.semantic_label.cpu().numpy() if g.semantic_label is not None else np.zeros(len(g.means), np.int64),
        scene.class_table,
        scene.cameras.extrinsics.detach().cpu().numpy(),
        scores,
        view,
    )


# ------------------------------------------------------------------------------------------------- call sites
@dataclass
class RelationalSelection(TextSelection):
    """A text selection the 3D relations decided: every chosen id (``instance_id`` is the first) and the relation
    that decided ("next to cabinet #6 (0.28 m)")."""

    instance_ids: list[int] = field(default_factory=list)
    relation: str = ""


def resolve_in_scene(scene, text: str, encoder) -> Referral | None:
    """``resolve_referral`` against a ``Scene`` (what ``edit --text`` and the viewer ask); None: plain sentence."""
    parsed = parse_referral(text)
    if parsed.plain:
        return None
    return resolve_referral(text, geometry_of_scene(scene), encoder, scene.class_table, parsed=parsed)


def module_instance_scores(text_logits, query_to_instance: dict[int, int]) -> dict[int, float]:
    """Instance id -> the text module's softmax score of its best query (text_logits [Q])."""
    probs = text_logits.detach().float().cpu().softmax(-1)
    out: dict[int, float] = {}
    for q, iid in query_to_instance.items():
        out[iid] = max(out.get(iid, 0.0), float(probs[q]))
    return out


def relational_selection(
    text: str,
    base,
    result,
    gaussians,
    cameras,
    encoder,
    class_table: ClassTable,
    text_logits=None,
    geometry: SceneGeometry | None = None,
):
    """The text selection of a relational sentence, or ``base`` (the class-name / text-module selection,
    unchanged) for a plain one.

    Args:
        base: ``text.selection.TextSelection`` of today's path; result: the ``LiftResult``; gaussians: the labelled
            pixel-aligned Gaussians (labels set from ``result``); cameras: the context ``Cameras``;
        text_logits: [Q] the trained text module's scores of this sentence (None without a module);
        geometry: a ``SceneGeometry`` already built for these Gaussians (several sentences share one).
    Returns:
        ``RelationalSelection`` (a ``TextSelection`` with ``instance_ids`` and ``relation``) or ``base``.
    """
    parsed = parse_referral(text)
    if parsed.plain:
        return base
    if geometry is None:
        geometry = pixel_scene_geometry(gaussians, cameras, class_table, result)
    scores = None if text_logits is None else module_instance_scores(text_logits, result.query_to_instance)
    ref = resolve_referral(text, geometry, encoder, class_table, module_scores=scores, parsed=parsed)
    return selection_of(ref, base, result, scores)


def pixel_scene_geometry(gaussians, cameras, class_table: ClassTable, result) -> SceneGeometry:
    """``scene_geometry`` of a prediction's labelled Gaussians (those scene.ply keeps)."""
    from ..scene import renderable_mask

    keep = renderable_mask(gaussians).numpy()
    scores = {s.id: s.score for s in result.segments}
    return scene_geometry(
        gaussians.means.detach().cpu().numpy()[keep],
        gaussians.instance_label.cpu().numpy()[keep],
        gaussians.semantic_label.cpu().numpy()[keep],
        class_table,
        cameras.extrinsics.detach().cpu().numpy(),
        scores,
    )


def selection_of(ref: Referral, base, result, module_scores: dict[int, float] | None):
    """A ``Referral`` as a text selection: the chosen instances' masks on the context views; the text module's
    own lifted mask is kept where it chose the same single instance."""
    method = "text_module+relations" if module_scores is not None else "relations"
    if not ref.matched:
        empty = torch.zeros_like(result.context.instance, dtype=torch.bool)
        return RelationalSelection(
            ref.text, base.query, 0, 0.0, method, empty, empty.reshape(-1).clone(), ref.note, [], ""
        )
    ids = ref.instance_ids
    if module_scores is not None and len(ids) == 1 and base.instance_id == ids[0]:
        masks, gmask, query = base.masks, base.gaussian_mask, base.query
    else:
        masks = torch.isin(result.context.instance, torch.tensor(ids, dtype=result.context.instance.dtype))
        gmask, query = masks.reshape(-1).clone(), -1
    score = module_scores.get(ids[0], 0.0) if module_scores is not None else base.score
    return RelationalSelection(
        ref.text, query, ids[0], float(score), method, masks, gmask, ref.note, list(ids), ref.relation
    )
