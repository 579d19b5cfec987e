"""Prediction directories in the authors' layout: reading, writing, errors, and reproduction of their evaluator.

Run as a script (``python tests/test_predictions_layout.py DIR``) this file is a stand-alone re-statement of
the authors' evaluator (reference §7) driven through torchmetrics itself, including
``MeanAveragePrecision`` (torchvision replaced by a stub module, only in that subprocess); the slow test
compares ``score_prediction_dir(..., protocol official)`` with it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

H = W = 32


# ------------------------------------------------------------------------- test-side layout writer
def _png(path: Path, arr: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR) if arr.ndim == 3 else arr
    assert cv2.imwrite(str(path), img)


def _ids_png(path: Path, ids: np.ndarray) -> None:
    _png(path, np.stack([ids % 256, ids // 256 % 256, ids // 65536], -1).astype(np.uint8))


def _scene_objects(rng: np.random.Generator, n_views: int):
    """GT and predicted (semantic, instance) maps for n views; global ids, a few perturbations."""
    gs = np.zeros((n_views, H, W), np.int64)
    gi = np.zeros((n_views, H, W), np.int64)
    gs[:, :8] = 1  # wall, instance 1
    gi[:, :8] = 1
    gs[:, -6:] = 2  # floor
    gi[:, -6:] = 2
    objs = []
    for k in range(3, 3 + int(rng.integers(2, 5))):
        c = int(rng.integers(3, 12))
        y, x, h, w = (
            int(rng.integers(6, 20)),
            int(rng.integers(0, 22)),
            int(rng.integers(4, 9)),
            int(rng.integers(4, 10)),
        )
        objs.append((k, c, y, x, h, w))
    ps, pi = gs.copy(), gi.copy()
    pi[pi == 1] = 101  # the authors' fused stuff ids
    pi[pi == 2] = 102
    segs = [{"id": 101, "label_id": 1, "score": 0.91, "was_fused": True}, {"id": 102, "label_id": 2, "score": 0.88}]
    for k, c, y, x, h, w in objs:
        for v in range(n_views):
            dx = v - 1  # the object moves between views
            gs[v, y : y + h, max(0, x + dx) : x + dx + w] = c
            gi[v, y : y + h, max(0, x + dx) : x + dx + w] = k
            if rng.random() < 0.85:  # sometimes missed in a view
                sy = int(rng.integers(-1, 2))
                pc = c if rng.random() < 0.8 else int(rng.integers(3, 12))
                ps[v, max(0, y + sy) : y + sy + h, max(0, x + dx) : x + dx + w - 1] = pc
                pi[v, max(0, y + sy) : y + sy + h, max(0, x + dx) : x + dx + w - 1] = 10 + k
        segs.append({"id": 10 + k, "label_id": c, "score": round(float(rng.uniform(0.3, 1.0)), 6)})
    segs.append({"id": 13, "label_id": 5, "score": 0.5})  # a duplicate entry: scores are averaged
    if rng.random() < 0.7:  # a hallucinated object
        ps[:, 20:24, 26:31] = 7
        pi[:, 20:24, 26:31] = 40
        segs.append({"id": 40, "label_id": 7, "score": 0.95})
    gs[:, 0, :6] = 0  # unlabeled GT pixels
    gi[:, 0, :6] = 0
    segs = [s for s in segs if (pi == s["id"]).any()]
    return gs, gi, ps, pi, segs


def write_authors_sample(root: Path, scene: str, ctx: list[int], targets: list[int], seed: int) -> Path:
    rng = np.random.default_rng(seed)
    d = root / f"{scene}_context{ctx[0]}_{ctx[1]}"
    yy, xx = np.mgrid[0:H, 0:W]
    for t in targets:
        base = np.stack([np.sin(xx / 5 + t), np.cos(yy / 7), (xx + yy) / (H + W)], -1) * 0.45 + 0.5
        gt = (base * 255).astype(np.uint8)
        pred = np.clip(base + rng.normal(0, 0.04, base.shape), 0, 1)
        _png(d / "rgb" / f"{scene}_{t}.png", (pred * 255).astype(np.uint8))
        _png(d / "rgb_gt" / f"{scene}_{t}.png", gt)
        gd = (1.0 + 2.5 * (yy / H) + 0.3 * np.sin(xx / 3)) * 1000
        gd[rng.random(gd.shape) < 0.1] = 0
        pdm = (0.21 * gd / 1000 + 0.05 + rng.normal(0, 0.01, gd.shape)) * 10 * 1000  # x10 renderer units
        pdm[:2] = 70000  # saturated rows
        _png(d / "depth_gt" / f"{scene}_{t}.png", np.clip(gd, 0, 65535).astype(np.uint16))
        _png(d / "depth" / f"{scene}_{t}.png", np.clip(pdm, 0, 65535).astype(np.uint16))
    for mode, views in (("context", ctx), ("target", targets)):
        gs, gi, ps, pi, segs = _scene_objects(rng, len(views))
        if mode == "target":  # GT ids renumbered per set, as the authors' video targets
            gi = np.where(gi > 0, gi + 1, 0)
        for v, vid in enumerate(views):
            _ids_png(d / f"{mode}_seg_pred" / f"{scene}_pred{vid}.png", 1000 * ps[v] + pi[v])
            _ids_png(d / f"{mode}_seg_gt" / f"{scene}_gt{vid}.png", 1000 * gs[v] + gi[v])
        (d / f"{mode}_seg_pred" / "pred.json").write_text(json.dumps(segs, indent=4))
    return d


def _make_split(root: Path) -> list[dict]:
    pairs = [
        ("scene0011_00", [10, 30], [10, 15, 20, 30]),
        ("scene0025_01", [5, 40], [5, 12, 22, 40]),
        ("scene0100_02", [0, 60], [0, 8, 60]),
    ]
    for i, (s, c, t) in enumerate(pairs):
        write_authors_sample(root, s, c, t, seed=i)
    return [{"scan": s, "context_ids": c, "target_ids": t} for s, c, t in pairs]


# ------------------------------------------------------------------------------------------- tests
def _flat(x, prefix=""):
    if isinstance(x, dict):
        return {k2: v for k, v in x.items() for k2, v in _flat(v, f"{prefix}/{k}").items()}
    if isinstance(x, list):
        return {k2: v for i, v in enumerate(x) for k2, v in _flat(v, f"{prefix}[{i}]").items()}
    return {prefix: x}


@pytest.mark.slow
def test_official_reproduces_the_authors_evaluator(tmp_path):
    from siu3r_core.prediction_dirs import score_prediction_dir

    pairs = _make_split(tmp_path)
    (tmp_path / "val_pair.json").write_text(json.dumps(pairs))
    out = score_prediction_dir(tmp_path, ("official",), pairs=tmp_path / "val_pair.json")
    ours = out["results"]["official"]
    proc = subprocess.run(
        [sys.executable, __file__, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        env={"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ref = json.loads(proc.stdout.strip().splitlines()[-1])
    assert ref["context_map"]["map"] > 0 and 0 < ref["target_pq"] < 1  # a non-trivial case
    keys = [
        "psnr",
        "ssim",
        "absrel",
        "rmse",
        "context_ious_per_class",
        "context_miou",
        "target_ious_per_class",
        "target_miou",
        "context_pqs_per_class",
        "context_pq",
        "target_pqs_per_class",
        "target_pq",
        "context_map",
        "target_map",
    ]
    fo, fr = _flat({k: ours[k] for k in keys}), _flat({k: ref[k] for k in keys})
    assert fo.keys() == fr.keys()
    for k in fr:
        assert fo[k] == pytest.approx(fr[k], rel=1e-5, abs=1e-7), k
    assert ours["lpips"] is None and ours["lpips_status"].startswith("unavailable")
    assert out["coverage"] == {"expected": 3, "found": 3, "missing": [], "extra": []}
    rows = out["rows"]["official"]
    assert [r["sample"] for r in rows] == [
        "scene0011_00_context10_30",
        "scene0025_01_context5_40",
        "scene0100_02_context0_60",
    ]


def test_reader_decodes_the_encodings(tmp_path):
    from siu3r_core.prediction_dirs import list_sample_dirs, read_sample_dir

    d = write_authors_sample(tmp_path, "scene0007_00", [3, 9], [3, 5, 9], seed=4)
    _ids_png(d / "context_seg_pred" / "scene0007_00_pred3.png", np.full((H, W), 1000 * 20 + 777))
    (sd,) = list_sample_dirs(tmp_path)
    assert sd.scene == "scene0007_00" and sd.context_ids == [3, 9]
    pred, gt = read_sample_dir(sd)
    assert pred.target.view_ids == [3, 5, 9] and pred.context.view_ids == [3, 9]
    assert int(pred.context.semantic[0, 0, 0]) == 20 and int(pred.context.instance[0, 0, 0]) == 777
    raw = cv2.imread(str(d / "depth" / "scene0007_00_5.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    assert pred.target.depth[1].numpy() == pytest.approx(raw.astype(np.float32) / 1000)
    rgb = cv2.cvtColor(cv2.imread(str(d / "rgb_gt" / "scene0007_00_9.png")), cv2.COLOR_BGR2RGB)
    assert (gt.target.rgb[2].numpy() * 255).round().astype(np.uint8).tolist() == rgb.tolist()
    assert {s.id for s in pred.target.segments} >= {101, 102}
    assert pred.target.png_encoded and gt.target.png_encoded


def test_library_writer_round_trip_matches_in_memory_official(tmp_path):
    from siu3r_core.metrics import Scorer
    from siu3r_core.prediction_dirs import list_sample_dirs, read_sample_dir, write_sample_dir

    d = write_authors_sample(tmp_path / "a", "scene0003_00", [1, 4], [1, 2, 4], seed=7)
    pred, gt = read_sample_dir(list_sample_dirs(tmp_path / "a")[0])
    # back to "in memory" values: depth in model units (the files hold x10), rgb as floats
    for s in (pred, gt):
        s.target.png_encoded = False
    pred.target.depth = pred.target.depth / 10.0
    pred.target.rgb = pred.target.rgb + 0.5 / 255  # mid-bin floats truncate back to the same uint8
    gt.target.rgb = gt.target.rgb + 0.5 / 255
    mem = Scorer("official")
    mem.update(pred, gt)
    write_sample_dir(tmp_path / "b", pred, gt)
    assert (tmp_path / "b" / d.name / "target_seg_pred" / "pred.json").is_file()
    disk = Scorer("official")
    disk.update(*read_sample_dir(list_sample_dirs(tmp_path / "b")[0]))
    a, b = mem.compute(), disk.compute()
    for k in ("psnr", "ssim", "absrel", "rmse", "context_miou", "target_pq"):
        assert a[k] == pytest.approx(b[k], rel=1e-4), k
    assert a["target_map"] == b["target_map"]


def test_missing_gt_file_names_the_sample(tmp_path):
    from siu3r_core.errors import BadInputError
    from siu3r_core.prediction_dirs import score_prediction_dir

    d = write_authors_sample(tmp_path, "scene0009_00", [1, 2], [1, 2], seed=1)
    (d / "rgb_gt" / "scene0009_00_2.png").unlink()
    with pytest.raises(BadInputError, match="scene0009_00_context1_2"):
        score_prediction_dir(tmp_path)


def test_size_mismatch_names_the_sample(tmp_path):
    from siu3r_core.errors import BadInputError
    from siu3r_core.prediction_dirs import score_prediction_dir

    d = write_authors_sample(tmp_path, "scene0009_00", [1, 2], [1, 2], seed=1)
    _png(d / "depth" / "scene0009_00_1.png", np.zeros((H, W + 4), np.uint16))
    with pytest.raises(BadInputError, match="scene0009_00_context1_2"):
        score_prediction_dir(tmp_path)


def test_pred_json_without_an_instance(tmp_path):
    from siu3r_core.errors import BadInputError
    from siu3r_core.prediction_dirs import score_prediction_dir

    d = write_authors_sample(tmp_path, "scene0009_00", [1, 2], [1, 2, 5], seed=1)
    pj = d / "target_seg_pred" / "pred.json"
    pj.write_text(json.dumps([e for e in json.loads(pj.read_text()) if e["id"] != 101]))
    with pytest.raises(BadInputError, match="instance id 101 has no entry in pred.json"):
        score_prediction_dir(tmp_path, ("official",))
    out = score_prediction_dir(tmp_path, ("corrected",))  # falls back to first pixel's class, score 1
    assert out["results"]["corrected"]["target_map"]["map"] >= 0


def test_coverage_of_the_split(tmp_path):
    from siu3r_core.errors import BadInputError
    from siu3r_core.prediction_dirs import score_prediction_dir

    write_authors_sample(tmp_path, "scene0009_00", [1, 2], [1, 2], seed=1)
    pairs = [
        {"scan": "scene0009_00", "context_ids": [1, 2], "target_ids": [1, 2]},
        {"scan": "scene0010_00", "context_ids": [3, 7], "target_ids": [3, 7]},
    ]
    with pytest.raises(BadInputError, match=r"1/2 samples.*scene0010_00_context3_7.*pass allow_missing"):
        score_prediction_dir(tmp_path, pairs=pairs)
    out = score_prediction_dir(tmp_path, ("official", "corrected"), pairs=pairs, allow_missing=True)
    assert out["coverage"]["missing"] == ["scene0010_00_context3_7"] and out["coverage"]["found"] == 1
    assert out["results"]["corrected"]["counts"]["samples"] == 1
    pairs[0]["target_ids"] = [1, 2, 9]
    with pytest.raises(BadInputError, match=r"scene0009_00_context1_2 has target views \[1, 2\]"):
        score_prediction_dir(tmp_path, pairs=pairs, allow_missing=True)


def test_processed_scannet_gt(tmp_path):
    from siu3r_core.prediction_dirs import read_processed_views

    scene = tmp_path / "val" / "scene0001_00"
    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[..., 0] = 200
    (scene / "color").mkdir(parents=True)
    assert cv2.imwrite(
        str(scene / "color" / "4.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 100]
    )
    _png(scene / "depth" / "4.png", np.full((8, 10), 2345, np.uint16))
    ids = np.full((8, 10), 5 * 1000 + 12)
    ids[0] = 3000  # a labeled pixel without instance: void, as the authors' instance-mask targets
    _ids_png(scene / "panoptic" / "4.png", ids)
    from siu3r_core.prediction_dirs import load_gt_sample

    s = load_gt_sample(scene, [4], [4])
    assert s.key == "scene0001_00_context4" and s.context.view_ids == [4] and s.target.view_ids == [4]
    vs = read_processed_views(scene, [4])
    assert vs.rgb.shape == (1, 8, 10, 3) and float(vs.rgb[0, 4, 4, 0]) == pytest.approx(200 / 255, abs=3 / 255)
    assert float(vs.depth[0, 0, 0]) == pytest.approx(2.345)
    assert int(vs.semantic[0, 3, 3]) == 5 and int(vs.instance[0, 3, 3]) == 12
    assert int(vs.semantic[0, 0, 0]) == 0 and int(vs.instance[0, 0, 0]) == 0


def test_processed_gt_agrees_with_the_data_layout_writers(tmp_path):
    layout = pytest.importorskip("siu3r_core.data.layout")
    from siu3r_core.prediction_dirs import read_processed_views

    scene = tmp_path / "scene0002_00"
    rng = np.random.default_rng(5)
    sem = rng.integers(0, 21, (6, 7))
    inst = np.where(sem > 0, rng.integers(1, 999, (6, 7)), 0)
    depth = rng.uniform(0.3, 9.0, (6, 7)).astype(np.float32)
    layout.write_panoptic(scene / "panoptic" / "3.png", sem, inst)
    layout.write_depth(scene / "depth" / "3.png", depth)
    vs = read_processed_views(scene, [3], rgb=False)
    assert vs.semantic[0].numpy().tolist() == sem.tolist() and vs.instance[0].numpy().tolist() == inst.tolist()
    assert vs.depth[0].numpy() == pytest.approx(layout.read_depth(scene / "depth" / "3.png"))


# =================================================================== stand-alone reference evaluator
def _reference_evaluate(root: Path) -> dict:
    """The authors' evaluator re-stated from the reference spec (§7), through torchmetrics' own classes."""
    import types

    import torch
    import torchmetrics.detection.mean_ap as mean_ap
    from PIL import Image

    # torchvision is only needed for bbox conversion; stub it in this process (segm never calls it)
    mean_ap._TORCHVISION_AVAILABLE = True
    tv, ops = types.ModuleType("torchvision"), types.ModuleType("torchvision.ops")
    ops.box_convert = lambda *a, **k: None
    tv.ops = ops
    sys.modules["torchvision"], sys.modules["torchvision.ops"] = tv, ops
    from torchmetrics.detection import PanopticQuality
    from torchmetrics.image import PeakSignalNoiseRatio, StructuralSimilarityIndexMeasure

    things, stuffs = list(range(3, 21)), [1, 2]

    def load(p, normalize=True):
        a = np.array(Image.open(p)).astype(np.float32)
        if normalize:
            a /= 255.0
        t = torch.from_numpy(a)
        return t if t.ndim == 2 else t.permute(2, 0, 1).unsqueeze(0)

    def ids(p):
        a = torch.from_numpy(np.array(Image.open(p))).to(torch.int64)
        return a[..., 0] + 256 * a[..., 1] + 65536 * a[..., 2]

    ssim = StructuralSimilarityIndexMeasure()
    state = {
        m: {
            "inter": torch.zeros(21),
            "union": torch.zeros(21),
            "pq": PanopticQuality(
                things=set(things), stuffs=set(stuffs), return_per_class=True, allow_unknown_preds_category=True
            ),
            "map_p": [],
            "map_g": [],
        }
        for m in ("context", "target")
    }
    psnrs, ssims, absrels, rmses = [], [], [], []
    for sd in sorted(d for d in root.iterdir() if d.is_dir()):
        for item in sorted((sd / "rgb").glob("*.png")):
            a, b = load(item), load(sd / "rgb_gt" / item.name)
            # torchmetrics 1.7 with data_range=None: peak = max(gt) - min(min(gt), 0)
            psnrs.append(PeakSignalNoiseRatio(data_range=float(b.max()))(a, b).item())
            ssims.append(ssim(a, b).item())
        for mode in ("context", "target"):
            ps, pi, gs, gi = [], [], [], []
            for item in sorted((sd / f"{mode}_seg_pred").glob("*.png")):
                p = ids(item)
                g = ids(sd / f"{mode}_seg_gt" / item.name.replace("pred", "gt"))
                ps.append(p // 1000), pi.append(p % 1000), gs.append(g // 1000), gi.append(g % 1000)
            ps, pi, gs, gi = (torch.cat(x, 0).unsqueeze(0) for x in (ps, pi, gs, gi))
            st = state[mode]
            oh_p = torch.nn.functional.one_hot(ps, 21)
            oh_g = torch.nn.functional.one_hot(gs, 21)
            oh_p[..., 0] = 0
            oh_g[..., 0] = 0
            inter = torch.logical_and(oh_p, oh_g).sum(dim=(1, 2))
            st["inter"] += inter.sum(0)
            st["union"] += (oh_g.sum(dim=(1, 2)) + oh_p.sum(dim=(1, 2)) - inter).sum(0)
            st["pq"].update(torch.stack([ps, pi], -1), torch.stack([gs, gi], -1))
            g_masks, g_labels = [], []
            for k in torch.unique(gi):
                if k == 0:
                    continue
                m = gi == k
                lab = gs[m][0] - 1
                if lab + 1 in stuffs:
                    continue
                g_masks.append(m), g_labels.append(lab)
            table = json.loads((sd / f"{mode}_seg_pred" / "pred.json").read_text())
            p_masks, p_labels, p_scores = [], [], []
            for k in torch.unique(pi):
                if k == 0:
                    continue
                m = pi == k
                entries = [e for e in table if e["id"] == k.item()]
                p_masks.append(m), p_labels.append(entries[0]["label_id"] - 1)
                p_scores.append(np.mean([e["score"] for e in entries]))
            st["map_g"].append(
                {
                    "masks": torch.cat(g_masks, 0) if g_masks else torch.zeros((0, *gi.shape[1:]), dtype=torch.bool),
                    "labels": torch.tensor(g_labels) if g_labels else torch.zeros(0, dtype=torch.long),
                }
            )
            st["map_p"].append(
                {"masks": torch.cat(p_masks, 0), "labels": torch.tensor(p_labels), "scores": torch.tensor(p_scores)}
            )
        for item in sorted((sd / "depth").glob("*.png")):
            d = load(item, False) / 1000.0
            g = load(sd / "depth_gt" / item.name, False) / 1000.0
            v = g > 0
            s, t = torch.linalg.lstsq(torch.stack([d[v], torch.ones_like(d[v])], 1), g[v]).solution
            e = d * s + t
            absrels.append(torch.mean(torch.abs(e[v] - g[v]) / g[v]).item())
            rmses.append(torch.sqrt(torch.mean((e[v] - g[v]) ** 2)).item())
    res = {
        "psnr": float(np.mean(psnrs)),
        "ssim": float(np.mean(ssims)),
        "absrel": float(np.mean(absrels)),
        "rmse": float(np.mean(rmses)),
    }
    for mode, st in state.items():
        inter, union = st["inter"][1:], st["union"][1:]
        ious = torch.where(union > 0, inter / union, 0.0).tolist()
        res[f"{mode}_ious_per_class"], res[f"{mode}_miou"] = ious, float(np.mean(ious))
        pqs = st["pq"].compute().tolist()
        res[f"{mode}_pqs_per_class"], res[f"{mode}_pq"] = pqs, float(np.mean(pqs))
        m = mean_ap.MeanAveragePrecision(iou_type="segm", class_metrics=True)
        m.update(st["map_p"], st["map_g"])
        res[f"{mode}_map"] = {k: v.tolist() for k, v in m.compute().items()}
    return res


if __name__ == "__main__":
    print(json.dumps(_reference_evaluate(Path(sys.argv[1]))))
