"""Typed provenance (siu3r_core/provenance.py): scene.json's object read and written back exactly, old keys kept."""

import json

from siu3r_core.provenance import ABSENT, Provenance


def test_an_old_bundles_object_round_trips_in_its_own_order():
    old = {"seed": 3, "crop": "pad", "model": "tiny", "text_method": None, "future_key": {"a": [1, 2]}}
    prov = Provenance.from_json(old)
    assert (prov.crop, prov.model, prov.text_method, prov.checkpoint) == ("pad", "tiny", None, ABSENT)
    assert prov.extra == {"seed": 3, "future_key": {"a": [1, 2]}}
    assert json.dumps(prov.to_json()) == json.dumps(old)  # same keys, same order
    prov.refilled_from = "b"  # a key set later goes last, as in a dict
    prov.crop = "center"  # a key replaced keeps its place
    assert list(prov.to_json()) == [*old, "refilled_from"] and prov.to_json()["crop"] == "center"
    assert Provenance.from_json(["not", "an", "object"]).to_json() == {}


def test_reading_by_key_still_works_for_old_scripts():
    prov = Provenance(crop="center", text_method=None, warnings=[])
    assert prov["crop"] == "center" and "text_method" in prov and "video" not in prov
    assert prov.get("video", "none") == "none" and dict(prov) == {"crop": "center", "text_method": None, "warnings": []}
    copy = prov.copy()
    copy.warnings.append("w")
    assert prov.warnings == [] and copy == Provenance(crop="center", text_method=None, warnings=["w"])


def test_a_bundle_read_and_written_again_has_the_same_scene_json(demo_bundle, tmp_path):
    from siu3r_core.io.bundle import read_bundle, write_bundle

    scene = read_bundle(demo_bundle)
    assert isinstance(scene.provenance, Provenance) and scene.provenance.model
    write_bundle(scene, tmp_path / "again")
    assert (tmp_path / "again" / "scene.json").read_bytes() == (demo_bundle / "scene.json").read_bytes()
