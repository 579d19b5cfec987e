"""Scene bundles (write/read) and every exporter, through the library."""

import json

import numpy as np
import pytest
import torch
import trimesh
from plyfile import PlyData

from siu3r_core.errors import BadInputError
from siu3r_core.export import EXPORTERS, export_scene
from siu3r_core.io.bundle import read_bundle, write_bundle
from siu3r_core.io.colmap import read_colmap_text
from siu3r_core.io.images import decode_panoptic, encode_panoptic, read_image_raw
from siu3r_core.io.nerfstudio import read_transforms_json


def test_bundle_round_trip(demo_bundle):
    scene = read_bundle(demo_bundle)
    meta = json.loads((demo_bundle / "scene.json").read_text())
    assert meta["format"] == "siu3r-scene" and meta["format_version"] == 2
    assert meta["classes"]["classes"][0] == {"id": 1, "name": "wall", "color": [174, 199, 232], "type": "stuff"}
    assert {i["class_name"] for i in meta["instances"]} == {"floor", "wall", "table", "chair", "cabinet"}
    counts = np.bincount(scene.gaussians.instance_label.numpy())
    for inst in scene.instances:
        assert inst.num_gaussians == counts[inst.id]
    assert len(scene.cameras) == 2 and len(scene.views) == 2
    v = scene.views[0]
    assert v.rgb.shape == (256, 256, 3) and v.semantic.dtype == np.int32
    pan = read_image_raw(demo_bundle / "views" / "view0_panoptic.png")
    sem, ins = decode_panoptic(pan)
    assert np.array_equal(sem, v.semantic) and np.array_equal(ins, v.instance)
    d16 = read_image_raw(demo_bundle / "views" / "view0_depth.png")
    assert d16.dtype == np.uint16
    np.testing.assert_allclose(d16 / 1000.0, v.depth, atol=6e-4)


def test_panoptic_encoding_matches_official():
    sem = np.array([[5, 0], [20, 1]])
    ins = np.array([[7, 0], [999, 3]])
    rgb = encode_panoptic(sem, ins)
    r = rgb.astype(np.int64)
    ids = r[..., 0] + 256 * r[..., 1] + 65536 * r[..., 2]
    assert ids.tolist() == [[5007, 0], [20999, 1003]]
    s2, i2 = decode_panoptic(rgb)
    assert np.array_equal(s2, sem) and np.array_equal(i2, ins)


def test_write_bundle_refuses_existing(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    out = tmp_path / "b"
    write_bundle(scene, out)
    with pytest.raises(BadInputError, match="overwrite"):
        write_bundle(scene, out)
    write_bundle(scene, out, overwrite=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


def test_export_ply_and_dc(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    res = export_scene(scene, demo_bundle, "ply", tmp_path / "s.ply")
    v = PlyData.read(str(tmp_path / "s.ply"))["vertex"]
    assert res.summary["gaussians"] == len(v) == len(scene.gaussians)
    assert sum(p.name.startswith("f_rest_") for p in v.properties) == 9  # demo is degree 1
    export_scene(scene, demo_bundle, "ply-dc", tmp_path / "dc.ply")
    v = PlyData.read(str(tmp_path / "dc.ply"))["vertex"]
    assert not any(p.name.startswith("f_rest_") for p in v.properties)
    assert "semantic_label" in v.data.dtype.names


def test_export_instances_partition(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "instances", tmp_path / "parts")
    index = json.loads((tmp_path / "parts" / "index.json").read_text())["parts"]
    files = {p["file"] for p in index}
    assert "stuff_floor.ply" in files and "stuff_wall.ply" in files
    assert any(f.startswith("instance_") and f.endswith("_chair.ply") for f in files)
    total = 0
    for p in index:
        v = PlyData.read(str(tmp_path / "parts" / p["file"]))["vertex"]
        assert set(np.unique(v["instance_label"])) == {p["instance_id"]}
        total += len(v)
    assert total == len(scene.gaussians)


@pytest.mark.parametrize("color_by", ["rgb", "semantic", "instance"])
def test_export_points(demo_bundle, tmp_path, color_by):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "points", tmp_path / "p.ply", color_by=color_by)
    v = PlyData.read(str(tmp_path / "p.ply"))["vertex"]
    assert {"x", "red", "semantic_label"} <= set(v.data.dtype.names)
    if color_by == "semantic":
        chair = v.data[v["semantic_label"] == 5][0]
        assert (chair["red"], chair["green"], chair["blue"]) == (188, 189, 34)
    export_scene(scene, demo_bundle, "points", tmp_path / "p.glb", color_by=color_by)
    loaded = trimesh.load(tmp_path / "p.glb")
    geom = list(loaded.geometry.values())[0]
    assert len(geom.vertices) == len(v)


def test_export_cameras(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    export_scene(scene, demo_bundle, "colmap", tmp_path / "colmap")
    cams, names = read_colmap_text(tmp_path / "colmap" / "sparse" / "0")
    assert names == ["view0.png", "view1.png"]
    assert (tmp_path / "colmap" / "images" / "view1.png").is_file()
    torch.testing.assert_close(cams.extrinsics, scene.cameras.extrinsics, atol=1e-5, rtol=0)
    export_scene(scene, demo_bundle, "nerfstudio", tmp_path / "ns")
    cams, paths = read_transforms_json(tmp_path / "ns" / "transforms.json")
    assert paths == ["images/view0.png", "images/view1.png"]
    torch.testing.assert_close(cams.extrinsics, scene.cameras.extrinsics, atol=1e-5, rtol=0)


def test_export_refuses_unknown_and_existing(demo_bundle, tmp_path):
    scene = read_bundle(demo_bundle)
    with pytest.raises(BadInputError, match="unknown format"):
        export_scene(scene, demo_bundle, "obj", tmp_path / "x")
    (tmp_path / "s.ply").write_text("keep me")
    with pytest.raises(BadInputError, match="overwrite"):
        export_scene(scene, demo_bundle, "ply", tmp_path / "s.ply")
    assert (tmp_path / "s.ply").read_text() == "keep me"
    assert set(EXPORTERS) == {"ply", "ply-dc", "instances", "points", "colmap", "nerfstudio", "mesh", "instance-meshes"}


def test_outputs_get_normal_permissions(demo_bundle, tmp_path):
    import os

    umask = os.umask(0)
    os.umask(umask)
    scene = read_bundle(demo_bundle)
    out = write_bundle(scene, tmp_path / "perm")
    assert (out.stat().st_mode & 0o777) == (0o777 & ~umask)
    assert ((out / "scene.ply").stat().st_mode & 0o777) == (0o666 & ~umask)


def test_views_written_in_parallel_are_the_same_files(tmp_path, monkeypatch):
    import filecmp
    import os

    from scene_factory import primitive_scene
    from siu3r_core.io import bundle

    scene = primitive_scene(seed=3)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    monkeypatch.setattr(bundle, "MAX_WRITE_THREADS", 1)
    bundle.write_bundle(scene, tmp_path / "serial")
    monkeypatch.setattr(bundle, "MAX_WRITE_THREADS", 4)
    bundle.write_bundle(scene, tmp_path / "parallel")
    files = sorted(p.relative_to(tmp_path / "serial") for p in (tmp_path / "serial").rglob("*.*"))
    assert len(files) > 10
    assert files == sorted(p.relative_to(tmp_path / "parallel") for p in (tmp_path / "parallel").rglob("*.*"))
    for f in files:
        if f.name != "scene.json":  # holds the write time
            assert filecmp.cmp(tmp_path / "serial" / f, tmp_path / "parallel" / f, shallow=False), f

    # a view that fails to write fails the bundle: nothing is left behind
    def broken(v, vdir, scene):
        if v.name == "view1":
            raise OSError("disk full")
        return real(v, vdir, scene)

    real = bundle._write_view
    monkeypatch.setattr(bundle, "_write_view", broken)
    with pytest.raises(OSError, match="disk full"):
        bundle.write_bundle(scene, tmp_path / "failed")
    assert not (tmp_path / "failed").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
