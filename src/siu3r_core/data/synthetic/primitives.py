"""Analytic primitives of the synthetic rooms and their vectorised ray intersections.

Two shapes cover the furniture: boxes rotated about the vertical axis (yaw) and vertical cylinders. All rays of
an image are intersected with one primitive at a time (numpy over pixels). World axes: z up, floor at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS = 1e-5


@dataclass
class Part:
    """One primitive of an object.

    Attributes:
        kind: "box" or "cyl".
        center: [3] world centre (a cylinder's centre is at mid-height).
        half: [3] half extents in the part's local frame (cylinder: (r, r, half height)).
        yaw: rotation about +z (radians), boxes only.
        color: [3] base RGB in [0, 1].
        pattern: texture name (see ``textures.PATTERNS``).
        seed: per-part texture seed.
        labelled: False for parts that belong to no labelled class (e.g. a pillow), rendered as semantic 0.
    """

    kind: str
    center: np.ndarray
    half: np.ndarray
    yaw: float = 0.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    pattern: str = "plain"
    seed: int = 0
    labelled: bool = True

    def to_json(self) -> dict:
        return {
            "kind": self.kind,
            "center": [float(v) for v in self.center],
            "half": [float(v) for v in self.half],
            "yaw": float(self.yaw),
            "color": [float(v) for v in self.color],
            "pattern": self.pattern,
            "seed": int(self.seed),
            "labelled": bool(self.labelled),
        }

    @classmethod
    def from_json(cls, d: dict) -> "Part":
        return cls(
            d["kind"],
            np.asarray(d["center"], float),
            np.asarray(d["half"], float),
            float(d["yaw"]),
            np.asarray(d["color"], float),
            d["pattern"],
            int(d["seed"]),
            bool(d["labelled"]),
        )

    def corners(self) -> np.ndarray:
        """[8, 3] corners of the (oriented) bounding box."""
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * self.half
        c, sn = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
        return s @ rot.T + self.center

    def to_local(self, p: np.ndarray) -> np.ndarray:
        """World points [..., 3] -> part-local coordinates (centre at origin, unrotated)."""
        q = p - self.center
        c, sn = np.cos(self.yaw), np.sin(self.yaw)
        return np.stack([c * q[..., 0] + sn * q[..., 1], -sn * q[..., 0] + c * q[..., 1], q[..., 2]], -1)

    def surface_distance(self, p: np.ndarray) -> np.ndarray:
        """Unsigned distance of world points [M, 3] to the part's surface (tests use it to check depth)."""
        q = self.to_local(p)
        if self.kind == "box":
            d = np.abs(q) - self.half
            outside = np.linalg.norm(np.maximum(d, 0), axis=-1)
            inside = np.minimum(d.max(-1), 0)
            return np.abs(outside + inside)
        r = np.hypot(q[..., 0], q[..., 1])
        d = np.stack([r - self.half[0], np.abs(q[..., 2]) - self.half[2]], -1)
        outside = np.linalg.norm(np.maximum(d, 0), axis=-1)
        inside = np.minimum(d.max(-1), 0)
        return np.abs(outside + inside)


def intersect(part: Part, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter of the first hit (inf where missed).

    Args:
        origin: [3] common ray origin (camera centre).
        dirs: [..., 3] ray directions (need not be unit).
    Returns:
        t [...] (float32); the hit point is origin + t * dir.
    """
    o = part.to_local(origin[None])[0]
    c, sn = np.cos(part.yaw), np.sin(part.yaw)
    dx = c * dirs[..., 0] + sn * dirs[..., 1]
    dy = -sn * dirs[..., 0] + c * dirs[..., 1]
    dz = dirs[..., 2]
    if part.kind == "box":
        tmin = np.full(dx.shape, -np.inf, dtype=np.float32)
        tmax = np.full(dx.shape, np.inf, dtype=np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for oa, da, h in ((o[0], dx, part.half[0]), (o[1], dy, part.half[1]), (o[2], dz, part.half[2])):
                inv = 1.0 / da
                t1 = (-h - oa) * inv
                t2 = (h - oa) * inv
                np.maximum(tmin, np.minimum(t1, t2), out=tmin)
                np.minimum(tmax, np.maximum(t1, t2), out=tmax)
        hit = (tmax >= tmin) & (tmin > EPS)
        return np.where(hit, tmin, np.inf).astype(np.float32)
    # vertical cylinder: side (quadratic in x, y) and the two caps
    r, hz = part.half[0], part.half[2]
    a = dx * dx + dy * dy
    b = 2 * (o[0] * dx + o[1] * dy)
    cc = o[0] ** 2 + o[1] ** 2 - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        zs = o[2] + ts * dz
        side = (disc >= 0) & (a > 1e-12) & (ts > EPS) & (np.abs(zs) <= hz)
        t_side = np.where(side, ts, np.inf)
        zcap = np.where(dz < 0, hz, -hz)
        tc = (zcap - o[2]) / dz
        xc = o[0] + tc * dx
        yc = o[1] + tc * dy
        cap = (tc > EPS) & (xc * xc + yc * yc <= r * r)
        t_cap = np.where(cap, tc, np.inf)
    return np.minimum(t_side, t_cap).astype(np.float32)


def normals(part: Part, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World normals [M, 3] and local coordinates [M, 3] of surface points [M, 3] of ``part``."""
    q = part.to_local(points)
    if part.kind == "box":
        rel = np.abs(q) / np.maximum(part.half, 1e-9)
        axis = rel.argmax(-1)
        n_local = np.zeros_like(q)
        n_local[np.arange(len(q)), axis] = np.sign(q[np.arange(len(q)), axis])
    else:
        on_cap = np.abs(q[:, 2]) >= part.half[2] * (1 - 1e-4)
        n_local = np.stack([q[:, 0], q[:, 1], np.zeros(len(q))], -1)
        n_local /= np.maximum(np.linalg.norm(n_local, axis=-1, keepdims=True), 1e-9)
        n_local[on_cap] = 0
        n_local[on_cap, 2] = np.sign(q[on_cap, 2])
    c, sn = np.cos(part.yaw), np.sin(part.yaw)
    n = np.stack([c * n_local[:, 0] - sn * n_local[:, 1], sn * n_local[:, 0] + c * n_local[:, 1], n_local[:, 2]], -1)
    return n, q
