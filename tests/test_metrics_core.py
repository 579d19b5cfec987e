"""Each metric against an independent computation (hand-made and random cases)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from siu3r_core.metrics import depth as depth_lib
from siu3r_core.metrics import image as image_lib
from siu3r_core.metrics import miou as miou_lib
from siu3r_core.metrics.coco_map import CocoMapAccumulator
from siu3r_core.metrics.panoptic import PQAccumulator, pq_from_stats

torch.set_num_threads(1)


# ----------------------------------------------------------------------------------------- depth
def test_depth_affine_prediction_is_perfect_and_invalid_pixels_ignored():
    gt = torch.tensor([[1.0, 2.0, 0.0], [3.0, 4.0, 0.0]])
    pred = (gt - 1.0) / 2.0  # an affine map of gt; masked pixels get garbage below
    pred[:, 2] = 100.0
    absrel, rmse = depth_lib.depth_errors(pred, gt)
    assert absrel == pytest.approx(0.0, abs=1e-5)
    assert rmse == pytest.approx(0.0, abs=1e-5)


def test_depth_matches_numpy_least_squares():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 5.0, (24, 20)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.2] = 0
    pred = rng.uniform(0.1, 2.0, gt.shape).astype(np.float32)
    absrel, rmse = depth_lib.depth_errors(torch.from_numpy(pred), torch.from_numpy(gt))
    v = gt > 0
    a = np.stack([pred[v], np.ones(v.sum())], 1).astype(np.float64)
    (s, t), *_ = np.linalg.lstsq(a, gt[v].astype(np.float64), rcond=None)
    d = s * pred[v] + t - gt[v]
    assert absrel == pytest.approx(np.mean(np.abs(d) / gt[v]), rel=1e-4)
    assert rmse == pytest.approx(np.sqrt(np.mean(d**2)), rel=1e-4)


def test_depth_without_valid_gt_is_nan():
    a, r = depth_lib.depth_errors(torch.ones(4, 4), torch.zeros(4, 4))
    assert math.isnan(a) and math.isnan(r)


def test_depth_png_encoding_truncates_and_saturates():
    d = torch.tensor([0.0015, 1.0, 7.0, -1.0])
    assert depth_lib.encode_depth_png(d).tolist() == pytest.approx([0.001, 1.0, 7.0, 0.0])
    # x10 renderer units: everything above 6.5535 model units saturates at 65.535
    out = depth_lib.encode_depth_png(torch.tensor([0.5, 6.5, 6.6, 20.0]), scale=10.0)
    assert out.tolist() == pytest.approx([5.0, 65.0, 65.535, 65.535])


# ----------------------------------------------------------------------------------------- image
def test_rgb_uint8_truncation():
    x = torch.tensor([0.5, 1.0, 0.999, 0.0, 1.7, -0.2]).reshape(2, 1, 3)
    out = (image_lib.encode_rgb_uint8(x) * 255).round().to(torch.int64).reshape(-1).tolist()
    assert out == [127, 255, 254, 0, 255, 0]  # 127.5 -> 127 (not 128): truncation


def test_psnr_against_direct_formula():
    g = torch.Generator().manual_seed(1)
    gt = torch.rand(16, 16, 3, generator=g) * 0.8
    pred = (gt + 0.05 * torch.randn(16, 16, 3, generator=g)).clamp(0, 1)
    mse = float(((pred.double() - gt.double()) ** 2).mean())
    peak = float(gt.max())
    assert image_lib.psnr(pred, gt, range_is_gt_max=True) == pytest.approx(10 * math.log10(peak**2 / mse), rel=1e-5)
    assert image_lib.psnr(pred, gt, range_is_gt_max=False) == pytest.approx(10 * math.log10(1.0 / mse), rel=1e-5)


def _ssim_direct(x: torch.Tensor, y: torch.Tensor, data_range: float, crop: int = 0) -> float:
    """SSIM written out: Gaussian window 11 / sigma 1.5, reflect padding, mean over pixels and channels."""
    coords = torch.arange(11, dtype=torch.float64) - 5
    g1 = torch.exp(-(coords**2) / (2 * 1.5**2))
    g1 = g1 / g1.sum()
    win = (g1[:, None] * g1[None, :])[None, None].repeat(3, 1, 1, 1)
    a = x.double().permute(2, 0, 1)[None]
    b = y.double().permute(2, 0, 1)[None]

    def blur(t):
        return torch.nn.functional.conv2d(torch.nn.functional.pad(t, (5, 5, 5, 5), mode="reflect"), win, groups=3)

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mu_a, mu_b = blur(a), blur(b)
    va = blur(a * a) - mu_a**2
    vb = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))
    if crop:
        s = s[..., crop:-crop, crop:-crop]
    return float(s.mean())


def test_ssim_against_direct_formula_and_scikit_image():
    from skimage.metrics import structural_similarity

    g = torch.Generator().manual_seed(2)
    gt = torch.rand(48, 40, 3, generator=g)
    gt = torch.nn.functional.avg_pool2d(gt.permute(2, 0, 1)[None], 5, 1, 2)[0].permute(1, 2, 0) * 0.7
    pred = (gt + 0.05 * torch.randn(48, 40, 3, generator=g)).clamp(0, 1)
    assert image_lib.ssim(pred, gt, range_from_data=False) == pytest.approx(_ssim_direct(pred, gt, 1.0), abs=1e-5)
    rng = max(float(pred.max() - pred.min()), float(gt.max() - gt.min()))
    assert image_lib.ssim(pred, gt, range_from_data=True) == pytest.approx(_ssim_direct(pred, gt, rng), abs=1e-5)
    # scikit-image averages only the interior (it crops 5 px instead of padding): compare the interiors
    ref = structural_similarity(
        gt.numpy(),
        pred.numpy(),
        channel_axis=2,
        data_range=1.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
    )
    assert _ssim_direct(pred, gt, 1.0, crop=5) == pytest.approx(ref, abs=1e-4)


def test_lpips_unavailable_is_reported_not_zero():
    fn, status = image_lib.load_lpips_scorer()
    if fn is None:
        assert status.startswith("unavailable")
    else:  # the training issue's network exists here: it must score identical images ~0
        x = torch.rand(32, 32, 3)
        assert image_lib.lpips_score(fn, x, x) == pytest.approx(0.0, abs=1e-4)


# ------------------------------------------------------------------------------------------ mIoU
def test_miou_by_hand():
    gt = torch.tensor([[1, 1, 2], [2, 0, 0]])
    pred = torch.tensor([[1, 2, 2], [2, 1, 3]])
    # classes 1..3; with void GT counted (authors): pixel (1,1) pred 1 on void, (1,2) pred 3 on void
    inter, union = miou_lib.intersection_union(pred, gt, 3, void_gt_counts_as_fp=True)
    assert inter.tolist() == [1, 2, 0]
    assert union.tolist() == [3, 3, 1]  # class1: gt 2 + pred 2 - 1; class2: 2+3-2; class3: 0+1-0
    inter, union = miou_lib.intersection_union(pred, gt, 3, void_gt_counts_as_fp=False)
    assert inter.tolist() == [1, 2, 0]
    assert union.tolist() == [2, 3, 0]
    acc = miou_lib.MeanIoUAccumulator(3, True, True, absent_as_zero=True)
    acc.update(pred, gt)
    r = acc.compute()
    assert r["per_class"] == pytest.approx([1 / 3, 2 / 3, 0.0])
    assert r["miou"] == pytest.approx((1 / 3 + 2 / 3) / 3)
    acc = miou_lib.MeanIoUAccumulator(3, False, False, absent_as_zero=False)
    acc.update(pred, gt)
    assert acc.compute()["miou"] == pytest.approx((1 / 2 + 2 / 3) / 2)  # class 3 has empty union: left out


def test_miou_accumulates_over_dataset_not_per_image():
    acc = miou_lib.MeanIoUAccumulator(1, False, False, absent_as_zero=False)
    acc.update(torch.tensor([1, 1, 1, 1]), torch.tensor([1, 1, 1, 1]))  # IoU 1 on 4 px
    acc.update(torch.tensor([1, 0]), torch.tensor([0, 1]))  # GT-void pixel ignored; 0/1 on the other
    assert acc.compute()["miou"] == pytest.approx(4 / 5)


def test_mask_iou():
    a = torch.tensor([[1, 1, 0]], dtype=torch.bool)
    b = torch.tensor([[0, 1, 1]], dtype=torch.bool)
    assert miou_lib.mask_iou(a, b) == pytest.approx(1 / 3)
    assert miou_lib.mask_iou(a & False, b & False) is None


# -------------------------------------------------------------------------------------------- PQ
def _pq_reference(pred_sem, pred_inst, gt_sem, gt_inst, things, stuffs):
    """panopticapi-style PQ counting, written for this test: per-class (iou_sum, tp, fp, fn).

    Void handling as torchmetrics defines it (symmetric): pixels of a pair that fall on void in the
    other map leave the union, and unmatched segments that are mostly void are neither FP nor FN.
    """
    cats = sorted(things) + sorted(stuffs)
    res = {c: [0.0, 0, 0, 0] for c in cats}

    def segments(sem, inst):
        segs = {}
        for s, i in zip(sem.reshape(-1).tolist(), inst.reshape(-1).tolist()):
            if s not in cats:
                key = None  # void
            else:
                key = (s, 0 if s in stuffs else i)
            segs.setdefault(key, 0)
            segs[key] += 1
        return segs

    ps, gs = segments(pred_sem, pred_inst), segments(gt_sem, gt_inst)
    inter = {}
    for s1, i1, s2, i2 in zip(
        pred_sem.reshape(-1).tolist(),
        pred_inst.reshape(-1).tolist(),
        gt_sem.reshape(-1).tolist(),
        gt_inst.reshape(-1).tolist(),
    ):
        pk = None if s1 not in cats else (s1, 0 if s1 in stuffs else i1)
        gk = None if s2 not in cats else (s2, 0 if s2 in stuffs else i2)
        inter[(pk, gk)] = inter.get((pk, gk), 0) + 1
    matched_p, matched_g = set(), set()
    for (pk, gk), n in inter.items():
        if pk is None or gk is None or pk[0] != gk[0]:
            continue
        union = ps[pk] + gs[gk] - n - inter.get((pk, None), 0) - inter.get((None, gk), 0)
        iou = n / union
        if iou > 0.5:
            res[pk[0]][0] += iou
            res[pk[0]][1] += 1
            matched_p.add(pk)
            matched_g.add(gk)
    for gk, area in gs.items():
        if gk is not None and gk not in matched_g:
            if inter.get((None, gk), 0) / area <= 0.5:
                res[gk[0]][3] += 1
    for pk, area in ps.items():
        if pk is not None and pk not in matched_p:
            if inter.get((pk, None), 0) / area <= 0.5:
                res[pk[0]][2] += 1
    return res


def _random_panoptic(seed: int, h: int = 24, w: int = 24):
    g = torch.Generator().manual_seed(seed)
    sem = torch.zeros(2, h, w, dtype=torch.int64)
    inst = torch.zeros(2, h, w, dtype=torch.int64)
    sem[:, : h // 3] = 1  # wall
    sem[:, -3:] = 2  # floor
    for k in range(1, 5):
        y, x = torch.randint(0, h - 6, (2,), generator=g).tolist()
        c = int(torch.randint(3, 7, (1,), generator=g))
        sem[:, y : y + 6, x : x + 7] = c
        inst[:, y : y + 6, x : x + 7] = k
    return sem, inst


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pq_against_panopticapi_style_counting(seed):
    gsem, ginst = _random_panoptic(seed)
    g = torch.Generator().manual_seed(100 + seed)
    psem, pinst = gsem.clone(), ginst.clone()
    psem = torch.roll(psem, shifts=int(torch.randint(-3, 4, (1,), generator=g)), dims=2)
    pinst = torch.roll(pinst, shifts=1, dims=1)
    noise = torch.rand(psem.shape, generator=g) < 0.05
    psem[noise] = 0  # void predictions
    psem[:, 0, :4] = 9  # a class GT never has
    gsem[:, -1, :5] = 0  # GT void
    things, stuffs = list(range(3, 21)), [1, 2]
    acc = PQAccumulator(absent_as_zero=True)
    stats = acc.update(psem, pinst, gsem, ginst)
    ref = _pq_reference(psem, pinst, gsem, ginst, things, stuffs)
    order = acc.class_ids
    assert stats.tp.tolist() == [ref[c][1] for c in order]
    assert stats.fp.tolist() == [ref[c][2] for c in order]
    assert stats.fn.tolist() == [ref[c][3] for c in order]
    assert stats.iou_sum.tolist() == pytest.approx([ref[c][0] for c in order])
    pq, present = pq_from_stats(stats)
    r = acc.compute()
    assert r["pq"] == pytest.approx(float(pq.sum()) / 20)  # authors: mean over all 20 classes
    assert sum(present.tolist()) < 20


@pytest.mark.parametrize("seed", range(6))
def test_pq_fast_path_equals_torchmetrics(seed):
    g = torch.Generator().manual_seed(seed)
    gsem, ginst = _random_panoptic(seed, 20, 28)
    psem = torch.where(torch.rand(gsem.shape, generator=g) < 0.15, torch.randint(0, 22, gsem.shape, generator=g), gsem)
    pinst = torch.where(torch.rand(gsem.shape, generator=g) < 0.1, torch.randint(0, 6, gsem.shape, generator=g), ginst)
    pinst = torch.roll(pinst, shifts=seed % 3, dims=2)
    acc = PQAccumulator(absent_as_zero=False)
    fast = acc.sample_stats(psem, pinst, gsem, ginst)
    ref = acc.sample_stats_torchmetrics(psem, pinst, gsem, ginst)
    assert fast.tp.tolist() == ref.tp.tolist()
    assert fast.fp.tolist() == ref.fp.tolist()
    assert fast.fn.tolist() == ref.fn.tolist()
    assert fast.iou_sum.tolist() == pytest.approx(ref.iou_sum.tolist(), rel=1e-12, abs=1e-12)


# ------------------------------------------------------------------------------------------- mAP
def _box(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), dtype=bool)
    m[y0:y1, x0:x1] = True
    return m


def test_map_known_answer_and_threshold_convention():
    gt = _box(20, 20, 0, 10, 0, 10)  # 100 px
    pred82 = _box(20, 20, 0, 10, 0, 10)
    pred82[8:, 2:] = False  # 100 - 16 = 84 px? keep exact count below
    pred82 = np.zeros((20, 20), dtype=bool)
    pred82.reshape(-1)[np.flatnonzero(gt.reshape(-1))[:82]] = True  # IoU = 82/100
    acc = CocoMapAccumulator(float32_thresholds=False, skip_images_without_gt=False)
    acc.add(gt[None], [3], pred82[None], [3], [0.9])
    r = acc.compute()
    assert r["map"] == pytest.approx(0.7)  # thresholds .50 ... .80 pass: 7 of 10
    assert r["map_50"] == pytest.approx(1.0) and r["map_75"] == pytest.approx(1.0)
    assert r["classes"] == [3] and r["map_per_class"] == pytest.approx([0.7])
    # IoU exactly 0.8: pycocotools' float64 0.8 counts it, torchmetrics' float32 0.800000011920929 does not
    pred80 = np.zeros((20, 20), dtype=bool)
    pred80.reshape(-1)[np.flatnonzero(gt.reshape(-1))[:80]] = True
    a64 = CocoMapAccumulator(float32_thresholds=False)
    a32 = CocoMapAccumulator(float32_thresholds=True)
    for a in (a64, a32):
        a.add(gt[None], [3], pred80[None], [3], [0.9])
    assert a64.compute()["map"] == pytest.approx(0.7)
    assert a32.compute()["map"] == pytest.approx(0.6)


def test_map_ranking_by_score():
    gt = np.stack([_box(20, 20, 0, 10, 0, 10), _box(20, 20, 10, 20, 10, 20)])
    good = gt.copy()
    fp = _box(20, 20, 0, 5, 12, 20)[None]
    # a false positive ranked above both true positives vs below them
    hi = CocoMapAccumulator(False, False)
    hi.add(gt, [4, 4], np.concatenate([good, fp]), [4, 4, 4], [0.5, 0.5, 0.9])
    lo = CocoMapAccumulator(False, False)
    lo.add(gt, [4, 4], np.concatenate([good, fp]), [4, 4, 4], [0.5, 0.5, 0.1])
    assert lo.compute()["map"] == pytest.approx(1.0)
    r = hi.compute()["map"]
    # COCO 101-point interpolated AP: precision 2/3 for every recall level -> 2/3
    assert r == pytest.approx(2 / 3, abs=1e-3)


def test_map_images_without_gt():
    empty = np.zeros((0, 10, 10), dtype=bool)
    gt = _box(10, 10, 0, 5, 0, 5)[None]
    fp = _box(10, 10, 5, 10, 5, 10)[None]
    for skip, want in ((True, 1.0), (False, None)):
        a = CocoMapAccumulator(False, skip_images_without_gt=skip)
        a.add(gt, [3], gt, [3], [0.5])  # perfect on image 0
        a.add(empty, [], fp, [3], [0.9])  # a confident false positive on an image without GT
        m = a.compute()["map"]
        if want is not None:
            assert m == pytest.approx(want)
        else:
            assert m < 0.9


def test_depth_fit_of_a_constant_prediction_is_the_minimum_norm_solution_every_time():
    """A prediction with no depth variation (an empty novel-view render, a collapsed model) makes the fit
    rank-deficient. The CPU default LAPACK driver (gelsy) answered such systems differently on each call, so
    `siu3r eval` gave AbsRel 0.80, 0.84 or 0.97 for the same checkpoint and data."""
    from siu3r_core.metrics.depth import depth_errors, fit_scale_and_shift

    gen = torch.Generator().manual_seed(0)
    for n in (100, 4000, 4096, 65536):
        for dtype in (torch.float32, torch.float64):
            gt = (torch.rand(n, generator=gen) + 0.5).to(dtype).reshape(1, n)
            for value in (0.0, 1.7):
                pred = torch.full_like(gt, value)
                scale, shift = fit_scale_and_shift(pred, gt)
                aligned = float(scale) * value + float(shift)  # any least-squares fit maps it to mean(gt)
                assert abs(aligned - float(gt.double().mean())) < 1e-4
                absrel, _ = depth_errors(pred, gt)
                want = float((torch.abs(gt.double().mean() - gt.double()) / gt.double()).mean())
                assert abs(absrel - want) < 1e-4
