"""Labelled meshes (`siu3r export --format mesh / instance-meshes`) against ground truth, and their cost.

    OMP_NUM_THREADS=2 OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_mesh.py --rooms 3 --json /tmp/mesh.json
    python benchmarks/bench_mesh.py --timing-only     # time and peak memory vs voxel size on examples/demo_scene

Quality, per synthetic room (src/siu3r_core/data/synthetic, two 256x256 views 3 frames apart):
  (a) oracle: a bundle of one flat Gaussian per pixel of the ground-truth depth, colour and labels of both views
      (isolates the fusion); (b) predicted: the bundled model on the two rendered photos, with the ground-truth
      poses, its depth scaled to the ground truth by the median ratio in view 0 (reported as it is).
  Ground truth: every primitive's surface (boxes, cylinders, the room's floor, walls and ceiling) sampled at
  ~1 point per cm^2 with its instance and class, kept where an input view sees it (the mesh cannot know the rest).
  Metrics: Chamfer-L1 (mean of both directions' mean distances, m), F-score at 5 cm (precision: mesh samples within
  5 cm of the ground truth, recall: ground truth within 5 cm of the mesh), for the scene mesh and for each
  instance's mesh (instance-meshes) against that instance's ground truth; per-vertex label accuracy: a vertex's
  semantic / instance label against the ground-truth point nearest to it (predicted instance ids are first mapped
  to the ground-truth id they overlap most).
Timing: wall and CPU seconds and peak RSS of one scene mesh of a 2-view 256x256 bundle, each voxel size in a fresh
  process (peak RSS is per process), min and median of --repeats runs; ratios against the default voxel size.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FRAMES = (0, 3)
SIZE = 256
F_TAU = 0.05


# ------------------------------------------------------------------------------------------- ground truth
def _box_samples(center, half, yaw, density, rng):
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        n = max(8, int(4 * half[u] * half[v] * density))
        for sign in (-1.0, 1.0):
            p = rng.uniform(-1, 1, (n, 3)) * half
            p[:, axis] = sign * half[axis]
            pts.append(p)
    p = np.concatenate(pts)
    c, s = math.cos(yaw), math.sin(yaw)
    return p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + center


def _cyl_samples(center, half, density, rng):
    r, hz = half[0], half[2]
    n_side = max(8, int(2 * math.pi * r * 2 * hz * density))
    th = rng.uniform(0, 2 * math.pi, n_side)
    side = np.stack([r * np.cos(th), r * np.sin(th), rng.uniform(-hz, hz, n_side)], 1)
    n_cap = max(8, int(math.pi * r * r * density))
    caps = []
    for sign in (-1.0, 1.0):
        rr, tt = r * np.sqrt(rng.uniform(0, 1, n_cap)), rng.uniform(0, 2 * math.pi, n_cap)
        caps.append(np.stack([rr * np.cos(tt), rr * np.sin(tt), np.full(n_cap, sign * hz)], 1))
    return np.concatenate([side, *caps]) + center


def room_surface_samples(room, density: float = 1e4, seed: int = 0):
    """World points [P, 3], semantic [P], instance [P] on every surface of a synthetic room (about ``density``
    points per square metre)."""
    from siu3r_core.classes import SCANNET20
    from siu3r_core.data.synthetic.room import FLOOR_INSTANCE, WALL_INSTANCE

    rng = np.random.default_rng(seed)
    w, d, h = room.size
    pts, sem, ins = [], [], []

    def add(p, s, i):
        pts.append(p)
        sem.append(np.full(len(p), s, np.int32))
        ins.append(np.full(len(p), i, np.int32))

    def plane(n, fixed_axis, value, ext_u, ext_v):
        p = np.empty((n, 3))
        others = [a for a in range(3) if a != fixed_axis]
        p[:, others[0]] = rng.uniform(0, ext_u, n)
        p[:, others[1]] = rng.uniform(0, ext_v, n)
        p[:, fixed_axis] = value
        return p

    wall, floor = SCANNET20.by_name("wall").id, SCANNET20.by_name("floor").id
    add(plane(int(w * d * density), 2, 0.0, w, d), floor, FLOOR_INSTANCE)
    add(plane(int(w * d * density), 2, h, w, d), 0, 0)  # the ceiling is in no class
    for axis, ext, other in ((0, w, d), (1, d, w)):
        for value in (0.0, ext):
            add(plane(int(other * h * density), axis, value, *(other, h)), wall, WALL_INSTANCE)
    for obj in room.objects:
        for part in obj.parts:
            if part.kind == "box":
                p = _box_samples(part.center, part.half, part.yaw, density, rng)
            else:
                p = _cyl_samples(part.center, part.half, density, rng)
            add(p, obj.semantic if part.labelled else 0, obj.instance if part.labelled else 0)
    return np.concatenate(pts), np.concatenate(sem), np.concatenate(ins)


def visible(points_view0: np.ndarray, c2w_rel: np.ndarray, K: np.ndarray, depths: list[np.ndarray]) -> np.ndarray:
    """[P] bool: a point (view-0 frame) lies on the surface some input view sees (depth within 1.5 cm + 0.5%)."""
    seen = np.zeros(len(points_view0), bool)
    for c2w, depth in zip(c2w_rel, depths):
        w2c = np.linalg.inv(c2w)
        cam = points_view0 @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(K[0, 0] * cam[:, 0] / z + K[0, 2])
            v = np.floor(K[1, 1] * cam[:, 1] / z + K[1, 2])
        ok = (z > 0.05) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
        dz = np.full(len(z), np.inf)
        dz[ok] = np.abs(depth[v[ok].astype(int), u[ok].astype(int)] - z[ok])
        seen |= dz < 0.015 + 0.005 * np.abs(z)
    return seen


# ------------------------------------------------------------------------------------------- bundles
def _normals_from_depth(points: np.ndarray) -> np.ndarray:
    """[H, W, 3] unit normals of a back-projected depth map [H, W, 3] (central differences), facing the camera."""
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dy[1:-1] = points[2:] - points[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    facing = -points / np.maximum(np.linalg.norm(points, axis=-1, keepdims=True), 1e-12)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), facing)  # image border: face the camera
    flip = (n * points).sum(-1) > 0
    n[flip] *= -1
    return n


def oracle_scene(room, rendered, K: np.ndarray, c2w_world: np.ndarray):
    """A Scene of one flat Gaussian per pixel of the ground-truth depth (view-0 frame), with its colour, labels."""
    import torch

    from siu3r_core.scene import Scene, ViewMaps, summarize_instances
    from siu3r_core.sh import rgb_to_sh0
    from siu3r_core.types import Cameras, Gaussians, rotmat_to_quat

    w2c0 = np.linalg.inv(c2w_world[0])
    rel = np.stack([w2c0 @ c for c in c2w_world])
    means, rots, scales, cols, sem, ins = [], [], [], [], [], []
    h, w = rendered[0].depth.shape
    ys, xs = np.mgrid[0:h, 0:w]
    for r, c2w in zip(rendered, rel):
        d = r.depth.astype(np.float64)
        cam = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0] * d, (ys + 0.5 - K[1, 2]) / K[1, 1] * d, d], -1)
        n_cam = _normals_from_depth(cam)
        cos = np.abs((n_cam * cam).sum(-1)) / np.maximum(np.linalg.norm(cam, axis=-1), 1e-9)
        foot = d / K[0, 0] / np.clip(cos, 0.25, 1.0)  # a pixel's footprint on the surface
        pts = cam.reshape(-1, 3) @ c2w[:3, :3].T + c2w[:3, 3]
        nrm = n_cam.reshape(-1, 3) @ c2w[:3, :3].T
        helper = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
        a = np.cross(nrm, helper)
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b = np.cross(nrm, a)
        means.append(pts)
        rots.append(np.stack([a, b, nrm], 2))
        f = foot.reshape(-1)
        scales.append(np.stack([f * 0.7, f * 0.7, f * 0.05], 1))
        cols.append(r.rgb.reshape(-1, 3) / 255.0)
        sem.append(r.semantic.reshape(-1))
        ins.append(r.instance.reshape(-1))
    n = sum(len(m) for m in means)
    sh = torch.zeros(n, 1, 3)
    sh[:, 0] = rgb_to_sh0(torch.from_numpy(np.concatenate(cols)).float())
    g = Gaussians(
        means=torch.from_numpy(np.concatenate(means)).float(),
        quats=rotmat_to_quat(torch.from_numpy(np.concatenate(rots))).float(),
        scales=torch.from_numpy(np.concatenate(scales)).float(),
        opacities=torch.full((n,), 0.99),
        sh=sh,
        semantic_label=torch.from_numpy(np.concatenate(sem)).int(),
        instance_label=torch.from_numpy(np.concatenate(ins)).int(),
    )
    cams = Cameras.from_pixel_intrinsics(torch.from_numpy(rel).float(), torch.from_numpy(K).float(), w, h)
    views = [ViewMaps(f"view{i}", r.rgb / 255.0, r.depth, r.semantic, r.instance) for i, r in enumerate(rendered)]
    return Scene(
        gaussians=g,
        cameras=cams,
        instances=summarize_instances(g),
        views=views,
        view_names=[v.name for v in views],
        provenance={"model": "oracle (ground-truth depth)"},
    ), rel


def predicted_scene(predictor, rendered, K: np.ndarray, rel: np.ndarray):
    import torch

    images = np.stack([r.rgb for r in rendered])
    pred = predictor.predict_views(images, K, poses=torch.from_numpy(rel).float())
    return pred.scene


# ------------------------------------------------------------------------------------------- metrics
def chamfer_f(mesh_pts: np.ndarray, gt_pts: np.ndarray, tau: float = F_TAU) -> dict:
    from scipy.spatial import cKDTree

    if len(mesh_pts) == 0 or len(gt_pts) == 0:
        return {"chamfer": float("nan"), "precision": 0.0, "recall": 0.0, "fscore": 0.0}
    d_m, _ = cKDTree(gt_pts).query(mesh_pts)
    d_g, _ = cKDTree(mesh_pts).query(gt_pts)
    p, r = float((d_m < tau).mean()), float((d_g < tau).mean())
    return {
        "chamfer": round(float(0.5 * (d_m.mean() + d_g.mean())), 4),
        "precision": round(p, 4),
        "recall": round(r, 4),
        "fscore": round(2 * p * r / max(p + r, 1e-12), 4),
    }


DIST_BINS = (0.0, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, math.inf)


def error_breakdown(
    mesh_pts: np.ndarray, gt_pts: np.ndarray, gt_ins: np.ndarray, names: dict, tau: float = F_TAU
) -> dict:
    """Where the scene mesh's errors are: histograms of both directions' distances (bins ``DIST_BINS``, m) and,
    per ground-truth segment (a mesh sample counts for the segment of its nearest ground-truth point), the
    points, the misses (ground truth farther than ``tau`` from the mesh), the mesh samples and the bad ones
    (farther than ``tau`` from the ground truth), worst first."""
    from scipy.spatial import cKDTree

    from siu3r_core.data.synthetic.room import FLOOR_INSTANCE, WALL_INSTANCE

    if len(mesh_pts) == 0 or len(gt_pts) == 0:
        return {}
    d_m, near = cKDTree(gt_pts).query(mesh_pts)
    d_g, _ = cKDTree(mesh_pts).query(gt_pts)
    rows = []
    for iid in np.unique(gt_ins):
        on_gt, on_mesh = gt_ins == iid, gt_ins[near] == iid
        name = names.get(int(iid)) or {WALL_INSTANCE: "wall", FLOOR_INSTANCE: "floor"}.get(
            int(iid), "ceiling/unlabelled"
        )
        rows.append(
            {
                "id": int(iid),
                "class": name,
                "gt": int(on_gt.sum()),
                "missed": int((d_g[on_gt] >= tau).sum()),
                "mesh": int(on_mesh.sum()),
                "bad": int((d_m[on_mesh] >= tau).sum()),
            }
        )
    rows.sort(key=lambda r: -(r["missed"] + r["bad"]))
    return {
        "bins_m": list(DIST_BINS[:-1]),
        "mesh_to_gt_hist": np.histogram(d_m, DIST_BINS)[0].tolist(),
        "gt_to_mesh_hist": np.histogram(d_g, DIST_BINS)[0].tolist(),
        "mesh_to_gt_median": round(float(np.median(d_m)), 4),
        "per_segment": rows,
    }


def surface_points(mesh, n: int = 200_000, seed: int = 0) -> np.ndarray:
    import trimesh

    if len(mesh.faces) == 0:
        return np.zeros((0, 3))
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts)


def label_accuracy(mesh, gt_pts, gt_sem, gt_ins, map_instances: bool) -> dict:
    from scipy.spatial import cKDTree

    _, near = cKDTree(gt_pts).query(np.asarray(mesh.vertices))
    sem = np.asarray(mesh.vertex_attributes["semantic_label"])
    ins = np.asarray(mesh.vertex_attributes["instance_label"])
    t_sem, t_ins = gt_sem[near], gt_ins[near]
    if map_instances:  # predicted ids are arbitrary: each to the ground-truth id it overlaps most
        mapped = np.zeros_like(ins)
        for i in np.unique(ins):
            vals, counts = np.unique(t_ins[ins == i], return_counts=True)
            mapped[ins == i] = vals[np.argmax(counts)] if i > 0 else 0
        ins = mapped
    return {
        "semantic_acc": round(float((sem == t_sem).mean()), 4),
        "instance_acc": round(float((ins == t_ins).mean()), 4),
    }


def evaluate_scene(scene, gt_pts, gt_sem, gt_ins, scale: float, predicted: bool, cls_names: dict) -> dict:
    import siu3r

    t0 = time.perf_counter()
    mesh = siu3r.export.mesh(scene)
    t_scene = time.perf_counter() - t0
    mesh.vertices = np.asarray(mesh.vertices) * scale
    samples = surface_points(mesh)
    res = {
        "scene": chamfer_f(samples, gt_pts),
        "errors": error_breakdown(samples, gt_pts, gt_ins, cls_names),
        "vertices": len(mesh.vertices),
        "voxel_size": mesh.metadata["siu3r"]["voxel_size"] * scale,
        "mesh_s": round(t_scene, 2),
        **label_accuracy(mesh, gt_pts, gt_sem, gt_ins, predicted),
    }
    t0 = time.perf_counter()
    parts, skipped = siu3r.export.instance_meshes(scene)
    res["instance_meshes_s"] = round(time.perf_counter() - t0, 2)
    inst = []
    for entry, m in parts:
        m.vertices = np.asarray(m.vertices) * scale
        if predicted:  # the ground-truth instance this predicted one overlaps most
            _, near = __import__("scipy.spatial", fromlist=["cKDTree"]).cKDTree(gt_pts).query(m.vertices)
            vals, counts = np.unique(gt_ins[near], return_counts=True)
            gid = int(vals[np.argmax(counts)])
        else:
            gid = int(entry["id"])
        sel = gt_ins == gid
        if gid <= 0 or not sel.any():
            continue
        g = gt_pts[sel]
        size = float((g.max(0) - g.min(0)).max())
        inst.append(
            {
                "id": entry["id"],
                "gt_id": gid,
                "class": cls_names.get(gid, entry["class_name"]),
                "size_m": round(size, 3),
                **chamfer_f(surface_points(m, 50_000), g),
            }
        )
    res["instances"] = inst
    big = [i["fscore"] for i in inst if i["size_m"] > 0.3]
    res["instances_over_30cm_mean_f"] = round(float(np.mean(big)), 4) if big else None
    res["instances_over_30cm_min_f"] = round(float(np.min(big)), 4) if big else None
    res["skipped_segments"] = len(skipped)
    return res


def quality(rooms: int, seed: int, with_model: bool) -> list[dict]:
    from siu3r_core.data.synthetic.generate import scene_name, scene_seed
    from siu3r_core.data.synthetic.render import render_view
    from siu3r_core.data.synthetic.room import generate_room

    predictor = None
    if with_model:
        import siu3r

        predictor = siu3r.Predictor()
    out = []
    for i in range(rooms):
        room = generate_room(scene_seed(seed, i), scene_name(i), max(FRAMES) + 1)
        K = room.intrinsics.copy()
        K[:2] *= SIZE
        c2w = room.extrinsics[list(FRAMES)]
        rendered = [render_view(room, K, c, SIZE, SIZE) for c in c2w]
        scene, rel = oracle_scene(room, rendered, K, c2w)
        pts, sem, ins = room_surface_samples(room, seed=i)
        w2c0 = np.linalg.inv(c2w[0])
        pts = pts @ w2c0[:3, :3].T + w2c0[:3, 3]
        seen = visible(pts, rel, K, [r.depth for r in rendered])
        gt_pts, gt_sem, gt_ins = pts[seen], sem[seen], ins[seen]
        names = {o.instance: o.cls for o in room.objects}
        row = {"room": room.name, "type": room.room_type, "objects": len(room.objects), "gt_points": int(seen.sum())}
        row["oracle"] = evaluate_scene(scene, gt_pts, gt_sem, gt_ins, 1.0, False, names)
        if predictor is not None:
            pred = predicted_scene(predictor, rendered, K, rel)
            print(json.dumps({"room": room.name, "oracle": row["oracle"]}), flush=True)
            d_pred = pred.views[0].depth
            gt_d = rendered[0].depth  # at the prediction's size (the model may run at a lower resolution)
            gy = np.arange(d_pred.shape[0]) * gt_d.shape[0] // d_pred.shape[0]
            gx = np.arange(d_pred.shape[1]) * gt_d.shape[1] // d_pred.shape[1]
            gt_d = gt_d[gy][:, gx]
            ok = (d_pred > 0) & (gt_d > 0)
            scale = float(np.median(gt_d[ok] / d_pred[ok])) if ok.any() else 1.0
            row["predicted"] = evaluate_scene(pred, gt_pts, gt_sem, gt_ins, scale, True, names)
            row["predicted"]["depth_scale"] = round(scale, 4)
        out.append(row)
        print(json.dumps(row), flush=True)
    return out


# ------------------------------------------------------------------------------------------- timing
def time_one(bundle: str, voxel: float | None, repeats: int) -> dict:
    import torch

    import siu3r

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    scene = siu3r.read_bundle(bundle)
    walls, cpus, meta = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        m = siu3r.export.mesh(scene, voxel_size=voxel)
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
        meta = m.metadata["siu3r"]
    return {
        "voxel_size": meta["voxel_size"],
        "faces": len(m.faces),
        "wall_min_s": round(min(walls), 3),
        "wall_median_s": round(statistics.median(walls), 3),
        "cpu_median_s": round(statistics.median(cpus), 3),
        "peak_rss_mb": round(peak_rss_mb(), 1),
    }


def timing(bundle: str, factors: list[float], repeats: int) -> list[dict]:
    rows = []
    base = None
    for f in factors:
        arg = "default" if f == 1.0 else str(f)
        cmd = [sys.executable, __file__, "--time-one", bundle, arg, "--repeats", str(repeats)]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        r["voxel_factor"] = f
        base = base or r
        r["wall_ratio_vs_default"] = round(r["wall_median_s"] / base["wall_median_s"], 3)
        r["rss_ratio_vs_default"] = round(r["peak_rss_mb"] / base["peak_rss_mb"], 3)
        rows.append(r)
        print(json.dumps(r), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rooms", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-model", action="store_true", help="skip (b), the bundled model's predictions")
    ap.add_argument("--timing-only", action="store_true")
    ap.add_argument("--quality-only", action="store_true")
    ap.add_argument("--bundle", default=str(ROOT / "examples" / "demo_scene"), help="timing: a 2-view bundle")
    ap.add_argument("--factors", default="1,2,0.5", help="timing: voxel sizes as multiples of the default")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write all results here")
    ap.add_argument("--time-one", nargs=2, metavar=("BUNDLE", "VOXEL"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    setup_threads(args.threads)
    if args.time_one:
        bundle, arg = args.time_one
        voxel = None
        if arg != "default":
            from siu3r import read_bundle
            from siu3r_core.meshing import default_voxel_size

            means = read_bundle(bundle, load_views=False).kept_gaussians.means.numpy().astype(np.float64)
            voxel = default_voxel_size(means) * float(arg)
        print(json.dumps(time_one(bundle, voxel, args.repeats)))
        return
    results: dict = {"threads": args.threads}
    factors = [float(f) for f in args.factors.split(",")]
    if factors[0] != 1.0:
        factors = [1.0, *[f for f in factors if f != 1.0]]
    if not args.quality_only:
        results["timing"] = timing(args.bundle, factors, args.repeats)
    if not args.timing_only:
        rows = quality(args.rooms, args.seed, not args.no_model)
        results["quality"] = rows
        for key in ("oracle", "predicted"):
            got = [r[key] for r in rows if key in r]
            if got:
                results[f"{key}_summary"] = {
                    "scene_f_mean": round(float(np.mean([g["scene"]["fscore"] for g in got])), 4),
                    "scene_chamfer_mean": round(float(np.mean([g["scene"]["chamfer"] for g in got])), 4),
                    "inst_over_30cm_f_mean": round(
                        float(np.mean([g["instances_over_30cm_mean_f"] or 0 for g in got])), 4
                    ),
                    "semantic_acc_mean": round(float(np.mean([g["semantic_acc"] for g in got])), 4),
                    "instance_acc_mean": round(float(np.mean([g["instance_acc"] for g in got])), 4),
                }
                print(json.dumps({key: results[f"{key}_summary"]}))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
