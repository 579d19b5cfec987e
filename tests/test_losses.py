"""Loss terms against hand-computed values on tiny cases: photometric, mask, depth continuity, text, total."""

from __future__ import annotations

import math

import pytest
import torch

from siu3r_core.errors import BadInputError
from siu3r_core.losses import (
    LossWeights,
    MaskLossConfig,
    depth_continuity_loss,
    mask_loss,
    matched_query_targets,
    paper_continuity,
    photometric_loss,
    release_continuity,
    text_referral_loss,
    total_loss,
)
from siu3r_core.losses.points import sample_uncertain_points

torch.set_num_threads(1)
# float(loss) on a graph-attached scalar is fine here; silence torch's generic advice about it
pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad=True:UserWarning")
LN2 = math.log(2.0)


def _ce(logits: list[float], target: int) -> float:
    """-log softmax(logits)[target], by hand."""
    return -logits[target] + math.log(sum(math.exp(x) for x in logits))


# ---------------------------------------------------------------- photometric


def test_photometric_mse_and_l1_by_hand():
    a = torch.tensor([0.0, 0.5, 1.0, 0.25]).view(1, 1, 2, 2).expand(1, 3, 2, 2)
    b = torch.tensor([0.5, 0.5, 0.0, 0.75]).view(1, 1, 2, 2).expand(1, 3, 2, 2)
    assert float(photometric_loss(a, b, "mse")) == pytest.approx((0.25 + 0 + 1 + 0.25) / 4)
    assert float(photometric_loss(a, b, "l1")) == pytest.approx((0.5 + 0 + 1 + 0.5) / 4)
    valid = torch.tensor([1.0, 1.0, 0.0, 0.0]).view(1, 1, 2, 2)  # only the first two pixels count
    assert float(photometric_loss(a, b, "mse", valid)) == pytest.approx(0.25 / 2)
    with pytest.raises(ValueError):
        photometric_loss(a, b, "huber")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        photometric_loss(a, b[..., :1])


# ---------------------------------------------------------------- mask loss


def _tiny_mask_case(v: int = 2, zero_target: bool = True):
    """Q=3 queries, K=2 classes (+ no object), one target of class 1; all mask logits 0 (sigmoid 0.5)."""
    class_logits = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 2.0, 0.0], [1.0, 0.0, 0.0]]], requires_grad=True)
    mask_logits = torch.zeros(1, 3, v, 8, 8, requires_grad=True)
    masks = torch.zeros(1, v, 16, 16, dtype=torch.bool)
    if not zero_target:
        masks[0, :, 4:12, 4:12] = True
    return class_logits, mask_logits, [{"labels": torch.tensor([1]), "masks": masks}]


def test_mask_loss_by_hand():
    class_logits, mask_logits, targets = _tiny_mask_case()
    p = 100
    cfg = MaskLossConfig(num_points=p)
    terms, indices = mask_loss(
        class_logits, mask_logits, targets, config=cfg, generator=torch.Generator().manual_seed(0)
    )
    # mask costs tie (all logits 0), so the class cost picks query 1 (highest prob of class 1)
    assert indices[0][0].tolist() == [1] and indices[0][1].tolist() == [0]
    # CE: query 1 -> class 1 (weight 1); queries 0 and 2 -> no object (index 2, weight 0.1); weighted mean
    ce = (0.1 * _ce([0, 0, 0], 2) + 1.0 * _ce([0, 2, 0], 1) + 0.1 * _ce([1, 0, 0], 2)) / 1.2
    assert float(terms["ce"]) == pytest.approx(2.0 * ce, rel=1e-6)
    # BCE at logit 0 is ln 2 whatever the label; one row per view (V=2), divided by the 1 target mask
    assert float(terms["bce"]) == pytest.approx(5.0 * 2 * LN2, rel=1e-6)
    # dice with an empty target: 1 - 1 / (0.5 P + 1) per row
    assert float(terms["dice"]) == pytest.approx(5.0 * 2 * (1 - 1 / (0.5 * p + 1)), rel=1e-6)
    assert float(terms["total"]) == pytest.approx(float(terms["ce"] + terms["bce"] + terms["dice"]), rel=1e-6)


def test_mask_loss_sums_aux_layers_and_normalises_by_instance_count():
    class_logits, mask_logits, targets = _tiny_mask_case(v=3, zero_target=False)
    aux = [(class_logits.detach().clone(), mask_logits.detach().clone()) for _ in range(2)]
    terms, _ = mask_loss(
        class_logits, mask_logits, targets, aux, MaskLossConfig(num_points=64), torch.Generator().manual_seed(0)
    )
    assert set(terms) == {"ce", "bce", "dice", "ce_0", "bce_0", "dice_0", "ce_1", "bce_1", "dice_1", "total"}
    # V=3 rows of ln 2, one instance
    for key in ("bce", "bce_0", "bce_1"):
        assert float(terms[key]) == pytest.approx(5.0 * 3 * LN2, rel=1e-6)
    assert float(terms["ce_1"]) == pytest.approx(float(terms["ce"]), rel=1e-6)
    assert float(terms["total"]) == pytest.approx(sum(float(v) for k, v in terms.items() if k != "total"), rel=1e-6)
    # an explicit normaliser (e.g. DDP's all-reduced count) divides the mask terms
    half, _ = mask_loss(
        class_logits,
        mask_logits,
        targets,
        None,
        MaskLossConfig(num_points=64),
        torch.Generator().manual_seed(0),
        num_masks=2.0,
    )
    assert float(half["bce"]) == pytest.approx(float(terms["bce"]) / 2, rel=1e-6)
    assert float(half["ce"]) == pytest.approx(float(terms["ce"]), rel=1e-6)


def test_mask_loss_gradients_seeding_and_empty_targets():
    g = torch.Generator().manual_seed(3)
    class_logits = torch.randn(2, 5, 4, generator=g, requires_grad=True)
    mask_logits = torch.randn(2, 5, 2, 8, 8, generator=g, requires_grad=True)
    masks = torch.rand(2, 2, 16, 16, generator=g) > 0.5
    targets = [
        {"labels": torch.tensor([0, 2]), "masks": masks},
        {"labels": torch.zeros(0, dtype=torch.long), "masks": torch.zeros(0, 2, 16, 16, dtype=torch.bool)},
    ]
    cfg = MaskLossConfig(num_points=80)
    a, _ = mask_loss(class_logits, mask_logits, targets, config=cfg, generator=torch.Generator().manual_seed(1))
    b, _ = mask_loss(class_logits, mask_logits, targets, config=cfg, generator=torch.Generator().manual_seed(1))
    c, _ = mask_loss(class_logits, mask_logits, targets, config=cfg, generator=torch.Generator().manual_seed(2))
    assert float(a["total"]) == float(b["total"])
    assert float(a["bce"]) != float(c["bce"])  # other points
    a["total"].backward()
    assert class_logits.grad is not None and class_logits.grad[1].abs().sum() > 0  # no-object CE on sample 1
    assert mask_logits.grad is not None and mask_logits.grad[0].abs().sum() > 0
    assert mask_logits.grad[1].abs().sum() == 0  # nothing matched in sample 1

    none = [targets[1], targets[1]]
    e, idx = mask_loss(class_logits, mask_logits, none, config=cfg)
    assert float(e["bce"]) == 0.0 and float(e["dice"]) == 0.0 and math.isfinite(float(e["total"]))
    assert all(s.numel() == 0 for s, _ in idx)


def test_importance_sampling_picks_uncertain_points():
    logits = torch.full((1, 1, 16, 16), 10.0)
    logits[..., :, 8:] = 0.0  # right half is maximally uncertain
    pts = sample_uncertain_points(logits, 100, 3.0, 0.75, torch.Generator().manual_seed(0))
    assert pts.shape == (1, 100, 2)
    # the 75 importance points come from the right half (x > 0.5); the last 25 are uniform
    assert bool((pts[0, :75, 0] > 0.5).all())
    assert bool(((pts >= 0) & (pts < 1)).all())


# ---------------------------------------------------------------- depth continuity

DEPTH = torch.tensor([[1.0, 2.0, 4.0], [2.0, 3.0, 4.0]])
SEGS = torch.tensor([[1, 1, 2], [1, 0, 2]])


def test_release_continuity_by_hand():
    # x pairs: (1,2) same seg 1 -> |1|; (2,4) differ; (2,3) 1 vs 0; (3,4) 0 vs 2  -> mean over 4 = 1/4
    # y pairs: col0 1=1 -> |1|; col1 1 vs 0; col2 2=2 -> |0|               -> mean over 3 = 1/3
    got = release_continuity(DEPTH, SEGS)
    assert float(got) == pytest.approx(1 / 4 + 1 / 3)
    assert float(depth_continuity_loss(DEPTH[None, None], SEGS[None, None], "release")) == pytest.approx(7 / 12)
    # all pixels unassigned: nothing pairs; counting id 0 as a segment smooths everything
    zeros = torch.zeros_like(SEGS)
    assert float(release_continuity(DEPTH, zeros)) == 0.0
    assert float(release_continuity(DEPTH, zeros, ignore_id=None)) == pytest.approx(
        (1 + 2 + 1 + 1) / 4 + (1 + 1 + 0) / 3
    )


def test_paper_continuity_by_hand():
    # (0,0): nbrs (0,1)=2,(1,0)=2 -> (1-2)^2=1; (0,1): nbr (0,0)=1 -> 1; (0,2): nbr (1,2)=4 -> 0
    # (1,0): nbr (0,0)=1 -> 1; (1,1) ignored (id 0); (1,2): nbr (0,2)=4 -> 0.  Sum 3 over 6 pixels.
    assert float(paper_continuity(DEPTH, SEGS, reduction="sum")) == pytest.approx(3.0)
    assert float(depth_continuity_loss(DEPTH, SEGS, "paper")) == pytest.approx(0.5)
    # a constant-depth segment costs nothing; an isolated pixel (no same-id neighbour) too
    assert float(paper_continuity(torch.ones(4, 4), torch.ones(4, 4, dtype=torch.long))) == 0.0
    iso = torch.tensor([[1, 2], [3, 4]])
    assert float(paper_continuity(torch.rand(2, 2), iso)) == 0.0


def test_continuity_gradients_and_shapes():
    depth = torch.rand(2, 2, 5, 6, dtype=torch.float64, requires_grad=True)
    segs = torch.randint(0, 3, (2, 2, 5, 6))
    assert torch.autograd.gradcheck(lambda d: paper_continuity(d, segs), (depth,))
    depth.grad = None
    release_continuity(depth, segs).backward()
    assert depth.grad is not None and depth.grad.abs().sum() > 0
    with pytest.raises(ValueError):
        depth_continuity_loss(depth, segs[..., :3])
    with pytest.raises(ValueError):
        depth_continuity_loss(depth, segs, "l2")  # type: ignore[arg-type]
    assert math.isfinite(float(release_continuity(torch.rand(1, 4), torch.ones(1, 4, dtype=torch.long))))


# ---------------------------------------------------------------- text referral


def test_text_referral_by_hand():
    logits = torch.tensor([[0.0, 1.0, 2.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0]], requires_grad=True)
    indices = [(torch.tensor([0, 2]), torch.tensor([1, 0]))]  # query 0 <-> target 1, query 2 <-> target 0
    refs = [torch.tensor([0, 1, 2])]  # text 2 refers to target 2, which is unmatched -> skipped
    assert matched_query_targets(indices[0], refs[0]).tolist() == [2, 0, -1]
    want = (_ce([0, 1, 2], 2) + _ce([3, 0, 0], 0)) / 2
    got = text_referral_loss([logits], indices, refs)
    assert float(got) == pytest.approx(want, rel=1e-6)
    got.backward()
    assert logits.grad[2].abs().sum() == 0 and logits.grad[0].abs().sum() > 0
    # default layout: text t refers to target t
    assert float(text_referral_loss([logits[:2].detach()], indices)) == pytest.approx(want, rel=1e-6)


def test_text_referral_batch_reductions():
    l1 = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    l2 = torch.tensor([[2.0, 0.0]])
    idx = [(torch.tensor([0, 1]), torch.tensor([0, 1])), (torch.tensor([1]), torch.tensor([0]))]
    a, b, c = _ce([1, 0], 0), _ce([0, 1], 1), _ce([2, 0], 1)
    assert float(text_referral_loss([l1, l2], idx)) == pytest.approx((a + b + c) / 3, rel=1e-6)
    assert float(text_referral_loss([l1, l2], idx, reduction="sample_sum")) == pytest.approx((a + b) / 2 + c, rel=1e-6)
    empty = text_referral_loss([torch.zeros(0, 2)], [(torch.zeros(0, dtype=torch.long),) * 2])
    assert float(empty) == 0.0
    # batched [B, T, Q] logits with [B, T] targets, -1 = padding text
    batched = torch.stack([l1, torch.cat([l2, torch.zeros(1, 2)])])
    refs = torch.tensor([[0, 1], [0, -1]])
    assert float(text_referral_loss(batched, idx, refs)) == pytest.approx((a + b + c) / 3, rel=1e-6)


# ---------------------------------------------------------------- total


def test_total_loss_paper_weights_and_config():
    w = LossWeights()
    assert (w.photometric, w.lpips, w.mask, w.continuity, w.text) == (1.0, 0.5, 0.05, 0.05, 1.0)
    terms = {
        k: torch.tensor(v) for k, v in dict(photometric=0.2, lpips=0.4, mask=10.0, continuity=2.0, text=0.3).items()
    }
    out = total_loss(terms)
    assert float(out["total"]) == pytest.approx(0.2 + 0.5 * 0.4 + 0.05 * 10 + 0.05 * 2 + 0.3)
    assert set(out) == set(terms) | {"total"}
    # LPIPS disabled (None) and no text: left out
    out = total_loss({"photometric": terms["photometric"], "lpips": None, "mask": terms["mask"]})
    assert "lpips" not in out and float(out["total"]) == pytest.approx(0.2 + 0.5)
    custom = LossWeights.from_dict({"mask": 1.0, "lpips": 0})
    assert float(total_loss(terms, custom)["total"]) == pytest.approx(0.2 + 10 + 0.1 + 0.3)
    with pytest.raises(BadInputError, match="unknown loss weight"):
        LossWeights.from_dict({"photometrc": 1.0}, source="cfg.json")
    with pytest.raises(BadInputError):
        LossWeights.from_dict({"mask": "high"})
    with pytest.raises(ValueError):
        total_loss({"depth": torch.tensor(1.0)})
