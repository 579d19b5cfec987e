"""benchmarks/referral_eval_set.py: a `siu3r eval` dataset of relational sentences with same-class distractors, and
the bundled model without its text module (issue 31)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _module():
    spec = importlib.util.spec_from_file_location("referral_eval_set", BENCH / "referral_eval_set.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def synth31(tmp_path_factory) -> Path:
    """Room 0 of seed 31 (a bedroom with two chairs and two curtains seen together) at 128x128."""
    from siu3r_core.data.synthetic.generate import SyntheticConfig, generate_dataset

    out = tmp_path_factory.mktemp("synth31") / "data"
    generate_dataset(out, SyntheticConfig(num_scenes=1, seed=31, size=128, frames=30, val_scenes=1))
    return out


def test_referral_pairs_are_relational_and_true_in_their_context_views(synth31, tmp_path):
    from siu3r_core.data import layout
    from siu3r_core.text.relations import parse_referral

    mod = _module()
    out = tmp_path / "refeval"
    summary = mod.build(synth31, out, pairs_per_scene=2)
    assert summary["sentences"] >= 2 and summary["pairs"] <= 2
    assert (out / "val").is_symlink() and (out / "val").resolve() == (synth31 / "val").resolve()
    pairs = json.loads((out / layout.VAL_PAIR_FILE).read_text())
    refer = json.loads((out / layout.VAL_REFER_PAIR_FILE).read_text())
    assert len(refer) == summary["sentences"]
    assert all(p in json.loads((synth31 / layout.VAL_PAIR_FILE).read_text()) for p in pairs)
    # what `siu3r eval` reads: each pair's own sentence, every one relational for the resolver
    read = layout.read_text_referrals(out, "val")
    assert [r["text"] for r in read] == [r["text"] for r in refer]
    assert all(not parse_referral(r["text"]).plain for r in read)
    scene = json.loads((synth31 / "val" / "synth0000_00" / layout.SCENE_FILE).read_text())
    cls_of = {o["instance"]: o["class"] for o in scene["objects"]}
    sd = layout.SceneDir(synth31 / "val" / "synth0000_00")
    for r in refer:
        ins = [sd.panoptic(f)[1] for f in r["context_views_id"]]
        target = r["context_objects"]
        same = {int(i) for m in ins for i in np.unique(m) if cls_of.get(int(i)) == cls_of[target]}
        assert target in same and 2 <= len(same) <= 4  # distractors of the target's class are in view
        if r["kind"] == "left/right":  # decided by view 0's pixels: the extreme mean column among them
            cols = {i: np.nonzero(ins[0] == i)[1].mean() for i in same}
            want = min(cols, key=cols.get) if r["text"].endswith("on the left") else max(cols, key=cols.get)
            assert target == want
    assert mod.main(["--data", str(synth31), "--out", str(out), "--pairs-per-scene", "2"]) == 0  # rerun: same link


def test_bad_inputs_exit_2(tmp_path, synth31, capsys):
    mod = _module()
    assert mod.main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert mod.main(["--data", str(synth31), "--out", str(tmp_path / "o"), "--pairs-per-scene", "0"]) == 2
    (tmp_path / "taken" / "val").mkdir(parents=True)
    assert mod.main(["--data", str(synth31), "--out", str(tmp_path / "taken")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


def test_checkpoint_without_text_module(tmp_path):
    from safetensors import safe_open

    from siu3r_core.predictor import BUNDLED_MODEL, Predictor

    dst = tmp_path / "tiny_no_text.safetensors"
    info = _module().write_without_text_module(None, dst)
    assert info["dropped_tensors"] > 0
    pred = Predictor(dst, precision="exact")
    assert not pred.text_module_trained and pred.report.optional_missing
    assert Predictor(precision="exact").text_module_trained  # the bundled model has a trained one
    with safe_open(str(BUNDLED_MODEL), "pt") as a, safe_open(str(dst), "pt") as b:
        kept = set(b.keys())
        assert kept == {k for k in a.keys() if not k.startswith("text_referral.")}
        for k in sorted(kept)[:: max(1, len(kept) // 20)]:
            assert (a.get_tensor(k) == b.get_tensor(k)).all(), k


def test_kind_report_reads_the_evaluation_cache(synth31, tmp_path):
    """Per-kind context / novel text mIoU from a `siu3r eval --out` cache (one record per referral pair, in
    order); a cache of another set or an unfinished one is refused."""
    from siu3r_core.errors import BadInputError

    mod = _module()
    refeval = tmp_path / "refeval"
    mod.build(synth31, refeval, pairs_per_scene=1)
    refer = json.loads((refeval / "val_refer_pair.json").read_text())
    cache = tmp_path / "ev" / "cache" / "0123"
    cache.mkdir(parents=True)
    (cache / "fingerprint.json").write_text("{}")
    for i, r in enumerate(refer):  # context IoU 1/2 for the first sentence, 0 for the others; novel 1/4 / none
        rec = {
            "text": r["text"],
            "intersection": 1 if i == 0 else 0,
            "union": 2,
            "target_intersection": 1 if i == 0 else 0,
            "target_union": 4 if i == 0 else 0,
        }
        (cache / f"text_{i:05d}_{r['scene_name']}.json").write_text(json.dumps(rec))
    rows = mod.kind_report(refeval, [tmp_path / "ev"]).splitlines()
    assert rows[0].startswith("| eval | all | ") and len(rows) == 3
    n = len(refer)
    assert rows[2].split(" | ")[1] == f"{100 * 0.5 / n:.1f} / 25.0 n={n}"
    rec = json.loads((cache / f"text_00000_{refer[0]['scene_name']}.json").read_text())
    (cache / f"text_00000_{refer[0]['scene_name']}.json").write_text(json.dumps({**rec, "text": "the lamp"}))
    with pytest.raises(BadInputError, match="another set"):
        mod.kind_report(refeval, [tmp_path / "ev"])
