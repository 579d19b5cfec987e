"""`siu3r edit` on a bundle with known instances: exact selections, untouched input, refill."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from siu3r_core import edit
from siu3r_core.io.bundle import read_bundle


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture
def bundle(demo_bundle, tmp_path):
    b = tmp_path / "scene"
    shutil.copytree(demo_bundle, b)
    return b


def _keyset(g):
    """Each Gaussian as a hashable row (means + first SH coefficient), for set comparisons."""
    arr = torch.cat([g.means, g.sh[:, 0], g.instance_label[:, None].float()], 1).numpy().round(5)
    return {tuple(r) for r in arr}


@pytest.mark.slow
def test_remove_drops_exactly_the_selection(cli, bundle):
    before = tree_hash(bundle)
    src = read_bundle(bundle)
    r = cli("edit", "remove", "--id", "4", cwd=bundle)  # run inside the bundle, SCENE_DIR defaults to "."
    assert r.returncode == 0, r.stderr
    out = Path(r.stdout.strip().split("wrote ")[-1])
    assert out.parent == bundle.parent and out.name == "scene_remove"
    res = read_bundle(out)
    g0, g1 = src.gaussians, res.gaussians
    assert len(g1) == int((g0.instance_label != 4).sum())
    assert _keyset(g1) == _keyset(g0.filter(g0.instance_label != 4))
    assert 4 not in [i.id for i in res.instances]
    hist = json.loads((out / "scene.json").read_text())["edit_history"]
    assert hist[-1]["op"] == "remove" and hist[-1]["selection"]["ids"] == [4]
    assert (out / "views" / "view0_before_after.png").is_file()
    assert tree_hash(bundle) == before


@pytest.mark.slow
def test_move_translates_centroid_exactly(cli, bundle, tmp_path):
    before = tree_hash(bundle)
    src = read_bundle(bundle)
    r = cli("edit", "move", str(bundle), "--id", "3", "--translate", "0.1", "-0.2", "0.3", "-o", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    g0, g1 = src.gaussians, read_bundle(tmp_path / "m").gaussians
    sel0, sel1 = g0.instance_label == 3, g1.instance_label == 3
    shift = g1.means[sel1].double().mean(0) - g0.means[sel0].double().mean(0)
    torch.testing.assert_close(shift, torch.tensor([0.1, -0.2, 0.3], dtype=torch.float64), atol=1e-5, rtol=0)
    assert torch.equal(g1.means[~sel1], g0.means[~sel0]) and torch.equal(g1.sh[~sel1], g0.sh[~sel0])
    assert tree_hash(bundle) == before


@pytest.mark.slow
def test_move_rotation_and_snap(bundle):
    scene = read_bundle(bundle)
    sel = edit.select(scene, bundle, ids=[6])
    g, notes = edit.move(scene, sel, (0, -0.5, 0), (0, 45, 0), "centroid", snap_to_floor=True)
    n, d = edit.floor_plane(scene)
    heights = g.means[sel.mask].double().numpy() @ n + d
    assert abs(np.percentile(heights, 1)) < 1e-3 and notes
    # rotation about the centroid keeps the centroid (up to the snap along the normal)
    c0 = scene.gaussians.means[sel.mask].double().mean(0).numpy()
    c1 = g.means[sel.mask].double().mean(0).numpy()
    off = c1 - c0
    assert np.linalg.norm(off - (off @ n) * n) < 1e-4


@pytest.mark.slow
def test_recolor_changes_only_selection(cli, bundle, tmp_path):
    src = read_bundle(bundle)
    r = cli("edit", "recolor", str(bundle), "--class", "chair", "--color", "#00ff00", "-o", str(tmp_path / "c"))
    assert r.returncode == 0, r.stderr
    g0, g1 = src.gaussians, read_bundle(tmp_path / "c").gaussians
    chairs = torch.isin(g0.instance_label, torch.tensor([4, 5], dtype=torch.int32))
    assert torch.equal(g1.sh[~chairs], g0.sh[~chairs])
    mean = g1.colors_dc[chairs].mean(0)
    assert mean[1] > 0.6 and mean[0] < 0.2 and mean[2] < 0.2
    # hue shift: a linear map of every band, a full turn is the identity
    sel = edit.select(src, bundle, ids=[4])
    back = edit.recolor(edit.recolor(src.gaussians, sel, hue_shift=200.0), sel, hue_shift=160.0)
    torch.testing.assert_close(back.sh, src.gaussians.sh, atol=1e-5, rtol=0)


@pytest.mark.slow
def test_extract_plus_rest_is_original(cli, bundle, tmp_path):
    src = read_bundle(bundle)
    assert cli("edit", "extract", str(bundle), "--id", "5", "-o", str(tmp_path / "x")).returncode == 0
    assert cli("edit", "remove", str(bundle), "--id", "5", "-o", str(tmp_path / "r")).returncode == 0
    part, rest = read_bundle(tmp_path / "x").gaussians, read_bundle(tmp_path / "r").gaussians
    assert _keyset(part) | _keyset(rest) == _keyset(src.gaussians)
    assert not (_keyset(part) & _keyset(rest))


@pytest.mark.slow
def test_duplicate_adds_fresh_instance(cli, bundle, tmp_path):
    src = read_bundle(bundle)
    r = cli(
        "edit",
        "duplicate",
        str(bundle),
        "--id",
        "6",
        "--translate",
        "-0.5",
        "0",
        "0",
        "-o",
        str(tmp_path / "d"),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    res = read_bundle(tmp_path / "d")
    ids0 = {i.id for i in src.instances}
    ids1 = {i.id for i in res.instances}
    assert ids1 - ids0 == {7} and len(res.gaussians) == len(src.gaussians) + int(
        (src.gaussians.instance_label == 6).sum()
    )


@pytest.mark.slow
def test_run_from_python_is_the_cli_edit(cli, bundle, tmp_path):
    """``siu3r.edit.run`` is the whole ``siu3r edit`` job: the same Gaussians and instances as the command; its
    options are checked before anything is read or written."""
    import siu3r

    r = cli(
        "edit",
        "move",
        str(bundle),
        "--id",
        "3",
        "--translate",
        "0.1",
        "-0.2",
        "0.3",
        "--around",
        "origin",
        "-o",
        str(tmp_path / "cli"),
    )
    assert r.returncode == 0, r.stderr
    res = siu3r.edit.run(
        "move",
        bundle,
        siu3r.edit.SelectionOptions(ids=[3]),
        siu3r.edit.MoveOptions(translate=(0.1, -0.2, 0.3), around="origin"),
        out=tmp_path / "py",
    )
    a, b = read_bundle(tmp_path / "cli"), read_bundle(tmp_path / "py")
    assert torch.equal(a.gaussians.means, b.gaussians.means) and torch.equal(a.gaussians.sh, b.gaussians.sh)
    assert [i.to_json() for i in a.instances] == [i.to_json() for i in res.scene.instances]
    assert json.loads((tmp_path / "py" / "scene.json").read_text())["edit_history"][-1]["params"] == {
        "translate": [0.1, -0.2, 0.3],
        "rotate_deg": [0.0, 0.0, 0.0],
        "around": "origin",
        "snap_to_floor": False,
    }
    with pytest.raises(siu3r.ParameterError, match="exactly one of color or hue_shift"):
        siu3r.edit.RecolorOptions()
    with pytest.raises(siu3r.ParameterError, match="around must be centroid or origin"):
        siu3r.edit.MoveOptions(around="sideways")
    with pytest.raises(TypeError, match="takes RecolorOptions"):
        siu3r.edit.run("recolor", bundle, siu3r.edit.SelectionOptions(ids=[3]), siu3r.edit.MoveOptions())
    before = tree_hash(bundle)
    with pytest.raises(siu3r.BadInputError):  # never over the input bundle, overwrite or not
        siu3r.edit.run("extract", bundle, siu3r.edit.SelectionOptions(ids=[3]), out=bundle, overwrite=True)
    assert tree_hash(bundle) == before


@pytest.mark.parametrize(
    "args,needle",
    [
        (["remove", "--id", "42"], "valid ids: 1 (floor)"),
        (["remove", "--class", "toilet"], "no toilet"),
        (["remove", "--class", "spaceship"], "unknown class"),
        (["remove"], "exactly one of"),
        (["recolor", "--id", "4", "--color", "green"], "#RRGGBB"),
    ],
)
@pytest.mark.slow
def test_bad_selections(cli, bundle, tmp_path, args, needle):
    before = tree_hash(bundle)
    r = cli("edit", args[0], str(bundle), *args[1:], "-o", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr.strip().splitlines()[-1] and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists() and tree_hash(bundle) == before


def test_bundle_without_labels(cli, bundle, tmp_path):
    from siu3r_core.io.ply import read_ply, write_ply

    g, _ = read_ply(bundle / "scene.ply")
    g.instance_label = None
    g.semantic_label = None
    write_ply(bundle / "scene.ply", g)
    r = cli("edit", "remove", str(bundle), "--id", "1", "-o", str(tmp_path / "o"))
    assert r.returncode == 2 and "no instance labels" in r.stderr


def test_text_selection_matches_class(bundle):
    scene = read_bundle(bundle)

    class Enc:  # keyword encoder standing in for MiniLM
        def encode(self, texts):
            out = torch.zeros(len(texts), 20)
            for i, t in enumerate(texts):
                for c, n in enumerate(scene.class_table.names):
                    out[i, c] = float(n in t)
            return torch.nn.functional.normalize(out + 1e-3, dim=1)

    sel = edit.select(scene, bundle, text="the cabinet", encoder=Enc())
    assert sel.ids == [6]


@pytest.mark.slow
def test_refill_rebuilds_a_bundle(cli, synthetic_data, tiny_checkpoint, tmp_path):
    scene_dir = sorted((synthetic_data / "val").iterdir())[0]
    imgs = sorted((scene_dir / "color").iterdir())
    out = tmp_path / "inf"
    r = cli(
        "infer",
        str(imgs[0]),
        str(imgs[2]),
        "-c",
        str(tiny_checkpoint),
        "--out",
        str(out),
        "--class-threshold",
        "0.01",
        "--pixel-threshold",
        "0.01",
    )
    assert r.returncode == 0, r.stderr
    ids = [i["id"] for i in json.loads((out / "scene.json").read_text())["instances"]]
    assert ids, "the random model labelled nothing even at low thresholds"
    r = cli("edit", "remove", str(out), "--id", str(ids[0]), "--refill", "-o", str(tmp_path / "refilled"), "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert len(data["holes"]) == 2 and all("hole_pixels" in h for h in data["holes"])
    res = tmp_path / "refilled"
    assert (res / "scene.ply").is_file() and (res / "refill" / "view0_filled.png").is_file()
    assert json.loads((res / "scene.json").read_text())["edit_history"][-1]["params"]["refill"] is True


@pytest.mark.slow
def test_refill_of_a_letterboxed_bundle_keeps_bands_empty_and_the_photo_frame(cli, tmp_path):
    """--refill re-runs the model on the bundle's model-size views; for a --crop pad bundle those hold grey bands,
    which must stay without Gaussians, and the rebuilt bundle still maps to the user's photo."""
    import cv2

    from siu3r_core.io.bundle import read_bundle
    from siu3r_core.predictor import default_checkpoint

    room = Path(__file__).resolve().parents[1] / "examples" / "room1"
    imgs = []
    for name in ("view1.jpg", "view2.jpg"):
        p = tmp_path / name.replace(".jpg", ".png")
        cv2.imwrite(str(p), cv2.resize(cv2.imread(str(room / name)), (384, 256), interpolation=cv2.INTER_AREA))
        imgs.append(str(p))
    out = tmp_path / "pad"
    r = cli(
        "infer", *imgs, "--fov", "60", "-c", str(default_checkpoint()), "--crop", "pad", "--out", str(out), "--quiet"
    )
    assert r.returncode == 0, r.stderr
    scene = read_bundle(out)
    shown = int(sum(f.image_mask_in_model().sum() for f in scene.frames))
    target = max((i for i in scene.instances if i.is_thing), key=lambda i: i.num_gaussians, default=None)
    assert target is not None
    r = cli("edit", "remove", str(out), "--id", str(target.id), "--refill", "-o", str(tmp_path / "re"), "--json")
    assert r.returncode == 0, r.stderr
    re = read_bundle(tmp_path / "re")
    assert re.num_gaussians <= shown  # no Gaussian from a band pixel
    cams = json.loads((tmp_path / "re" / "cameras.json").read_text())
    assert cams["output_frame"] == "original"
    assert [(v["original"]["width"], v["original"]["height"]) for v in cams["views"]] == [(384, 256)] * 2
    assert all(v["original"]["crop"] == "pad" for v in cams["views"])
    sem = cv2.imread(str(tmp_path / "re" / "views" / "view0_semantic.png"), cv2.IMREAD_UNCHANGED)
    assert sem.shape[:2] == (256, 384)
