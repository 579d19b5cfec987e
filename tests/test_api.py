"""The public Python API: ``import siu3r`` is light, the README's Python block runs and agrees with the CLI,
``predict_views`` on arrays equals ``predict`` on the files, bad arrays are one clear error."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def readme_python_block() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.DOTALL)
    assert len(blocks) == 1, "the README's Python API section should hold exactly one python block"
    return blocks[0]


def test_import_is_light_and_exports_resolve():
    # importlib.metadata too: the version is read on first use, not by every CLI start
    code = (
        "import sys, siu3r; heavy = [m for m in ('torch', 'numpy', 'cv2', 'siu3r_core.predictor', "
        "'importlib.metadata') if m in sys.modules]; print(heavy, siu3r.__version__)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    heavy, version = proc.stdout.strip().split("] ")
    assert heavy == "[", f"import siu3r imported {heavy}]"
    assert re.fullmatch(r"\d+\.\d+\.\d+\S*", version), version
    import siu3r

    for name in siu3r.__all__:
        assert getattr(siu3r, name) is not None, name
    from siu3r_core.predictor import Predictor

    assert siu3r.Predictor is Predictor
    assert set(siu3r.__all__) >= {
        "Predictor",
        "Prediction",
        "Scene",
        "load_model",
        "read_bundle",
        "write_bundle",
        "render",
        "evaluate",
        "remove",
        "recolor",
        "move",
        "extract",
        "duplicate",
        "refill",
        "BadInputError",
        "Siu3rError",
        "CheckpointError",
    }
    with pytest.raises(AttributeError):
        siu3r.no_such_name  # noqa: B018


@pytest.mark.slow
def test_readme_python_block_matches_the_cli(cli, tmp_path, monkeypatch, capsys):
    from siu3r_core.io.images import read_image_raw

    shutil.copytree(REPO / "examples" / "room3", tmp_path / "examples" / "room3")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(readme_python_block(), "README.md:python-api", "exec"), ns)  # noqa: S102 - our own README
    printed = capsys.readouterr().out
    assert "classes in view 0:" in printed and "Gaussians" in printed
    room = tmp_path / "examples" / "room3"
    r = cli(
        "infer",
        str(room / "view1.jpg"),
        str(room / "view2.jpg"),
        "--intrinsics",
        str(room / "intrinsics.json"),
        "--text",
        "the white table",
        "--out",
        str(tmp_path / "cli"),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    cli_sem = read_image_raw(tmp_path / "cli" / "views" / "view0_semantic.png")
    cli_ins = read_image_raw(tmp_path / "cli" / "views" / "view0_instance.png")
    assert ns["semantic"].shape == cli_sem.shape
    assert (ns["semantic"] > 0).mean() > 0.5  # labelled, not an empty map that trivially matches
    np.testing.assert_array_equal(ns["semantic"], cli_sem)
    np.testing.assert_array_equal(ns["instance"], cli_ins)
    # the block's own bundle is the CLI's (same instances, same view0 maps)
    api = tmp_path / "out" / "room3_api"
    assert (
        json.loads((api / "scene.json").read_text())["instances"]
        == json.loads((tmp_path / "cli" / "scene.json").read_text())["instances"]
    )
    np.testing.assert_array_equal(read_image_raw(api / "views" / "view0_semantic.png"), cli_sem)


@pytest.fixture(scope="module")
def predictor():
    import siu3r

    return siu3r.Predictor()


def _room1():
    import cv2

    room = REPO / "examples" / "room1"
    imgs = [np.ascontiguousarray(cv2.imread(str(room / f"view{i}.jpg"))[..., ::-1]) for i in (1, 2)]
    k = json.loads((room / "intrinsics.json").read_text())
    K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]])
    return room, imgs, K


@pytest.mark.slow
def test_predict_views_equals_predict_on_files(predictor):
    """Arrays (uint8, float, a torch tensor, a list) give exactly what the file path gives."""
    import torch

    from siu3r_core.intrinsics import IntrinsicsSpec

    room, imgs, K = _room1()
    by_path = predictor.predict([room / "view1.jpg", room / "view2.jpg"], IntrinsicsSpec(file=room / "intrinsics.json"))
    ref_g = by_path.scene.gaussians
    as_float = np.stack(imgs).astype(np.float32) / 255.0
    for images, k in (
        (np.stack(imgs), K),
        (list(imgs), np.stack([K, K])),
        (torch.from_numpy(as_float), torch.from_numpy(K)),
    ):
        pred = predictor.predict_views(images, k)
        torch.testing.assert_close(pred.scene.gaussians.means, ref_g.means)
        torch.testing.assert_close(pred.scene.cameras.extrinsics, by_path.scene.cameras.extrinsics)
        np.testing.assert_array_equal(pred.labels(0)[0], by_path.labels(0)[0])
        np.testing.assert_array_equal(pred.labels(1, "model")[1], by_path.scene.views[1].instance)
    given = predictor.predict_views(np.stack(imgs), K, poses=by_path.scene.cameras.extrinsics.numpy())
    torch.testing.assert_close(given.scene.cameras.extrinsics, by_path.scene.cameras.extrinsics)
    assert given.scene.provenance["pose_estimation"][1] == "poses given (not estimated)"


@pytest.mark.slow
def test_predict_and_predict_views_share_one_vocabulary(predictor):
    """Both entry points take (images, K, poses, texts, orbit_views) in that order; predict's K is pixel K or an
    IntrinsicsSpec; the old predict(images, texts, intrinsics, ...) form and the old names still work, with a
    DeprecationWarning each, and give the same scene."""
    import inspect

    import torch

    from siu3r_core.intrinsics import IntrinsicsSpec

    order = ["images", "K", "poses", "texts", "orbit_views"]
    for fn in (predictor.predict, predictor.predict_views):
        assert list(inspect.signature(fn).parameters)[:5] == order, fn.__name__
    room, _, K = _room1()
    paths = [room / "view1.jpg", room / "view2.jpg"]
    spec = IntrinsicsSpec(file=room / "intrinsics.json")
    new = predictor.predict(paths, spec, texts=["the chair"])
    with pytest.warns(DeprecationWarning, match="second argument") as said:
        old = predictor.predict(paths, ["the chair"], spec)
    assert said[0].filename == __file__  # the warning points at the caller's line
    assert old.scene.text_queries[0].to_json() == new.scene.text_queries[0].to_json()
    torch.testing.assert_close(old.scene.gaussians.means, new.scene.gaussians.means, rtol=0, atol=0)
    with pytest.warns(DeprecationWarning, match="known_poses"):
        posed = predictor.predict(paths, K, known_poses=new.scene.cameras.extrinsics)  # pixel K of the files
    torch.testing.assert_close(posed.scene.cameras.extrinsics, new.scene.cameras.extrinsics, rtol=0, atol=0)
    torch.testing.assert_close(posed.scene.gaussians.means, new.scene.gaussians.means, rtol=0, atol=0)
    assert posed.scene.provenance["intrinsics_source"] == ["intrinsics given (K)"] * 2
    with pytest.raises(TypeError, match="one parameter"), pytest.warns(DeprecationWarning, match="intrinsics="):
        predictor.predict(paths, K, intrinsics=spec)
    with pytest.warns(DeprecationWarning, match="lift_result"):
        assert new.lift is new.lift_result
    with pytest.warns(DeprecationWarning, match="class_table"):
        assert predictor.classes is predictor.class_table is new.scene.class_table


@pytest.mark.slow
def test_prediction_renders_any_cameras_with_labels(predictor):
    """``Prediction.render``: at the input cameras it gives back the scene's own maps; anywhere else, a labelled
    novel view from the same single pass."""
    import torch

    import siu3r

    room, imgs, K = _room1()
    pred = predictor.predict_views(np.stack(imgs), K)
    views = pred.render(pred.scene.cameras)
    assert isinstance(views, siu3r.LabelledViews)
    for i in range(2):
        np.testing.assert_array_equal(views.semantic[i].numpy(), pred.scene.views[i].semantic)
        np.testing.assert_array_equal(views.instance[i].numpy(), pred.scene.views[i].instance)
        rendered = pred.scene.views[2 + i]  # the "<view>_render" maps
        np.testing.assert_array_equal(views.rgb[i].numpy(), rendered.rgb)
        np.testing.assert_array_equal(views.depth[i].numpy(), rendered.depth)
    assert (views.semantic > 0).float().mean() > 0.5  # the room really is labelled
    moved = pred.scene.cameras[0]
    moved.extrinsics[0, 0, 3] += 0.05  # 5 cm to the right of view 0
    novel = pred.render(moved)
    assert novel.semantic.shape == views.semantic[:1].shape and (novel.semantic > 0).any()
    assert not torch.equal(novel.rgb[0], views.rgb[0])


@pytest.mark.slow
def test_differently_sized_images_are_framed_per_view(predictor):
    import cv2

    _, (a, b), K = _room1()
    b2 = cv2.resize(b, (384, 320), interpolation=cv2.INTER_AREA)
    K2 = np.diag([384 / 256, 320 / 256, 1.0]) @ K
    pred = predictor.predict_views([a, b2], np.stack([K, K2]))
    assert pred.labels(0)[0].shape == (256, 256) and pred.labels(1)[0].shape == (320, 384)
    frame = pred.scene.frames[1]
    assert (frame.original_width, frame.original_height) == (384, 320)
    np.testing.assert_allclose(frame.K_original, K2)


@pytest.mark.parametrize(
    "images,K,poses,message",
    [
        ("one", None, None, "at least 2 images"),
        ("bad_shape", None, None, "expected [H, W, 3]"),
        ("float_range", None, None, "in [0, 1]"),
        ("int32", None, None, "unsupported pixel type"),
        ("ok", np.eye(4), None, "K must be [3, 3]"),
        ("ok", np.diag([-5.0, 5.0, 1.0]), None, "focal length must be positive"),
        ("ok", None, np.eye(4), "poses must be [2, 4, 4]"),
    ],
)
def test_bad_arrays_are_one_clear_error(predictor, images, K, poses, message):
    import siu3r

    _, (a, b), K0 = _room1()
    arrays = {
        "one": [a],
        "bad_shape": [a[..., :2], b],
        "float_range": np.stack([a, b]).astype(np.float32),
        "int32": np.stack([a, b]).astype(np.int32),
        "ok": [a, b],
    }[images]
    with pytest.raises(siu3r.BadInputError) as exc:
        predictor.predict_views(arrays, K0 if K is None else K, poses=poses)
    assert message in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.slow
def test_api_quickstart_example_runs(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(REPO / "examples" / "api_quickstart.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Gaussians" in proc.stdout and "removed instance" in proc.stdout
    assert (tmp_path / "scene" / "scene.ply").is_file() and (tmp_path / "removed" / "scene.json").is_file()
    assert json.loads((tmp_path / "removed" / "scene.json").read_text())["edit_history"][-1]["op"] == "remove"


@pytest.mark.slow
def test_refill_in_the_core_runs_in_memory(predictor, tmp_path, cli):
    """siu3r.refill rebuilds from the inpainted views without temporary files: the rebuilt bundle's inputs are
    the in-memory images, its history gains exactly one entry, and the CLI's --device reaches it."""
    import torch

    import siu3r

    _, imgs, K = _room1()
    bundle = siu3r.write_bundle(predictor.predict_views(imgs, K).scene, tmp_path / "scene")
    scene = siu3r.read_bundle(bundle)
    target = max(scene.instances, key=lambda i: i.num_gaussians)
    sel = siu3r.select(scene, bundle, ids=[target.id])
    res = siu3r.refill(scene, sel, bundle, tmp_path / "refilled", checkpoint=predictor.checkpoint, device="cpu")
    out = json.loads((tmp_path / "refilled" / "scene.json").read_text())
    assert len(out["edit_history"]) == len(scene.edit_history) + 1
    last = out["edit_history"][-1]
    assert last["op"] == "remove" and last["params"] == {"refill": True, "inpaint": "telea"}
    assert last["selection"]["ids"] == [target.id] and len(last["holes"]) == 2
    assert sum(h["hole_pixels"] for h in last["holes"]) > 0
    assert res.scene.provenance["inputs"] == ["image 0", "image 1"]
    assert res.scene.provenance["refilled_from"] == str(bundle)
    torch.testing.assert_close(res.scene.cameras.extrinsics, scene.cameras.extrinsics)  # the bundle's poses kept
    assert (tmp_path / "refilled" / "refill" / "view0_filled.png").is_file()
    with pytest.raises(siu3r.BadInputError, match="inpaint must be telea or ns"):
        siu3r.refill(scene, sel, bundle, tmp_path / "x", predictor=predictor, inpaint="bogus")
    if not torch.cuda.is_available():  # the option exists and is checked (it was hard-coded to "cpu")
        r = cli(
            "edit",
            "remove",
            str(bundle),
            "--id",
            str(target.id),
            "--refill",
            "--device",
            "cuda",
            "-o",
            str(tmp_path / "cuda"),
        )
        assert r.returncode == 2 and "CUDA is not available" in r.stderr, r.stderr
        assert not (tmp_path / "cuda").exists()


def test_job_functions_own_what_the_cli_used_to_do(demo_bundle, tmp_path, monkeypatch):
    """train.resume reads the run's saved config itself; refill finds (or refuses) its model itself: a Python
    user needs no copy of the CLI for either."""
    import siu3r

    with pytest.raises(siu3r.BadInputError, match="nothing to resume"):
        siu3r.train.resume(tmp_path / "no_run")
    monkeypatch.delenv("SIU3R_CHECKPOINT", raising=False)
    scene = siu3r.read_bundle(demo_bundle)  # made by the test factory: no checkpoint recorded
    with pytest.raises(siu3r.ParameterError) as e:
        siu3r.edit.refill_checkpoint(scene)
    assert e.value.params == ("refill", "checkpoint") and "needs the model" in str(e.value)
    assert siu3r.edit.refill_checkpoint(scene, demo_bundle / "scene.ply") == demo_bundle / "scene.ply"
