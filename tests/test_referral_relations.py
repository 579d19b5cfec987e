"""Referring sentences resolved in 3D (issue 31): the parser, each relation on constructed instance sets, the
text-module combination, "no match" reasons, and the CLI on examples/demo_scene."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from siu3r_core.classes import SCANNET20
from siu3r_core.text import get_text_encoder
from siu3r_core.text.referral import (
    Object3D,
    SceneGeometry,
    estimate_up,
    resolve_referral,
    scene_geometry,
    upright_basis,
)
from siu3r_core.text.relations import parse_referral

DEMO = Path(__file__).resolve().parents[1] / "examples" / "demo_scene"


@pytest.fixture(scope="module")
def encoder():
    return get_text_encoder("minilm")


@pytest.fixture(scope="module")
def demo_scene():
    from siu3r_core.io.bundle import read_bundle

    return read_bundle(DEMO)


# --------------------------------------------------------------------------------------------------- the parser
def test_plain_sentences_have_no_relation():
    for s in ("the chair", "the red chair", "a cabinet", "The Table.", "one of the chairs"):
        assert parse_referral(s).plain, s


@pytest.mark.parametrize(
    "text, head, kinds, anchors",
    [
        ("the chair next to the cabinet", "chair", ["near"], [["the cabinet"]]),
        ("the lamp on the desk", "lamp", ["on"], [["the desk"]]),
        ("the lamp on top of the desk", "lamp", ["on"], [["the desk"]]),
        ("the chair to the left of the table", "chair", ["left_of"], [["the table"]]),
        ("the box under the table", "box", ["under"], [["the table"]]),
        ("the chair between the table and the cabinet", "chair", ["between"], [["the table", "the cabinet"]]),
        ("the table closest to the door", "table", ["closest"], [["the door"]]),
        ("the chair far from the window", "chair", ["far"], [["the window"]]),
        ("the one next to the bed", "", ["near"], [["the bed"]]),
        (
            "the chair behind the table and near the window",
            "chair",
            ["behind", "near"],
            [["the table"], ["the window"]],
        ),
        ("the picture above the bed", "picture", ["above"], [["the bed"]]),
    ],
)
def test_binary_relations_parse(text, head, kinds, anchors):
    p = parse_referral(text)
    assert p.head == head and [r.kind for r in p.relations] == kinds and [r.anchors for r in p.relations] == anchors
    assert not p.plain


@pytest.mark.parametrize(
    "text, head, selectors, count",
    [
        ("the chair on the right", "chair", [("rightmost", 1)], None),
        ("the left chair", "chair", [("leftmost", 1)], None),
        ("the second chair from the left", "chair", [("leftmost", 2)], None),
        ("the last chair on the right", "chair", [("rightmost", -1)], None),
        ("the chair closest to the camera", "chair", [("camera_nearest", 1)], None),
        ("the chair farthest from the camera", "chair", [("camera_farthest", 1)], None),
        ("the biggest cabinet", "cabinet", [("biggest", 1)], None),
        ("the tallest chair", "chair", [("tallest", 1)], None),
        ("the left one of the two chairs", "chair", [("leftmost", 1)], None),
        ("the two chairs", "chair", [], 2),
        ("both chairs", "chair", [], 2),
        ("all the chairs", "chair", [], -1),
        ("the chair in the middle", "chair", [("middle", 1)], None),
        ("the nearest chair", "chair", [("camera_nearest", 1)], None),
    ],
)
def test_selectors_and_counts_parse(text, head, selectors, count):
    p = parse_referral(text)
    assert p.head == head and [(s.kind, s.rank) for s in p.selectors] == selectors and p.count == count
    assert not p.relations


def test_view_phrase_parses():
    assert parse_referral("the chair on the left as seen from view 1").view == 1
    p = parse_referral("the chair on the left in the second image")
    assert p.view == 1 and p.head == "chair"


# ------------------------------------------------------------------------------------------- constructed scenes
def _obj(iid, name, lo, hi, score=1.0):
    """A box in the gravity-aligned frame of an identity camera 0 (right = x, up = -y, forward = z)."""
    info = SCANNET20.by_name(name)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    # scene frame = OpenCV camera 0: the box's gravity coordinates (x, up, z) <- (x, -y, z)
    c = (lo + hi) / 2
    return Object3D(iid, info.id, name, info.is_thing, score, np.array([c[0], -c[1], c[2]]), lo, hi)


def _geo(objs, cams=None):
    cams = np.eye(4)[None] if cams is None else cams
    return SceneGeometry(objs, upright_basis(np.array([0.0, -1.0, 0.0]), cams[0]), cams)


def _room():
    """Floor at up 0; three chairs along x at depths 3, 2 and 4; a table, a cabinet at the right, a box under
    the table, a lamp on the table, a picture above the cabinet."""
    return _geo(
        [
            _obj(1, "floor", [-3, -0.02, 1], [3, 0.0, 6]),
            _obj(2, "chair", [-1.6, 0, 2.8], [-1.2, 0.9, 3.2]),  # left, middle depth
            _obj(3, "chair", [-0.2, 0, 2.4], [0.2, 0.9, 2.8]),  # centre, nearest
            _obj(4, "chair", [1.2, 0, 3.8], [1.6, 1.2, 4.2]),  # right, farthest, tallest
            _obj(5, "table", [-0.6, 0, 3.0], [0.6, 0.75, 3.8]),
            _obj(6, "cabinet", [1.9, 0, 3.7], [2.5, 1.1, 4.3]),
            _obj(7, "toilet", [-0.2, 0, 3.2], [0.2, 0.3, 3.6]),  # under the table (a box of a known class)
            _obj(8, "sink", [-0.15, 0.75, 3.3], [0.15, 0.95, 3.5]),  # on the table
            _obj(9, "picture", [1.95, 1.5, 4.28], [2.45, 2.0, 4.3]),  # above the cabinet
        ]
    )


@pytest.mark.parametrize(
    "text, ids, says",
    [
        ("the chair on the right", [4], "right-most in view 0 of 3 chairs"),
        ("the chair on the left", [2], "left-most in view 0 of 3 chairs"),
        ("the second chair from the left", [3], "second from the left"),
        ("the chair in the middle", [3], "middle"),
        ("the chair closest to the camera", [3], "closest to camera 0"),
        ("the chair farthest from the camera", [4], "farthest from camera 0"),
        ("the tallest chair", [4], "tallest"),
        ("the chair next to the cabinet", [4], "next to cabinet #6 (0.30 m)"),
        ("the chair far from the cabinet", [2], "far from cabinet #6"),
        ("the chair closest to the table", [3], "closest to table #5"),
        ("the chair left of the table", [2], "left of table #5"),
        ("the chair to the right of the table", [4], "right of table #5"),
        ("the chair in front of the table", [3], "in front of table #5"),
        ("the chair behind the table", [4], "behind table #5"),
        ("the sink on the table", [8], "on table #5"),
        ("the toilet under the table", [7], "under table #5"),
        ("the picture above the cabinet", [9], "above cabinet #6"),
        ("the chair between the table and the cabinet", [4], "between table #5 and cabinet #6"),
        ("the two chairs on the left", [2, 3], "left-most"),
        ("all the chairs", [2, 3, 4], "all 3 of 3 chairs"),
        ("the one on the table", [8], "on table #5"),
    ],
)
def test_relations_on_constructed_scene(encoder, text, ids, says):
    ref = resolve_referral(text, _room(), encoder, SCANNET20)
    assert ref.matched, ref.note
    assert ref.instance_ids == ids, ref.note
    assert says in ref.relation, ref.relation
    assert ref.note.startswith(f'text "{text}" -> instance')


def test_view_frame_turns_left_and_right():
    """Seen from a camera on the far side of the room (turned 180 degrees), left and right swap."""
    enc = get_text_encoder("minilm")
    back = np.eye(4)
    back[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # yaw 180 degrees about the (vertical) y axis
    back[:3, 3] = [0.0, 0.0, 7.0]
    geo = _room()
    geo = _geo(geo.objects, np.stack([np.eye(4), back]))
    assert resolve_referral("the chair on the right", geo, enc, SCANNET20).instance_ids == [4]
    ref = resolve_referral("the chair on the right as seen from view 1", geo, enc, SCANNET20)
    assert ref.instance_ids == [2] and "in view 1" in ref.relation


@pytest.mark.parametrize(
    "text, reason",
    [
        ("the chair next to the bed", "no bed in this scene"),
        ("the chair on the left next to the cabinet", "contradicting relations"),
        ("the chair left of the table and right of the table", "contradicting relations"),
        ("the fourth chair from the left", "this scene has 3 chairs"),
        ("the four chairs", "names 4 chairs; this scene has 3"),
        ("the bed on the right", "no instance of this scene is a class the sentence names"),
        ("the chair on the left as seen from view 3", "the scene has views 0-0"),
        ("the sink under the table", "none of the 1 sink is under the table"),
    ],
)
def test_unresolvable_sentences_say_why(encoder, text, reason):
    ref = resolve_referral(text, _room(), encoder, SCANNET20)
    assert not ref.matched and ref.instance_ids == []
    assert reason in ref.reason, ref.reason
    assert ref.note.startswith(f'text "{text}": no match: ')


def test_plain_sentence_is_left_to_the_class_name_path(encoder):
    assert resolve_referral("the chair", _room(), encoder, SCANNET20) is None


def test_text_module_chooses_among_the_relation_satisfying_instances(encoder):
    # every chair is left of the cabinet: alone, the relation's own measure (nearest to the anchor) decides;
    # with a module, its scores among those three chairs do
    geo = _room()
    ref = resolve_referral("the chair left of the cabinet", geo, encoder, SCANNET20)
    assert ref.instance_ids == [4] and not ref.used_module  # without a module: the nearest one to the cabinet
    scores = {2: 0.1, 3: 0.7, 4: 0.2, 5: 0.9}  # the table scores highest, but it is not a chair
    ref = resolve_referral("the chair left of the cabinet", geo, encoder, SCANNET20, module_scores=scores)
    assert ref.instance_ids == [3] and ref.used_module and "text module chose among 3 chairs" in ref.relation
    # an exact selector is not overridden by the module
    ref = resolve_referral("the chair on the right", geo, encoder, SCANNET20, module_scores=scores)
    assert ref.instance_ids == [4]


def test_text_module_names_a_class_the_encoder_cannot(encoder):
    """ "ottoman" is no class name: alone it is a no match; with a module, the module's best instance names the
    class and the relation still decides among that class's instances."""
    geo = _room()
    ref = resolve_referral("the ottoman on the right", geo, encoder, SCANNET20)
    assert not ref.matched and "no instance of this scene is a class the sentence names" in ref.reason
    ref = resolve_referral("the ottoman on the right", geo, encoder, SCANNET20, module_scores={2: 0.6, 5: 0.1})
    assert ref.instance_ids == [4] and "class chair from the text module" in ref.relation
    # the encoder's best class has no instance: never the next class down ("the curtains" are no window)
    ref = resolve_referral("the two beds", geo, encoder, SCANNET20)
    assert not ref.matched


def test_up_direction_from_a_tilted_floor():
    """The floor's plane normal, not the camera's axis, is up when the camera is tilted down 20 degrees."""
    rng = np.random.default_rng(0)
    a = np.radians(20)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])  # camera pitched down
    floor_world = np.c_[rng.uniform(-2, 2, 500), np.full(500, 1.2), rng.uniform(1, 5, 500)]
    floor = floor_world @ tilt.T  # the same floor seen by the tilted camera (scene frame = camera frame)
    floor[:20] += rng.normal(0, 1.0, (20, 3))  # stray Gaussians
    up, source = estimate_up(floor, np.eye(4)[None])
    assert source == "the floor's plane normal"
    assert np.degrees(np.arccos(up @ (tilt @ np.array([0, -1.0, 0])))) < 2.0
    up0, source0 = estimate_up(None, np.eye(4)[None])
    assert np.allclose(up0, [0, -1, 0]) and "no floor" in source0


def test_scene_geometry_from_labelled_gaussians():
    rng = np.random.default_rng(1)
    pts, ins, sem = [], [], []
    for iid, name, c in ((1, "floor", None), (2, "chair", (-1, 0.8, 3)), (3, "chair", (1, 0.8, 3))):
        if c is None:
            p = np.c_[rng.uniform(-2, 2, 300), np.full(300, 1.2), rng.uniform(1, 5, 300)]
        else:
            p = np.asarray(c) + rng.uniform(-0.2, 0.2, (200, 3))
        pts.append(p)
        ins += [iid] * len(p)
        sem += [SCANNET20.by_name(name).id] * len(p)
    geo = scene_geometry(np.concatenate(pts), np.array(ins), np.array(sem), SCANNET20, np.eye(4)[None])
    assert geo.up_source == "the floor's plane normal" and np.allclose(geo.up, [0, -1, 0], atol=1e-6)
    chairs = [o for o in geo.objects if o.class_name == "chair"]
    assert [o.id for o in chairs] == [2, 3] and chairs[0].centroid[0] < 0 < chairs[1].centroid[0]
    assert abs(chairs[0].lo[1] - (-0.8 - 0.2)) < 0.05  # heights are along up (minus y)


# ---------------------------------------------------------------------------------------- CLI on the demo scene
def _edit_extract(cli, tmp_path, text, name):
    out = tmp_path / name
    r = cli("edit", "extract", str(DEMO), "--text", text, "--out", str(out))
    return r, out


@pytest.mark.parametrize(
    "text, iid, says",
    [
        ("the chair on the right", 5, "right-most in view 0 of 2 chairs"),
        ("the chair farthest from the camera", 5, "farthest from camera 0"),
        ("the chair on the left", 4, "left-most in view 0 of 2 chairs"),
        ("the chair next to the cabinet", 5, "next to cabinet #6 (0.28 m)"),
        ("the two chairs", None, "2 of 2 chairs"),
        ("the table between the two chairs", 3, "between chair #4 and chair #5"),
    ],
)
def test_demo_scene_relations(encoder, demo_scene, text, iid, says):
    """examples/demo_scene: chair #4 left and nearer, chair #5 right, farther, next to cabinet #6."""
    from siu3r_core.text.referral import resolve_in_scene

    ref = resolve_in_scene(demo_scene, text, encoder)
    assert ref.instance_ids == ([4, 5] if iid is None else [iid]) and says in ref.relation, ref.note


@pytest.mark.slow
@pytest.mark.parametrize(
    "text, iid, says",
    [
        ("the chair on the right", 5, "right-most in view 0 of 2 chairs"),
        ("the chair next to the cabinet", 5, "next to cabinet #6"),
    ],
)
def test_cli_edit_extract_resolves_relations_on_the_demo_scene(cli, tmp_path, text, iid, says):
    before = sorted(p.name for p in DEMO.rglob("*"))
    r, out = _edit_extract(cli, tmp_path, text, "x")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "scene.json").read_text())
    assert [i["id"] for i in meta["instances"]] == [iid]
    hist = meta["edit_history"][-1]
    assert hist["selection"]["ids"] == [iid] and says in hist["note"], hist["note"]
    assert f"instance {iid}: chair" in r.stdout + r.stderr
    assert sorted(p.name for p in DEMO.rglob("*")) == before


@pytest.mark.slow
def test_cli_edit_text_no_match_exits_2_with_the_reason(cli, tmp_path):
    r, out = _edit_extract(cli, tmp_path, "the chair next to the bed", "x")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "no match: no bed in this scene" in lines[0] and "the chair next to the bed" in lines[0]
    assert not out.exists()


@pytest.mark.slow
def test_cli_edit_plain_sentence_unchanged(cli, tmp_path):
    r, out = _edit_extract(cli, tmp_path, "the cabinet", "x")
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "scene.json").read_text())
    assert [i["id"] for i in meta["instances"]] == [6]
    assert meta["edit_history"][-1]["note"].startswith("matched the class name 'cabinet'")


def test_text_query_records_relations_and_old_records_read():
    from siu3r_core.scene import TextQuery

    old = {"text": "the chair", "instance_id": 3, "score": 0.5, "method": "class_name_fallback", "mask_files": []}
    q = TextQuery.from_json(old)
    assert q.to_json() == old and q.ids == [3]  # an old bundle's record reads and writes back unchanged
    new = TextQuery("both chairs", 4, 0.6, "relations", [], [4, 5], "2 of 2 chairs")
    d = new.to_json()
    assert d["instance_ids"] == [4, 5] and d["relation"] == "2 of 2 chairs"
    assert TextQuery.from_json(json.loads(json.dumps(d))).ids == [4, 5]


# ------------------------------------------------------------------------------------ Predictor and infer --text
def _views(synthetic_data):
    from siu3r_core.io.images import load_rgb

    scene = sorted((synthetic_data / "val").iterdir())[0]
    imgs = sorted((scene / "color").iterdir())
    return [imgs[0], imgs[3]], np.stack([load_rgb(p)[0] for p in (imgs[0], imgs[3])])


@pytest.mark.slow
def test_predictor_plain_sentences_unchanged_and_relations_recorded(synthetic_data):
    from siu3r_core.predictor import Predictor

    _, images = _views(synthetic_data)
    k = np.array([[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]])
    on, off = Predictor(), Predictor(relations=False)  # the bundled model: it has segments to relate
    plain = ["the chair", "the red table"]
    a, b = on.predict_views(images, k, texts=plain), off.predict_views(images, k, texts=plain)
    assert [q.to_json() for q in a.scene.text_queries] == [q.to_json() for q in b.scene.text_queries]
    assert all(torch.equal(x.masks, y.masks) for x, y in zip(a.texts, b.texts))
    assert a.scene.notes == b.scene.notes and a.scene.provenance == b.scene.provenance
    # a relational sentence: every instance of the class a segment of this scene has ("all the <class>s")
    first = a.scene.instances[0]
    name = first.class_name
    want = sorted(i.id for i in a.scene.instances if i.class_id == first.class_id)
    text = f"all the {name}s"
    p = on.predict_views(images, k, texts=[text])
    q, sel = p.scene.text_queries[0], p.texts[0]
    assert q.method == "text_module+relations" and q.ids == want and q.relation.startswith("all ")
    assert torch.equal(sel.masks, torch.isin(p.lift_result.context.instance, torch.tensor(want, dtype=torch.int32)))
    assert any(n.startswith(f'text "{text}" -> instance') for n in p.scene.notes)
    assert off.predict_views(images, k, texts=[text]).scene.text_queries[0].method == "text_module"


@pytest.mark.slow
def test_infer_cli_records_the_relation_and_no_match(cli, synthetic_data, tiny_checkpoint, tmp_path):
    (a, b), _ = _views(synthetic_data)
    out = tmp_path / "scene"
    r = cli(
        "infer",
        str(a),
        str(b),
        "-c",
        str(tiny_checkpoint),
        "--text",
        "the chair next to the bathtub",
        "--text",
        "the wall",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    meta = json.loads((out / "scene.json").read_text())
    q0, q1 = meta["text_queries"]
    assert SCANNET20.by_name("bathtub").id not in {i["class_id"] for i in meta["instances"]}
    assert q0["instance_id"] == 0 and q0["method"] == "relations" and "instance_ids" not in q0
    assert any(n.startswith('text "the chair next to the bathtub": no match: ') for n in meta["notes"])
    assert "relation" not in q1 and q1["method"] == "class_name_fallback"  # plain: today's record
    assert 'text "the chair next to the bathtub" -> no match (relations)' in r.stdout + r.stderr


def test_viewer_text_query_resolves_relations():
    from siu3r_core.viewer import load_viewer_data, run_text_query

    data = load_viewer_data(DEMO)
    res = run_text_query(data, "the chair on the right")
    assert res.instance_ids == [5] and "right-most in view 0 of 2 chairs" in res.note
    res = run_text_query(data, "the chair next to the bed")
    assert res.instance_ids == [] and "no bed in this scene" in res.note
