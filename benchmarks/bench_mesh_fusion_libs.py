"""The fusion library, chosen by measurement: our TSDF (numpy band + skimage marching cubes) against Open3D's
UniformTSDFVolume, on the same rendered views of the same oracle room, against the same ground truth.

    OMP_NUM_THREADS=2 python benchmarks/bench_mesh_fusion_libs.py --open3d-python "python3" \
        --open3d-path /tmp/o3d_site:/tmp/o3d_deps [--ld-path /tmp/libusb/usr/lib/x86_64-linux-gnu]

Open3D is not a siu3r dependency: it runs in a separate interpreter (``--open3d-python`` with ``--open3d-path`` on
its PYTHONPATH), fed the views through an .npz, so nothing of it is installed into siu3r's environment. Both fuse the
views (input + virtual cameras) that ``siu3r_core.meshing`` renders, at the same voxel size and truncation; only the
fusion and extraction are timed (min / median of --repeats), each in its own process for peak RSS.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads  # noqa: E402

O3D_SCRIPT = r"""
import json, resource, statistics, sys, time
import numpy as np
import open3d as o3d
d = np.load(sys.argv[1]); repeats = int(sys.argv[3])
voxel, trunc = float(d["voxel"]), float(d["trunc"])
ts = []
for _ in range(repeats):
    t = time.perf_counter()
    # ScalableTSDFVolume (0.20) extracted no triangle even from one fronto-parallel plane here; the uniform volume
    # over the surface's bounding cube works
    lo, hi = d["lo"] - trunc, d["hi"] + trunc
    res = int(np.ceil((hi - lo).max() / voxel))
    vol = o3d.pipelines.integration.UniformTSDFVolume(length=res * voxel, resolution=res, sdf_trunc=trunc,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8, origin=lo.astype(np.float64))
    for c in range(len(d["depth"])):
        h, w = d["depth"][c].shape
        K = d["K"][c]
        # Open3D puts pixel centres at integer coordinates; ours at +0.5
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2] - 0.5, K[1, 2] - 0.5)
        depth = np.where(d["valid"][c], d["depth"][c], 0).astype(np.float32)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray((d["rgb"][c] * 255).clip(0, 255).astype(np.uint8))),
            o3d.geometry.Image(depth), depth_scale=1.0, depth_trunc=1e4, convert_rgb_to_intensity=False)
        vol.integrate(rgbd, intr, np.linalg.inv(d["c2w"][c]))
    m = vol.extract_triangle_mesh()
    ts.append(time.perf_counter() - t)
np.savez(sys.argv[2], vertices=np.asarray(m.vertices), faces=np.asarray(m.triangles))
print(json.dumps({"min_s": min(ts), "median_s": statistics.median(ts),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


def _views(room_index: int, seed: int):
    """The oracle scene of bench_mesh, its rendered views (input + virtual) and the ground truth."""
    from bench_mesh import FRAMES, SIZE, oracle_scene, room_surface_samples, visible

    from siu3r_core import meshing
    from siu3r_core.data.synthetic.generate import scene_name, scene_seed
    from siu3r_core.data.synthetic.render import render_view
    from siu3r_core.data.synthetic.room import generate_room

    room = generate_room(scene_seed(seed, room_index), scene_name(room_index), max(FRAMES) + 1)
    K = room.intrinsics.copy()
    K[:2] *= SIZE
    c2w = room.extrinsics[list(FRAMES)]
    rendered = [render_view(room, K, c, SIZE, SIZE) for c in c2w]
    scene, rel = oracle_scene(room, rendered, K, c2w)
    g = scene.kept_gaussians
    means = g.means.numpy().astype(np.float64)
    voxel = meshing.default_voxel_size(means)
    trunc = meshing.TRUNC_VOXELS * voxel
    views = [
        meshing._render_views(g, scene.cameras, 2 * trunc),
        meshing._render_views(
            g,
            meshing.covering_cameras(scene.cameras, np.median(means, 0), meshing.VIRTUAL_VIEWS, meshing.SCENE_CAP_DEG),
            2 * trunc,
        ),
    ]
    pts, sem, ins = room_surface_samples(room, seed=room_index)
    w2c0 = np.linalg.inv(c2w[0])
    pts = pts @ w2c0[:3, :3].T + w2c0[:3, 3]
    gt = pts[visible(pts, rel, K, [r.depth for r in rendered])]
    return views, voxel, trunc, gt


def ours(views, voxel, trunc, repeats):
    from siu3r_core import meshing

    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        vol, mask, lo, surface = meshing._fuse(views, voxel, trunc, None)
        v, f = meshing._extract(vol, mask, lo, voxel)
        off = meshing._off_surface_faces(v, f, surface, voxel)
        v, f, _ = meshing._drop_small_components(v, f[~off], meshing.MIN_COMPONENT_FRACTION)
        ts.append(time.perf_counter() - t)
    return v, f, {"min_s": min(ts), "median_s": statistics.median(ts)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rooms", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--open3d-python", default="python3")
    ap.add_argument("--open3d-path", default="", help="PYTHONPATH for the Open3D interpreter")
    ap.add_argument("--ld-path", default="", help="LD_LIBRARY_PATH for it (Open3D needs libusb-1.0)")
    ap.add_argument("--ours-only", help=argparse.SUPPRESS)
    args = ap.parse_args()
    setup_threads(args.threads)
    import torch
    import trimesh
    from bench_mesh import chamfer_f

    torch.set_num_threads(args.threads)
    if args.ours_only:  # a child process: our fusion alone, for its own peak RSS
        d = np.load(args.ours_only)
        from siu3r_core.meshing import _Views

        views = [_Views(d["c2w"], d["K"], d["rgb"], d["depth"], d["valid"], d["sem"], d["ins"])]
        v, f, t = ours(views, float(d["voxel"]), float(d["trunc"]), args.repeats)
        np.savez(args.ours_only + ".out.npz", vertices=v, faces=f)
        print(json.dumps({**t, "peak_rss_mb": peak_rss_mb()}))
        return
    rows = []
    for i in range(args.rooms):
        views, voxel, trunc, gt = _views(i, args.seed)
        with tempfile.TemporaryDirectory() as tmp:
            npz = os.path.join(tmp, "views.npz")
            cat = {k: np.concatenate([getattr(v, k) for v in views]) for k in ("c2w", "K", "rgb", "depth", "valid")}
            from siu3r_core.meshing import _surface_points

            surf = np.concatenate([_surface_points(v) for v in views])
            np.savez(
                npz,
                **cat,
                lo=surf.min(0),
                hi=surf.max(0),
                sem=np.concatenate([v.semantic for v in views]),
                ins=np.concatenate([v.instance for v in views]),
                voxel=voxel,
                trunc=trunc,
            )
            row = {"room": i, "voxel_size": round(voxel, 5), "views": int(len(cat["depth"]))}
            r = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--ours-only",
                    npz,
                    "--repeats",
                    str(args.repeats),
                    "--threads",
                    str(args.threads),
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            t = json.loads(r.stdout.strip().splitlines()[-1])
            o = np.load(npz + ".out.npz")
            row["open3d_note"] = "UniformTSDFVolume over the surface's bounding cube; marching cubes inside Open3D"
            m = trimesh.Trimesh(o["vertices"], o["faces"], process=False)
            row["ours"] = {
                **{k: round(v, 3) for k, v in t.items()},
                "faces": len(m.faces),
                **chamfer_f(np.asarray(trimesh.sample.sample_surface(m, 200_000, seed=0)[0]), gt),
            }
            env = dict(os.environ, PYTHONPATH=args.open3d_path, LD_LIBRARY_PATH=args.ld_path)
            script = os.path.join(tmp, "o3d_fuse.py")
            Path(script).write_text(O3D_SCRIPT)
            out = os.path.join(tmp, "o3d.npz")
            r = subprocess.run(
                [args.open3d_python, script, npz, out, str(args.repeats)], env=env, capture_output=True, text=True
            )
            if r.returncode != 0:
                row["open3d"] = {"error": r.stderr.strip().splitlines()[-1:]}
            else:
                t = json.loads(r.stdout.strip().splitlines()[-1])
                o = np.load(out)
                m = trimesh.Trimesh(o["vertices"], o["faces"], process=False)
                row["open3d"] = {
                    **{k: round(v, 3) for k, v in t.items()},
                    "faces": len(m.faces),
                    **chamfer_f(np.asarray(trimesh.sample.sample_surface(m, 200_000, seed=0)[0]), gt),
                }
        if "median_s" in row.get("open3d", {}):
            row["open3d_time_ratio_vs_ours"] = round(row["open3d"]["median_s"] / row["ours"]["median_s"], 3)
        rows.append(row)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
