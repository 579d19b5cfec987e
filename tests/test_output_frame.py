"""Per-view outputs in the user's own image frame: size and framing, --crop center|pad, unknown = 0 outside the
crop, the crop warning, overlay legends, depth_vis.png, and cameras.json's original-frame record."""

import dataclasses
import json

import cv2
import numpy as np
import pytest
import torch

from siu3r_core.framing import ImageFrame, fit_image
from siu3r_core.io.images import read_image_raw, resize_center_crop

PHOTO_W, PHOTO_H = 200, 120  # non-square, not 256
BOX_IN = (80, 40, 120, 90)  # x0, y0, x1, y1: fully inside the centre crop
BOX_EDGE = (150, 20, 190, 60)  # straddles the crop's right edge (x ~ 158.9)
RED = (230, 20, 20)


def _photo(path, seed=0):
    """A textured grey photo with two red boxes (the known objects); returns the box mask [H, W] bool."""
    rng = np.random.default_rng(seed)
    img = (100 + rng.integers(0, 40, (PHOTO_H, PHOTO_W, 3))).astype(np.uint8)
    mask = np.zeros((PHOTO_H, PHOTO_W), bool)
    for x0, y0, x1, y1 in (BOX_IN, BOX_EDGE):
        img[y0:y1, x0:x1] = RED
        mask[y0:y1, x0:x1] = True
    cv2.imwrite(str(path), img[:, :, ::-1])
    return mask


def _project(K, pts):
    uvw = pts @ np.asarray(K).T
    return uvw[:, :2] / uvw[:, 2:3]


# ------------------------------------------------------------------------------------------------ geometry
@pytest.mark.parametrize("mode", ["pad", "center"])
@pytest.mark.parametrize("size", [(64, 64), (96, 64), (128, 128)])
def test_frame_intrinsics_exact(mode, size):
    """A 3D point projected with the adjusted K lands where the original K puts it, after un-padding/un-cropping."""
    img = np.zeros((173, 301, 3), np.float32)
    K = np.array([[260.0, 0, 151.3], [0, 255.0, 88.1], [0, 0, 1]])
    out, frame = fit_image(img, K, size, mode)
    assert out.shape == (size[1], size[0], 3)
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(2, 5, 50)]
    back = frame.model_to_original(_project(frame.K_model, pts))
    np.testing.assert_allclose(back, _project(K, pts), atol=1e-9)
    if mode == "pad":
        assert frame.visible_fraction() == pytest.approx(1.0)
        # the whole photo is inside the model window, bands are grey (0.5) and flagged as not-image
        band = ~frame.image_mask_in_model()
        assert band.any() and np.allclose(out[band], 0.5)


@pytest.mark.parametrize("mode", ["pad", "center"])
def test_frame_pixels_follow_the_intrinsics(mode):
    """A bright dot drawn where K_original projects a point appears, after resize + pad/crop, where K_model
    projects it (sub-pixel), so the carried K describes the pixels the model sees."""
    h, w = 173, 301
    K = np.array([[260.0, 0, 151.3], [0, 255.0, 88.1], [0, 0, 1]])
    X = np.array([[0.1, -0.05, 3.0]])
    u, v = _project(K, X)[0]
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0**2)).astype(np.float32)
    img = np.repeat(img[..., None], 3, 2)
    out, frame = fit_image(img, K, (96, 64), mode)
    g = out[..., 0] - (0.5 if mode == "pad" else 0.0) * (~frame.image_mask_in_model())
    g = np.clip(g, 0, None)
    my, mx = np.mgrid[0 : g.shape[0], 0 : g.shape[1]] + 0.5
    c = np.array([(g * mx).sum() / g.sum(), (g * my).sum() / g.sum()])
    np.testing.assert_allclose(c, _project(frame.K_model, X)[0], atol=0.1)


def test_resize_center_crop_unchanged():
    img = np.random.default_rng(0).random((300, 400, 3)).astype(np.float32)
    K = np.array([[350.0, 0, 210], [0, 340, 150], [0, 0, 1]])
    out, K2 = resize_center_crop(img, K, 128)
    new_w = round(400 * 128 / 300)
    assert K2[0, 2] == pytest.approx(210 * new_w / 400 - (new_w - 128) // 2)
    assert out.shape == (128, 128, 3)


def _center_frame():
    K = np.array([[180.0, 0, 100], [0, 180, 60], [0, 0, 1]])
    return fit_image(np.zeros((PHOTO_H, PHOTO_W, 3), np.float32), K, 64, "center")[1]


def test_labels_to_original_nearest_unknown_outside():
    f = _center_frame()
    lab = np.random.default_rng(2).integers(1, 50, (64, 64)).astype(np.int32)
    out = f.labels_to_original(lab)
    assert out.shape == (PHOTO_H, PHOTO_W) and out.dtype == np.int32
    seen = f.seen_mask()
    assert not seen.all() and (out[~seen] == 0).all()  # outside the crop: unknown
    assert (out[seen] > 0).all()
    # nearest: each original pixel takes the id of the model pixel containing its centre
    yy, xx = np.mgrid[0:PHOTO_H, 0:PHOTO_W] + 0.5
    mu = np.floor(f.scale_x * xx + f.offset_x).astype(int)
    mv = np.floor(f.scale_y * yy + f.offset_y).astype(int)
    np.testing.assert_array_equal(out[seen], lab[mv[seen], mu[seen]])


def test_depth_to_original_does_not_blend_edges_or_invalid():
    f = _center_frame()
    d = np.full((64, 64), 1.0, np.float32)
    d[:, 32:] = 3.0  # an occlusion edge
    d[40:, :20] = 0.0  # no depth there
    ramp = np.tile(np.linspace(1.0, 1.2, 64, dtype=np.float32), (64, 1))
    d[:10] = ramp[:10]  # a smooth surface: interpolated
    out = f.depth_to_original(d)
    seen = f.seen_mask()
    assert (out[~seen] == 0).all()
    v = out[seen]
    assert not ((v > 1.2 + 1e-4) & (v < 3.0 - 1e-4)).any()  # nothing floats between 1 m and 3 m
    nearest = f.labels_to_original(d)
    assert ((out == 0) == (nearest == 0)).all()  # invalid area kept exactly, never filled or grown
    top = out[:15][seen[:15]]
    assert len(np.setdiff1d(np.round(top, 6), np.round(ramp[0], 6))) > 10  # bilinear, not blocky, on the ramp


# ------------------------------------------------------------------------------------------------ end to end
class _RedObjectModel(torch.nn.Module):
    """The real (random) tiny network, whose segmentation is replaced by an oracle that sees red pixels as one
    chair: query 0 = chair with the red area as its mask, query 1 = wall everywhere else, the rest no object.
    Everything after the network (framing, decoding, bundle writing) is the real code."""

    def __init__(self, model):
        super().__init__()
        self.inner = model
        self.cfg = model.cfg
        self.classes = model.classes

    def forward(self, images, K, **kw):
        out = self.inner(images, K, **kw)
        b, q, c1 = out.class_logits.shape
        hm, wm = out.mask_logits.shape[-2:]
        red = ((images[:, :, 0] > 0.7) & (images[:, :, 1] < 0.3)).float()  # [B, V, H, W]
        frac = torch.nn.functional.adaptive_avg_pool2d(red, (hm, wm))
        cls = torch.full_like(out.class_logits, -10.0)
        cls[..., -1] = 10.0
        chair = self.classes.names.index("chair")
        wall = self.classes.names.index("wall")
        cls[:, 0, chair], cls[:, 0, -1] = 10.0, -10.0
        cls[:, 1, wall], cls[:, 1, -1] = 10.0, -10.0
        masks = torch.full_like(out.mask_logits, -10.0)
        masks[:, 0] = 24.0 * (frac - 0.5)
        masks[:, 1] = -masks[:, 0]
        return dataclasses.replace(out, class_logits=cls, mask_logits=masks)


@pytest.fixture(scope="module")
def red_predictor_factory(tiny_checkpoint):
    from siu3r_core.lifting import LiftingConfig
    from siu3r_core.predictor import Predictor

    def make(crop, output_size="original"):
        p = Predictor(
            tiny_checkpoint, "cpu", lifting=LiftingConfig(aggregation=False), crop=crop, output_size=output_size
        )
        p.model = _RedObjectModel(p.model)
        return p

    return make


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.mark.parametrize("crop", ["center", "pad"])
def test_masks_line_up_with_the_photo(red_predictor_factory, tmp_path, crop):
    """A known object in a 200x120 photo: the semantic, instance, panoptic and text maps written at the original
    size cover it where it is in the photo; outside the centre crop every map is 0 (unknown)."""
    from siu3r_core.io.bundle import write_bundle
    from siu3r_core.io.images import decode_panoptic

    a, b = tmp_path / "a.png", tmp_path / "b.png"
    truth = _photo(a, 0)
    _photo(b, 1)
    pred = red_predictor_factory(crop).predict([a, b], texts=["the chair"])
    out = write_bundle(pred.scene, tmp_path / "scene")
    chair = pred.scene.class_table.names.index("chair") + 1
    cams = json.loads((out / "cameras.json").read_text())
    frame = ImageFrame.from_json(cams["views"][0]["original"], cams["views"][0]["width"], cams["views"][0]["height"])
    seen = frame.seen_mask()
    assert cams["output_frame"] == "original" and cams["views"][0]["original"]["crop"] == crop
    sem = read_image_raw(out / "views" / "view0_semantic.png")
    ins = read_image_raw(out / "views" / "view0_instance.png")
    text = read_image_raw(out / "views" / "view0_text0.png")
    psem, pins = decode_panoptic(read_image_raw(out / "views" / "view0_panoptic.png"))
    depth = read_image_raw(out / "views" / "view0_depth.png")
    for m in (sem, ins, text, psem, depth):
        assert m.shape[:2] == (PHOTO_H, PHOTO_W)
    want = truth & seen
    # the decoder's masks are at 1/4 of the model's resolution (~7 photo pixels a cell here): IoU is bounded by
    # that, so the precise check is where each object lands
    assert _iou(sem == chair, want) > 0.8, _iou(sem == chair, want)
    chair_id = np.bincount(ins[sem == chair]).argmax()  # the wall (stuff) has an instance id of its own
    assert chair_id > 0 and _iou(ins == chair_id, want) > 0.8 and _iou(text > 0, want) > 0.8
    np.testing.assert_array_equal(psem, sem)
    np.testing.assert_array_equal(pins, ins)
    # each box found where it is in the photo (centroid within 1 px, edges within 2 px): a wrong offset or
    # scale (even half a model pixel, ~1.9 photo pixels) moves it
    for x0, y0, x1, y1 in (BOX_IN, BOX_EDGE):
        near = np.zeros_like(want)
        near[max(0, y0 - 15) : y1 + 15, x0 - 15 : x1 + 15] = True
        ys, xs = np.nonzero((sem == chair) & near)
        ty, tx = np.nonzero(want & near)
        assert abs(xs.mean() - tx.mean()) < 1.0 and abs(ys.mean() - ty.mean()) < 1.0
        for got, ref in ((xs.min(), tx.min()), (xs.max(), tx.max()), (ys.min(), ty.min()), (ys.max(), ty.max())):
            assert abs(int(got) - int(ref)) <= 2
    if crop == "center":
        assert not seen.all()
        for m in (sem, ins, text, psem, pins, depth):
            assert (m[~seen] == 0).all()  # the crop dropped these pixels: unknown
        assert any("drops" in w for w in pred.scene.provenance["warnings"])
    else:
        assert seen.all() and not any("drops" in w for w in pred.scene.provenance["warnings"])
        assert _iou(sem == chair, truth) > 0.8  # the box at the edge is kept whole by letterboxing
        assert (depth > 0).mean() > 0.95
    # the model-frame maps of the same run are what was mapped back (nearest, no new ids)
    assert set(np.unique(ins)) <= set(np.unique(pred.scene.views[0].instance)) | {0}


def test_pad_letterbox_gaussians_are_dropped(red_predictor_factory, tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    _photo(a, 0)
    _photo(b, 1)
    pred = red_predictor_factory("pad").predict([a, b])
    band = ~pred.scene.frames[0].image_mask_in_model()
    op = pred.scene.gaussians.opacities.reshape(2, 64, 64)
    assert band.any() and (op[0][torch.from_numpy(band)] == 0).all() and (op[0][torch.from_numpy(~band)] > 0).all()
    v = pred.scene.views[0]  # the model-frame maps mark the bands unknown too (--output-size model)
    assert (v.semantic[band] == 0).all() and (v.instance[band] == 0).all() and (v.depth[band] == 0).all()
    assert (v.semantic[~band] > 0).all()


@pytest.mark.parametrize("width,warns", [(70, False), (64, False), (80, True)])
def test_crop_warning_threshold(red_predictor_factory, tmp_path, width, warns):
    """64 px high photos for a 64x64 model: a crop of 6/70 (8.6%) is silent, 16/80 (20%) warns."""
    paths = []
    for i in range(2):
        p = tmp_path / f"{i}.png"
        cv2.imwrite(str(p), np.full((64, width, 3), 120, np.uint8))
        paths.append(p)
    prep = red_predictor_factory("center").prepare(paths)
    assert bool(prep.warnings) == warns
    if warns:
        assert len(prep.warnings) == 2 and "drops 20%" in prep.warnings[0]


def _swatch_present(img, color, w0):
    panel = img[:, w0:]
    return bool(((panel == np.asarray(color, np.uint8)).all(-1)).sum() >= 16)


@pytest.mark.slow
def test_cli_output_size_crop_warning_legend_depth_vis(cli, tiny_checkpoint, tmp_path):
    from siu3r_core.classes import SCANNET20
    from siu3r_core.drawing import instance_colors

    a, b = tmp_path / "a.png", tmp_path / "b.png"
    _photo(a, 0)
    _photo(b, 1)
    orig, model = tmp_path / "orig", tmp_path / "model"
    r = cli("infer", str(a), str(b), "-c", str(tiny_checkpoint), "--out", str(orig), "--json")
    assert r.returncode == 0, r.stderr
    assert "warning:" in r.stderr and "drops 40%" in r.stderr and "--crop pad" in r.stderr
    data = json.loads(r.stdout)["scenes"][0]
    assert data["output_frame"] == "original" and data["warnings"]
    r = cli(
        "infer", str(a), str(b), "-c", str(tiny_checkpoint), "--out", str(model), "--output-size", "model", "--json"
    )
    assert r.returncode == 0, r.stderr
    cams = json.loads((orig / "cameras.json").read_text())
    v0 = cams["views"][0]
    assert (v0["width"], v0["height"]) == (64, 64)  # the cameras stay the model's
    assert (v0["original"]["width"], v0["original"]["height"]) == (PHOTO_W, PHOTO_H)
    frame = ImageFrame.from_json(v0["original"], 64, 64)
    np.testing.assert_allclose(frame.K_model, np.asarray(v0["K_pixels"]), atol=1e-4)
    for name in ("view0", "view1", "view0_render"):
        for suffix, shape in (("semantic", (PHOTO_H, PHOTO_W)), ("depth", (PHOTO_H, PHOTO_W)), ("rgb", (64, 64, 3))):
            p = orig / "views" / f"{name}_{suffix}.png"
            if p.is_file():
                assert read_image_raw(p).shape == shape, (name, suffix)
    # original-size maps are the model-size maps of the same run, looked up by nearest, 0 outside the crop
    for suffix in ("semantic", "instance", "depth"):
        m = read_image_raw(model / "views" / f"view0_{suffix}.png")
        o = read_image_raw(orig / "views" / f"view0_{suffix}.png")
        assert m.shape == (64, 64) and o.shape == (PHOTO_H, PHOTO_W)
        seen = frame.seen_mask()
        assert (o[~seen] == 0).all()
        if suffix != "depth":
            np.testing.assert_array_equal(o, frame.labels_to_original(m))
    d_o = np.load(orig / "views" / "view0_depth.npy")
    assert d_o.dtype == np.float32 and d_o.shape == (PHOTO_H, PHOTO_W)
    assert read_image_raw(orig / "views" / "view0_depth.png").dtype == np.uint16  # metric 16-bit stays
    # depth_vis: colour, same frame, black where there is no depth
    vis = read_image_raw(orig / "views" / "view0_depth_vis.png")
    assert vis.shape == (PHOTO_H, PHOTO_W, 3) and vis.dtype == np.uint8
    assert (vis[d_o == 0] == 0).all() and len(np.unique(vis[d_o > 0].reshape(-1, 3), axis=0)) > 5
    # legends: every class / instance id shown gets its swatch in the panel right of the image
    sem = read_image_raw(orig / "views" / "view0_semantic.png")
    ins = read_image_raw(orig / "views" / "view0_instance.png")
    so = read_image_raw(orig / "views" / "view0_semantic_overlay.png")
    io_ = read_image_raw(orig / "views" / "view0_instance_overlay.png")
    assert so.shape[1] > PHOTO_W and io_.shape[1] > PHOTO_W
    pal = SCANNET20.palette()
    for cid in set(np.unique(sem)) - {0}:
        assert _swatch_present(so, pal[cid], PHOTO_W), cid
    for iid in set(np.unique(ins)) - {0}:
        assert _swatch_present(io_, instance_colors(np.array(iid)), PHOTO_W), iid
    assert _swatch_present(so, (102, 102, 102), PHOTO_W)  # the "outside the crop" entry
    # the overlay's image part is the user's photo (not the model crop) where nothing is labelled
    photo = read_image_raw(a)
    unl = (sem == 0) & frame.seen_mask()
    if unl.any():
        np.testing.assert_array_equal(so[:PHOTO_H, :PHOTO_W][unl], photo[unl])


@pytest.mark.slow
def test_cli_pad_no_warning_and_bad_options(cli, tiny_checkpoint, tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    _photo(a, 0)
    _photo(b, 1)
    out = tmp_path / "pad"
    r = cli("infer", str(a), str(b), "-c", str(tiny_checkpoint), "--out", str(out), "--crop", "pad", "--json")
    assert r.returncode == 0, r.stderr
    assert "drops" not in r.stderr
    cams = json.loads((out / "cameras.json").read_text())
    assert cams["views"][0]["original"]["crop"] == "pad"
    assert cams["views"][0]["original"]["visible_fraction"] == pytest.approx(1.0)
    for opt, val in (("--crop", "stretch"), ("--output-size", "huge")):
        r = cli("infer", str(a), str(b), "-c", str(tiny_checkpoint), "--out", str(tmp_path / "x"), opt, val)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert r.stderr.strip().splitlines()[-1].startswith("error:") and opt in r.stderr
        assert not (tmp_path / "x").exists()


def test_square_photo_no_warning_and_bundle_roundtrip(demo_bundle):
    """Bundles without an original frame (the demo) still read, and write their maps at their own size."""
    from siu3r_core.io.bundle import read_bundle

    s = read_bundle(demo_bundle)
    assert s.frames == [] and s.output_frame == "model"
    assert read_image_raw(demo_bundle / "views" / "view0_semantic.png").shape == (256, 256)
    assert (demo_bundle / "views" / "view0_depth_vis.png").is_file()
