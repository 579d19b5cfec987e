"""`siu3r infer` end to end on synthetic images with a small (random) model, and every bad-input case."""

import json
import shutil

import cv2
import numpy as np
import pytest
from plyfile import PlyData

from siu3r_core.io.images import load_rgb, resize_center_crop


def two_images(synthetic_data, tmp_path):
    scene = sorted((synthetic_data / "val").iterdir())[0]
    imgs = sorted((scene / "color").iterdir())
    a, b = tmp_path / "a.jpg", tmp_path / "b.jpg"
    shutil.copy(imgs[0], a)
    shutil.copy(imgs[3], b)
    return a, b


@pytest.mark.slow
def test_infer_bundle_complete(cli, synthetic_data, tiny_checkpoint, tmp_path):
    a, b = two_images(synthetic_data, tmp_path)
    out = tmp_path / "scene"
    r = cli(
        "infer",
        str(a),
        str(b),
        "-c",
        str(tiny_checkpoint),
        "--text",
        "the chair",
        "--text",
        "the bed",
        "--out",
        str(out),
        "--render-orbit",
        "3",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    s = data["scenes"][0]
    assert s["out"] == str(out) and s["gaussians"] == 2 * 64 * 64
    assert {"forward", "lifting", "model_load", "write", "total"} <= set(s["timings_s"])
    assert [q["text"] for q in s["text_queries"]] == ["the chair", "the bed"]
    ply = PlyData.read(str(out / "scene.ply"))["vertex"]
    assert {"semantic_label", "instance_label", "opacity", "f_rest_44"} <= set(ply.data.dtype.names)
    meta = json.loads((out / "scene.json").read_text())
    assert meta["provenance"]["checkpoint_sha256"] and len(meta["provenance"]["inputs"]) == 2
    assert meta["provenance"]["segmentation"] == "multi-view mask aggregation"
    cams = json.loads((out / "cameras.json").read_text())
    assert len(cams["views"]) == 2 and cams["views"][0]["camera_to_world"] == np.eye(4).tolist()
    for name in ("view0", "view1"):
        for suffix in (
            "rgb.png",
            "depth.png",
            "depth.npy",
            "semantic.png",
            "instance.png",
            "panoptic.png",
            "semantic_overlay.png",
            "text0.png",
            "text1.png",
        ):
            assert (out / "views" / f"{name}_{suffix}").is_file(), suffix
    assert (out / "orbit.gif").is_file() and (out / "views" / "orbit002_rgb.png").is_file()
    # the bundle is readable by the rest of the tool
    r = cli("export", str(out), "--format", "instances", "--out", str(tmp_path / "parts"))
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_infer_no_aggregation_and_intrinsics_flags(cli, synthetic_data, tiny_checkpoint, tmp_path):
    a, b = two_images(synthetic_data, tmp_path)
    out = tmp_path / "s2d"
    r = cli(
        "infer",
        str(a),
        str(b),
        "-c",
        str(tiny_checkpoint),
        "--no-aggregation",
        "--fx",
        "60",
        "--fy",
        "60",
        "--cx",
        "32",
        "--cy",
        "32",
        "--out",
        str(out),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "scene.json").read_text())
    assert meta["provenance"]["segmentation"] == "2D-only decoding"
    assert meta["provenance"]["intrinsics_source"] == ["intrinsics from --fx/--fy"] * 2
    cams = json.loads((out / "cameras.json").read_text())
    assert cams["views"][0]["K_pixels"][0][0] == pytest.approx(60.0)  # 64 px images: no resize


@pytest.mark.slow
def test_batch_continues_after_a_failure(cli, synthetic_data, tiny_checkpoint, tmp_path):
    a, b = two_images(synthetic_data, tmp_path)
    (tmp_path / "broken.jpg").write_bytes(b"not an image")
    lst = tmp_path / "list.txt"
    lst.write_text(f"# two scenes\n{a} {b} --out good\nbroken.jpg {b} --out bad\n{b} {a} --text 'the table'\n")
    r = cli("infer", "--batch", str(lst), "-c", str(tiny_checkpoint), "--out", str(tmp_path / "rest"), "--json")
    assert r.returncode == 1, r.stderr  # some scenes failed
    data = json.loads(r.stdout)
    assert data["ok"] == 2 and data["errors"] == 1
    assert "broken.jpg" in data["failed"][0]["error"]
    assert (tmp_path / "good" / "scene.json").is_file() and not (tmp_path / "bad").exists()
    assert len(list((tmp_path / "rest").glob("scene002_*/scene.json"))) == 1  # default name under --out


def _err(r, needle):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error:") and needle in last, last


@pytest.mark.parametrize(
    "case,needle",
    [
        ("corrupt", "not a readable image"),
        ("one", "at least 2 images"),
        ("counts", "--fx was given 3 times"),
        ("absurd", "absurd intrinsics"),
        ("missing_ckpt", "no such checkpoint"),
        ("wrong_arch", "checkpoint"),
        ("missing_image", "no such image"),
    ],
)
@pytest.mark.slow
def test_bad_inputs(cli, synthetic_data, tiny_checkpoint, tmp_path, case, needle):
    a, b = two_images(synthetic_data, tmp_path)
    out = tmp_path / "out"
    args = [str(a), str(b), "-c", str(tiny_checkpoint), "--out", str(out)]
    if case == "corrupt":
        bad = tmp_path / "bad.png"
        bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
        args[1] = str(bad)
    elif case == "one":
        args = [str(a), "-c", str(tiny_checkpoint), "--out", str(out)]
    elif case == "counts":
        args += ["--fx", "50", "--fx", "60", "--fx", "70"]
    elif case == "absurd":
        args += ["--fx", "0.5"]
    elif case == "missing_ckpt":
        args[3] = str(tmp_path / "nope.safetensors")
    elif case == "wrong_arch":
        import torch

        junk = tmp_path / "other.pth"
        torch.save({"model": {"enc_blocks.0.attn.qkv.weight": torch.zeros(3, 3)}}, junk)
        args[3] = str(junk)
    elif case == "missing_image":
        args[0] = str(tmp_path / "nothing.jpg")
    _err(cli("infer", *args), needle)
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_infer_without_arguments_prints_usage(cli):
    r = cli("infer")
    assert "Usage" in (r.stdout + r.stderr)


def test_image_formats_and_exif(tmp_path):
    from PIL import Image, ImageOps

    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (40, 60, 3), dtype=np.uint8)
    # 16-bit, grayscale, RGBA
    cv2.imwrite(str(tmp_path / "16.png"), (base[:, :, ::-1].astype(np.uint16) * 257))
    a16, _ = load_rgb(tmp_path / "16.png")
    np.testing.assert_allclose(a16, base / 255.0, atol=1e-6)
    cv2.imwrite(str(tmp_path / "g.png"), base[:, :, 0])
    g, _ = load_rgb(tmp_path / "g.png")
    assert g.shape == (40, 60, 3) and np.allclose(g[..., 0], g[..., 2])
    rgba = np.concatenate([base, np.full((40, 60, 1), 255, np.uint8)], 2)
    cv2.imwrite(str(tmp_path / "a.png"), rgba[:, :, [2, 1, 0, 3]])
    a, _ = load_rgb(tmp_path / "a.png")
    np.testing.assert_allclose(a, base / 255.0, atol=1e-6)
    # every EXIF orientation matches Pillow's own transpose
    for orientation in range(1, 9):
        im = Image.fromarray(base)
        exif = im.getexif()
        exif[0x0112] = orientation
        exif[0x8769] = {0xA405: 28}
        p = tmp_path / f"o{orientation}.png"
        im.save(p, exif=exif)
        ours, info = load_rgb(p)
        ref = np.asarray(ImageOps.exif_transpose(Image.open(p)).convert("RGB")) / 255.0
        assert ours.shape == ref.shape, orientation
        np.testing.assert_allclose(ours, ref, atol=1e-6, err_msg=str(orientation))


def test_resize_crop_carries_intrinsics_exactly():
    img = np.zeros((300, 400, 3), np.float32)
    K = np.array([[350.0, 0, 210.0], [0, 340.0, 155.0], [0, 0, 1]])
    out, K2 = resize_center_crop(img, K, 128)
    assert out.shape == (128, 128, 3)
    s = 128 / 300  # shorter side to 128
    new_w = round(400 * s)
    assert K2[0, 0] == pytest.approx(350 * new_w / 400) and K2[1, 1] == pytest.approx(340 * 128 / 300)
    assert K2[0, 2] == pytest.approx(210 * new_w / 400 - (new_w - 128) // 2)
    # a 3D point projects to the same place before (mapped through resize+crop) and after
    X = np.array([0.3, -0.2, 2.0])
    u0 = (K @ X)[:2] / X[2]
    u1 = (K2 @ X)[:2] / X[2]
    np.testing.assert_allclose(u1, [u0[0] * new_w / 400 - (new_w - 128) // 2, u0[1] * 128 / 300], atol=1e-9)
