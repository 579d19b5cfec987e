"""Fast mode runs the chosen stages in bfloat16 and leaves the others (by default the label path) in float32."""

from __future__ import annotations

import pytest
import torch

from siu3r_core.model import SIU3R, tiny
from siu3r_core.model.siu3r import DEFAULT_FAST_STAGES, FAST_STAGE_NAMES


@pytest.fixture(scope="module")
def model_and_inputs():
    torch.manual_seed(0)
    model = SIU3R(tiny()).eval()
    g = torch.Generator().manual_seed(1)
    images = torch.rand(1, 2, 3, 64, 64, generator=g)
    k = torch.tensor([[1.1, 0, 0.5], [0, 1.1, 0.5], [0, 0, 1.0]]).expand(1, 2, 3, 3).contiguous()
    with torch.inference_mode():
        exact = model(images, k)
    return model, images, k, exact


def _run(model, images, k, stages):
    model.fast_stages = stages
    try:
        with torch.inference_mode():
            return model(images, k, fast=True)
    finally:
        model.fast_stages = DEFAULT_FAST_STAGES


def test_default_keeps_the_label_path_exact(model_and_inputs):
    model, images, k, exact = model_and_inputs
    assert "encoder" not in DEFAULT_FAST_STAGES and "query_decoder" not in DEFAULT_FAST_STAGES
    fast = _run(model, images, k, DEFAULT_FAST_STAGES)
    # encoder -> adapter -> query decoder stay float32: the segmentation is bit-identical to exact mode
    assert torch.equal(fast.class_logits, exact.class_logits)
    assert torch.equal(fast.mask_logits, exact.mask_logits)
    # the decoder and the DPT heads did run in bf16: geometry differs, but only at bf16 precision
    assert not torch.equal(fast.means, exact.means)
    rel = (fast.means - exact.means).norm() / exact.means.norm()
    assert rel < 0.05
    for t in (fast.means, fast.opacities, fast.sh, fast.class_logits, fast.mask_logits):
        assert t.dtype == torch.float32


def test_all_stages_in_bf16_change_the_segmentation_too(model_and_inputs):
    model, images, k, exact = model_and_inputs
    fast = _run(model, images, k, FAST_STAGE_NAMES)
    assert fast.mask_logits.dtype == torch.float32
    assert not torch.equal(fast.mask_logits, exact.mask_logits)
    # random tiny weights give small logits, so compare as a whole: still the same prediction, roughly
    a, b = fast.mask_logits.flatten(), exact.mask_logits.flatten()
    assert torch.corrcoef(torch.stack((a, b)))[0, 1] > 0.9


def test_no_fast_stage_is_exact(model_and_inputs):
    model, images, k, exact = model_and_inputs
    fast = _run(model, images, k, ())
    assert torch.equal(fast.means, exact.means) and torch.equal(fast.mask_logits, exact.mask_logits)


def test_unknown_stage_is_refused(model_and_inputs):
    model, images, k, _ = model_and_inputs
    with pytest.raises(ValueError, match="unknown fast stages"):
        _run(model, images, k, ("encoder", "everything"))


def test_meta_build_does_not_import_dynamo():
    """Building on the meta device (how checkpoints load) skips random init, whose meta normal_ imports dynamo."""
    import subprocess
    import sys

    code = (
        "import sys, torch\nfrom siu3r_core.model import SIU3R, tiny\nwith torch.device('meta'):\n"
        "    SIU3R(tiny())\nprint('torch._dynamo' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"
