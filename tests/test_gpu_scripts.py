"""The GPU scripts of issue #17 stay runnable: their --dry-run (CPU, tiny sizes, the same code paths minus CUDA)
writes every figure key, with null + a reason where CUDA is absent."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHON": sys.executable, "OMP_NUM_THREADS": "2", "NUMBA_NUM_THREADS": "2"}
    return subprocess.run(
        ["bash", str(REPO / "scripts" / script), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )


def test_gpu_check_dry_run_writes_every_figure(tmp_path):
    out = tmp_path / "check"
    r = _run("gpu_check.sh", str(out), "--dry-run")
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((out / "gpu_check.json").read_text())
    assert (out / "gpu_check.log").read_text().count("section ") == 4
    assert rep["dry_run"] is True and rep["errors"] == {} and rep["environment"]["cuda_available"] is False
    # golden: the fixture figures need CUDA; the comparison code ran on the tiny self-reference
    g = rep["golden"]
    assert all(k in g and g[k] is None for k in ("two_views", "three_views", "bf16_label_agreement", "passed"))
    assert g["reason"] and g["dry_run_check"]["two_views"]["passed"] is True
    assert set(g["dry_run_check"]["three_views"]["max_rel_err"]) >= {"gauss_means_at_idx", "masks_queries_logits"}
    # render: the twin and numba really compared (float precision), gsplat null with a reason
    rd = rep["render"]
    assert rd["parity"]["torch_vs_numba"]["within_tolerance"] is True
    assert rd["parity"]["gsplat_vs_numba"] is None and rd["parity"]["gsplat_vs_torch"] is None
    assert rd["reasons"]["gsplat"] and rd["time_s"]["gsplat"] is None
    for backend in ("torch", "numba"):
        t = rd["time_s"][backend]
        assert t["forward"]["median_s"] > 0 and t["forward_backward"]["median_s"] > 0
    # infer and train: every figure key, null on the CPU, the dry run's own numbers alongside
    inf = rep["infer"]
    for k in ("forward_s", "lifting_s", "total_s", "peak_gpu_mem_gb", "forward_vs_paper", "total_vs_paper"):
        assert k in inf and inf[k] is None
        assert k in inf["dry_run_check"]
    assert inf["reason"] and inf["dry_run_check"]["total_s"] > 0 and inf["paper_s"] == 0.067
    tr = rep["train"]
    assert [(r_["batch"], r_["precision"]) for r_ in tr["rows"]] == [
        (b, p) for b in (8, 16, 32) for p in ("float32", "bf16")
    ]
    assert all(r_["steps_per_s"] is None and r_["samples_per_s"] is None for r_ in tr["rows"])
    assert tr["reason"] and all(r_["steps_per_s"] > 0 for r_ in tr["dry_run_check"])


def test_gpu_check_refuses_a_real_run_without_cuda(tmp_path):
    r = _run("gpu_check.sh", str(tmp_path / "x"))
    assert r.returncode == 2 and "no CUDA device" in r.stderr
    r = _run("gpu_check.sh")
    assert r.returncode == 2 and "usage" in r.stderr


def test_gpu_train_tiny_dry_run(tmp_path):
    out = tmp_path / "tiny"
    r = _run("gpu_train_tiny.sh", "1", str(out), "--dry-run")
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["recipe"] == "tiny-gpu" and summary["steps"] == 3 and summary["calibration_step_s"] > 0
    from safetensors.torch import load_file

    assert load_file(str(out / "candidate.safetensors"))
    for name in ("candidate", "bundled"):
        ev = json.loads((out / f"eval_{name}.json").read_text())
        assert ev["counts"]["samples"] == 1 and "psnr" in ev
    assert set(summary["comparison"]) >= {"psnr", "absrel", "context_miou"}
    assert all(set(v) == {"candidate", "bundled", "better"} for v in summary["comparison"].values())
