"""`siu3r infer --no-aggregation` with the fixture's weights on the fixture's images reproduces the authors'
per-Gaussian labels end to end (release-style checkpoint file -> CLI -> labelled PLY)."""

import json

import numpy as np
import pytest
from plyfile import PlyData

from siu3r_core.io.images import write_png
from test_golden import release_like_checkpoint

pytestmark = [pytest.mark.golden, pytest.mark.slow]


def test_infer_reproduces_authors_labels(cli, tmp_path, official_fixture):
    g = official_fixture.npz("golden.npz")
    imgs = []
    for v in range(2):
        p = tmp_path / f"view{v}.png"
        write_png(p, np.round(g["input_images"][0, v].transpose(1, 2, 0) * 255).astype(np.uint8))  # exact: k/255
        imgs.append(p)
    ckpt = tmp_path / "siu3r_release_like.ckpt"
    release_like_checkpoint(official_fixture, ckpt, timeout=900)
    out = tmp_path / "scene"
    r = cli(
        "infer",
        str(imgs[0]),
        str(imgs[1]),
        "-c",
        str(ckpt),
        "--no-aggregation",
        "--fx",
        "318",
        "--fy",
        "318",
        "--cx",
        "128",
        "--cy",
        "128",
        "--out",
        str(out),
        "--json",
        env={"OMP_NUM_THREADS": "2"},
        timeout=1200,
    )
    ckpt.unlink()
    assert r.returncode == 0, r.stderr
    v = PlyData.read(str(out / "scene_full.ply"))["vertex"]
    assert len(v) == 2 * 256 * 256  # nothing dropped: every opacity is above 1/255
    sem, ins = np.asarray(v["semantic_label"]), np.asarray(v["instance_label"])
    assert np.mean(sem != g["semantic_labels"][0]) <= 0.005
    assert np.mean(ins != g["instance_labels"][0]) <= 0.005
    means = np.stack([v["x"], v["y"], v["z"]], 1)[g["gauss_idx"]]  # vertex i = Gaussian i (nothing dropped)
    np.testing.assert_allclose(
        means, g["gauss_means_at_idx"][0], rtol=0, atol=1e-3 * float(g["std/gauss_means_at_idx"])
    )
    meta = json.loads((out / "scene.json").read_text())
    assert meta["provenance"]["checkpoint_format"] == "siu3r-lightning"
    assert meta["provenance"]["segmentation"] == "2D-only decoding"
    want = {int(c) for c in np.unique(g["semantic_labels"][0]) if c > 0}
    assert {i["class_id"] for i in meta["instances"]} == want
