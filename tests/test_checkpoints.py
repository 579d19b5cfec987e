"""Checkpoint formats: safe unpickling, release layout, DUSt3R/MASt3R and COCO-seg mapping, native round trip."""

from __future__ import annotations

import json
import os
import sys
import types
from pathlib import Path

import pytest
import torch

from conftest import run_cli
from siu3r_core.checkpoints import (
    Placeholder,
    convert_checkpoint,
    detect_format,
    load_model,
    load_pretrained,
    read_checkpoint,
    read_metadata,
    save_native,
)
from siu3r_core.errors import BadInputError, CheckpointError
from siu3r_core.model.configs import large, tiny
from siu3r_core.model.siu3r import SIU3R

ROOM = Path(__file__).resolve().parents[1] / "examples" / "room3"


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return SIU3R(tiny()).eval()


@pytest.fixture(scope="module")
def inputs():
    g = torch.Generator().manual_seed(1)
    images = torch.rand(1, 2, 3, 64, 64, generator=g)
    k = torch.tensor([[1.2, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1.0]]).expand(1, 2, 3, 3).clone()
    return images, k


class _Evil:
    """Unpickling this would create a marker file (the classic __reduce__ attack)."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').close()",))


class _EvilSystem:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _lightning(sd: dict, extra: dict | None = None) -> dict:
    return {"epoch": 3, "state_dict": {"model." + k: v for k, v in sd.items()}, **(extra or {})}


def _foreign_object():
    """An instance of a class living in a module that the loading side does not have."""
    mod = types.ModuleType("src.config")

    class RootCfg:
        def __init__(self):
            self.lr = 1e-4

    RootCfg.__module__ = "src.config"
    RootCfg.__qualname__ = "RootCfg"
    mod.RootCfg = RootCfg
    return mod, RootCfg()


def _save_with_foreign(obj: dict, path: Path, key: str = "hyper_parameters") -> None:
    mod, cfg = _foreign_object()
    pkg = types.ModuleType("src")
    sys.modules.update({"src": pkg, "src.config": mod})
    try:
        torch.save({**obj, key: {"cfg": cfg}}, path)
    finally:
        sys.modules.pop("src", None)
        sys.modules.pop("src.config", None)


def test_malicious_pickle_does_not_run(tmp_path, tiny_model):
    marker1, marker2 = tmp_path / "pwned_exec", tmp_path / "pwned_system"
    ckpt = _lightning(tiny_model.state_dict(), {"callbacks": [_Evil(str(marker1)), _EvilSystem(str(marker2))]})
    path = tmp_path / "evil.ckpt"
    torch.save(ckpt, path)
    raw = read_checkpoint(path)
    assert raw.format == "siu3r-lightning"
    assert not marker1.exists() and not marker2.exists()
    model, report = load_model(path, config=tiny())
    assert not marker1.exists() and not marker2.exists()
    assert report.missing == []


def test_placeholders_record_instead_of_running(tmp_path):
    path = tmp_path / "objs.pt"
    marker = tmp_path / "x"
    torch.save({"evil": _Evil(str(marker)), "t": torch.ones(2)}, path)
    from siu3r_core.checkpoints import safe_torch_load

    obj = safe_torch_load(path)
    assert isinstance(obj["evil"], Placeholder) and not marker.exists()
    assert obj["evil"].args[0].startswith("open(")
    torch.testing.assert_close(obj["t"], torch.ones(2))


def test_release_layout_with_foreign_config(tmp_path, tiny_model, inputs):
    path = tmp_path / "release.ckpt"
    sd = tiny_model.state_dict()
    _save_with_foreign(
        _lightning(sd, {"lpips": None})
        | {
            "state_dict": {
                **{"model." + k: v for k, v in sd.items()},
                "lpips.net.w": torch.zeros(1),
                "model.backbone.mask_token": torch.zeros(1, 1, 128),
            }
        },
        path,
    )
    assert "src.config" not in sys.modules
    assert detect_format(path) == "siu3r-lightning"
    model, report = load_model(path, config=tiny())
    assert "src.config" not in sys.modules
    assert sorted(report.ignored) == ["backbone.mask_token", "lpips.net.w"]
    assert report.missing == [] and report.unexpected == []
    with torch.no_grad():
        a, b = tiny_model(*inputs), model(*inputs)
    torch.testing.assert_close(a.means, b.means)
    torch.testing.assert_close(a.class_logits, b.class_logits)


def test_text_module_absent_is_reported_not_error(tmp_path, tiny_model, inputs):
    sd = {k: v for k, v in tiny_model.state_dict().items() if not k.startswith("text_referral.")}
    path = tmp_path / "no_text.ckpt"
    torch.save(_lightning(sd), path)
    model, report = load_model(path, config=tiny())
    assert report.optional_missing and all(k.startswith("text_referral.") for k in report.optional_missing)
    assert report.missing == []
    text = torch.randn(1, 2, 384)
    with torch.no_grad():
        out = model(*inputs, text_embeddings=text)
    assert out.text_logits.shape == (1, 2, tiny().query_decoder.num_queries)


def test_shape_mismatch_names_keys(tmp_path, tiny_model):
    sd = dict(tiny_model.state_dict())
    sd["backbone.decoder_embed.weight"] = torch.zeros(7, 7)
    path = tmp_path / "bad.ckpt"
    torch.save(_lightning(sd), path)
    with pytest.raises(CheckpointError, match="backbone.decoder_embed.weight"):
        load_model(path, config=tiny())


def test_missing_keys_refused(tmp_path, tiny_model):
    sd = {k: v for k, v in tiny_model.state_dict().items() if not k.startswith("gaussian_param_head2.")}
    path = tmp_path / "partial.ckpt"
    torch.save(_lightning(sd), path)
    with pytest.raises(CheckpointError, match="gaussian_param_head2"):
        load_model(path, config=tiny())


def test_tied_aliases_must_agree(tmp_path, tiny_model):
    sd = dict(tiny_model.state_dict())
    sd["downstream_head1.dpt.scratch.layer_rn.0.weight"] = sd["downstream_head1.dpt.scratch.layer_rn.0.weight"] + 1
    path = tmp_path / "alias.ckpt"
    torch.save(_lightning(sd), path)
    with pytest.raises(CheckpointError, match="tied"):
        load_model(path, config=tiny())
    # one name of a tied pair is enough
    sd = dict(tiny_model.state_dict())
    del sd["downstream_head1.dpt.scratch.layer_rn.0.weight"]
    torch.save(_lightning(sd), path)
    model, report = load_model(path, config=tiny())
    s = model.downstream_head1.dpt.scratch
    assert s.layer_rn[0].weight is s.layer1_rn.weight


def test_unknown_content_and_missing_file(tmp_path):
    path = tmp_path / "junk.pt"
    torch.save({"hello": 1}, path)
    with pytest.raises(CheckpointError, match="unrecognised"):
        read_checkpoint(path)
    (tmp_path / "text.ckpt").write_text("not a checkpoint")
    with pytest.raises(CheckpointError):
        read_checkpoint(tmp_path / "text.ckpt")
    with pytest.raises(CheckpointError):
        read_checkpoint(tmp_path / "nope.ckpt")


def _dust3r_like(model: SIU3R, mast3r: bool) -> dict:
    sd, fresh = {}, {}
    for k, v in model.state_dict(keep_vars=True).items():
        if id(v) not in fresh:  # tied tensors (DPT layer_rn aliases) stay tied, as in DUSt3R's files
            fresh[id(v)] = torch.randn_like(v.detach()) if v.is_floating_point() else v.detach().clone()
        if k.startswith("backbone."):
            sd[k[len("backbone.") :]] = fresh[id(v)]
        elif k.startswith("downstream_head"):
            if k.endswith("dpt.head.4.weight"):
                sd[k] = torch.randn(4, *v.shape[1:])  # xyz + confidence
            elif k.endswith("dpt.head.4.bias"):
                sd[k] = torch.randn(4)
            else:
                sd[k] = fresh[id(v)]
    if mast3r:
        sd["mask_token"] = torch.zeros(1, 1, 128)
        sd["downstream_head1.head_local_features.fc1.weight"] = torch.zeros(3, 3)
    return sd


@pytest.mark.parametrize("mast3r", [False, True])
def test_dust3r_mapping(tmp_path, mast3r):
    torch.manual_seed(2)
    model = SIU3R(tiny())
    before_gs = model.gaussian_param_head1.dpt.head[4].weight.clone()
    before_adapter = model.adapter.level_embed.clone()
    sd = _dust3r_like(model, mast3r)
    path = tmp_path / "dust3r.pth"
    _save_with_foreign({"model": sd}, path, key="args")  # DUSt3R pickles its argparse namespace
    report = load_pretrained(model, path)
    assert report.format == ("mast3r" if mast3r else "dust3r")
    torch.testing.assert_close(model.backbone.enc_blocks[0].attn.qkv.weight, sd["enc_blocks.0.attn.qkv.weight"])
    torch.testing.assert_close(model.backbone.dec_blocks2[1].mlp.fc2.bias, sd["dec_blocks2.1.mlp.fc2.bias"])
    w = sd["downstream_head2.dpt.head.4.weight"]
    torch.testing.assert_close(model.downstream_head2.dpt.head[4].weight, w[:3])
    torch.testing.assert_close(model.downstream_head1.dpt.head[4].bias, sd["downstream_head1.dpt.head.4.bias"][:3])
    torch.testing.assert_close(model.gaussian_param_head1.dpt.head[4].weight, before_gs)
    torch.testing.assert_close(model.adapter.level_embed, before_adapter)
    assert any(k.startswith("gaussian_param_head1.") for k in report.missing)
    assert ("mask_token" in report.ignored) == mast3r
    with pytest.raises(CheckpointError, match="only part"):
        load_model(path, config=tiny())


def test_dust3r_without_second_decoder_copies_first(tmp_path):
    torch.manual_seed(3)
    model = SIU3R(tiny())
    sd = {k: v for k, v in _dust3r_like(model, False).items() if not k.startswith("dec_blocks2.")}
    path = tmp_path / "croco.pth"
    torch.save({"model": sd}, path)
    load_pretrained(model, path)
    torch.testing.assert_close(model.backbone.dec_blocks2[0].attn.qkv.weight, sd["dec_blocks.0.attn.qkv.weight"])


def test_coco_seg_mapping(tmp_path):
    torch.manual_seed(4)
    model = SIU3R(tiny())
    q_before = model.mask2former.model.transformer_module.queries_features.weight.clone()
    backbone_before = model.backbone.enc_blocks[0].attn.qkv.weight.clone()
    src = {}
    for k, v in model.state_dict().items():
        if k.startswith(("adapter.", "mask2former.")):
            src["model." + k] = torch.randn_like(v.float()).to(v.dtype) if v.is_floating_point() else v
    src["model.mask2former.class_predictor.weight"] = torch.randn(134, 64)
    src["model.mask2former.class_predictor.bias"] = torch.randn(134)
    src["model.mask2former.criterion.empty_weight"] = torch.ones(134)
    src["model.backbone.enc_blocks.0.attn.qkv.weight"] = torch.randn(576, 192)
    nq = 10
    qf = torch.randn(nq, 64)
    src["model.mask2former.model.transformer_module.queries_features.weight"] = qf
    src["model.mask2former.model.transformer_module.queries_embedder.weight"] = torch.randn(nq, 64)
    path = tmp_path / "coco.ckpt"
    _save_with_foreign({"state_dict": src}, path)
    report = load_pretrained(model, path)
    assert report.format == "coco-seg"
    tm = model.mask2former.model.transformer_module
    torch.testing.assert_close(tm.queries_features.weight[:nq], qf)
    torch.testing.assert_close(tm.queries_features.weight[nq:], q_before[nq:])
    torch.testing.assert_close(model.adapter.level_embed, src["model.adapter.level_embed"])
    torch.testing.assert_close(model.backbone.enc_blocks[0].attn.qkv.weight, backbone_before)
    assert model.mask2former.class_predictor.weight.shape[0] == 21
    assert "model.mask2former.class_predictor.weight" in report.ignored
    assert "model.backbone.enc_blocks.0.attn.qkv.weight" in report.ignored


def test_native_round_trip_and_conversion(tmp_path, tiny_model, inputs):
    native = tmp_path / "tiny.safetensors"
    save_native(tiny_model, native, provenance={"note": "test"})
    meta = read_metadata(native)
    assert meta["format"] == "siu3r-native" and json.loads(meta["config"])["name"] == "tiny"
    assert detect_format(native) == "native"
    model, report = load_model(native)  # config comes from the file
    assert model.cfg == tiny_model.cfg and report.missing == []
    with torch.no_grad():
        a, b = tiny_model(*inputs), model(*inputs)
    for name in ("means", "scales", "quats", "opacities", "sh", "class_logits", "mask_logits"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), msg=name)
    s = model.gaussian_param_head2.dpt.scratch
    assert s.layer_rn[3].weight is s.layer4_rn.weight
    # lightning -> native conversion, then refusing to overwrite
    src = tmp_path / "release.ckpt"
    _save_with_foreign(_lightning(tiny_model.state_dict()), src)
    dst = tmp_path / "converted.safetensors"
    report = convert_checkpoint(src, dst, config=tiny())
    assert report.format == "siu3r-lightning"
    prov = json.loads(read_metadata(dst)["provenance"])
    assert prov["source_format"] == "siu3r-lightning"
    model2, _ = load_model(dst)
    with torch.no_grad():
        torch.testing.assert_close(model2(*inputs).means, a.means)
    with pytest.raises(BadInputError):
        convert_checkpoint(src, dst, config=tiny())


def test_large_state_dict_layout_equals_release_manifest(official_fixture):
    """Key names, order, shapes and the 16 tied aliases of ``large`` equal the authors' manifest."""
    manifest = official_fixture.json("manifest.json")
    with torch.device("meta"):
        model = SIU3R(large())
    ours = [(k, list(v.shape)) for k, v in model.state_dict().items() if not k.startswith("text_referral.")]
    theirs = [(e["key"], e["shape"]) for e in manifest["entries"]]
    assert ours == theirs
    from siu3r_core.checkpoints import alias_groups

    groups = alias_groups(model)
    aliases = {e["key"]: e["alias_of"] for e in manifest["entries"] if "alias_of" in e}
    assert len(aliases) == 16
    for k, target in aliases.items():
        assert any(k in g and target in g for g in groups), k
    n_params = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("text_referral."))
    assert n_params == manifest["total_parameters"]
    assert "gaussian_adapter.sh_mask" not in model.state_dict()
    from siu3r_core.model.gaussian_adapter import GaussianAdapter

    expected = torch.tensor(manifest["non_persistent_buffers"]["gaussian_adapter.sh_mask"])
    torch.testing.assert_close(GaussianAdapter(4).sh_mask, expected)


@pytest.mark.slow
def test_truncated_init_file_is_exit_2(tmp_path):
    """An init-format safetensors cut short (an interrupted copy) is bad input wherever a checkpoint is taken."""
    from siu3r_core.checkpoints.native import save_init

    path = save_init({"enc.weight": torch.randn(64, 64)}, "dust3r", tmp_path / "init.safetensors")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    before = path.read_bytes()
    r = run_cli(
        "infer",
        str(ROOM / "view1.jpg"),
        str(ROOM / "view2.jpg"),
        "-c",
        str(path),
        "--out",
        str(tmp_path / "out"),
        "--quiet",
    )
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert path.read_bytes() == before and not (tmp_path / "out").exists()
