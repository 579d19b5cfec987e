"""Hungarian matching: assignment solver, pairwise costs, the cost matrix and the video-level matcher."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from siu3r_core.losses.matching import (
    RELEASE_MATCH_COSTS,
    MatchCosts,
    hungarian_match,
    match_cost_matrix,
    pairwise_dice_cost,
    pairwise_sigmoid_ce_cost,
    solve_assignment,
)
from siu3r_core.losses.points import point_sample, random_points

torch.set_num_threads(1)


def _brute_force(cost: np.ndarray) -> float:
    """Minimum total cost over every injective assignment of the smaller side."""
    r, c = cost.shape
    if r <= c:
        return min(sum(cost[i, p[i]] for i in range(r)) for p in itertools.permutations(range(c), r))
    return min(sum(cost[p[j], j] for j in range(c)) for p in itertools.permutations(range(r), c))


def test_solve_assignment_known_matrix():
    cost = torch.tensor([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    rows, cols = solve_assignment(cost)
    # optimum: 0->1 (1), 1->0 (2), 2->2 (2) = 5; the greedy choice 1->1 (0) leads to 6
    assert rows.tolist() == [0, 1, 2]
    assert cols.tolist() == [1, 0, 2]
    assert float(cost[rows, cols].sum()) == 5.0
    assert rows.dtype == torch.int64 and cols.dtype == torch.int64


def test_solve_assignment_rectangular_matches_scipy_and_brute_force():
    rng = np.random.default_rng(3)
    for shape in [(5, 3), (3, 5), (4, 4)]:
        cost = rng.normal(size=shape)
        rows, cols = solve_assignment(torch.from_numpy(cost))
        sr, sc = linear_sum_assignment(cost)
        assert rows.tolist() == sr.tolist() and cols.tolist() == sc.tolist()
        assert len(rows) == min(shape)
        assert cost[rows.numpy(), cols.numpy()].sum() == pytest.approx(_brute_force(cost), abs=1e-12)


def test_solve_assignment_rejects_nan():
    with pytest.raises(ValueError, match="not finite"):
        solve_assignment(torch.tensor([[0.0, float("nan")], [1.0, 2.0]]))


def test_point_sample_reads_pixel_centres_and_interpolates():
    fmap = torch.arange(12, dtype=torch.float32).view(1, 1, 3, 4)  # H=3, W=4
    # pixel (y=1, x=2) centre is ((2 + .5) / 4, (1 + .5) / 3); halfway between x=0 and x=1 of row 0 is 0.5
    coords = torch.tensor([[[2.5 / 4, 1.5 / 3], [1.0 / 4, 0.5 / 3]]])
    out = point_sample(fmap, coords)
    assert out.shape == (1, 1, 2)
    assert out[0, 0].tolist() == pytest.approx([6.0, 0.5])


def test_pairwise_costs_against_loops():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(4, 7, generator=g) * 2
    labels = (torch.rand(3, 7, generator=g) > 0.5).float()
    ce = pairwise_sigmoid_ce_cost(logits, labels)
    dice = pairwise_dice_cost(logits, labels)
    for q in range(4):
        for m in range(3):
            s = [1 / (1 + math.exp(-float(x))) for x in logits[q]]
            t = labels[m].tolist()
            bce = -sum(ti * math.log(si) + (1 - ti) * math.log(1 - si) for si, ti in zip(s, t)) / 7
            d = 1 - (2 * sum(si * ti for si, ti in zip(s, t)) + 1) / (sum(s) + sum(t) + 1)
            assert float(ce[q, m]) == pytest.approx(bce, rel=1e-5)
            assert float(dice[q, m]) == pytest.approx(d, rel=1e-5)


def test_cost_matrix_by_hand_uses_shared_points_across_views():
    g = torch.Generator().manual_seed(1)
    q, m, v, k = 3, 2, 2, 4
    class_logits = torch.randn(q, k + 1, generator=g)
    mask_logits = torch.randn(q, v, 8, 8, generator=g)
    labels = torch.tensor([2, 0])
    masks = torch.rand(m, v, 16, 16, generator=g) > 0.5
    costs = MatchCosts(cls=2.0, mask=5.0, dice=5.0, num_points=50)
    got = match_cost_matrix(class_logits, mask_logits, labels, masks, costs, torch.Generator().manual_seed(7))

    pts = random_points(1, 50, device="cpu", generator=torch.Generator().manual_seed(7))[0]  # same draw
    probs = class_logits.softmax(-1)
    for i in range(q):
        for j in range(m):
            # every view is read at the same 50 points; the cost sees the V*50 values together
            pred = torch.cat([point_sample(mask_logits[i, vv][None, None], pts[None])[0, 0] for vv in range(v)])
            tgt = torch.cat([point_sample(masks[j, vv][None, None].float(), pts[None])[0, 0] for vv in range(v)])
            s = pred.sigmoid()
            bce = torch.nn.functional.binary_cross_entropy_with_logits(pred, tgt)
            d = 1 - (2 * (s * tgt).sum() + 1) / (s.sum() + tgt.sum() + 1)
            want = 5.0 * bce + 5.0 * d - 2.0 * probs[i, labels[j]]
            assert float(got[i, j]) == pytest.approx(float(want), rel=1e-5, abs=1e-6)


def _instances(g: torch.Generator, m: int, v: int, size: int) -> torch.Tensor:
    """m disjoint-ish random blob masks spanning v views."""
    ids = torch.randint(0, m, (v, size, size), generator=g)
    return torch.stack([ids == i for i in range(m)])  # [m, v, size, size]


def test_hungarian_recovers_planted_permutation_video_level():
    g = torch.Generator().manual_seed(2)
    b, q, k, v = 2, 6, 5, 2
    targets, class_logits, mask_logits, planted = [], torch.zeros(b, q, k + 1), torch.zeros(b, q, v, 16, 16), []
    for bi, perm in enumerate([[4, 0, 2], [1, 5]]):
        masks = _instances(g, len(perm), v, 16)
        labels = torch.randint(0, k, (len(perm),), generator=g)
        mask_logits[bi] = torch.randn(q, v, 16, 16, generator=g) * 0.1
        for j, qi in enumerate(perm):
            mask_logits[bi, qi] = masks[j].float() * 16 - 8  # confident copy of target j, in every view
            class_logits[bi, qi, labels[j]] = 4.0
        targets.append({"labels": labels, "masks": masks})
        planted.append(perm)
    out = hungarian_match(
        class_logits, mask_logits, targets, MatchCosts(num_points=500), torch.Generator().manual_seed(0)
    )
    for (src, tgt), perm in zip(out, planted):
        assert {int(s): int(t) for s, t in zip(src, tgt)} == {qi: j for j, qi in enumerate(perm)}
        assert src.tolist() == sorted(src.tolist())


def test_hungarian_is_optimal_for_its_cost_and_handles_edge_cases():
    g = torch.Generator().manual_seed(4)
    q, k, v = 3, 4, 2
    class_logits = torch.randn(2, q, k + 1, generator=g)
    mask_logits = torch.randn(2, q, v, 8, 8, generator=g)
    targets = [
        {"labels": torch.tensor([0, 1, 2, 3, 1]), "masks": _instances(g, 5, v, 12)},  # more targets than queries
        {"labels": torch.zeros(0, dtype=torch.long), "masks": torch.zeros(0, v, 12, 12, dtype=torch.bool)},
    ]
    out = hungarian_match(class_logits, mask_logits, targets, RELEASE_MATCH_COSTS, torch.Generator().manual_seed(9))
    src, tgt = out[0]
    assert len(src) == q and len(set(tgt.tolist())) == q
    cost = (
        match_cost_matrix(
            class_logits[0],
            mask_logits[0],
            targets[0]["labels"],
            targets[0]["masks"],
            RELEASE_MATCH_COSTS,
            torch.Generator().manual_seed(9),
        )
        .double()
        .numpy()
    )
    assert cost[src.numpy(), tgt.numpy()].sum() == pytest.approx(_brute_force(cost), abs=1e-9)
    assert out[1][0].numel() == 0 and out[1][1].numel() == 0


def test_hungarian_deterministic_with_generator_and_checks_shapes():
    g = torch.Generator().manual_seed(5)
    class_logits = torch.randn(1, 8, 4, generator=g)
    mask_logits = torch.randn(1, 8, 2, 8, 8, generator=g)
    targets = [{"labels": torch.tensor([0, 1, 2]), "masks": _instances(g, 3, 2, 8)}]
    a = hungarian_match(class_logits, mask_logits, targets, MatchCosts(num_points=64), torch.Generator().manual_seed(1))
    b = hungarian_match(class_logits, mask_logits, targets, MatchCosts(num_points=64), torch.Generator().manual_seed(1))
    assert all(torch.equal(x, y) for pa, pb in zip(a, b) for x, y in zip(pa, pb))
    bad = [{"labels": torch.tensor([0]), "masks": torch.zeros(1, 3, 8, 8)}]  # 3 views vs 2
    with pytest.raises(ValueError, match="views"):
        hungarian_match(class_logits, mask_logits, bad)
    with pytest.raises(ValueError, match="batch"):
        hungarian_match(class_logits, mask_logits, targets * 2)
    with pytest.raises(ValueError):
        MatchCosts(cls=0, mask=0, dice=0)
