"""View overlap (the paper's appendix-A IoU) and context/target pair sampling.

IoU recipe: unproject view i's valid depths to world, project them into view j; a point counts as valid when it
lands inside view j, in front of it, on a valid depth with |z_projected - D_j| < tol (0.1 m).
IoU_{i->j} = #valid / #valid depths of view i, and IoU = (IoU_{i->j} + IoU_{j->i}) / 2.
Pixel convention: pixel (x, y) covers [x, x+1) x [y, y+1); its centre is (x + 0.5, y + 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def unproject(depth: np.ndarray, k: np.ndarray, c2w: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """World points of the valid pixels of one view.

    Args:
        depth: [H, W] metres (0 = invalid). k: [3, 3] pixel intrinsics. c2w: [4, 4].
        stride: sample every ``stride``-th pixel in x and y (starting at 0).
    Returns:
        points [M, 3] world coordinates, and their flat pixel indices [M] into the full image.
    """
    h, w = depth.shape
    ys, xs = np.mgrid[0:h:stride, 0:w:stride]
    d = depth[ys, xs]
    ok = d > 0
    xs, ys, d = xs[ok], ys[ok], d[ok].astype(np.float64)
    x = (xs + 0.5 - k[0, 2]) / k[0, 0] * d
    y = (ys + 0.5 - k[1, 2]) / k[1, 1] * d
    cam = np.stack([x, y, d], -1)
    world = cam @ c2w[:3, :3].T + c2w[:3, 3]
    return world, ys * w + xs


def project(points: np.ndarray, k: np.ndarray, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project world points [..., 3] into a camera: (u, v) continuous pixel coordinates and z (camera depth)."""
    r, t = c2w[:3, :3], c2w[:3, 3]
    cam = (points - t) @ r  # world -> camera is R^T (p - t)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * cam[..., 0] / z + k[0, 2]
        v = k[1, 1] * cam[..., 1] / z + k[1, 2]
    return u, v, z


def directed_overlap(
    points: np.ndarray, depth_j: np.ndarray, k_j: np.ndarray, c2w_j: np.ndarray, tol: float = 0.1
) -> np.ndarray:
    """Bool [M]: which world points land on view j's valid depth within ``tol`` metres."""
    h, w = depth_j.shape
    u, v, z = project(points, k_j, c2w_j)
    with np.errstate(invalid="ignore"):
        inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ui = np.zeros(u.shape, dtype=np.int64)
    vi = np.zeros(v.shape, dtype=np.int64)
    ui[inside] = np.floor(u[inside]).astype(np.int64)
    vi[inside] = np.floor(v[inside]).astype(np.int64)
    dj = depth_j[vi, ui]
    return inside & (dj > 0) & (np.abs(z - dj) < tol)


def pairwise_iou(
    depths: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, stride: int = 4, tol: float = 0.1
) -> np.ndarray:
    """Symmetric overlap matrix of N views.

    Args:
        depths: [N, H, W] metres (0 = invalid).
        intrinsics: [3, 3] or [N, 3, 3] pixel K.
        extrinsics: [N, 4, 4] camera-to-world.
        stride: source-pixel subsampling (targets are looked up at full resolution).
        tol: depth agreement threshold in metres (paper: 0.1).
    Returns:
        float32 [N, N] with IoU in [0, 1] and 1 on the diagonal (0 for a view without valid depth).
    """
    n = depths.shape[0]
    ks = np.broadcast_to(np.asarray(intrinsics, dtype=np.float64), (n, 3, 3))
    ext = np.asarray(extrinsics, dtype=np.float64)
    directed = np.zeros((n, n), dtype=np.float64)
    for i in range(n):
        pts, _ = unproject(depths[i], ks[i], ext[i], stride)
        if len(pts) == 0:
            continue
        for j in range(n):
            if j == i:
                directed[i, j] = 1.0
                continue
            directed[i, j] = directed_overlap(pts, depths[j], ks[j], ext[j], tol).mean()
    iou = 0.5 * (directed + directed.T)
    return iou.astype(np.float32)


@dataclass(frozen=True)
class PairRules:
    """The authors' training recipe (reference §5.3): contexts 10..100 positions apart, 0.3 < IoU < 0.8."""

    min_gap: int = 10
    max_gap: int = 100
    iou_low: float = 0.3
    iou_high: float = 0.8
    num_extra_targets: int = 2
    max_tries: int = 100


class NoValidPairError(ValueError):
    """No context pair satisfies the rules within the retry budget."""


def sample_training_views(
    iou: np.ndarray, frame_ids: list[int], rng: np.random.Generator, rules: PairRules = PairRules()
) -> tuple[list[int], list[int]]:
    """Draw (context_ids [2], target_ids [2 + extra]) by the authors' recipe with bounded retries.

    ``iou`` is indexed by frame id; positions refer to the sorted ``frame_ids``. Extra targets are drawn
    strictly between the two contexts. Raises NoValidPairError after ``rules.max_tries`` failed draws.
    """
    n = len(frame_ids)
    ids = np.asarray(frame_ids)
    if n < rules.min_gap + 1:
        raise NoValidPairError(f"only {n} frames, need more than {rules.min_gap}")
    for _ in range(rules.max_tries):
        p1 = int(rng.integers(0, n - rules.min_gap))
        cand = np.arange(p1 + rules.min_gap, min(n, p1 + rules.max_gap + 1))
        vals = iou[ids[p1], ids[cand]]
        cand = cand[(vals > rules.iou_low) & (vals < rules.iou_high)]
        cand = cand[cand - p1 - 1 >= rules.num_extra_targets]
        if len(cand) == 0:
            continue
        p2 = int(rng.choice(cand))
        between = np.arange(p1 + 1, p2)
        extra = rng.choice(between, size=rules.num_extra_targets, replace=False) if rules.num_extra_targets else []
        ctx = [int(ids[p1]), int(ids[p2])]
        tgt = sorted(ctx + [int(ids[p]) for p in extra])
        return ctx, tgt
    raise NoValidPairError(
        f"no context pair with {rules.iou_low} < IoU < {rules.iou_high} found in {rules.max_tries} tries"
    )


def sample_val_pairs(
    scene: str,
    iou: np.ndarray,
    frame_ids: list[int],
    rng: np.random.Generator,
    num_pairs: int,
    num_extra_targets: int = 4,
    min_gap: int = 10,
    max_gap: int = 100,
    iou_low: float = 0.3,
    iou_high: float = 0.8,
) -> list[dict]:
    """Validation pairs for one scene, in ``val_pair.json`` format.

    Each entry: {"scan", "context_ids" [2], "target_ids" [2 + extra] (contexts included, sorted)}; pairs have
    iou_low <= IoU <= iou_high, positions min_gap..max_gap apart, and enough frames between them for the extra
    targets (spread evenly between the contexts). Distinct pairs, at most ``num_pairs``.
    """
    ids = np.asarray(frame_ids)
    n = len(ids)
    cands = []
    for p1 in range(n):
        for p2 in range(p1 + max(min_gap, num_extra_targets + 1), min(n, p1 + max_gap + 1)):
            v = iou[ids[p1], ids[p2]]
            if iou_low <= v <= iou_high:
                cands.append((p1, p2))
    if not cands:
        return []
    order = rng.permutation(len(cands))[:num_pairs]
    out = []
    for c in sorted(order.tolist()):
        p1, p2 = cands[c]
        inner = np.linspace(p1, p2, num_extra_targets + 2)[1:-1].round().astype(int)
        inner = np.unique(np.clip(inner, p1 + 1, p2 - 1))
        if len(inner) < num_extra_targets:  # rounding collided: take the first free positions instead
            inner = np.arange(p1 + 1, p1 + 1 + num_extra_targets)
        tgt = sorted({int(ids[p1]), int(ids[p2]), *[int(ids[p]) for p in inner]})
        out.append({"scan": scene, "context_ids": [int(ids[p1]), int(ids[p2])], "target_ids": tgt})
    return out
