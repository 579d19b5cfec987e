"""The processed-layout dataset: shapes, conventions, the training recipe, collate, and error handling."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest
import torch

from siu3r_core.classes import PANOPTIC_ID_DIVISOR
from siu3r_core.data import layout
from siu3r_core.data.dataset import ProcessedScanNet, collate, video_mask_targets
from siu3r_core.data.pairs import PairRules
from siu3r_core.data.synthetic.generate import SyntheticConfig, generate_dataset
from siu3r_core.errors import BadInputError

torch.set_num_threads(1)
SIZE = 48


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    generate_dataset(out, SyntheticConfig(num_scenes=3, seed=5, size=SIZE, frames=30, val_scenes=1))
    return out


@pytest.fixture()
def copy(root, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(root, dst)
    return dst


def test_training_item_shapes_and_conventions(root):
    ds = ProcessedScanNet(root, "train", refer=True, seed=1)
    assert len(ds) == 2
    it = ds[0]
    vc, vt, h, w = 2, 4, SIZE, SIZE
    assert it["context_images"].shape == (vc, 3, h, w) and it["context_images"].dtype == torch.float32
    assert 0 <= float(it["context_images"].min()) and float(it["context_images"].max()) <= 1
    assert it["target_images"].shape == (vt, 3, h, w)
    for p, v in (("context", vc), ("target", vt)):
        assert it[f"{p}_intrinsics"].shape == (v, 3, 3) and it[f"{p}_extrinsics"].shape == (v, 4, 4)
        assert it[f"{p}_depths"].shape == (v, h, w) and float(it[f"{p}_depths"].min()) >= 0
        for key in ("semantic", "instance", "panoptic"):
            assert it[f"{p}_{key}"].shape == (v, h, w) and it[f"{p}_{key}"].dtype == torch.int64
        assert torch.equal(it[f"{p}_panoptic"], it[f"{p}_semantic"] * PANOPTIC_ID_DIVISOR + it[f"{p}_instance"])
    # intrinsics normalised by the image size; poses relative to context view 1
    sd = layout.SceneDir(root / "train" / it["scene"])
    k = sd.intrinsics()
    assert torch.allclose(
        it["context_intrinsics"][0],
        torch.tensor([[k[0, 0] / w, 0, k[0, 2] / w], [0, k[1, 1] / h, k[1, 2] / h], [0, 0, 1]], dtype=torch.float32),
    )
    assert torch.allclose(it["context_extrinsics"][0], torch.eye(4), atol=1e-6)
    c1, c2 = (sd.extrinsic(f) for f in it["context_ids"])
    assert np.allclose(it["context_extrinsics"][1].numpy(), np.linalg.inv(c1) @ c2, atol=1e-5)
    # targets include the contexts, with the same relative poses
    for j, f in enumerate(it["context_ids"]):
        t = it["target_ids"].index(f)
        assert torch.allclose(it["target_extrinsics"][t], it["context_extrinsics"][j], atol=1e-6)
        assert torch.equal(it["target_semantic"][t], it["context_semantic"][j])


def test_training_draw_follows_the_recipe(root):
    ds = ProcessedScanNet(root, "train", seed=3)
    for i in range(6):
        it = ds[i % len(ds)]
        sd = layout.SceneDir(root / "train" / it["scene"])
        a, b = it["context_ids"]
        ids = sd.frame_ids()
        assert 10 <= ids.index(b) - ids.index(a) <= 100
        assert 0.3 < float(sd.iou()[a, b]) < 0.8
        extra = [t for t in it["target_ids"] if t not in (a, b)]
        assert len(extra) == 2 and all(a < t < b for t in extra)


def test_mask_targets_cover_every_labelled_context_pixel(root):
    it = ProcessedScanNet(root, "train", seed=0)[1]
    m, cls, ids = it["mask_targets"], it["mask_classes"], it["mask_ids"]
    assert m.dtype == torch.bool and m.shape[1:] == (2, SIZE, SIZE) and m.shape[0] == cls.shape[0] == ids.shape[0]
    assert int(cls.min()) >= 0 and int(cls.max()) <= 19
    sem = it["context_semantic"]
    labelled = (sem > 0) & ~((sem > 2) & (it["context_instance"] == 0))
    assert torch.equal(m.any(0), labelled)
    assert int(m.sum(0).max()) == 1  # segments are disjoint
    # stuff: one row per class; things: one row per instance, consistent across both views
    stuff_rows = [i for i, c in enumerate(cls.tolist()) if c in (0, 1)]
    assert len(stuff_rows) == len({cls[i].item() for i in stuff_rows})
    for r in range(len(cls)):
        sem_vals = torch.unique(sem[m[r]])
        assert sem_vals.tolist() == [int(cls[r]) + 1]


def test_video_mask_targets_merges_stuff_and_splits_things():
    sem = np.array([[[1, 1, 5, 5], [2, 2, 5, 0]], [[1, 1, 5, 3], [2, 2, 0, 3]]])
    ins = np.array([[[7, 8, 4, 4], [9, 9, 4, 0]], [[7, 7, 4, 6], [9, 9, 0, 6]]])
    classes, masks, ids = video_mask_targets(sem, ins)
    assert classes.tolist() == [0, 1, 2, 4] and ids.tolist() == [1000, 2000, 3006, 5004]
    assert masks[0].sum() == 4 and masks[3].sum() == 4  # wall merged over two instance ids; 4 chair px


def test_validation_items_and_collate(root):
    ds = ProcessedScanNet(root, "val", refer=True)
    pairs = layout.read_json(root / layout.VAL_PAIR_FILE)
    assert len(ds) == len(pairs)
    it = ds[0]
    assert it["context_ids"] == pairs[0]["context_ids"] and it["target_ids"] == pairs[0]["target_ids"]
    assert it["target_images"].shape[0] == 6
    assert len(it["text"]) == len(it["text_target_index"])
    refer = layout.read_json(root / layout.refer_seg_file("val"))[it["scene"]]["objects"]
    for t, r in zip(it["text"], it["text_target_index"].tolist()):
        inst = int(it["mask_ids"][r]) % PANOPTIC_ID_DIVISOR
        assert t in refer[str(inst)]["text"]
    b = collate([ds[0], ds[1]])
    assert b["context_images"].shape == (2, 2, 3, SIZE, SIZE) and b["target_depths"].shape == (2, 6, SIZE, SIZE)
    assert isinstance(b["mask_targets"], list) and len(b["mask_targets"]) == 2 and len(b["text"]) == 2
    with pytest.raises(ValueError, match="shapes differ"):
        collate([ds[0], ProcessedScanNet(root, "train")[0]])


def test_loader_accepts_the_authors_layout(copy):
    # the release has a 4x4 ScanNet-style intrinsic.txt and none of our extra files
    sd = layout.SceneDir(copy / "train" / "synth0000_00")
    k = sd.intrinsics()
    m = np.eye(4)
    m[:3, :3] = k
    np.savetxt(sd.path / layout.INTRINSIC_FILE, m)
    for extra in (layout.SCENE_FILE, layout.DONE_FILE):
        (sd.path / extra).unlink()
    it = ProcessedScanNet(copy, "train", seed=0)[0]
    assert it["context_intrinsics"].shape == (2, 3, 3)


def test_bad_frame_is_skipped_with_a_warning(copy):
    ds = ProcessedScanNet(copy, "val")
    pair = layout.read_json(copy / layout.VAL_PAIR_FILE)[0]
    bad = layout.SceneDir(copy / "val" / pair["scan"]).color_path(pair["context_ids"][0])
    bad.write_bytes(b"garbage")
    with pytest.warns(RuntimeWarning, match="skipping sample"):
        it = ds[0]
    assert it["context_ids"] != pair["context_ids"] or it["scene"] != pair["scan"]
    # training: a missing frame is excluded and the draw repeated in the same scene
    tr = ProcessedScanNet(copy, "train", seed=0)
    first = tr[0]
    layout.SceneDir(copy / "train" / first["scene"]).depth_path(first["context_ids"][1]).unlink()
    tr2 = ProcessedScanNet(copy, "train", seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = tr2[0]
    assert again["context_ids"][1] != first["context_ids"][1] or again["scene"] != first["scene"]


def test_clear_errors_for_missing_or_corrupt_files(copy, tmp_path):
    with pytest.raises(BadInputError, match="split folder not found"):
        ProcessedScanNet(tmp_path / "nothing", "train")
    (copy / layout.VAL_PAIR_FILE).unlink()
    with pytest.raises(BadInputError, match="val_pair.json: file not found"):
        ProcessedScanNet(copy, "val")
    for name in layout.list_scenes(copy, "train"):
        (copy / "train" / name / layout.IOU_FILE).write_bytes(b"broken")
    ds = ProcessedScanNet(copy, "train", max_retries=3)
    with pytest.raises(BadInputError, match="iou.pt"):
        ds[0]
    # a scene that never yields a valid pair ends in a bounded, clear error (not endless recursion)
    ds = ProcessedScanNet(copy.parent / "copy", "train", rules=PairRules(iou_low=0.99, max_tries=5), max_retries=2)
    for name in layout.list_scenes(copy, "train"):
        layout.save_iou(copy / "train" / name / layout.IOU_FILE, np.eye(30))
    with pytest.raises(BadInputError, match="no usable sample after 3 attempts"):
        ds[0]


def test_referral_pairs_give_one_text_for_the_named_object(root):
    ds = ProcessedScanNet(root, "val", pairs_file=layout.VAL_REFER_PAIR_FILE)
    entries = layout.read_json(root / layout.VAL_REFER_PAIR_FILE)
    assert len(ds) == len(entries) > 0
    for n in (0, len(ds) - 1):
        it, e = ds[n], entries[n]
        assert it["context_ids"] == e["context_views_id"] and it["target_images"].shape[0] == 2
        assert len(it["text"]) == 1
        row = int(it["text_target_index"][0])
        assert int(it["mask_ids"][row]) % PANOPTIC_ID_DIVISOR == e["context_objects"]
        assert bool(it["mask_targets"][row].any())


def test_sparse_frame_ids_index_the_iou_matrix_by_id(copy):
    # the authors' scenes keep raw ScanNet frame ids (gaps) and index iou.pt by id: rename 0..29 -> 0, 10, ..., 290
    sd = layout.SceneDir(copy / "train" / "synth0000_00")
    iou = sd.iou().numpy()
    ids = sd.frame_ids()
    for f in reversed(ids):
        for p in (sd.color_path(f), sd.depth_path(f), sd.extrinsic_path(f), sd.panoptic_path(f)):
            p.rename(p.with_name(f"{f * 10}{p.suffix}"))
    big = np.zeros((10 * ids[-1] + 1,) * 2, np.float32)
    big[np.ix_([10 * f for f in ids], [10 * f for f in ids])] = iou
    layout.save_iou(sd.path / layout.IOU_FILE, big)
    ds = ProcessedScanNet(copy, "train", seed=0)
    it = ds[ds.scenes.index("synth0000_00")]
    a, b = it["context_ids"]
    assert a % 10 == 0 and b % 10 == 0 and 0.3 < big[a, b] < 0.8
    assert 10 <= (b - a) // 10 <= 100


def test_text_referrals_read_through_the_layout(tmp_path):
    import json

    assert layout.read_text_referrals(tmp_path, "val") == []  # no referral files: no text evaluation
    (tmp_path / "val_refer_pair.json").write_text(
        json.dumps(
            [
                {"scene_name": "s0", "context_objects": [3], "context_views_id": [0, 5]},
                {"scene_name": "s0", "context_objects": 4, "context_views_id": [1, 2]},
            ]
        )
    )
    (tmp_path / layout.refer_seg_file("val")).write_text(
        json.dumps({"s0": {"objects": {"3": {"text": ["the red chair", "a chair"]}, "4": {"text": []}}}})
    )
    assert layout.read_text_referrals(tmp_path, "val") == [
        {"scene": "s0", "context_ids": [0, 5], "object": 3, "text": "the red chair"}
    ]  # object 4 has no sentence
    (tmp_path / "val_refer_pair.json").write_text(json.dumps([{"scene_name": "s0"}]))
    with pytest.raises(BadInputError, match="malformed referral files"):  # was a KeyError traceback
        layout.read_text_referrals(tmp_path, "val")


def test_a_referral_pair_may_carry_its_own_sentence(tmp_path):
    """A pair's "text" (a sentence decided by its context views) replaces the object's first sentence, also for an
    object without sentences of its own; a blank or non-string one is a malformed file."""
    import json

    (tmp_path / layout.refer_seg_file("val")).write_text(
        json.dumps({"s0": {"objects": {"3": {"text": ["the red chair"]}}}})
    )
    (tmp_path / "val_refer_pair.json").write_text(
        json.dumps(
            [
                {"scene_name": "s0", "context_objects": 3, "context_views_id": [0, 5], "text": "the chair on the left"},
                {"scene_name": "s0", "context_objects": 3, "context_views_id": [0, 5]},
                {"scene_name": "s0", "context_objects": 7, "context_views_id": [1, 2], "text": " the tallest chair "},
            ]
        )
    )
    assert layout.read_text_referrals(tmp_path, "val") == [
        {"scene": "s0", "context_ids": [0, 5], "object": 3, "text": "the chair on the left"},
        {"scene": "s0", "context_ids": [0, 5], "object": 3, "text": "the red chair"},
        {"scene": "s0", "context_ids": [1, 2], "object": 7, "text": "the tallest chair"},
    ]
    for bad in ("  ", 3):
        (tmp_path / "val_refer_pair.json").write_text(
            json.dumps([{"scene_name": "s0", "context_objects": 3, "context_views_id": [0, 5], "text": bad}])
        )
        with pytest.raises(BadInputError, match="malformed referral files"):
            layout.read_text_referrals(tmp_path, "val")


def test_pairs_file_that_is_not_a_list_says_so(tmp_path):
    p = tmp_path / "pairs.json"
    p.write_text('{"scan": "scene0000_00"}')
    with pytest.raises(BadInputError, match="must be a JSON list of pairs"):
        layout.read_val_pairs(p)
