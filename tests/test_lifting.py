"""Algorithm 1 on hand-made inputs with known answers, and the 2D-only decoding on the authors' golden outputs."""

import numpy as np
import pytest
import torch

from siu3r_core.classes import SCANNET20
from siu3r_core.lifting import LiftingConfig, lift, scene_channels
from siu3r_core.render.labelled import render_labelled
from siu3r_core.text.selection import select_by_class_name, select_by_text_module
from siu3r_core.types import Cameras, Gaussians

S = 32  # image side
NC = 20  # classes (+1 no-object)
CHAIR, WALL, TABLE = 4, 0, 6  # model class indices


def plane_scene(offset=0.1, depth=2.0, opacity=0.6):
    """Two cameras looking at a fronto-parallel plane; one pixel-aligned Gaussian per pixel and view."""
    f = float(S)
    K = torch.tensor([[f, 0, S / 2], [0, f, S / 2], [0, 0, 1]])
    c2w = torch.eye(4).repeat(2, 1, 1)
    c2w[1, 0, 3] = offset
    cams = Cameras.from_pixel_intrinsics(c2w, K, S, S)
    v, u = torch.meshgrid(torch.arange(S) + 0.5, torch.arange(S) + 0.5, indexing="ij")
    means = []
    for i in range(2):
        x = (u - S / 2) / f * depth
        y = (v - S / 2) / f * depth
        pts = torch.stack([x, y, torch.full_like(x, depth)], -1).reshape(-1, 3)
        means.append(pts @ c2w[i, :3, :3].T + c2w[i, :3, 3])
    n = 2 * S * S
    g = Gaussians(
        torch.cat(means),
        torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1),
        torch.full((n, 3), 0.6 * depth / f),
        torch.full((n,), opacity),
        torch.zeros(n, 1, 3),
    )
    return g, cams


def logits(*classes_probs):
    """Class logits [Q, 21] with the given (class, strength) per query; class None = no-object."""
    out = torch.full((len(classes_probs), NC + 1), -4.0)
    for q, (c, s) in enumerate(classes_probs):
        out[q, NC if c is None else c] = s
    return out


def object_masks():
    """q0 chair: columns 8..15 in view 0, missed in view 1; q1 wall: everything else (weakly on the object in
    view 1, which the 2D decoding therefore calls wall); q2 no-object; q3 table below tau_c."""
    m = torch.full((4, 2, S, S), -9.0)
    m[0, 0, :, 8:16] = 6.0
    m[1, 0] = 6.0
    m[1, 0, :, 8:16] = -9.0
    m[1, 1] = 6.0
    m[1, 1, :, 6:15] = -6.0  # the object in view 1 (it spans ~6.4..14.4 there)
    m[3] = 6.0
    return m


CLASS_LOGITS = logits((CHAIR, 4.0), (WALL, 4.0), (None, 4.0), (TABLE, -1.85))  # table p ~ 0.3


def test_aggregation_reconciles_views():
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams)
    assert res.method == "aggregation"
    assert res.kept_queries.tolist() == [0, 1]  # no-object and the weak table are dropped
    seg = res.context
    chair_id = res.query_to_instance[0]
    wall_id = res.query_to_instance[1]
    assert chair_id != wall_id
    # view 0 sees the chair where its mask is; view 1 now sees it too, with the same instance id
    assert (seg.instance[0, :, 9:15] == chair_id).all()
    assert (seg.semantic[0, :, 9:15] == CHAIR + 1).all()
    assert (seg.instance[1, 4:-4, 8:13] == chair_id).float().mean() > 0.95
    assert (seg.instance[1, :, 20:] == wall_id).all() and (seg.semantic[1, :, 20:] == WALL + 1).all()
    # Gaussians of view 1 on the object carry the chair label
    gi = res.gaussian_instance.reshape(2, S, S)
    assert (gi[1, 4:-4, 8:13] == chair_id).float().mean() > 0.95
    assert {s.class_id for s in res.segments} == {CHAIR + 1, WALL + 1}


def test_without_aggregation_views_disagree():
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams, config=LiftingConfig(aggregation=False))
    assert res.method == "2d" and res.gaussian_z is None
    seg = res.context
    assert (seg.semantic[0, :, 9:15] == CHAIR + 1).all()
    assert (seg.semantic[1, :, 8:13] == WALL + 1).all()  # the 2D decoding missed the chair in view 1
    # instance ids are still shared across views (queries are shared)
    assert set(torch.unique(seg.instance[0]).tolist()) >= set(torch.unique(seg.instance[1]).tolist()) - {0}


def test_stuff_fusion_one_segment_per_class():
    g, cams = plane_scene()
    m = torch.full((3, 2, S, S), -9.0)
    m[0, :, :, :16] = 6.0  # wall, left half
    m[1, :, :, 16:] = 6.0  # another wall query, right half
    m[2, :, 12:20, 12:20] = 8.0  # a chair in the middle
    cl = logits((WALL, 4.0), (WALL, 3.5), (CHAIR, 4.0))
    for agg in (True, False):
        res = lift(cl, m, g, cams, config=LiftingConfig(aggregation=agg))
        walls = [s for s in res.segments if s.class_id == WALL + 1]
        assert len(walls) == 1 and sorted(walls[0].queries) == [0, 1], agg
        assert set(torch.unique(res.context.instance[0, :, 2:10]).tolist()) == {walls[0].id}
        assert set(torch.unique(res.context.instance[0, :, 24:30]).tolist()) == {walls[0].id}


def test_thresholds_are_parameters():
    g, cams = plane_scene()
    strict = lift(CLASS_LOGITS, object_masks(), g, cams, config=LiftingConfig(class_threshold=0.999))
    assert len(strict.kept_queries) == 0 and (strict.context.instance == 0).all() and strict.notes
    loose = lift(CLASS_LOGITS, object_masks(), g, cams, config=LiftingConfig(class_threshold=0.2))
    assert 3 in loose.kept_queries.tolist()  # the table (p ~ 0.3) is kept at tau_c = 0.2
    high_tau = lift(CLASS_LOGITS, object_masks(), g, cams, config=LiftingConfig(pixel_threshold=0.99))
    assert (high_tau.context.semantic == 0).all()


def test_novel_view_labels():
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams)
    mid = Cameras(cams.extrinsics[:1].clone(), cams.intrinsics[:1].clone(), [S], [S])
    mid.extrinsics[0, 0, 3] = 0.05
    seg = render_labelled(g, mid, scene_channels(res), rgb=False)
    chair_id = res.query_to_instance[0]
    assert (seg.instance[0, 4:-4, 9:14] == chair_id).float().mean() > 0.95


def test_text_module_selection():
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams)
    text_logits = torch.tensor([5.0, 1.0, 0.0, 0.5])
    sel = select_by_text_module("the chair", text_logits, object_masks(), res, g, cams)
    assert sel.query == 0 and sel.instance_id == res.query_to_instance[0] and sel.method == "text_module"
    assert sel.masks[0, :, 9:15].all() and not sel.masks[0, :, 20:].any()
    assert sel.masks[1, 4:-4, 8:13].float().mean() > 0.9  # lifted: the chair is selected in view 1 too
    sel2d = select_by_text_module(
        "the chair",
        text_logits,
        object_masks(),
        lift(CLASS_LOGITS, object_masks(), g, cams, config=LiftingConfig(aggregation=False)),
        g,
        cams,
    )
    assert not sel2d.masks[1].any()  # without aggregation view 1's own (missed) mask is used


class KeywordEncoder:
    """A stand-in text encoder: one dimension per class name that occurs in the string."""

    def encode(self, texts):
        out = torch.zeros(len(texts), NC)
        for i, t in enumerate(texts):
            for c, name in enumerate(SCANNET20.names):
                if name in t:
                    out[i, c] = 1.0
        return torch.nn.functional.normalize(out + 1e-3, dim=1)


def test_class_name_fallback():
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams)
    sel = select_by_class_name("the chair", KeywordEncoder(), res)
    assert sel.method == "class_name_fallback" and sel.instance_id == res.query_to_instance[0]
    assert "class name" in sel.note
    # no bed in the scene: "no match", never the next best class (issue 14: "the wardrobe" removed the floor)
    sel = select_by_class_name("the bed", KeywordEncoder(), res)
    assert sel.instance_id == 0 and "no match" in sel.note


def test_2d_decoding_matches_authors_golden(official_fixture):
    z = official_fixture.npz("golden.npz")
    cl = torch.from_numpy(z["class_queries_logits"][0])
    ml = torch.from_numpy(z["masks_queries_logits"][0])
    v = ml.shape[1]
    n = v * 256 * 256
    g = Gaussians(torch.zeros(n, 3), torch.zeros(n, 4), torch.ones(n, 3), torch.ones(n), torch.zeros(n, 1, 3))
    cams = Cameras(torch.eye(4).repeat(v, 1, 1), torch.eye(3).repeat(v, 1, 1), [256] * v, [256] * v)
    res = lift(cl, ml, g, cams, config=LiftingConfig(aggregation=False))
    sem = res.gaussian_semantic.numpy()
    ins = res.gaussian_instance.numpy()
    assert np.mean(sem != z["semantic_labels"][0]) <= 0.005
    assert np.mean(ins != z["instance_labels"][0]) <= 0.005
    assert [s.score for s in res.segments] == pytest.approx(list(z["segments_score"]), abs=1e-5)


def test_novel_views_only_show_instances_of_the_scene():
    """A thing query that won no pixel of the lifted views is in no instance table: other views must not show
    its id (the eval's strict protocol rejects such maps); its pixels go to the next-best query instead."""
    g, cams = plane_scene()
    res = lift(CLASS_LOGITS, object_masks(), g, cams)
    chair_id, wall_id = res.query_to_instance[0], res.query_to_instance[1]
    mid = Cameras(cams.extrinsics[:1].clone(), cams.intrinsics[:1].clone(), [S], [S])
    mid.extrinsics[0, 0, 3] = 0.05
    before = render_labelled(g, mid, scene_channels(res), rgb=False).instance
    assert (before == chair_id).any()
    res.segments = [s for s in res.segments if s.id != chair_id]  # as if the chair had won nowhere
    seg = render_labelled(g, mid, scene_channels(res), rgb=False)
    assert not (seg.instance == chair_id).any()
    assert set(torch.unique(seg.instance).tolist()) <= {0, wall_id}
    # the wall is untouched; the chair's pixels fall to the wall's weak Z there, below tau: unlabeled
    assert torch.equal(seg.instance[before == wall_id], before[before == wall_id])
    assert (seg.instance[0, 4:-4, 9:14] == 0).float().mean() > 0.95
