"""The bundled default model loads and still gives its stored answer on a shipped example (so a broken or
replaced model file fails CI)."""

import json
from pathlib import Path

import pytest

from siu3r_core.predictor import BUNDLED_MODEL

EXPECT = Path(__file__).parent / "data" / "bundled_expectations.json"
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.slow
def test_bundled_model_is_default_and_answers_as_stored(cli, tmp_path):
    assert BUNDLED_MODEL.is_file(), "the bundled default model is missing"
    assert BUNDLED_MODEL.stat().st_size < 50 * 2**20
    expect = json.loads(EXPECT.read_text())
    room = EXAMPLES / expect["example"]
    out = tmp_path / "scene"
    r = cli(
        "infer",
        str(room / "view1.jpg"),
        str(room / "view2.jpg"),
        "--intrinsics",
        str(room / "intrinsics.json"),
        "--text",
        expect["text"],
        "--out",
        str(out),
        "--json",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["scenes"][0]
    classes = {i["class_name"] for i in s["instances"]}
    missing = set(expect["classes_required"]) - classes
    assert not missing, f"classes no longer found: {missing} (got {sorted(classes)})"
    n = len(s["instances"])
    assert expect["instances_min"] <= n <= expect["instances_max"], n
    q = s["text_queries"][0]
    assert q["method"] == "text_module"  # the bundled model's text module is trained
    assert (q["instance_id"] > 0) == expect["text_selects_an_instance"]
    # the selected instance is the object the sentence names in the example's ground truth: class and colour
    chosen = next(i for i in s["instances"] if i["id"] == q["instance_id"])
    assert chosen["class_name"] == expect["text_class"], chosen
    import numpy as np
    from plyfile import PlyData

    v = PlyData.read(str(out / "scene.ply"))["vertex"]
    sel = np.asarray(v["instance_label"]) == q["instance_id"]
    rgb = 0.5 + 0.28209479 * np.stack([np.asarray(v[f"f_dc_{c}"])[sel] for c in range(3)], 1)
    colour = np.median(np.clip(rgb, 0, 1), 0)
    assert np.abs(colour - np.array(expect["text_color_rgb"])).max() <= expect["text_color_tolerance"], colour
    assert chosen["num_gaussians"] == int(sel.sum())  # one count: scene.json = scene.ply
    meta = json.loads((out / "scene.json").read_text())
    assert meta["provenance"]["checkpoint"] == str(BUNDLED_MODEL)
