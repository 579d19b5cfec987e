"""Regression tests of issue 14 (silent wrong results): counts, pose notes, duplicate views, text matching, batch."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import run_cli

REPO = Path(__file__).resolve().parents[1]
ROOM = REPO / "examples" / "room3"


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
    old = {**meta, "format_version": 1, "num_gaussians": len(scene.gaussians),
           "instances": [i.to_json() for i in unfiltered]}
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


def test_predictor_counts_instances_after_filtering(tiny_checkpoint, tmp_path):
    """infer --json, scene.json, per-instance counts and info: one number, that of scene.ply."""
    from plyfile import PlyData

    out = tmp_path / "s"
    r = run_cli("infer", str(ROOM / "view1.jpg"), str(ROOM / "view2.jpg"), "-c", str(tiny_checkpoint), "--out",
                str(out), "--json", "--quiet")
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


# ------------------------------------------------------------------------------------------ pose notes
def test_pose_summary_says_which_pose_is_stored():
    from siu3r_core.pose import PoseEstimate

    low = PoseEstimate(np.eye(4), 40, 4000, 1.2, False, "PnP")
    assert "identity" not in low.summary and "kept in cameras.json" in low.summary
    failed = PoseEstimate(np.eye(4), 0, 3, float("nan"), False, "too few valid points for PnP")
    assert "identity pose used" in failed.summary


def test_near_duplicate_views():
    from siu3r_core.pose import near_duplicate_views

    rng = np.random.default_rng(0)
    a = rng.random((3, 16, 16))
    imgs = np.stack([a, a + 0.001, rng.random((3, 16, 16))])
    assert near_duplicate_views(imgs) == [(0, 1)]


def test_same_image_twice_warns(tiny_checkpoint, tmp_path):
    r = run_cli("infer", str(ROOM / "view1.jpg"), str(ROOM / "view1.jpg"), "-c", str(tiny_checkpoint), "--out",
                str(tmp_path / "s"), "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "near-duplicate" in r.stderr and r.stderr.startswith("warning: ")
    s = json.loads(r.stdout)["scenes"][0]
    assert any("near-duplicate" in w for w in s["warnings"])


# ------------------------------------------------------------------------------------------ text matching
@pytest.fixture(scope="module")
def encoder():
    from siu3r_core.text import get_text_encoder

    return get_text_encoder("minilm")


def test_object_phrase_never_selects_stuff(encoder):
    from siu3r_core.classes import SCANNET20
    from siu3r_core.text.class_match import match_class

    floor, wall = SCANNET20.by_name("floor").id, SCANNET20.by_name("wall").id
    chair = SCANNET20.by_name("chair").id
    cid, _, note = match_class("the wardrobe", encoder, SCANNET20, {floor, wall, chair})
    assert cid is None and note.startswith("no match")
    assert match_class("the floor", encoder, SCANNET20, {floor, wall})[0] == floor  # asked by class: fine
    assert match_class("the red chair", encoder, SCANNET20, {floor, chair})[0] == chair
    assert match_class("the red chair", encoder, SCANNET20, {floor, wall})[0] is None


def test_edit_text_no_match_is_exit_2(demo_bundle, tmp_path):
    r = run_cli("edit", "remove", str(demo_bundle), "--text", "the wardrobe", "--out", str(tmp_path / "e"))
    assert r.returncode == 2 and "no match" in r.stderr and not (tmp_path / "e").exists()


def test_infer_text_no_match_is_reported(tiny_checkpoint, tmp_path):
    r = run_cli("infer", str(ROOM / "view1.jpg"), str(ROOM / "view2.jpg"), "-c", str(tiny_checkpoint), "--text",
                "the spaceship", "--out", str(tmp_path / "s"), "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["scenes"][0]
    assert s["text_queries"][0]["instance_id"] == 0
    assert any("no match" in n for n in s["notes"])


# ------------------------------------------------------------------------------------------ batch
def test_batch_internal_error_does_not_stop_the_rest(tiny_checkpoint, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import siu3r_core.infer_job as infer_mod  # run_batch (the batch policy) imports run_scene from here when it runs
    from siu3r_cli.main import app

    real = infer_mod.run_scene
    calls = []

    def flaky(predictor, images, out, *a, **kw):
        calls.append(out.name)
        if out.name == "boom":
            raise RuntimeError("simulated crash")
        return real(predictor, images, out, *a, **kw)

    monkeypatch.setattr(infer_mod, "run_scene", flaky)
    lst = tmp_path / "list.txt"
    a, b = ROOM / "view1.jpg", ROOM / "view2.jpg"
    lst.write_text(f"{a} {b} --out boom\n{b} {a} --out fine\n")
    res = CliRunner().invoke(app, ["infer", "--batch", str(lst), "-c", str(tiny_checkpoint), "--json", "--quiet"])
    assert res.exit_code == 1, res.output
    data = json.loads(res.stdout)
    assert calls == ["boom", "fine"]
    assert [s["status"] for s in data["status"]] == ["failed", "ok"]
    assert "simulated crash" in data["status"][0]["error"]
    assert (tmp_path / "fine" / "scene.json").is_file() and not (tmp_path / "boom").exists()


def test_truncated_init_file_is_exit_2(tmp_path):
    """An init-format safetensors cut short (an interrupted copy) is bad input wherever a checkpoint is taken."""
    from siu3r_core.checkpoints.native import save_init

    path = save_init({"enc.weight": torch.randn(64, 64)}, "dust3r", tmp_path / "init.safetensors")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    before = path.read_bytes()
    r = run_cli("infer", str(ROOM / "view1.jpg"), str(ROOM / "view2.jpg"), "-c", str(path), "--out",
                str(tmp_path / "out"), "--quiet")
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert path.read_bytes() == before and not (tmp_path / "out").exists()
