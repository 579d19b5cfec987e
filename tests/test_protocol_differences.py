"""``official`` vs ``corrected`` on crafted samples, global instance ids, records and reports."""

from __future__ import annotations

import json
import math

import pytest
import torch

from siu3r_core.errors import BadInputError
from siu3r_core.metrics import (
    CORRECTED,
    OFFICIAL,
    MultiScorer,
    ReferralMasks,
    Sample,
    SampleRecord,
    ScoredSegment,
    Scorer,
    ViewSet,
    report,
)

torch.set_num_threads(1)
H = W = 16


def seg_maps(v: int, objects: list[tuple[int, int, slice, slice]]):
    """[v, H, W] semantic / instance maps; objects = (semantic, instance, rows, cols) painted in every view."""
    sem = torch.zeros(v, H, W, dtype=torch.int64)
    inst = torch.zeros(v, H, W, dtype=torch.int64)
    for s, i, ys, xs in objects:
        sem[:, ys, xs] = s
        inst[:, ys, xs] = i
    return sem, inst


def make_pair(view_ids=(1, 2, 3), context_ids=(1, 2), objects=None, rgb=None, depth=None):
    objects = objects or [(1, 1, slice(0, 4), slice(None)), (5, 7, slice(6, 12), slice(2, 8))]
    v = len(view_ids)
    sem, inst = seg_maps(v, objects)
    ctx_pos = [view_ids.index(c) for c in context_ids]
    g = torch.Generator().manual_seed(0)
    rgb = rgb if rgb is not None else torch.rand(v, H, W, 3, generator=g)
    depth = depth if depth is not None else torch.rand(v, H, W, generator=g) * 3 + 1
    target = ViewSet(list(view_ids), rgb=rgb, depth=depth, semantic=sem, instance=inst)
    gt = Sample("scene0001_00", list(context_ids), target.select(ctx_pos), target)
    pred_t = ViewSet(
        list(view_ids),
        rgb=rgb.clone(),
        depth=depth.clone(),
        semantic=sem.clone(),
        instance=inst.clone(),
        segments=[ScoredSegment(i, s, 0.9) for s, i, _, _ in objects],
    )
    pred = Sample("scene0001_00", list(context_ids), pred_t.select(ctx_pos), pred_t)
    return pred, gt


def scores(pred, gt, protocol, **kw):
    s = Scorer(protocol, **kw)
    s.update(pred, gt)
    return s.compute()


def test_perfect_prediction():
    pred, gt = make_pair()
    for proto in ("official", "corrected"):
        r = scores(pred, gt, proto)
        # official: millimetre truncation of the x10 prediction and of the GT leaves a tiny error
        assert r["absrel"] == pytest.approx(0, abs=1e-5 if proto == "corrected" else 1e-3)
        assert r["ssim"] == pytest.approx(1.0, abs=1e-5)
        assert math.isinf(r["psnr"])
        if proto == "corrected":
            assert r["context_miou"] == pytest.approx(1.0) and r["context_pq"] == pytest.approx(1.0)
            assert r["target_map"]["map"] == pytest.approx(1.0)


def test_absent_classes_average_as_zero_in_official():
    pred, gt = make_pair()  # classes 1 (wall) and 5 (chair) only, predicted perfectly
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    assert off["context_miou"] == pytest.approx(2 / 20)
    assert off["context_pq"] == pytest.approx(2 / 20)
    assert len(off["context_ious_per_class"]) == 20 and len(off["context_pqs_per_class"][0]) == 20
    assert cor["context_miou"] == pytest.approx(1.0)
    assert cor["context_pq"] == pytest.approx(1.0)


def test_void_gt_pixels_penalise_only_official_miou():
    pred, gt = make_pair()
    for vs in (pred.context, pred.target):
        vs.semantic[:, 14:, :] = 5  # predicted chair on GT-unlabeled pixels (instance 0: no segment)
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    chair = off["context_ious_per_class"][4]
    assert chair == pytest.approx(36 / (36 + 32))  # 6x6 chair, 2 rows x 16 px of FP per view
    assert cor["context_ious_per_class"][4] == pytest.approx(1.0)


def test_depth_above_6_55_saturates_only_in_official():
    gt_depth = torch.linspace(1.0, 9.0, 3 * H * W).reshape(3, H, W)
    pred_depth = gt_depth * 1.5  # affine in gt (perfect after the fit) but up to 13.5 model units
    pred, gt = make_pair(depth=gt_depth)
    pred.target.depth = pred_depth
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    assert cor["absrel"] == pytest.approx(0.0, abs=1e-5)
    assert off["absrel"] > 0.01  # everything above 6.5535 model units is clipped before the fit
    # without saturation the official path only adds millimetre truncation
    pred.target.depth = gt_depth * 0.05
    assert scores(pred, gt, "official")["absrel"] < 1e-3


def test_context_views_in_target_set():
    g = torch.Generator().manual_seed(3)
    rgb = torch.rand(3, H, W, 3, generator=g) * 0.9 + 0.05
    pred, gt = make_pair(view_ids=(1, 2, 3), context_ids=(1, 3), rgb=rgb)
    pred.target.rgb = rgb.clone()
    pred.target.rgb[1] = (rgb[1] + 0.1).clamp(0, 1)  # only the novel view (id 2) is imperfect
    pred.target.semantic[1] = 0  # and its segmentation is missing
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    assert off["counts"]["target_images"] == 3 and cor["counts"]["target_images"] == 1
    assert math.isinf(off["psnr"])  # two perfect context views in the mean
    mse = float(((pred.target.rgb[1] - rgb[1]) ** 2).mean())
    assert cor["psnr"] == pytest.approx(10 * math.log10(1 / mse), rel=1e-3)
    assert cor["target_miou"] == pytest.approx(0.0)
    assert off["target_miou"] > 0  # context views dilute the miss
    assert cor["context_miou"] == pytest.approx(1.0)


def test_psnr_peak_is_max_gt_in_official():
    rgb = torch.full((3, H, W, 3), 0.4)
    pred, gt = make_pair(rgb=rgb)
    pred.target.rgb = torch.full((3, H, W, 3), 0.5)
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    # official: uint8 truncation (0.4 -> 102/255, 0.5 -> 127/255), peak = max(gt)
    a, b = 102 / 255, 127 / 255
    assert off["psnr"] == pytest.approx(10 * math.log10(a**2 / (a - b) ** 2), rel=1e-4)
    assert cor["psnr"] == pytest.approx(10 * math.log10(1 / 0.01), rel=1e-4)


def test_text_miou_only_in_corrected():
    pred, gt = make_pair()
    m = torch.zeros(2, H, W, dtype=torch.bool)
    m[:, 6:12, 2:8] = True
    half = m.clone()
    half[:, 6:9] = False
    tm = torch.zeros(3, H, W, dtype=torch.bool)
    tm[:, 6:12, 2:8] = True
    tpred = tm.clone()
    tpred[2] = False  # wrong on the novel view (id 3) only
    pred.text = [ReferralMasks("the chair", half, m, tpred, tm, [1, 2, 3])]
    off, cor = scores(pred, gt, "official"), scores(pred, gt, "corrected")
    assert "context_text_miou" not in off
    assert cor["context_text_miou"] == pytest.approx(0.5)
    assert cor["target_text_miou"] == pytest.approx(0.0)  # novel view only


def test_global_ids_penalise_pq_and_map_not_miou():
    pred, gt = make_pair(view_ids=(1, 2), context_ids=(1, 2))
    split = Sample(
        pred.scene,
        pred.context_ids,
        ViewSet([1, 2], semantic=pred.context.semantic.clone(), instance=pred.context.instance.clone()),
        pred.target,
    )
    split.context.instance[1][split.context.instance[1] == 7] = 8  # the chair gets id 8 in view 2
    split.context.segments = [ScoredSegment(1, 1, 0.9), ScoredSegment(7, 5, 0.9), ScoredSegment(8, 5, 0.8)]
    same, other = scores(pred, gt, "corrected"), scores(split, gt, "corrected")
    assert other["context_miou"] == pytest.approx(same["context_miou"]) == pytest.approx(1.0)
    assert same["context_pq"] == pytest.approx(1.0)
    assert other["context_pq"] < 0.75  # chair: IoU 0.5 per half -> no match: 2 FP + 1 FN
    assert same["context_map"]["map"] == pytest.approx(1.0)
    assert other["context_map"]["map"] < 0.5


def test_map_false_positives_on_sample_without_gt_things():
    pred, gt = make_pair(objects=[(1, 1, slice(0, 4), slice(None))])  # only wall: no thing in GT
    pred.context.semantic[:, 8:12, 8:12] = 6
    pred.context.instance[:, 8:12, 8:12] = 9
    pred.context.segments = [ScoredSegment(1, 1, 0.9), ScoredSegment(9, 6, 0.95)]
    pred2, gt2 = make_pair()
    s_off, s_cor = Scorer("official"), Scorer("corrected")
    for s in (s_off, s_cor):
        s.update(pred2, gt2)
        s.update(pred, gt)
    assert s_off.compute()["context_map"]["map"] == pytest.approx(1.0)  # the FP image is dropped
    assert s_cor.compute()["context_map"]["map"] < 1.0


def test_errors_name_the_sample():
    pred, gt = make_pair()
    bad = ViewSet([1, 2, 3], rgb=torch.rand(3, H, W + 2, 3))
    with pytest.raises(BadInputError, match="scene0001_00_context1_2"):
        Scorer().update(Sample(pred.scene, pred.context_ids, pred.context, bad), gt)
    with pytest.raises(BadInputError, match="no prediction for view"):
        Scorer().update(Sample(pred.scene, pred.context_ids, pred.context, pred.target.select([0, 1])), gt)


def test_lpips_is_reported_when_given_and_never_zero_when_not():
    pred, gt = make_pair()
    pred.target.rgb = (pred.target.rgb + 0.1).clamp(0, 1)
    fake = lambda a, b: (a - b).abs().mean(dim=(1, 2, 3))  # noqa: E731  stands in for the network
    with_net = scores(pred, gt, "corrected", lpips=fake)
    without = scores(pred, gt, "corrected")
    assert with_net["lpips"] > 0 and with_net["lpips_status"] == "ok"
    assert without["lpips"] is None and without["lpips_status"].startswith("unavailable")


def test_records_round_trip_through_json_and_shards_merge():
    pairs = [make_pair(), make_pair(view_ids=(4, 5, 6), context_ids=(4, 6))]
    pairs[1][0].target.rgb = pairs[1][0].target.rgb * 0.9
    noise = torch.Generator().manual_seed(1)
    for p, _ in pairs:  # a depth error no scale fit removes, so the comparison is not between rounding noise
        p.target.depth = p.target.depth * (1 + 0.2 * torch.rand(p.target.depth.shape, generator=noise))
        p.context.depth = p.context.depth * (1 + 0.2 * torch.rand(p.context.depth.shape, generator=noise))
    whole = MultiScorer(("official", "corrected"))
    for p, g in pairs:
        whole.update(p, g)
    # two "ranks", each caching JSON records, merged on rank 0
    cached = []
    for p, g in pairs:
        shard = MultiScorer(("official", "corrected"))
        cached.append(json.loads(json.dumps({k: r.to_json() for k, r in shard.update(p, g).items()})))
    merged = MultiScorer(("official", "corrected"))
    for c in cached:
        merged.add(c)
    a, b = whole.compute(), merged.compute()
    # merged shards must give the same table; depth fits run through BLAS, whose last bits may differ between calls
    # (float64 for corrected, float32 like the authors for official), so floats compare to that precision
    for proto, rel in (("corrected", 1e-9), ("official", 1e-4)):
        fa, fb = _flat(a[proto]), _flat(b[proto])
        assert fa.keys() == fb.keys()
        for k in fa:
            if isinstance(fa[k], float):
                assert fa[k] == pytest.approx(fb[k], rel=rel, abs=1e-9), (proto, k)
            else:
                assert fa[k] == fb[k], (proto, k)
    assert a["corrected"]["absrel"] > 0.01  # the perturbed depth is really scored
    assert isinstance(SampleRecord.from_json(cached[0]["official"]), SampleRecord)


def _flat(x, prefix=""):
    if isinstance(x, dict):
        return {k2: v for k, v in x.items() for k2, v in _flat(v, f"{prefix}/{k}").items()}
    if isinstance(x, list):
        return {k2: v for i, v in enumerate(x) for k2, v in _flat(v, f"{prefix}[{i}]").items()}
    return {prefix: x}


def test_reports(tmp_path):
    pred, gt = make_pair()
    m = MultiScorer(("corrected", "official"))
    m.update(pred, gt)
    res = m.compute()
    doc = report.results_document(res, meta={"checkpoint": "x"})
    assert set(doc["official"]) >= {
        "psnr",
        "ssim",
        "lpips",
        "absrel",
        "rmse",
        "context_miou",
        "target_miou",
        "context_pq",
        "target_pq",
        "context_map",
        "target_map",
    }
    assert doc["protocols"]["official"] == OFFICIAL.to_json() and doc["protocols"]["corrected"] == CORRECTED.to_json()
    (tmp_path / "results.json").write_text(report.results_json(doc))
    back = json.loads((tmp_path / "results.json").read_text())
    assert back["official"]["context_map"]["map"] == pytest.approx(res["official"]["context_map"]["map"])
    (tmp_path / "scenes.csv").write_text(report.rows_to_csv(m.rows("corrected")))
    lines = (tmp_path / "scenes.csv").read_text().splitlines()
    assert lines[0].startswith("sample,scene,") and lines[1].startswith("scene0001_00_context1_2,")
    md = report.render_table1(res["corrected"], protocol="corrected")
    assert "| SIU3R (paper) | 0.07421 | 0.2081 | 25.96 |" in md
    assert md.count("\n|") == 3 + len(report.PAPER_TABLE1)  # header, separator, our row, paper rows
    ours = [ln for ln in md.splitlines() if ln.startswith("| siu3r (this run)")][0]
    assert "n/a" in ours  # LPIPS unavailable is not printed as a number
    assert list(report.authors_results(res["official"])) == report.AUTHORS_KEYS
    ctx = report.select_views(res["corrected"], "context")
    assert "context_pq" in ctx and "target_pq" not in ctx and "psnr" not in ctx and "counts" in ctx
    nov = report.select_views(res["corrected"], "novel")
    assert "target_pq" in nov and "psnr" in nov and "context_miou" not in nov
