"""A small labelled Gaussian scene built from coloured primitives: a test fixture (``conftest.demo_bundle``) and
the source of ``examples/demo_scene`` (``python tests/scene_factory.py examples/demo_scene --overwrite`` rewrites it).

The scene lives in the camera frame of view 0 (OpenCV axes: y down, z forward): a floor and a back wall (stuff)
with a table, two chairs and a cabinet (things). Gaussians are flat discs sampled on the primitives' surfaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from siu3r_core.classes import SCANNET20
from siu3r_core.render.labelled import render_scene_views
from siu3r_core.scene import Scene, summarize_instances
from siu3r_core.sh import rgb_to_sh0
from siu3r_core.types import Cameras, Gaussians, rotmat_to_quat


@dataclass
class _Box:
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[float, float, float]
    class_name: str
    instance: int


def _box_surface(box: _Box, density: float, rng: np.random.Generator):
    """Points, normals on the 6 faces of an axis-aligned box, about ``density`` points per square metre."""
    c, s = np.array(box.center), np.array(box.size)
    pts, nrm = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = [a for a in range(3) if a != axis]
            area = s[u] * s[v]
            n = max(4, int(area * density))
            p = rng.uniform(-0.5, 0.5, (n, 3)) * s
            p[:, axis] = sign * 0.5 * s[axis]
            nn = np.zeros((n, 3))
            nn[:, axis] = sign
            pts.append(p + c)
            nrm.append(nn)
    return np.concatenate(pts), np.concatenate(nrm)


def _disc_frames(normals: np.ndarray) -> np.ndarray:
    """Rotation matrices whose third column is the normal (flat discs lie in the surface)."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    a = np.cross(n, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    return np.stack([a, b, n], axis=2)


def demo_boxes() -> list[_Box]:
    """The demo scene's primitives (view-0 frame, metres): its ground-truth geometry."""
    floor_y, wall_z = 1.2, 4.5
    return [
        _Box((0.0, floor_y + 0.01, 2.9), (4.0, 0.02, 3.4), (0.55, 0.45, 0.35), "floor", 1),
        _Box((0.0, -0.3, wall_z), (4.0, 3.0, 0.02), (0.85, 0.85, 0.8), "wall", 2),
        _Box((0.0, floor_y - 0.75, 3.0), (1.2, 0.05, 0.8), (0.6, 0.35, 0.15), "table", 3),
        _Box((-0.5, floor_y - 0.375, 3.0), (0.05, 0.75, 0.7), (0.5, 0.3, 0.12), "table", 3),
        _Box((0.5, floor_y - 0.375, 3.0), (0.05, 0.75, 0.7), (0.5, 0.3, 0.12), "table", 3),
        _Box((-0.9, floor_y - 0.45, 2.5), (0.45, 0.05, 0.45), (0.15, 0.35, 0.75), "chair", 4),
        _Box((-0.9, floor_y - 0.7, 2.3), (0.45, 0.5, 0.05), (0.15, 0.35, 0.75), "chair", 4),
        _Box((-0.9, floor_y - 0.22, 2.5), (0.3, 0.45, 0.3), (0.12, 0.3, 0.65), "chair", 4),
        _Box((0.9, floor_y - 0.45, 3.5), (0.45, 0.05, 0.45), (0.8, 0.2, 0.2), "chair", 5),
        _Box((0.9, floor_y - 0.7, 3.7), (0.45, 0.5, 0.05), (0.8, 0.2, 0.2), "chair", 5),
        _Box((0.9, floor_y - 0.22, 3.5), (0.3, 0.45, 0.3), (0.7, 0.15, 0.15), "chair", 5),
        _Box((1.6, floor_y - 0.6, 4.2), (0.6, 1.2, 0.5), (0.9, 0.9, 0.95), "cabinet", 6),
    ]


def box_surface_distance(points: np.ndarray, boxes: list[_Box] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance [M] of points [M, 3] to the nearest box surface of the demo scene, and that box's instance [M]."""
    boxes = demo_boxes() if boxes is None else boxes
    best = np.full(len(points), np.inf)
    inst = np.zeros(len(points), np.int32)
    for box in boxes:
        q = np.abs(points - np.array(box.center)) - 0.5 * np.array(box.size)
        d = np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0))
        closer = d < best
        best[closer], inst[closer] = d[closer], box.instance
    return best, inst


def primitive_scene(seed: int = 0, density: float = 300.0) -> Scene:
    """Build the demo scene (about 15-20k Gaussians) with two cameras."""
    rng = np.random.default_rng(seed)
    boxes = demo_boxes()
    means, normals, colors, sem, ins = [], [], [], [], []
    for box in boxes:
        p, n = _box_surface(box, density, rng)
        means.append(p)
        normals.append(n)
        shade = rng.uniform(0.9, 1.1, (len(p), 1))
        colors.append(np.clip(np.array(box.color) * shade, 0, 1))
        sem.append(np.full(len(p), SCANNET20.by_name(box.class_name).id))
        ins.append(np.full(len(p), box.instance))
    means, normals, colors = np.concatenate(means), np.concatenate(normals), np.concatenate(colors)
    rot = torch.from_numpy(_disc_frames(normals))
    spacing = 1.0 / np.sqrt(density)
    n = len(means)
    scales = np.stack([np.full(n, spacing * 0.6), np.full(n, spacing * 0.6), np.full(n, spacing * 0.05)], 1)
    sh = torch.zeros(n, 4, 3)
    sh[:, 0] = rgb_to_sh0(torch.from_numpy(colors).float())
    g = Gaussians(
        means=torch.from_numpy(means).float(),
        quats=rotmat_to_quat(rot).float(),
        scales=torch.from_numpy(scales).float(),
        opacities=torch.full((n,), 0.95),
        sh=sh,
        semantic_label=torch.from_numpy(np.concatenate(sem)).int(),
        instance_label=torch.from_numpy(np.concatenate(ins)).int(),
    )
    # view 0 at the origin; view 1 moved right and turned left by 12 degrees
    a = np.deg2rad(-12.0)
    c2w1 = np.eye(4)
    c2w1[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    c2w1[:3, 3] = [0.6, 0.0, 0.1]
    K = np.array([[200.0, 0, 128], [0, 200.0, 128], [0, 0, 1]])
    cams = Cameras.from_pixel_intrinsics(
        torch.tensor(np.stack([np.eye(4), c2w1])).float(), torch.tensor(K).float(), 256, 256
    )
    scene = Scene(
        gaussians=g,
        cameras=cams,
        instances=summarize_instances(g),
        view_names=["view0", "view1"],
        provenance={
            "model": "tests/scene_factory.primitive_scene",
            "seed": seed,
            "note": "synthetic primitives, not a model prediction",
        },
    )
    scene.views = render_scene_views(scene)  # colour, depth and labels in its cameras (one pass per view)
    return scene


if __name__ == "__main__":
    import sys

    from siu3r_core.io.bundle import write_bundle

    write_bundle(primitive_scene(seed=0), sys.argv[1], overwrite="--overwrite" in sys.argv[2:])
