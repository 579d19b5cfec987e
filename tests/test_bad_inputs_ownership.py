"""--overwrite replaces only a previous siu3r output of the same kind: never an input, a folder holding one or inside
one, an unrelated file or folder, ``.``, ``..``, ``$HOME``; refused (exit 2, one line naming the path) before any
work. Leftovers of an interrupted replace are recovered by the next run, and never deleted when they may be user
data. Each case runs the real CLI and checks every input byte for byte afterwards.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

import test_bad_inputs as corpus
from conftest import run_cli
from test_bad_inputs import I, tree_hash

base, ws = corpus.base, corpus.ws  # the corpus's workspace fixtures: inputs/ (hashed) and out/ (must stay empty)

O = "out/result"


def imgs(ws: Path) -> list[str]:
    return [str(ws / I / "img/view1.jpg"), str(ws / I / "img/view2.jpg")]


def ckpt(ws: Path) -> list[str]:
    return ["-c", str(ws / I / "tiny.safetensors")]


def thing_id(ws: Path) -> str:
    inst = json.loads((ws / I / "bundle" / "scene.json").read_text())["instances"]
    return str(next(i["id"] for i in inst if i["type"] == "thing"))


def refused(ws: Path, args: list[str], message: str, cwd: Path | None = None, env: dict | None = None) -> None:
    """Exit 2, one stderr line holding ``message``, inputs unchanged, nothing written, no temporaries left."""
    before = tree_hash(ws / I)
    proc = run_cli(*args, "--quiet", cwd=cwd or ws, env=env, timeout=300)
    corpus.assert_clean_failure(proc, ws, before, message=message)


def _foreign_dir(ws: Path) -> Path:
    d = ws / I / "notes"
    d.mkdir()
    (d / "thesis.txt").write_text("three years of work\n")
    return d


def _foreign_ply(ws: Path) -> Path:
    p = ws / I / "mesh.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n0 0 0\n"
    )
    return p


# (args builder, message); every path that would be destroyed lies under inputs/, so the hash check catches it
CASES = {
    # ------------------------------------------------------------------ infer: the data-loss cases
    "infer-out-is-the-image-folder": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(ws / I / "img"), "--overwrite"],
        "contains the input",
    ),
    "infer-out-is-an-image": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(ws / I / "img/view1.jpg"), "--overwrite"],
        "is the input",
    ),
    "infer-out-is-an-unrelated-folder": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(_foreign_dir(ws)), "--overwrite"],
        "is a directory that is not a previous siu3r scene bundle",
    ),
    "infer-out-is-an-unrelated-file": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(_foreign_ply(ws)), "--overwrite"],
        "is a file that is not a previous siu3r scene",
    ),
    "infer-out-is-the-intrinsics-file": (
        lambda ws: [
            "infer",
            *imgs(ws),
            *ckpt(ws),
            "--intrinsics",
            str(ws / I / "img/intrinsics.json"),
            "--out",
            str(ws / I / "img/intrinsics.json"),
            "--overwrite",
        ],
        "is the input",
    ),
    "infer-out-is-the-checkpoint": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(ws / I / "tiny.safetensors"), "--overwrite"],
        "is the input",
    ),
    "infer-out-holds-the-checkpoint": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(ws / I), "--overwrite"],
        "contains the input",
    ),
    "infer-out-is-home": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", str(_home(ws)), "--overwrite"],
        "is the root, your home or the current directory",
    ),
    "infer-out-is-root": (
        lambda ws: ["infer", *imgs(ws), *ckpt(ws), "--out", "/", "--overwrite"],
        "is the root, your home or the current directory",
    ),
    # ------------------------------------------------------------------ export
    "export-colmap-out-is-the-bundle": (
        lambda ws: [
            "export",
            str(ws / I / "bundle"),
            "--format",
            "colmap",
            "--out",
            str(ws / I / "bundle"),
            "--overwrite",
        ],
        "is the input",
    ),
    "export-out-inside-the-bundle": (
        lambda ws: ["export", str(ws / I / "bundle"), "--format", "instances", "--out", str(ws / I / "bundle/parts")],
        "lies inside the input",
    ),
    "export-ply-over-a-foreign-ply": (
        lambda ws: ["export", str(ws / I / "bundle"), "--format", "ply", "--out", str(_foreign_ply(ws)), "--overwrite"],
        "is a file that is not a previous siu3r PLY file",
    ),
    "export-nerfstudio-over-a-folder": (
        lambda ws: [
            "export",
            str(ws / I / "bundle"),
            "--format",
            "nerfstudio",
            "--out",
            str(_foreign_dir(ws)),
            "--overwrite",
        ],
        "not a previous siu3r nerfstudio export",
    ),
    "export-colmap-over-a-bundle": (
        lambda ws: [
            "export",
            str(ws / I / "bundle"),
            "--format",
            "colmap",
            "--out",
            str(_bundle_copy(ws)),
            "--overwrite",
        ],
        "not a previous siu3r COLMAP export",
    ),
    # ------------------------------------------------------------------ edit / convert / train
    "edit-out-is-an-unrelated-folder": (
        lambda ws: [
            "edit",
            "remove",
            str(ws / I / "bundle"),
            "--id",
            thing_id(ws),
            "--out",
            str(_foreign_dir(ws)),
            "--overwrite",
        ],
        "not a previous siu3r scene bundle",
    ),
    "edit-out-holds-the-bundle": (
        lambda ws: [
            "edit",
            "recolor",
            str(ws / I / "bundle"),
            "--id",
            thing_id(ws),
            "--color",
            "#ff0000",
            "--out",
            str(ws / I),
            "--overwrite",
        ],
        "contains the input",
    ),
    "convert-dst-is-the-source": (
        lambda ws: ["convert", str(ws / I / "tiny.safetensors"), str(ws / I / "tiny.safetensors"), "--overwrite"],
        "is the input",
    ),
    "convert-over-a-foreign-file": (
        lambda ws: ["convert", str(ws / I / "tiny.safetensors"), str(_foreign_safetensors(ws)), "--overwrite"],
        "not a previous siu3r native checkpoint",
    ),
    "train-out-is-an-unrelated-folder": (
        lambda ws: [
            "train",
            "--config",
            "tiny",
            "--data",
            str(ws / I / "data"),
            "--out",
            str(_foreign_dir(ws)),
            "--overwrite",
            "--steps",
            "1",
            "--set",
            "image_size=64",
        ],
        "not a previous siu3r training run",
    ),
    "train-out-is-the-data": (
        lambda ws: [
            "train",
            "--config",
            "tiny",
            "--data",
            str(ws / I / "data"),
            "--out",
            str(ws / I / "data"),
            "--overwrite",
            "--steps",
            "1",
            "--set",
            "image_size=64",
        ],
        "is the input",
    ),
    "prepare-scannet-out-inside-the-raw-data": (
        lambda ws: ["prepare", "scannet", str(ws / I / "img"), "--out", str(ws / I / "img/processed")],
        "lies inside the input",
    ),
}


def _home(ws: Path) -> Path:
    return ws / I / "img"  # run with HOME pointing here (see test_overwrite_refused)


def _bundle_copy(ws: Path) -> Path:
    dst = ws / I / "other_bundle"
    shutil.copytree(ws / I / "bundle", dst)
    return dst


def _foreign_safetensors(ws: Path) -> Path:
    p = ws / I / "other.safetensors"
    p.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{}              ")
    return p


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_overwrite_refused(name, ws):
    build, message = CASES[name]
    args = build(ws)
    env = {"HOME": str(_home(ws))} if name == "infer-out-is-home" else None
    refused(ws, args, message, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("out", [".", ".."])
def test_out_dot_and_dotdot_refused_before_inference(out, ws):
    cwd = ws / I / "img"  # --out . would replace the photos' folder; .. the whole inputs/
    refused(
        ws,
        ["infer", "view1.jpg", "view2.jpg", *ckpt(ws), "--out", out, "--overwrite"],
        "is the root, your home or the current directory",
        cwd=cwd,
    )


@pytest.mark.slow
def test_refused_before_the_model_loads(ws):
    """The output is checked before the model: a missing checkpoint is not what the user hears about."""
    refused(
        ws,
        ["infer", *imgs(ws), "-c", str(ws / I / "missing.ckpt"), "--out", str(ws / I / "img"), "--overwrite"],
        "contains the input",
    )


@pytest.mark.slow
def test_leftover_user_data_from_an_old_replace_is_never_deleted(ws):
    """An older siu3r moved a photo aside as .result.replaced and put a bundle at result: the next --overwrite
    refuses (exit 2, before inference) instead of deleting the photo, and names it."""
    res = ws / I / "result"
    shutil.copytree(ws / I / "bundle", res)
    shutil.copy(ws / I / "img/view1.jpg", ws / I / ".result.replaced")
    before = tree_hash(ws / I)
    proc = run_cli("infer", *imgs(ws), *ckpt(ws), "--out", str(res), "--overwrite", "--quiet", cwd=ws)
    assert proc.returncode == 2, proc.stderr
    assert ".result.replaced: left by an interrupted replace" in proc.stderr
    assert "it may be your data" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert tree_hash(ws / I) == before


@pytest.mark.slow
def test_interrupted_replace_is_put_back_by_the_next_run(ws):
    """kill -9 between the two renames: the old bundle waits as .result.replaced and nothing is at result. The next
    run puts it back (then refuses to replace it without --overwrite)."""
    backup = ws / "out" / ".result.replaced"
    shutil.copytree(ws / I / "bundle", backup)
    proc = run_cli("infer", *imgs(ws), *ckpt(ws), "--out", str(ws / O), "--quiet", cwd=ws)
    assert proc.returncode == 2, proc.stderr
    assert "already exists (pass --overwrite to replace it)" in proc.stderr
    assert not backup.exists() and (ws / O / "scene.json").is_file()
    assert tree_hash(ws / O) == tree_hash(ws / I / "bundle")


@pytest.mark.slow
def test_a_stale_copy_of_our_own_bundle_is_cleaned_by_overwrite(ws):
    """Both the old (.result.replaced, a bundle) and the new output exist: --overwrite removes the old copy, and
    used to fail with exit 1 after the whole inference when the copy was a file."""
    shutil.copytree(ws / I / "bundle", ws / O)
    shutil.copytree(ws / I / "bundle", ws / "out" / ".result.replaced")
    proc = run_cli("infer", *imgs(ws), *ckpt(ws), "--out", str(ws / O), "--overwrite", "--quiet", cwd=ws)
    assert proc.returncode == 0, proc.stderr
    assert not (ws / "out" / ".result.replaced").exists()
    assert json.loads((ws / O / "scene.json").read_text())["provenance"]["checkpoint"]


@pytest.mark.slow
def test_overwrite_replaces_our_own_outputs(ws, tmp_path):
    """What is ours is still replaced: a bundle, each export format, an edited bundle, a converted checkpoint."""
    before = tree_hash(ws / I)
    b = str(ws / I / "bundle")
    outs = {
        "ply": "x.ply",
        "ply-dc": "x_dc.ply",
        "instances": "parts",
        "points": "p.glb",
        "colmap": "colmap",
        "nerfstudio": "ns",
    }
    for fmt, name in outs.items():
        for _ in range(2):
            r = run_cli("export", b, "--format", fmt, "--out", str(tmp_path / name), "--overwrite", "--quiet")
            assert r.returncode == 0, (fmt, r.stderr)
    for _ in range(2):
        r = run_cli("export", b, "--format", "points", "--out", str(tmp_path / "p.ply"), "--overwrite", "--quiet")
        assert r.returncode == 0, r.stderr
        r = run_cli("convert", str(ws / I / "tiny.safetensors"), str(tmp_path / "c.safetensors"), "--overwrite")
        assert r.returncode == 0, r.stderr
        r = run_cli(
            "edit", "remove", b, "--id", thing_id(ws), "--out", str(tmp_path / "edited"), "--overwrite", "--quiet"
        )
        assert r.returncode == 0, r.stderr
        r = run_cli("infer", *imgs(ws), *ckpt(ws), "--out", str(tmp_path / "bundle"), "--overwrite", "--quiet")
        assert r.returncode == 0, r.stderr
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith((".tmp", ".replaced"))]
    assert tree_hash(ws / I) == before


@pytest.mark.slow
def test_overwrite_reuses_a_previous_training_run(ws, tmp_path):
    before = tree_hash(ws / I)
    for _ in range(2):
        r = run_cli(
            "train",
            "--config",
            "tiny",
            "--data",
            str(ws / I / "data"),
            "--out",
            str(tmp_path / "run"),
            "--overwrite",
            "--steps",
            "1",
            "--set",
            "image_size=64",
            "--set",
            "val_every=0",
            "--set",
            "mask_points=512",
            "--quiet",
            timeout=600,
        )
        assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "model.safetensors").is_file()
    assert tree_hash(ws / I) == before


def test_an_empty_directory_may_be_replaced(tmp_path):
    """Replacing an empty directory loses nothing: it is allowed for every kind."""
    from siu3r_core.io.ownership import check_output

    (tmp_path / "empty").mkdir()
    for kind in ("bundle", "colmap", "train-run"):
        check_output(tmp_path / "empty", True, kind)


def test_symlink_output_is_never_followed(tmp_path):
    from siu3r_core.errors import BadInputError
    from siu3r_core.io.ownership import check_output

    (tmp_path / "real").mkdir()
    (tmp_path / "real" / "scene.json").write_text(json.dumps({"format": "siu3r-scene"}))
    os.symlink(tmp_path / "real", tmp_path / "link")
    with pytest.raises(BadInputError, match="symbolic link"):
        check_output(tmp_path / "link", True, "bundle")
