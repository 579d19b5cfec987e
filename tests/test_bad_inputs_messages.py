"""The last bad inputs of the corpus (issue 25): each exits 2 with one line naming the file or option and the
problem, or gives a correct result with a notice; never exit 1, never a silent wrong result. Plus the pipe and
script conventions: tables and lists on stdout, notes on stderr, ``--json`` failures as one JSON object.
Every case runs the real CLI; inputs are checked byte for byte afterwards.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import test_bad_inputs as corpus
from conftest import run_cli
from test_bad_inputs import I, tree_hash

base, ws = corpus.base, corpus.ws  # the corpus's workspace fixtures: inputs/ (hashed) and out/ (must stay empty)

REPO = Path(__file__).resolve().parents[1]
O = "out/result"


def infer(ws: Path, *extra: str, imgs=("img/view1.jpg", "img/view2.jpg"), ckpt: str = "tiny.safetensors"):
    return ["infer", *[str(ws / I / p) for p in imgs], "-c", str(ws / I / ckpt), "--out", str(ws / O), *extra]


def assert_refused(proc, ws: Path, before: str, message: str) -> str:
    return corpus.assert_clean_failure(proc, ws, before, message=message)


def _write(ws: Path, name: str, data: str | bytes) -> Path:
    p = ws / I / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def _float_tiff(ws: Path, name: str, fill) -> Path:
    img = cv2.imread(str(ws / I / "img/view1.jpg")).astype(np.float32) / 255.0
    img = fill(img)
    p = ws / I / name
    assert cv2.imwrite(str(p), img)
    return p


def _intr(ws: Path, name: str, data: str | bytes, *extra: str) -> list[str]:
    return infer(ws, "--intrinsics", str(_write(ws, name, data)), *extra)


def _big_thin(ws: Path) -> list[str]:
    cv2.imwrite(str(ws / I / "wide.png"), np.full((20, 10000, 3), 128, np.uint8))
    return infer(ws, imgs=("wide.png", "img/view2.jpg"), ckpt="missing.ckpt")


def _empty_bundle(ws: Path) -> Path:
    from siu3r_core.io.bundle import read_bundle, write_bundle

    scene = read_bundle(ws / I / "bundle")
    scene.gaussians.opacities[:] = 0.0  # nothing at or above the points export's opacity threshold
    return write_bundle(scene, ws / I / "empty_bundle")


def _thing(ws: Path) -> str:
    inst = json.loads((ws / I / "bundle" / "scene.json").read_text())["instances"]
    return str(next(i["id"] for i in inst if i["type"] == "thing"))


# name -> (args builder, the message's key part). "missing.ckpt": the check must come before the model loads.
CASES = {
    "colmap-pinhole-too-few-params": (
        lambda ws: _intr(ws, "cameras.txt", "1 PINHOLE 256 256 229\n"),
        "line 1: a PINHOLE camera has 4 parameters, this line gives 1",
    ),
    "colmap-simple-pinhole-no-params": (
        lambda ws: _intr(ws, "cameras.txt", "1 SIMPLE_PINHOLE 256 256\n"),
        "a SIMPLE_PINHOLE camera has 3 parameters, this line gives 0",
    ),
    "colmap-not-utf8": (
        lambda ws: _intr(ws, "cameras.txt", b"1 PINHOLE 256 256 \xff\xfe 229 128 128\n"),
        "cameras.txt: not a UTF-8 text file",
    ),
    "colmap-unknown-model": (
        lambda ws: _intr(ws, "cameras.txt", "1 FANCY_FISHEYE_9000 256 256 229 128 128\n"),
        "unknown COLMAP camera model 'FANCY_FISHEYE_9000'",
    ),
    "colmap-fisheye": (
        lambda ws: _intr(ws, "cameras.txt", "1 OPENCV_FISHEYE 256 256 229 229 128 128 .1 0 0 0\n"),
        "is a OPENCV_FISHEYE (fisheye) camera",
    ),
    "colmap-other-aspect": (
        lambda ws: _intr(ws, "cameras.txt", "1 PINHOLE 512 256 458 458 256 128\n"),
        "camera 1 (PINHOLE) is for 512x256 images but the photo is 256x256",
    ),
    "views-json-without-K": (
        lambda ws: _intr(ws, "k.json", '{"views": [{"name": "a"}, {"name": "b"}]}'),
        "views[0]: missing fx (give fx, fy, cx, cy, or K_pixels)",
    ),
    "views-json-views-not-a-list": (
        lambda ws: _intr(ws, "k.json", '{"views": 5}'),
        '"views" must be a list of cameras, got int',
    ),
    "intrinsics-before-model": (
        lambda ws: [
            "infer",
            str(ws / I / "img/view1.jpg"),
            str(ws / I / "img/view2.jpg"),
            "-c",
            str(ws / I / "missing.ckpt"),
            "--out",
            str(ws / O),
            "--intrinsics",
            str(_write(ws, "c.txt", "1 PINHOLE 256 256\n")),
        ],
        "a PINHOLE camera has 4 parameters",
    ),
    "empty-text-before-model": (
        lambda ws: infer(ws, "--text", "  ", ckpt="missing.ckpt"),
        "--text must be a non-empty sentence",
    ),
    "default-intrinsics-absurd": (_big_thin, "from the default field of view"),
    "nan-float-image": (
        lambda ws: infer(ws, imgs=(str(_float_tiff(ws, "nan.tiff", lambda a: a * np.nan)), "img/view2.jpg")),
        "pixels are NaN or infinite",
    ),
    "float-image-above-one": (
        lambda ws: infer(ws, imgs=(str(_float_tiff(ws, "hdr.tiff", lambda a: a * 4.0)), "img/view2.jpg")),
        "outside 0..1",
    ),
    "dev-null-as-image": (lambda ws: infer(ws, imgs=("/dev/null", "img/view2.jpg")), "is a character device"),
    "symlink-loop-as-image": (
        lambda ws: (os.symlink("loop.jpg", ws / I / "loop.jpg"), infer(ws, imgs=("loop.jpg", "img/view2.jpg")))[1],
        "is a symbolic link loop",
    ),
    "out-in-proc": (lambda ws: [*infer(ws)[:-2], "--out", "/proc/siu3r-x"], "is a virtual file system"),
    "export-empty-bundle-to-glb": (
        lambda ws: ["export", str(_empty_bundle(ws)), "--format", "points", "--out", str(ws / "out" / "x.glb")],
        "a .glb point cloud needs at least one",
    ),
    "edit-move-beyond-float32": (
        lambda ws: [
            "edit",
            "move",
            str(ws / I / "bundle"),
            "--id",
            _thing(ws),
            "--translate",
            "1e39",
            "0",
            "0",
            "--out",
            str(ws / O),
        ],
        "--translate: the moved Gaussians' positions are not finite in float32",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_is_refused_with_its_reason(name, ws):
    build, message = CASES[name]
    args = build(ws)
    before = tree_hash(ws / I)
    proc = run_cli(*args, "--quiet", cwd=ws, timeout=300)
    assert_refused(proc, ws, before, message)


# ------------------------------------------------------------------------------------ correct result with a notice
def _ok_with_warning(ws: Path, args: list[str], warning: str) -> dict:
    before = tree_hash(ws / I)
    proc = run_cli(*args, "--json", cwd=ws, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert warning in proc.stderr, proc.stderr
    assert tree_hash(ws / I) == before
    res = json.loads(proc.stdout)["scenes"][0]
    assert any(warning in w for w in res["warnings"]), res["warnings"]
    return res


@pytest.mark.slow
def test_colmap_camera_of_another_size_is_rescaled_with_a_notice(ws):
    """A 512x512 camera for 256x256 photos (same aspect): K scaled by 0.5, said so; the principal point stays at the
    photo's centre instead of landing in a corner."""
    _ok_with_warning(
        ws,
        _intr(ws, "cameras.txt", "1 PINHOLE 512 512 458.17 458.17 256 256\n"),
        "is for 512x512 images; scaled by 0.5 to this 256x256 photo",
    )
    cams = json.loads((ws / O / "cameras.json").read_text())["views"]
    ref = ws / "ref"
    r = run_cli(
        "infer",
        str(ws / I / "img/view1.jpg"),
        str(ws / I / "img/view2.jpg"),
        "-c",
        str(ws / I / "tiny.safetensors"),
        "--intrinsics",
        str(ws / I / "img/intrinsics.json"),
        "--out",
        str(ref),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    want = json.loads((ref / "cameras.json").read_text())["views"]
    np.testing.assert_allclose([c["K_pixels"] for c in cams], [c["K_pixels"] for c in want], rtol=1e-3)


@pytest.mark.slow
def test_colmap_distortion_is_reported_not_dropped_silently(ws):
    _ok_with_warning(
        ws,
        _intr(ws, "cameras.txt", "1 OPENCV 256 256 229 229 128 128 -0.1 0.01 0 0\n"),
        "has lens distortion (-0.1, 0.01, 0, 0) that siu3r does not model",
    )


@pytest.mark.slow
def test_animated_gif_says_which_frame_is_used(ws):
    from PIL import Image

    frames = [Image.open(ws / I / "img/view1.jpg").convert("RGB"), Image.new("RGB", (256, 256), (255, 0, 0))]
    frames[0].save(ws / I / "anim.gif", save_all=True, append_images=frames[1:], duration=100)
    _ok_with_warning(
        ws, infer(ws, imgs=("anim.gif", "img/view2.jpg")), "GIF file holds 2 frames; only frame 0 (the first) is used"
    )


@pytest.mark.slow
def test_batch_line_with_an_inline_comment(ws):
    (ws / I / "batch.txt").write_text("img/view1.jpg img/view2.jpg --out ../out/result  # the room, take 2\n")
    before = tree_hash(ws / I)
    r = run_cli(
        "infer",
        "--batch",
        str(ws / I / "batch.txt"),
        "-c",
        str(ws / I / "tiny.safetensors"),
        "--json",
        "--quiet",
        cwd=ws,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["ok"] == 1 and res["scenes"][0]["images"] == [
        str(ws / I / "img/view1.jpg"),
        str(ws / I / "img/view2.jpg"),
    ]
    assert tree_hash(ws / I) == before


@pytest.mark.slow
def test_one_gaussian_count_everywhere(ws):
    """--json's "gaussians", info, scene.json and scene.ply agree; "gaussians_predicted" names the larger count
    (every Gaussian predicted, len(scene.gaussians) in the API)."""
    from plyfile import PlyData

    r = run_cli(*infer(ws), "--json", "--quiet", cwd=ws)
    assert r.returncode == 0, r.stderr
    scene = json.loads(r.stdout)["scenes"][0]
    ply = len(PlyData.read(str(ws / O / "scene.ply"))["vertex"])
    info = json.loads(run_cli("info", str(ws / O), "--json").stdout)
    assert scene["gaussians"] == info["num_gaussians"] == ply
    assert scene["gaussians_predicted"] == 2 * 64 * 64 >= ply  # the tiny test model: one per pixel of 2 views
    r = run_cli(*infer(ws)[:-1], str(ws / "out" / "again"), "--overwrite", cwd=ws)
    assert f"gaussians: {ply} kept in scene.ply of {2 * 64 * 64} predicted" in r.stderr


# ------------------------------------------------------------------------------------ pipes, scripts, help, repo
@pytest.mark.slow
def test_info_table_goes_to_stdout(demo_bundle):
    r = run_cli("info", str(demo_bundle))
    assert r.returncode == 0, r.stderr
    header = re.compile(r"^id\s+class\s+type\s+score\s+gaussians\s+centroid", re.M)
    assert header.search(r.stdout) and not header.search(r.stderr), (r.stdout, r.stderr)


def test_models_list_goes_to_stdout():
    r = run_cli("models")
    assert r.returncode == 0, r.stderr
    header = re.compile(r"^name\s+kind\s+size\s+present", re.M)
    assert header.search(r.stdout) and not header.search(r.stderr), (r.stdout, r.stderr)


@pytest.mark.parametrize(
    "args",
    [
        ["info", "/nonexistent/bundle"],
        ["export", "/nonexistent/b", "--format", "ply", "--out", "/nonexistent/x.ply"],
        ["info", "--no-such-flag"],
    ],
)
@pytest.mark.slow
def test_json_failure_is_one_object_on_stdout(args):
    r = run_cli(*args, "--json")
    assert r.returncode == 2, r.stderr
    obj = json.loads(r.stdout)
    assert set(obj) == {"error", "exit_code"} and obj["exit_code"] == 2
    assert obj["error"] in r.stderr


def test_help_keeps_bracketed_extras():
    assert "siu3r[viewer]" in run_cli("view", "--help").stdout
    assert "[viewer]" in run_cli("infer", "--help", env={"COLUMNS": "300"}).stdout


def test_walkthrough_outputs_are_ignored_by_git():
    r = subprocess.run(
        ["git", "check-ignore", "room3.ply", "room3_parts/index.json", "demo_parts/index.json"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and len(r.stdout.split()) == 3, r.stdout + r.stderr


@pytest.mark.slow
def test_viewer_sigterm_does_not_claim_it_removed_outputs(demo_bundle):
    pytest.importorskip("viser", reason="viser (the [viewer] extra) is not installed")
    exe = Path(sys.executable).with_name("siu3r")
    proc = subprocess.Popen(
        [str(exe), "view", str(demo_bundle), "--port", "0", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        json.loads(proc.stdout.readline())  # serving
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "partial outputs removed" not in err


def test_sigterm_once_outputs_are_written_claims_no_removal(capsys):
    """infer --view: a SIGTERM while it serves the finished bundle removed nothing, and says so."""
    import typer

    from siu3r_cli.common import Terminated, handle_errors, outputs_complete

    @handle_errors
    def writing():
        raise Terminated()

    @handle_errors
    def serving():
        outputs_complete()
        raise Terminated()

    for command, removed in ((writing, True), (serving, False), (writing, True)):
        with pytest.raises(typer.Exit) as exit_info:
            command()
        err = capsys.readouterr().err
        assert exit_info.value.exit_code == 143 and "terminated (SIGTERM)" in err
        assert ("partial outputs removed" in err) == removed
