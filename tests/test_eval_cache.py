"""`siu3r eval` into a reused --out never reuses scores of another checkpoint or decoding."""

from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="module")
def other_checkpoint():
    """The bundled trained model: it scores very differently from the random tiny fixture."""
    from siu3r_core.predictor import default_checkpoint

    return default_checkpoint()


def _eval(cli, data, ckpt, out, *extra):
    r = cli(
        "eval",
        "--data",
        str(data),
        "-c",
        str(ckpt),
        "--limit",
        "1",
        "--no-text",
        "--out",
        str(out),
        "--json",
        "--quiet",
        *extra,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.slow
def test_reused_out_with_another_checkpoint_does_not_reuse_scores(
    cli, synthetic_data, tiny_checkpoint, other_checkpoint, tmp_path
):
    shared = tmp_path / "shared"
    a = _eval(cli, synthetic_data, tiny_checkpoint, shared)
    b_reused = _eval(cli, synthetic_data, other_checkpoint, shared)
    b_fresh = _eval(cli, synthetic_data, other_checkpoint, tmp_path / "fresh")
    assert b_reused["psnr"] == pytest.approx(b_fresh["psnr"])
    assert b_reused["absrel"] == pytest.approx(b_fresh["absrel"])  # deterministic since the SVD depth fit
    assert b_reused["context_miou"] == pytest.approx(b_fresh["context_miou"])
    assert b_reused["psnr"] != pytest.approx(a["psnr"])  # the two models really score differently
    # decoding is part of the key as well
    c_reused = _eval(cli, synthetic_data, tiny_checkpoint, shared, "--no-aggregation")
    c_fresh = _eval(cli, synthetic_data, tiny_checkpoint, tmp_path / "fresh2", "--no-aggregation")
    assert c_reused["context_miou"] == pytest.approx(c_fresh["context_miou"], nan_ok=True)
    assert len(list((shared / "cache").iterdir())) == 3


@pytest.mark.slow
def test_tampered_cache_fingerprint_is_refused(cli, synthetic_data, tiny_checkpoint, tmp_path):
    out = tmp_path / "ev"
    _eval(cli, synthetic_data, tiny_checkpoint, out)
    (manifest,) = list((out / "cache").glob("*/fingerprint.json"))
    fp = json.loads(manifest.read_text())
    fp["checkpoint_sha256"] = "0" * 64
    manifest.write_text(json.dumps(fp))
    r = cli(
        "eval",
        "--data",
        str(synthetic_data),
        "-c",
        str(tiny_checkpoint),
        "--limit",
        "1",
        "--no-text",
        "--out",
        str(out),
        "--quiet",
    )
    assert r.returncode == 2 and "different run" in r.stderr and "Traceback" not in r.stderr
