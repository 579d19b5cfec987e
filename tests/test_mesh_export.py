"""Labelled meshes through the real ``siu3r export`` (mesh, instance-meshes) and ``siu3r.export.mesh``: files open in
trimesh with their labels, labels match the scene's segments, the surface lies where the known geometry is, and bad
input exits 2 with nothing written."""

import json

import numpy as np
import pytest
import trimesh
from plyfile import PlyData
from scipy.spatial import cKDTree

from scene_factory import box_surface_distance

# a coarse, quick fusion (the defaults are exercised by the slow test and benchmarks/bench_mesh.py)
FAST = ("--views", "4", "--voxel-size", "0.03")


def _ply_labels(path):
    v = PlyData.read(str(path))["vertex"]
    return (
        np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64),
        np.asarray(v["semantic_label"]),
        np.asarray(v["instance_label"]),
    )


def _gaussians(bundle):
    from siu3r import read_bundle

    g = read_bundle(bundle, load_views=False).kept_gaussians
    return (g.means.numpy().astype(np.float64), g.semantic_label.numpy(), g.instance_label.numpy())


def _seen_in_inputs(bundle, points):
    from siu3r import read_bundle

    scene = read_bundle(bundle)
    seen = np.zeros(len(points), bool)
    K = scene.cameras.pixel_intrinsics().numpy()
    for c, view in enumerate(scene.views):
        w2c = np.linalg.inv(scene.cameras.extrinsics[c].numpy())
        cam = points @ w2c[:3, :3].T + w2c[:3, 3]
        u = np.floor(K[c, 0, 0] * cam[:, 0] / cam[:, 2] + K[c, 0, 2]).astype(int)
        v = np.floor(K[c, 1, 1] * cam[:, 1] / cam[:, 2] + K[c, 1, 2]).astype(int)
        h, w = view.depth.shape
        ok = (cam[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen[ok] |= np.abs(view.depth[v[ok], u[ok]] - cam[ok, 2]) < 0.03
    return seen


@pytest.mark.slow
def test_mesh_ply_labels_match_segments_and_geometry(cli, demo_bundle, tmp_path):
    out = tmp_path / "scene.ply"
    r = cli("export", str(demo_bundle), "--format", "mesh", "--out", str(out), *FAST, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["format"] == "mesh" and info["faces"] > 1000 and info["voxel_size"] == pytest.approx(0.03)
    mesh = trimesh.load(out, process=False)
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    assert len(mesh.faces) == info["faces"] and set(raw.dtype.names) >= {"semantic_label", "instance_label"}
    verts, sem, ins = _ply_labels(out)
    means, g_sem, g_ins = _gaussians(demo_bundle)
    # every label is one of the scene's segments, and all six segments are on the mesh
    assert set(np.unique(ins)) == set(np.unique(g_ins)) - {0}
    # a vertex carries the labels of the surface it lies on (the nearest Gaussian's), nearly everywhere
    dist, near = cKDTree(means).query(verts)
    assert (ins == g_ins[near]).mean() > 0.95 and (sem == g_sem[near]).mean() > 0.95
    # geometry against the scene's primitives (tests/scene_factory.py): the mesh lies on their surfaces...
    d_true, inst_true = box_surface_distance(verts)
    assert np.median(d_true) < 0.01 and (d_true < 0.045).mean() > 0.95
    assert (ins == inst_true).mean() > 0.95
    # ...and covers what the input cameras saw (Gaussians in front in view 0 or 1, by the bundle's depth maps)
    seen = _seen_in_inputs(demo_bundle, means)
    d_back, _ = cKDTree(np.asarray(mesh.vertices)).query(means[seen])
    assert seen.mean() > 0.3 and (d_back < 0.04).mean() > 0.9  # boxes hide their back faces
    # faces point to free space: towards camera 0 for the back wall (instance 2, z = 4.5)
    wall = np.flatnonzero(np.all(ins[mesh.faces] == 2, 1))
    normals = mesh.face_normals[wall]
    assert (normals[:, 2] < 0).mean() > 0.8


@pytest.mark.slow
def test_mesh_glb_and_obj(cli, demo_bundle, tmp_path):
    means, _, g_ins = _gaussians(demo_bundle)
    glb = tmp_path / "scene.glb"
    r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(glb), *FAST)
    assert r.returncode == 0, r.stderr
    loaded = trimesh.load(glb, process=False)
    geom = list(loaded.geometry.values())[0]
    assert geom.visual.kind == "vertex" and {"_SEMANTIC", "_INSTANCE"} <= set(geom.vertex_attributes)
    # glTF axes (+Y up): the OpenCV y and z of the bundle are negated
    pts = np.asarray(geom.vertices) * [1, -1, -1]
    _, near = cKDTree(means).query(pts)
    inst = np.asarray(geom.vertex_attributes["_INSTANCE"]).ravel()
    assert (inst == g_ins[near]).mean() > 0.95
    obj = tmp_path / "scene.obj"
    r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(obj), *FAST)
    assert r.returncode == 0, r.stderr
    text = obj.read_text()
    groups = [line.split()[1] for line in text.splitlines() if line.startswith("g ")]
    assert {"instance_003_table", "instance_006_cabinet", "instance_002_wall"} <= set(groups)
    m = trimesh.load(obj, process=False)
    assert len(m.faces) > 1000 and m.visual.kind == "vertex"


@pytest.mark.slow
def test_instance_meshes(cli, demo_bundle, tmp_path):
    out = tmp_path / "parts"
    r = cli("export", str(demo_bundle), "-f", "instance-meshes", "-o", str(out), *FAST, "--json")
    assert r.returncode == 0, r.stderr
    index = json.loads((out / "index.json").read_text())
    by_file = {p["file"]: p for p in index["parts"]}
    assert {
        "stuff_floor.ply",
        "stuff_wall.ply",
        "instance_003_table.ply",
        "instance_004_chair.ply",
        "instance_005_chair.ply",
        "instance_006_cabinet.ply",
    } == set(by_file)
    means, _, g_ins = _gaussians(demo_bundle)
    for fname, entry in by_file.items():
        verts, sem, ins = _ply_labels(out / fname)
        assert len(verts) == entry["vertices"] and set(np.unique(ins)) == set(entry["instance_ids"])
        d, inst_true = box_surface_distance(verts)
        # its own Gaussians only; at 3 cm voxels the 2-5 cm slabs (floor, wall, table top, seats), sampled on both
        # faces and seen from both sides, merge into one sheet between their faces: within 2 cm, not better
        assert np.median(d) < 0.02, fname
        assert (inst_true == entry["id"]).mean() > 0.9, fname
        lo, hi = np.array(entry["bbox_min"]), np.array(entry["bbox_max"])
        assert np.all(verts.min(0) >= lo - 1e-4) and np.all(verts.max(0) <= hi + 1e-4)
        assert entry["surface_area"] > 0 and (entry["volume"] is None) == (not entry["watertight"])


@pytest.mark.xfail(
    strict=True,
    reason="known defect (docs/MESH.md): at 3 cm voxels the cabinet's instance mesh is "
    "0.67 m wide in x, not 0.6: its front face's splats (sigma 3.5 cm) render opaque ~2 sigma past "
    "the edges and hide the side faces just behind the front, a lip one truncation deep",
)
@pytest.mark.slow
def test_instance_mesh_extent_matches_the_box(cli, demo_bundle, tmp_path):
    out = tmp_path / "parts"
    r = cli("export", str(demo_bundle), "-f", "instance-meshes", "-o", str(out), *FAST)
    assert r.returncode == 0, r.stderr
    cab, _, _ = _ply_labels(out / "instance_006_cabinet.ply")
    ext = np.percentile(cab, 99, axis=0) - np.percentile(cab, 1, axis=0)
    assert np.allclose(ext, [0.6, 1.2, 0.5], atol=0.05), ext


def test_python_api_returns_trimesh(demo_bundle):
    import siu3r

    scene = siu3r.read_bundle(demo_bundle)
    m = siu3r.export.mesh(scene, views=2, voxel_size=0.04)
    assert isinstance(m, trimesh.Trimesh) and len(m.faces) > 500
    assert m.vertex_attributes["instance_label"].dtype == np.int32
    assert m.metadata["siu3r"]["voxel_size"] == pytest.approx(0.04)
    parts, skipped = siu3r.export.instance_meshes(scene, views=2, voxel_size=0.04)
    assert len(parts) == 6 and not skipped and all(isinstance(p[1], trimesh.Trimesh) for p in parts)


def test_segment_with_too_few_gaussians_is_skipped_with_reason(demo_bundle):
    import torch

    import siu3r

    scene = siu3r.read_bundle(demo_bundle)
    ins = scene.gaussians.instance_label.clone()
    ins[torch.nonzero(ins == 6)[5:, 0]] = 3  # the cabinet keeps 5 Gaussians
    scene.gaussians.instance_label = ins
    parts, skipped = siu3r.export.instance_meshes(scene, views=2, voxel_size=0.04)
    assert [s["key"] for s in skipped] == ["instance_006_cabinet"]
    assert "5 Gaussians" in skipped[0]["reason"] and len(parts) == 5


@pytest.mark.slow
def test_bad_inputs_exit_2_and_write_nothing(cli, demo_bundle, tmp_path):
    out = tmp_path / "m.ply"
    # a voxel size whose grid would not fit in memory
    r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(out), "--voxel-size", "0.0001")
    assert r.returncode == 2 and "--voxel-size" in r.stderr and "GiB" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not list(tmp_path.iterdir())
    for args, word in (
        (("--voxel-size", "-1"), "--voxel-size"),
        (("--trunc", "0"), "--trunc"),
        (("--views", "-3"), "--views"),
    ):
        r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(out), *args)
        errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
        assert r.returncode == 2 and len(errors) == 1 and word in errors[0] and "Traceback" not in r.stderr
    r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(tmp_path / "m.stl"), *FAST)
    assert r.returncode == 2 and ".ply" in r.stderr
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_bundle_without_gaussians_exits_2(cli, demo_bundle, tmp_path):
    import torch

    import siu3r

    scene = siu3r.read_bundle(demo_bundle)
    scene.gaussians = scene.gaussians.filter(torch.zeros(len(scene.gaussians), dtype=torch.bool))
    scene.keep = None
    empty = tmp_path / "empty"
    siu3r.write_bundle(scene, empty)
    for fmt, out in (("mesh", "m.glb"), ("instance-meshes", "parts")):
        r = cli("export", str(empty), "-f", fmt, "-o", str(tmp_path / out))
        assert r.returncode == 2 and "Gaussian" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / out).exists()


@pytest.mark.slow
def test_default_options_on_demo_scene(cli, demo_bundle, tmp_path):
    out = tmp_path / "scene.ply"
    r = cli("export", str(demo_bundle), "-f", "mesh", "-o", str(out), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    verts, _, ins = _ply_labels(out)
    means, _, g_ins = _gaussians(demo_bundle)
    d, inst_true = box_surface_distance(verts)
    # median distance to the true box surfaces: 9.3 mm at the default 1.49 cm voxels with the final depth-jump
    # filter (session 5); under one voxel. Tightening it is issue #28's open quality work.
    assert info["voxel_size"] < 0.02 and np.median(d) < 0.8 * info["voxel_size"] and (ins == inst_true).mean() > 0.97


@pytest.mark.parametrize(
    "fmt, name", [("mesh", "m.ply"), ("mesh", "m.glb"), ("mesh", "m.obj"), ("instance-meshes", "parts")]
)
@pytest.mark.slow
def test_overwrite_replaces_our_mesh_export_only(cli, demo_bundle, tmp_path, fmt, name):
    out = tmp_path / name
    coarse = ("--views", "2", "--voxel-size", "0.06")
    assert cli("export", str(demo_bundle), "--format", fmt, "--out", str(out), *coarse).returncode == 0
    again = cli("export", str(demo_bundle), "--format", fmt, "--out", str(out), *coarse, "--overwrite")
    assert again.returncode == 0, again.stderr  # our own export: replaced
    foreign = tmp_path / ("mine" + out.suffix if out.suffix else "mine")
    if out.suffix:
        foreign.write_bytes(b"ply\nformat ascii 1.0\nend_header\n" if out.suffix == ".ply" else b"not ours")
    else:
        foreign.mkdir()
        (foreign / "notes.txt").write_text("mine")
    before = sorted((p.name, p.read_bytes()) for p in ([foreign] if foreign.is_file() else foreign.iterdir()))
    r = cli("export", str(demo_bundle), "--format", fmt, "--out", str(foreign), *coarse, "--overwrite")
    assert r.returncode == 2 and str(foreign) in r.stderr and "Traceback" not in r.stderr
    after = sorted((p.name, p.read_bytes()) for p in ([foreign] if foreign.is_file() else foreign.iterdir()))
    assert after == before


def test_mesh_of_a_floor_seen_at_a_grazing_angle_lies_on_it():
    """A floor of flat splats seen from 1 m above (depth 2-6 m): the fused surface lies on the plane. Regression:
    the rasterizer's expected depth (every covered pixel gets the splat centre's depth) came out ~1 % of the depth
    short on such slanted surfaces, and the mesh floated 2-3 cm above the floor."""
    import torch

    from siu3r_core.meshing import MeshOptions, fuse_mesh
    from siu3r_core.sh import rgb_to_sh0
    from siu3r_core.types import Cameras, Gaussians

    xs, zs = np.meshgrid(np.arange(-2.0, 2.0, 0.02), np.arange(2.0, 6.0, 0.02), indexing="ij")
    means = np.stack([xs.ravel(), np.ones(xs.size), zs.ravel()], 1)  # the plane y = 1 (OpenCV: 1 m below)
    n = len(means)
    half = float(np.sqrt(0.5))
    g = Gaussians(
        means=torch.from_numpy(means).float(),
        quats=torch.tensor([[half, half, 0.0, 0.0]]).expand(n, 4).clone(),  # disc normal along y
        scales=torch.tensor([[0.015, 0.015, 1e-4]]).expand(n, 3).clone(),
        opacities=torch.full((n,), 0.99),
        sh=rgb_to_sh0(torch.full((n, 3), 0.5))[:, None],
        semantic_label=torch.full((n,), 2, dtype=torch.int32),
        instance_label=torch.full((n,), 1, dtype=torch.int32),
    )
    cams = Cameras.from_pixel_intrinsics(
        torch.eye(4)[None], torch.tensor([[150.0, 0, 64], [0, 150.0, 64], [0, 0, 1]]), 128, 128
    )
    mesh = fuse_mesh(g, cams, MeshOptions(views=0, voxel_size=0.02))
    err = np.abs(mesh.vertices[:, 1] - 1.0)
    assert len(mesh.faces) > 1000
    assert np.median(err) < 0.005 and np.percentile(err, 90) < 0.01, (np.median(err), np.percentile(err, 90))
