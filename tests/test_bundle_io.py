"""io.bundle and the scene's instance summaries: one Gaussian count everywhere (scene.ply, scene.json,
instances), version-1 bundles still read, and the predictor counts after filtering."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli

ROOM = Path(__file__).resolve().parents[1] / "examples" / "room3"


# ------------------------------------------------------------------------------------------ one Gaussian count
def _scene_with_invisible_gaussians():
    from scene_factory import primitive_scene

    scene = primitive_scene(seed=1)
    g = scene.gaussians
    op = g.opacities.clone()
    op[::3] = 1e-4  # invisible: scene.ply drops them
    means = g.means.clone()
    means[1::7] = float("nan")
    scene.gaussians = replace(g, opacities=op, means=means)
    return scene


@pytest.mark.slow
def test_counts_agree_after_filtering(tmp_path):
    from plyfile import PlyData

    from siu3r_core.io.bundle import read_bundle, write_bundle
    from siu3r_core.scene import summarize_instances

    scene = _scene_with_invisible_gaussians()
    scene.instances = summarize_instances(scene.kept_gaussians, scene.class_table)
    out = write_bundle(scene, tmp_path / "b")
    v = PlyData.read(str(out / "scene.ply"))["vertex"]
    meta = json.loads((out / "scene.json").read_text())
    assert meta["num_gaussians"] == len(v) < len(scene.gaussians)
    ins = np.asarray(v["instance_label"])
    for inst in meta["instances"]:
        assert inst["num_gaussians"] == int((ins == inst["id"]).sum()), inst
    assert read_bundle(out).num_gaussians == len(v)
    r = run_cli("info", str(out), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["num_gaussians"] == len(v)


@pytest.mark.slow
def test_version_1_bundle_with_counts_before_filtering_still_reads(tmp_path):
    """Bundles of the first release counted Gaussians before filtering: they must still open (not 'damaged'),
    with every count taken from scene.ply; a current bundle with a wrong count is still refused."""
    from plyfile import PlyData

    from siu3r_core.io.bundle import read_bundle, write_bundle
    from siu3r_core.scene import summarize_instances

    scene = _scene_with_invisible_gaussians()
    scene.instances = summarize_instances(scene.kept_gaussians, scene.class_table)
    out = write_bundle(scene, tmp_path / "b")
    ins = np.asarray(PlyData.read(str(out / "scene.ply"))["vertex"]["instance_label"])
    meta = json.loads((out / "scene.json").read_text())
    unfiltered = summarize_instances(scene.gaussians, scene.class_table)
    old = {
        **meta,
        "format_version": 1,
        "num_gaussians": len(scene.gaussians),
        "instances": [i.to_json() for i in unfiltered],
    }
    assert old["num_gaussians"] > meta["num_gaussians"]
    (out / "scene.json").write_text(json.dumps(old))
    back = read_bundle(out)
    assert back.num_gaussians == len(ins)
    for inst in back.instances:
        assert inst.num_gaussians == int((ins == inst.id).sum())
    r = run_cli("info", str(out), "--json")
    assert r.returncode == 0, r.stderr
    (out / "scene.json").write_text(json.dumps({**old, "format_version": 2}))
    r = run_cli("info", str(out), "--json")
    assert r.returncode == 2 and "damaged" in r.stderr


@pytest.mark.slow
def test_predictor_counts_instances_after_filtering(tiny_checkpoint, tmp_path):
    """infer --json, scene.json, per-instance counts and info: one number, that of scene.ply."""
    from plyfile import PlyData

    out = tmp_path / "s"
    r = run_cli(
        "infer",
        str(ROOM / "view1.jpg"),
        str(ROOM / "view2.jpg"),
        "-c",
        str(tiny_checkpoint),
        "--out",
        str(out),
        "--json",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["scenes"][0]
    v = PlyData.read(str(out / "scene.ply"))["vertex"]
    meta = json.loads((out / "scene.json").read_text())
    assert s["gaussians"] == meta["num_gaussians"] == len(v)
    ins = np.asarray(v["instance_label"])
    for inst in meta["instances"]:
        assert inst["num_gaussians"] == int((ins == inst["id"]).sum())
    info = json.loads(run_cli("info", str(out), "--json").stdout)
    assert info["num_gaussians"] == len(v)
    # cameras.json carries the same pose notes as scene.json
    cams = json.loads((out / "cameras.json").read_text())["views"]
    assert [c["pose_estimation"] for c in cams] == meta["provenance"]["pose_estimation"]
