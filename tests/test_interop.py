"""Exports read by their real consumers (pycolmap, trimesh) or checked against the consumer's documented rule
(nerfstudio's dataparser, glTF axes, the INRIA 3DGS loader)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from plyfile import PlyData

from siu3r_core.export import SPARSE_MIN_OPACITY, export_scene
from siu3r_core.export_options import PointsOptions
from siu3r_core.io.bundle import read_bundle, write_bundle
from siu3r_core.io.colmap import point_observations
from siu3r_core.types import Cameras

INRIA_COLUMNS = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]


def _nerfstudio_intrinsics(meta: dict) -> list[dict]:
    """nerfstudio 1.1.5's dataparser rule (nerfstudio_dataparser.py): for each of fl_x fl_y cx cy w h, a value at
    the top level of transforms.json is used for every frame and the frames' own values are not read."""
    return [
        {k: float(meta[k] if k in meta else f[k]) for k in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
        for f in meta["frames"]
    ]


def _two_focal_bundle(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    k = scene.cameras.pixel_intrinsics().clone()
    k[1, 0, 0] *= 1.25  # view 1 zoomed in: another focal length, as photos from two phones
    k[1, 1, 1] *= 1.25
    k[1, 0, 2] += 7.0
    scene.cameras = Cameras.from_pixel_intrinsics(
        scene.cameras.extrinsics, k, scene.cameras.widths, scene.cameras.heights
    )
    out = tmp_path / "two_focal"
    write_bundle(scene, out)
    return read_bundle(out), out


def test_nerfstudio_reads_each_frames_own_intrinsics(demo_bundle, tmp_path):
    scene, bundle = _two_focal_bundle(demo_bundle, tmp_path)
    export_scene(scene, bundle, "nerfstudio", tmp_path / "ns")
    meta = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    k = scene.cameras.pixel_intrinsics().double()
    got = _nerfstudio_intrinsics(meta)
    for i, f in enumerate(got):
        assert (f["fl_x"], f["fl_y"], f["cx"], f["cy"]) == pytest.approx(
            (float(k[i, 0, 0]), float(k[i, 1, 1]), float(k[i, 0, 2]), float(k[i, 1, 2]))
        )
    # what still agrees (the image size) may stay shared
    assert meta["w"] == 256 and meta["h"] == 256 and "fl_x" not in meta and "cx" not in meta


def test_nerfstudio_keeps_shared_intrinsics_when_all_frames_agree(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "nerfstudio", tmp_path / "ns")
    meta = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert meta["fl_x"] == 200.0 and meta["cx"] == 128.0
    assert _nerfstudio_intrinsics(meta)[1]["fl_x"] == meta["frames"][1]["fl_x"]


def test_glb_points_are_in_gltf_y_up_axes(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "points", tmp_path / "p.ply", color_by="semantic")
    export_scene(scene, demo_bundle, "points", tmp_path / "p.glb", color_by="semantic")
    ply = PlyData.read(str(tmp_path / "p.ply"))["vertex"].data
    cv = np.stack([ply["x"], ply["y"], ply["z"]], 1).astype(np.float64)
    geom = list(trimesh.load(tmp_path / "p.glb").geometry.values())[0]
    np.testing.assert_allclose(np.asarray(geom.vertices), cv * [1, -1, -1], atol=1e-6)
    # glTF 2.0 (section 3.4): +Y is up and the front of the asset faces +Z: the floor is under the table
    up = np.asarray(geom.vertices)[:, 1]
    floor, table = ply["semantic_label"] == 2, ply["semantic_label"] == 7
    assert up[floor].mean() < up[table].mean() - 0.3
    # the input cameras looked at the scene along -Z (glTF cameras look down -Z)
    assert np.median(np.asarray(geom.vertices)[:, 2]) < 0


@pytest.mark.slow
def test_colmap_model_has_consistent_tracks_in_pycolmap(demo_bundle, tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    scene = read_bundle(demo_bundle)
    res = export_scene(scene, demo_bundle, "colmap", tmp_path / "colmap")
    rec = pycolmap.Reconstruction(str(tmp_path / "colmap" / "sparse" / "0"))
    assert rec.num_images() == 2
    # points no view sees (the demo's primitives have faces outside both views) are not COLMAP points
    kept = int((scene.gaussians.opacities >= SPARSE_MIN_OPACITY).sum())
    assert rec.num_points3D() == kept - res.summary["dropped_unobserved"] == res.summary["points3D"]
    assert res.summary["dropped_unobserved"] < 0.2 * kept
    assert res.summary["observations"] == rec.compute_num_observations()
    # every image observes points (gsplat's parser indexes points per image for --depth_loss)
    for image in rec.images.values():
        assert image.num_points3D > 1000, image.name
    # every point has a track; each track element points back to it and reprojects onto its 2D point
    lengths = []
    for pid, pt in rec.points3D.items():
        els = pt.track.elements
        assert els, pid
        lengths.append(len(els))
        for el in els:
            image = rec.images[el.image_id]
            p2d = image.points2D[el.point2D_idx]
            assert p2d.point3D_id == pid
            np.testing.assert_allclose(image.project_point(pt.xyz), p2d.xy, atol=1e-3)
    assert max(lengths) == 2 and min(lengths) == 1  # seen in both views where both see it, else in one
    rec.update_point_3d_errors()
    assert rec.compute_mean_reprojection_error() < 1e-3


def test_pixel_aligned_points_are_observed_at_their_source_pixel():
    # view 0 sees a fronto-parallel wall at depth 2 behind a small box at depth 1; view 1 is beside it
    h = w = 32
    k = torch.tensor([[[40.0, 0, 16], [0, 40.0, 16], [0, 0, 1]]]).repeat(2, 1, 1)
    c2w = torch.eye(4).repeat(2, 1, 1)
    c2w[1, 0, 3] = 0.1
    cams = Cameras.from_pixel_intrinsics(c2w, k, [w, w], [h, h])
    depth = np.full((h, w), 2.0)
    depth[12:20, 12:20] = 1.0
    ys, xs = np.mgrid[0:h, 0:w]
    u, v = xs + 0.5, ys + 0.5  # pixel centres
    pts = np.stack([(u - 16) / 40 * depth, (v - 16) / 40 * depth, depth], -1).reshape(-1, 3)
    obs = point_observations(pts, cams, [depth, None])
    src = obs.view == 0
    np.testing.assert_array_equal(np.sort(obs.point[src]), np.arange(h * w))  # each one in its source view
    np.testing.assert_allclose(obs.xy[src][np.argsort(obs.point[src])], np.stack([u, v], -1).reshape(-1, 2), atol=1e-9)
    # with view 1's depth map, points hidden from it behind the box are not in its track
    d1 = np.full((h, w), 2.0)
    box_in_1 = np.zeros((h, w), bool)
    uv1 = pts.copy()
    uv1[:, 0] -= 0.1
    px = np.floor(40 * uv1[:, 0] / uv1[:, 2] + 16).astype(int)
    py = np.floor(40 * uv1[:, 1] / uv1[:, 2] + 16).astype(int)
    on_box = pts[:, 2] == 1.0
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    d1[py[on_box & inside], px[on_box & inside]] = 1.0
    box_in_1[py[on_box & inside], px[on_box & inside]] = True
    obs = point_observations(pts, cams, [depth, d1])
    seen_in_1 = set(obs.point[obs.view == 1].tolist())
    occluded = np.nonzero(~on_box & inside & box_in_1[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)])[0]
    assert len(occluded) > 10 and not (set(occluded.tolist()) & seen_in_1)
    assert set(np.nonzero(on_box & inside)[0].tolist()) <= seen_in_1


@pytest.mark.slow
def test_export_no_labels_writes_the_plain_inria_layout(cli, demo_bundle, tmp_path):
    r = cli(
        "export",
        str(demo_bundle),
        "--format",
        "ply",
        "--out",
        str(tmp_path / "s.ply"),
        "--no-labels",
        "--sh-degree",
        "1",
    )
    assert r.returncode == 0, r.stderr
    names = list(PlyData.read(str(tmp_path / "s.ply"))["vertex"].data.dtype.names)
    assert names == INRIA_COLUMNS + [f"f_rest_{i}" for i in range(9)] + [
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
    ]
    r = cli("export", str(demo_bundle), "--format", "points", "--out", str(tmp_path / "p.ply"), "--no-labels")
    assert r.returncode == 0, r.stderr
    assert list(PlyData.read(str(tmp_path / "p.ply"))["vertex"].data.dtype.names) == [
        "x",
        "y",
        "z",
        "red",
        "green",
        "blue",
    ]
    r = cli("export", str(demo_bundle), "--format", "ply", "--out", str(tmp_path / "l.ply"))
    assert "instance_label" in PlyData.read(str(tmp_path / "l.ply"))["vertex"].data.dtype.names  # default keeps


def test_ply_dc_matches_inria_loader_at_sh_degree_0(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "ply-dc", tmp_path / "dc.ply")
    names = PlyData.read(str(tmp_path / "dc.ply"))["vertex"].data.dtype.names
    rest = [n for n in names if n.startswith("f_rest_")]
    # INRIA's GaussianModel.load_ply asserts len(f_rest_*) == 3 * ((max_sh_degree + 1) ** 2 - 1)
    assert len(rest) == 3 * ((0 + 1) ** 2 - 1)
    assert len(rest) != 3 * ((3 + 1) ** 2 - 1)  # why its default --sh_degree 3 refuses the file


def test_point_exports_use_the_documented_opacity_thresholds(demo_bundle, tmp_path):
    from siu3r_core.io.ply import write_ply

    scene = read_bundle(demo_bundle)
    op = scene.gaussians.opacities.clone()
    op[::3] = 0.3  # between the two thresholds
    op[1::7] = 0.05  # below both
    scene.gaussians.opacities = op
    bundle = tmp_path / "b"
    shutil.copytree(demo_bundle, bundle)
    write_ply(bundle / "scene.ply", scene.gaussians, max_sh_degree=3, min_opacity=None)
    scene = read_bundle(bundle)
    o = scene.gaussians.opacities.numpy()
    res = export_scene(scene, bundle, "points", tmp_path / "p.ply")
    points_min = PointsOptions().min_opacity  # the points format's default threshold (an option of the format)
    assert res.summary["points"] == int((o >= points_min).sum()) and points_min == 0.1
    res = export_scene(scene, bundle, "colmap", tmp_path / "c")
    assert res.summary["points3D"] + res.summary["dropped_unobserved"] == int((o >= SPARSE_MIN_OPACITY).sum())
    assert SPARSE_MIN_OPACITY == 0.5
    doc = (__import__("pathlib").Path(__file__).resolve().parents[1] / "docs" / "FORMAT.md").read_text()
    assert "opacity >= 0.5" in doc and "opacity >= 0.1" in doc


def test_instances_export_without_labels(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "instances", tmp_path / "parts", labels=False)
    index = json.loads((tmp_path / "parts" / "index.json").read_text())["parts"]
    for part in index:
        names = PlyData.read(str(tmp_path / "parts" / part["file"]))["vertex"].data.dtype.names
        assert "instance_label" not in names and "semantic_label" not in names
    assert sum(p["gaussians"] for p in index) == len(scene.gaussians)


@pytest.mark.slow
def test_bundle_in_the_photo_frame_reads_back_and_exports_like_the_model_frame(cli, tmp_path):
    """Bundles whose maps are written at the photo's size (the default) read back into model-frame maps, so the
    COLMAP tracks, which check each point against its view's depth, are those of a model-frame bundle."""
    import cv2

    from siu3r_core.predictor import default_checkpoint

    room = Path(__file__).resolve().parents[1] / "examples" / "room1"
    imgs = []
    for name in ("view1.jpg", "view2.jpg"):
        img = cv2.imread(str(room / name))
        p = tmp_path / name.replace(".jpg", ".png")
        cv2.imwrite(str(p), cv2.resize(img, (384, 256), interpolation=cv2.INTER_AREA))  # wide: a real crop
        imgs.append(str(p))
    outs = {}
    for size in ("model", "original"):
        out = tmp_path / f"b_{size}"
        r = cli(
            "infer",
            *imgs,
            "--fov",
            "60",
            "-c",
            str(default_checkpoint()),
            "--output-size",
            size,
            "--out",
            str(out),
            "--quiet",
        )
        assert r.returncode == 0, r.stderr
        outs[size] = out
    a, b = read_bundle(outs["model"]), read_bundle(outs["original"])
    for va, vb in zip(a.views, b.views):
        assert vb.semantic.shape == va.semantic.shape == va.rgb.shape[:2]
        assert (va.semantic == vb.semantic).all() and (va.instance == vb.instance).all()
        assert np.allclose(va.depth, vb.depth, rtol=0.02, atol=1e-4)
    counts = {}
    for size, bundle in outs.items():
        r = cli("export", str(bundle), "--format", "colmap", "--out", str(tmp_path / f"colmap_{size}"), "--json")
        assert r.returncode == 0, r.stderr
        lines = (tmp_path / f"colmap_{size}" / "sparse" / "0" / "images.txt").read_text().splitlines()
        points2d = [ln for ln in lines if ln and not ln.startswith("#")][1::2]
        counts[size] = [len(ln.split()) // 3 for ln in points2d]
    for m, o in zip(counts["model"], counts["original"]):
        assert abs(m - o) <= 0.02 * m, counts
