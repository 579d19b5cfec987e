"""The GPU path in one run (issue #17): CUDA golden check, gsplat parity and speed, ``large`` infer timing against
the paper's 0.067 s, ``tiny`` training throughput. Writes ``OUTDIR/gpu_check.json`` (rewritten after every section,
so a run cut short keeps what it measured) and ``OUTDIR/gpu_check.log``.

Sections (every figure key is always present; a figure that could not be measured is null, with a reason):
- golden: the ``large`` model with the fixture's synthetic weights (tests/test_golden.py builds the same), run on
  CUDA in float32 on the 2- and 3-view golden inputs: max |ours - golden| / std(golden) per array against the same
  tolerances as the CPU test, label maps (<= 0.5 % of pixels may differ); then the same forward under bf16 autocast
  (the fast mode) and the fraction of pixels whose labels agree with the golden ones.
- render: 2 x 256^2 = 131,072 Gaussians (benchmarks/bench_render.py's scene) into one 256^2 view with gsplat
  (CUDA), our PyTorch twin (CUDA) and the numba renderer (CPU): forward and gradient agreement against numba, and
  min / median seconds per render (forward; forward + backward), CUDA-synchronised.
- infer: ``siu3r_core.predictor.Predictor`` with the ``large`` model (fixture weights, so the lifting has real
  segments to aggregate) on a 2-view 256^2 pair: network forward, lifting/aggregation and total predict() time
  after warm-up, CUDA-synchronised, peak GPU memory; ratios to the paper's 0.067 s and ~4 GB.
- train: ``tiny`` (the recipe's 128^2) through the real ``siu3r_core.train.loop.train`` at batch 8/16/32, float32
  and bf16 autocast: steps/s and samples/s from the loop's own per-step timer (data loading excluded), peak memory.

``--dry-run`` runs on CPU with tiny sizes and a few steps through the same code: golden compares the ``tiny``
model on CUDA-less CPU against its own float32 reference (exercising the comparison, bf16 via CPU autocast), the
render section compares the twin with numba (gsplat skipped when absent), infer and train use ``tiny`` at 64^2.
The figure keys then hold null + reason; what the dry run computed is under each section's ``dry_run_check``.

Usage: python benchmarks/gpu_check.py OUTDIR [--dry-run] [--fixture DIR] [--budget-s 450]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
PAPER_INFER_S = 0.067  # 2 views, supplementary Table "different numbers of input views"
PAPER_INFER_VRAM_GB = 4.0
TIGHT, LOOSE, LABEL_FRACTION = 1e-4, 1e-3, 0.005  # as tests/test_golden.py
# rendering tolerances: gsplat as tests/test_render_gsplat.py (mean < tol/4, p99 < 4 tol: alpha clamp 0.999 and
# whole-tile evaluation), the twin as tests/test_render.py (float32, atol 1e-5); gradients: relative L2 error
RENDER_TOL = {
    "gsplat": {"rgb": 2e-2, "alpha": 2e-2, "depth_acc": 6e-2, "grad_rel_l2": 0.2},
    "torch": {"rgb": 1e-5, "alpha": 1e-5, "depth_acc": 4e-5, "grad_rel_l2": 1e-3},
}
GOLDEN_KEYS = (
    ("gauss_means_at_idx", TIGHT),
    ("gauss_scales_at_idx", TIGHT),
    ("gauss_rotations_at_idx", TIGHT),
    ("gauss_opacities_at_idx", TIGHT),
    ("gauss_covariances_at_idx", LOOSE),
    ("gauss_harmonics_at_idx", TIGHT),
    ("m2f_decoder_last_hidden_state", LOOSE),
    ("class_queries_logits", LOOSE),
    ("masks_queries_logits", LOOSE),
)
LABEL_KEYS = ("seg_segmentation", "semantic_labels", "instance_labels")
TRAIN_ROWS_FULL = [(b, p) for b in (8, 16, 32) for p in ("float32", "bf16")]
TRAIN_ROWS_DRY = [(b, p) for b in (1, 2) for p in ("float32", "bf16")]

log = logging.getLogger("gpu_check")


# ------------------------------------------------------------------------------------------------ helpers
def _sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _timed(fn, device: str, runs: int, warmup: int) -> dict:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        _sync(device)
        t = time.perf_counter()
        fn()
        _sync(device)
        ts.append(time.perf_counter() - t)
    return {"min_s": round(min(ts), 5), "median_s": round(statistics.median(ts), 5), "runs": runs, "warmup": warmup}


def _peak_reset(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()


def _peak_gb(device: str) -> float | None:
    import torch

    if device.startswith("cuda"):
        return round(torch.cuda.max_memory_allocated() / 2**30, 3)
    return None


def _nulls(keys, reason: str) -> dict:
    return {**{k: None for k in keys}, "reason": reason}


# ------------------------------------------------------------------------------------------------ golden
def golden_arrays(out, gauss_idx) -> dict:
    """The compared arrays of one forward, named and laid out as in the fixture (batch 1)."""
    import torch

    from siu3r_core.postprocess import gaussian_labels, panoptic_postprocess

    gi = torch.as_tensor(gauss_idx, device=out.means.device)
    arrs = {
        "gauss_means_at_idx": out.means[:, gi],
        "gauss_scales_at_idx": out.scales[:, gi],
        "gauss_rotations_at_idx": out.quats[:, gi][..., [1, 2, 3, 0]],
        "gauss_opacities_at_idx": out.opacities[:, gi],
        "gauss_covariances_at_idx": out.covariances[:, gi],
        "gauss_harmonics_at_idx": out.sh[:, gi].transpose(-1, -2),
        "m2f_decoder_last_hidden_state": out.query_states,
        "class_queries_logits": out.class_logits,
        "masks_queries_logits": out.mask_logits,
    }
    arrs = {k: v.detach().float().cpu().numpy() for k, v in arrs.items()}
    h, w = out.image_size
    res = panoptic_postprocess(
        out.class_logits.detach().float().cpu(),
        out.mask_logits.detach().float().cpu(),
        target_size=(h, w),
        with_query_class_probs=True,
    )
    sem, ins = gaussian_labels(res)
    arrs.update(
        {
            "seg_segmentation": res[0].segmentation.numpy(),
            "semantic_labels": sem.numpy(),
            "instance_labels": ins.numpy(),
        }
    )
    return arrs


def compare_golden(ours: dict, ref) -> dict:
    import numpy as np

    rel, failures, labels = {}, [], {}
    for name, tol in GOLDEN_KEYS:
        r = np.asarray(ref[name])
        o = ours[name].reshape(r.shape)
        # the shipped fixture stores subsets; std/<key> is the std of the full array the tests scale by
        std = float(ref["std/" + name]) if "std/" + name in ref else float(r.std())
        rel[name] = float(np.abs(o.astype(np.float64) - r).max() / max(std, 1e-12))
        if not rel[name] <= tol:
            failures.append(f"{name}: rel err {rel[name]:.2e} > {tol:.0e}")
    for name in LABEL_KEYS:
        r = np.asarray(ref[name])
        labels[name] = float((ours[name].reshape(r.shape) != r).mean())
        if labels[name] > LABEL_FRACTION:
            failures.append(f"{name}: {labels[name]:.3%} of pixels differ")
    return {
        "passed": not failures,
        "max_rel_err": {k: float(f"{v:.3e}") for k, v in rel.items()},
        "label_mismatch_fraction": labels,
        "failures": failures,
    }


def label_agreement(ours: dict, ref) -> dict:
    import numpy as np

    return {k: float((ours[k].reshape(np.asarray(ref[k]).shape) == np.asarray(ref[k])).mean()) for k in LABEL_KEYS}


def _forward(model, images, intr, device: str, bf16: bool):
    import torch

    with torch.no_grad(), torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=bf16):
        return model(images.to(device), intr.to(device))


def build_golden_model(fixture: Path, device: str):
    """The fixture's synthetic weights (official key names) mapped into our ``large`` model on ``device``."""
    import torch

    from siu3r_core.checkpoints import apply_state_dict
    from siu3r_core.checkpoints.official import map_official_state_dict
    from siu3r_core.classes import SCANNET20
    from siu3r_core.model.configs import large
    from siu3r_core.model.siu3r import SIU3R

    sys.path.insert(0, str(fixture))
    try:
        from make_state_dict import make_state_dict
    finally:
        sys.path.remove(str(fixture))
    raw = make_state_dict(str(fixture / "manifest_multi.json"))
    sd, ignored = map_official_state_dict(raw, prefixed=False)
    del raw
    with torch.device("meta"):
        model = SIU3R(large())
    report = apply_state_dict(model, sd, "siu3r-state-dict", path=None, assign=True, ignored=ignored)
    model.materialize_(torch.device("cpu"))  # the adopted tensors are CPU tensors; .to() keeps the tied ones tied
    model.to(device)
    model.classes = SCANNET20
    return model.eval(), report


def section_golden(device: str, dry: bool, fixture: Path, state: dict) -> dict:
    import numpy as np
    import torch

    keys = ("two_views", "three_views", "bf16_label_agreement", "passed")
    if dry:
        # the same comparison code on CPU: tiny model, random inputs, its own float32 outputs as the reference
        import dataclasses

        from siu3r_core.model.configs import tiny
        from siu3r_core.model.siu3r import SIU3R

        torch.manual_seed(0)
        model = SIU3R(dataclasses.replace(tiny(), image_size=(64, 64))).eval()
        check = {}
        for name, v in (("two_views", 2), ("three_views", 3)):
            g = torch.Generator().manual_seed(v)
            images = torch.rand(1, v, 3, 64, 64, generator=g)
            intr = torch.tensor([[0.9, 0, 0.5], [0, 0.9, 0.5], [0, 0, 1.0]]).expand(1, v, 3, 3).contiguous()
            gi = np.arange(0, v * 64 * 64, 97)
            ref = golden_arrays(_forward(model, images, intr, "cpu", False), gi)
            ours = golden_arrays(_forward(model, images, intr, device, False), gi)
            check[name] = compare_golden(ours, ref)
            check[f"bf16_{name}"] = label_agreement(golden_arrays(_forward(model, images, intr, device, True), gi), ref)
        return {
            **_nulls(keys, "dry run: no CUDA golden check (the fixture's large model runs only on a GPU)"),
            "dry_run_check": check,
        }
    if not (fixture / "golden.npz").is_file():
        return _nulls(keys, f"golden fixture not found at {fixture} (pass --fixture)")
    t = time.perf_counter()
    model, report = build_golden_model(fixture, device)
    res: dict = {
        "build_s": round(time.perf_counter() - t, 1),
        "loaded_tensors": len(report.loaded),
        "bf16_label_agreement": {},
    }
    for name, npz in (("two_views", "golden.npz"), ("three_views", "golden_3view.npz")):
        g = np.load(fixture / npz)
        images, intr = torch.from_numpy(g["input_images"]), torch.from_numpy(g["input_intrinsics"])
        res[name] = compare_golden(golden_arrays(_forward(model, images, intr, device, False), g["gauss_idx"]), g)
        res["bf16_label_agreement"][name] = label_agreement(
            golden_arrays(_forward(model, images, intr, device, True), g["gauss_idx"]), g
        )
        log.info("golden %s: passed=%s %s", name, res[name]["passed"], res[name]["failures"])
    res["passed"] = res["two_views"]["passed"] and res["three_views"]["passed"]
    res["reason"] = None
    state["golden_model"] = model  # reused by the infer section (real segments for the lifting)
    return res


# ------------------------------------------------------------------------------------------------ render
def _render_all(backend: str, scene: dict, viewmats, Ks, size: int, device: str, weights: dict):
    """Forward outputs and the gradients of a fixed random linear loss, on ``device``."""

    from siu3r_core.render import rasterize

    params = {k: v.to(device).clone().requires_grad_() for k, v in scene.items()}
    out = rasterize(
        params["means"],
        params["quats"],
        params["scales"],
        params["opacities"],
        params["sh"],
        viewmats.to(device),
        Ks.to(device),
        size,
        size,
        backend=backend,
    )
    loss = sum((getattr(out, k) * w.to(device)).sum() for k, w in weights.items())
    loss.backward()
    fwd = {k: getattr(out, k).detach().cpu() for k in ("rgb", "alpha", "depth_acc")}
    grads = {k: p.grad.detach().cpu() for k, p in params.items()}
    return fwd, grads, out.backend


def _agreement(a: dict, ref: dict, ga: dict, gref: dict, tol: dict) -> dict:
    import torch

    res, ok = {}, True
    for k in ("rgb", "alpha", "depth_acc"):
        d = (a[k] - ref[k]).abs().flatten().double()
        mean, p99, mx = float(d.mean()), float(torch.quantile(d, 0.99)), float(d.max())
        res[k] = {"mean_abs": mean, "p99_abs": p99, "max_abs": mx}
        if tol is RENDER_TOL["gsplat"]:
            ok &= mean < tol[k] / 4 and p99 < 4 * tol[k]
        else:
            ok &= mx <= tol[k]
    for k in ga:
        num, den = float((ga[k] - gref[k]).double().norm()), float(gref[k].double().norm())
        res[f"grad_{k}_rel_l2"] = num / max(den, 1e-30)
        ok &= res[f"grad_{k}_rel_l2"] <= tol["grad_rel_l2"]
    res["within_tolerance"] = bool(ok)
    return res


def section_render(device: str, dry: bool, state: dict) -> dict:
    import torch
    from bench_render import make_scene

    from siu3r_core.render.gsplat_backend import gsplat_available

    size = 24 if dry else 256
    scene, viewmats, Ks = make_scene(size)
    n = scene["means"].shape[0]
    g = torch.Generator().manual_seed(3)
    weights = {
        "rgb": torch.rand(1, size, size, 3, generator=g),
        "alpha": torch.rand(1, size, size, generator=g),
        "depth_acc": 0.1 * torch.rand(1, size, size, generator=g),
    }
    res: dict = {
        "gaussians": n,
        "size": size,
        "tolerance": RENDER_TOL,
        "parity": {"gsplat_vs_numba": None, "torch_vs_numba": None, "gsplat_vs_torch": None},
        "time_s": {"gsplat": None, "torch": None, "numba": None},
        "reasons": {},
    }
    runs, warm = (2, 1) if dry else (5, 2)
    cuda = device.startswith("cuda")
    have_gsplat = cuda and gsplat_available()
    if not have_gsplat:
        res["reasons"]["gsplat"] = "no CUDA device" if not cuda else "gsplat is not installed"
    build = state.pop("gsplat_build", None)
    if build is not None:
        t = time.perf_counter()
        rc = build.wait()
        res["gsplat_build_wait_s"] = round(time.perf_counter() - t, 1)
        res["gsplat_build_total_s"] = round(time.perf_counter() - state["t_start"], 1)
        if rc != 0:
            have_gsplat = False
            res["reasons"]["gsplat"] = f"gsplat's CUDA build failed (exit {rc}; see gsplat_build.log)"
    ref_f, ref_g, _ = _render_all("numba", scene, viewmats, Ks, size, "cpu", weights)
    outs = {"numba": (ref_f, ref_g)}
    for backend, dev in (("torch", device), ("gsplat", device)):
        if backend == "gsplat" and not have_gsplat:
            continue
        t = time.perf_counter()
        f, gr, used = _render_all(backend, scene, viewmats, Ks, size, dev, weights)
        if backend == "gsplat":
            res["gsplat_first_call_s"] = round(time.perf_counter() - t, 2)  # kernel compile / cache load
        assert used == backend, (used, backend)
        outs[backend] = (f, gr)
        res["parity"][f"{backend}_vs_numba"] = _agreement(f, ref_f, gr, ref_g, RENDER_TOL[backend])
    if "gsplat" in outs:
        res["parity"]["gsplat_vs_torch"] = _agreement(
            outs["gsplat"][0], outs["torch"][0], outs["gsplat"][1], outs["torch"][1], RENDER_TOL["gsplat"]
        )
    else:
        res["reasons"]["gsplat_vs_torch"] = res["reasons"]["gsplat"]
    if not cuda:
        res["reasons"]["torch"] = "no CUDA device: the twin ran on the CPU"

    from siu3r_core.render import rasterize

    for backend in ("numba", "torch", "gsplat"):
        if backend not in outs:
            continue
        dev = "cpu" if backend == "numba" else device
        sc = {k: v.to(dev) for k, v in scene.items()}
        vm, kk = viewmats.to(dev), Ks.to(dev)
        params = {k: v.clone().requires_grad_() for k, v in sc.items()}

        def fwd():
            with torch.no_grad():
                rasterize(
                    sc["means"],
                    sc["quats"],
                    sc["scales"],
                    sc["opacities"],
                    sc["sh"],
                    vm,
                    kk,
                    size,
                    size,
                    backend=backend,
                )

        def fwd_bwd():
            out = rasterize(
                params["means"],
                params["quats"],
                params["scales"],
                params["opacities"],
                params["sh"],
                vm,
                kk,
                size,
                size,
                backend=backend,
            )
            (out.rgb.square().sum() + out.depth.sum() + out.alpha.sum()).backward()
            for p in params.values():
                p.grad = None

        res["time_s"][backend] = {
            "device": dev,
            "forward": _timed(fwd, dev, runs, warm),
            "forward_backward": _timed(fwd_bwd, dev, runs, warm),
        }
        log.info("render %s: %s", backend, res["time_s"][backend])
    if dry:
        res["dry_run_check"] = {"sizes": "dry run: 2 x 24^2 Gaussians, 24^2 image", "torch_on": device}
    return res


# ------------------------------------------------------------------------------------------------ infer
def _example_pair() -> list[Path]:
    ex = REPO / "examples"
    for d in sorted(p for p in ex.iterdir() if p.is_dir()):
        imgs = sorted(d.glob("*.jpg")) + sorted(d.glob("*.png"))
        if len(imgs) >= 2:
            return imgs[:2]
    raise RuntimeError("no example scene with two images under examples/")


def section_infer(device: str, dry: bool, state: dict, tmp: Path) -> dict:
    import torch

    from siu3r_core.checkpoints import save_native
    from siu3r_core.lifting import lift
    from siu3r_core.predictor import Predictor

    keys = ("forward_s", "lifting_s", "total_s", "peak_gpu_mem_gb", "forward_vs_paper", "total_vs_paper")
    model = state.pop("golden_model", None)
    if model is None:
        import dataclasses

        from siu3r_core.model.configs import large, tiny
        from siu3r_core.model.siu3r import SIU3R

        torch.manual_seed(0)
        model = SIU3R(dataclasses.replace(tiny(), image_size=(64, 64)) if dry else large())
    ckpt = tmp / "infer_model.safetensors"
    save_native(model.cpu() if not dry else model, ckpt)
    del model
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
    pred = Predictor(ckpt, device)
    images = _example_pair()
    runs, warm = (2, 1) if dry else (10, 3)
    h, w = pred.cfg.image_size
    prep = pred.prepare(images)
    K = prep.K_model.clone()
    K[:, 0] /= w
    K[:, 1] /= h
    x, k = prep.images[None].to(device), K[None].to(device)
    _peak_reset(device)

    @torch.no_grad()
    def forward():
        state["out"] = pred.model(x, k)

    fwd = _timed(forward, device, runs, warm)
    out = state.pop("out")
    gaussians = out.gaussians(0).to("cpu")
    cams, _ = pred._estimate_cameras(gaussians, prep.K_model, w, h, len(images))
    lifting = _timed(
        lambda: lift(out.class_logits[0], out.mask_logits[0], gaussians, cams, pred.class_table, pred.lifting),
        device,
        runs,
        warm,
    )
    kept = int(
        len(lift(out.class_logits[0], out.mask_logits[0], gaussians, cams, pred.class_table, pred.lifting).kept_queries)
    )
    total = _timed(lambda: pred.predict(images), device, runs, warm)
    peak = _peak_gb(device)
    res = {
        "model": pred.cfg.name if hasattr(pred.cfg, "name") else None,
        "image_size": [h, w],
        "views": 2,
        "kept_queries": kept,
        "paper_s": PAPER_INFER_S,
        "paper_vram_gb": PAPER_INFER_VRAM_GB,
        "forward": fwd,
        "lifting": lifting,
        "total": total,
    }
    figures = {
        "forward_s": fwd["median_s"],
        "lifting_s": lifting["median_s"],
        "total_s": total["median_s"],
        "peak_gpu_mem_gb": peak,
        "forward_vs_paper": round(fwd["median_s"] / PAPER_INFER_S, 3),
        "total_vs_paper": round(total["median_s"] / PAPER_INFER_S, 3),
        "reason": None,
    }
    log.info("infer: %s", figures)
    if dry:
        return {
            **res,
            **_nulls(keys, "dry run: tiny model on the CPU, not the large model on a GPU"),
            "dry_run_check": figures,
        }
    return {**res, **figures}


# ------------------------------------------------------------------------------------------------ train
def section_train(device: str, dry: bool, state: dict, tmp: Path) -> dict:

    from siu3r_core.data.synthetic.generate import SyntheticConfig, generate_dataset
    from siu3r_core.train import loop
    from siu3r_core.train.config import load_train_config

    size = 64 if dry else 128
    data = tmp / "train_data"
    t = time.perf_counter()
    generate_dataset(data, SyntheticConfig(num_scenes=3 if dry else 4, seed=11, size=size, frames=24, val_scenes=1))
    res: dict = {"model": "tiny", "image_size": size, "data_s": round(time.perf_counter() - t, 1), "rows": []}
    warm, steps = (1, 2) if dry else (2, 6)
    for batch, prec in TRAIN_ROWS_DRY if dry else TRAIN_ROWS_FULL:
        cfg = load_train_config(
            "tiny",
            {
                "image_size": size,
                "batch_size": batch,
                "steps": warm + steps,
                "amp": prec == "bf16",
                "val_every": 0,
                "log_every": 1,
                "checkpoint_every": 10**6,
                "num_workers": 0 if dry else 4,
                **({"mask_points": 1024, "num_extra_targets": 1} if dry else {}),
            },
        )
        _peak_reset(device)
        run = tmp / f"train_b{batch}_{prec}"
        loop.train(cfg, data, run, overwrite=True, device=device)
        recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        step_s = [r["step_s"] for r in recs if "step_s" in r][warm:]
        med = statistics.median(step_s)
        row = {
            "batch": batch,
            "precision": prec,
            "autocast_active": prec == "bf16" and device.startswith("cuda"),
            "steps_per_s": round(1.0 / med, 3),
            "samples_per_s": round(batch / med, 2),
            "step_s_median": round(med, 4),
            "peak_gpu_mem_gb": _peak_gb(device),
            "skipped_steps": sum(bool(r.get("skipped")) for r in recs),
        }
        res["rows"].append(row)
        log.info("train %s", row)
    if dry:
        rows = res.pop("rows")
        res.update(
            {
                "rows": [
                    {"batch": b, "precision": p, "steps_per_s": None, "samples_per_s": None, "peak_gpu_mem_gb": None}
                    for b, p in TRAIN_ROWS_FULL
                ],
                "reason": "dry run: tiny sizes on the CPU (bf16 autocast is CUDA-only in the loop)",
                "dry_run_check": rows,
            }
        )
    else:
        res["reason"] = None
    return res


# ------------------------------------------------------------------------------------------------ main
def environment(device: str) -> dict:
    import numpy
    import torch

    from siu3r_core.render.gsplat_backend import gsplat_available

    env = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "cuda_available": torch.cuda.is_available(),
        "torch_cuda": torch.version.cuda,
        "device": device,
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "gsplat": None,
        "numba": None,
        "host": platform.node(),
    }
    try:
        import gsplat

        env["gsplat"] = getattr(gsplat, "__version__", "installed") if gsplat_available() else None
    except ImportError:
        pass
    try:
        import numba

        env["numba"] = numba.__version__
    except ImportError:
        pass
    try:
        env["nvcc"] = (
            subprocess.run(["nvcc", "--version"], capture_output=True, text=True, timeout=30)
            .stdout.strip()
            .splitlines()[-1]
        )
    except (OSError, subprocess.SubprocessError, IndexError):
        env["nvcc"] = None
    return env


SECTIONS = ("golden", "render", "infer", "train")
# every figure key of each section, present (null) even when a section fails or is skipped
SKELETON = {
    "golden": ("two_views", "three_views", "bf16_label_agreement", "passed"),
    "render": ("parity", "time_s"),
    "infer": ("forward_s", "lifting_s", "total_s", "peak_gpu_mem_gb", "forward_vs_paper", "total_vs_paper"),
    "train": ("rows",),
}


def start_gsplat_build(outdir: Path) -> subprocess.Popen | None:
    """Compile gsplat's CUDA kernels (a JIT build on first import) in the background while the golden section
    runs; the render section waits for it. Sm 9.0 only (H100) unless TORCH_CUDA_ARCH_LIST says otherwise."""
    from siu3r_core.render.gsplat_backend import gsplat_available

    if not gsplat_available():
        return None
    env = {
        **os.environ,
        "TORCH_CUDA_ARCH_LIST": os.environ.get("TORCH_CUDA_ARCH_LIST", "9.0"),
        "MAX_JOBS": os.environ.get("MAX_JOBS", "12"),
    }
    fh = open(outdir / "gsplat_build.log", "w")
    return subprocess.Popen(
        [sys.executable, "-c", "from gsplat.cuda._backend import _C; assert _C is not None"],
        stdout=fh,
        stderr=subprocess.STDOUT,
        env=env,
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--dry-run", action="store_true", help="CPU, tiny sizes, a few steps (CI)")
    ap.add_argument("--fixture", type=Path, default=REPO / "tests" / "fixtures" / "official_siu3r")
    ap.add_argument("--budget-s", type=float, default=450.0, help="skip the remaining sections after this")
    ap.add_argument("--sections", default=",".join(SECTIONS))
    args = ap.parse_args(argv)

    import torch

    args.outdir.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(message)s",
        handlers=[logging.FileHandler(args.outdir / "gpu_check.log", mode="w"), logging.StreamHandler(sys.stderr)],
    )
    if not args.dry_run and not torch.cuda.is_available():
        print("error: no CUDA device (use --dry-run on a CPU machine)", file=sys.stderr)
        return 2
    device = "cpu" if args.dry_run else "cuda"
    torch.manual_seed(0)
    t0 = time.perf_counter()
    report: dict = {
        "schema": 1,
        "dry_run": args.dry_run,
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "environment": environment(device),
        "sections_s": {},
        "errors": {},
    }
    for name in SECTIONS:
        report[name] = _nulls(SKELETON[name], "not run")
    out_json = args.outdir / "gpu_check.json"

    def write() -> None:
        tmpf = out_json.with_suffix(".json.tmp")
        tmpf.write_text(json.dumps(report, indent=1, default=str))
        os.replace(tmpf, out_json)

    write()
    state: dict = {"t_start": t0}
    if not args.dry_run:
        state["gsplat_build"] = start_gsplat_build(args.outdir)
    wanted = [s for s in args.sections.split(",") if s]
    with tempfile.TemporaryDirectory(prefix="gpu_check_") as tmp_s:
        tmp = Path(tmp_s)
        for name in SECTIONS:
            if name not in wanted:
                report[name]["reason"] = "not selected (--sections)"
                continue
            if time.perf_counter() - t0 > args.budget_s:
                report[name]["reason"] = f"skipped: the {args.budget_s:.0f} s budget was spent"
                continue
            log.info("section %s ...", name)
            ts = time.perf_counter()
            try:
                if name == "golden":
                    report[name] = section_golden(device, args.dry_run, args.fixture, state)
                elif name == "render":
                    report[name] = section_render(device, args.dry_run, state)
                elif name == "infer":
                    report[name] = section_infer(device, args.dry_run, state, tmp)
                else:
                    report[name] = section_train(device, args.dry_run, state, tmp)
            except Exception as exc:  # noqa: BLE001 - one broken section must not lose the others' numbers
                log.error("section %s failed:\n%s", name, traceback.format_exc())
                report["errors"][name] = f"{type(exc).__name__}: {exc}"
                report[name] = _nulls(SKELETON[name], f"failed: {type(exc).__name__}: {exc}")
            report["sections_s"][name] = round(time.perf_counter() - ts, 1)
            if device.startswith("cuda"):
                torch.cuda.empty_cache()
            write()
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    write()
    log.info("wrote %s (%.1f s)", out_json, report["wall_s"])
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
