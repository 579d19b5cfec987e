"""text.class_match: a sentence's class, never a stuff class for an object phrase; a sentence that matches
nothing is a clear "no match" (edit: exit 2; infer: reported)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_cli

ROOM = Path(__file__).resolve().parents[1] / "examples" / "room3"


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


@pytest.mark.slow
def test_edit_text_no_match_is_exit_2(demo_bundle, tmp_path):
    r = run_cli("edit", "remove", str(demo_bundle), "--text", "the wardrobe", "--out", str(tmp_path / "e"))
    assert r.returncode == 2 and "no match" in r.stderr and not (tmp_path / "e").exists()


@pytest.mark.slow
def test_infer_text_no_match_is_reported(tiny_checkpoint, tmp_path):
    r = run_cli(
        "infer",
        str(ROOM / "view1.jpg"),
        str(ROOM / "view2.jpg"),
        "-c",
        str(tiny_checkpoint),
        "--text",
        "the spaceship",
        "--out",
        str(tmp_path / "s"),
        "--json",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)["scenes"][0]
    assert s["text_queries"][0]["instance_id"] == 0
    assert any("no match" in n for n in s["notes"])
