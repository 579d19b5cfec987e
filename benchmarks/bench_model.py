#!/usr/bin/env python3
"""Benchmark the SIU3R network on CPU: ``large`` forward (exact and fast mode) and ``tiny`` forward / step.

* ``large``: the golden fixture input (2 views, 256x256), weights from a release-style checkpoint (generated
  from the fixture's synthetic state dict unless ``--checkpoint`` is given), loaded through the public loader
  (memory-mapped). One warm-up, then ``--repeats`` timed forwards: min / median wall time, process CPU time,
  and peak RSS of a fresh process (each mode runs in its own subprocess, so the numbers do not mix).
* fast mode (bf16 autocast): same timings plus its fidelity against the golden outputs (per-Gaussian label
  agreement, mean / depth errors, logit errors); the exact mode's fidelity is printed alongside.
* ``tiny``: 2 views at 256x256, forward (no grad) and forward + backward + optimizer step.

Usage::

    OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_model.py [--json] [--threads 2] [--checkpoint PATH]
    OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_model.py --profile [--fast] [--views 2] [--flops]

``--profile``: one ``large`` forward on the fixture (after a warm-up) with wall time per stage (module hooks),
then ``torch.profiler``'s operator table (self CPU time) and, with ``--flops``, FLOPs per top-level module
(``torch.utils.flop_counter``).

Numbers are reported, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "official_siu3r"  # the shipped cut


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _cpu() -> str:
    """The CPU as every figure is labelled (model, avx2 / avx512f / avx512_bf16 / amx, torch's kernels)."""
    from bench_cpu_paths import cpu_line

    return cpu_line()


# ----------------------------------------------------------------------------- workers (run in subprocesses)
def make_release_checkpoint(path: Path, fixture: Path) -> None:
    """Fixture state dict -> Lightning-style checkpoint (``model.`` prefixes) at ``path``."""
    import torch

    sys.path.insert(0, str(fixture))
    from make_state_dict import make_state_dict

    sd = make_state_dict(str(fixture / "manifest.json"))
    torch.save({"state_dict": {"model." + k: v for k, v in sd.items()}, "epoch": 0}, path)


def _fidelity(out, g) -> dict:
    import numpy as np
    import torch

    from siu3r_core.postprocess import gaussian_labels, panoptic_postprocess

    res = panoptic_postprocess(out.class_logits, out.mask_logits, target_size=out.image_size)
    sem, ins = gaussian_labels(res)
    # the full fixture has every Gaussian; the shipped cut has them at its index set gauss_idx
    full = "gauss_means" in g.files
    gi = slice(None) if full else torch.from_numpy(g["gauss_idx"])
    ref_means = torch.from_numpy(g["gauss_means" if full else "gauss_means_at_idx"])
    ref_opacities = torch.from_numpy(g["gauss_opacities" if full else "gauss_opacities_at_idx"])
    means, opacities = out.means[:, gi], out.opacities[:, gi]
    z, z_ref = means[..., 2], ref_means[..., 2]
    depth_rel = ((z - z_ref).abs() / z_ref.abs().clamp_min(1e-6)).flatten()
    return {
        "semantic_label_agreement": float((sem.numpy() == g["semantic_labels"]).mean()),
        "instance_label_agreement": float((ins.numpy() == g["instance_labels"]).mean()),
        "gaussians_compared": int(means.shape[1]),
        "means_max_abs_err": float((means - ref_means).abs().max()),
        "means_mean_abs_err": float((means - ref_means).abs().mean()),
        "depth_rel_err_median": float(depth_rel.median()),
        "depth_rel_err_p99": float(depth_rel.kthvalue(int(0.99 * depth_rel.numel())).values),
        "opacity_max_abs_err": float((opacities - ref_opacities).abs().max()),
        "class_logits_max_abs_err": float(np.abs(out.class_logits.numpy() - g["class_queries_logits"]).max()),
        "mask_logits_max_abs_err": float(np.abs(out.mask_logits.numpy() - g["masks_queries_logits"]).max()),
        "segments": [[s.id, s.label_id] for s in res[0].segments],
    }


def worker_large(checkpoint: str, mode: str, repeats: int, threads: int, fixture: Path) -> dict:
    import numpy as np
    import torch

    from siu3r_core.checkpoints import load_model

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    model, _ = load_model(checkpoint, "cpu")
    load_s = time.perf_counter() - t0
    g = np.load(fixture / "golden.npz")
    images, k = torch.from_numpy(g["input_images"]), torch.from_numpy(g["input_intrinsics"])
    fast = mode == "fast"
    walls, cpus = [], []
    with torch.inference_mode():
        out = model(images, k, fast=fast)  # warm-up
        for _ in range(repeats):
            w, c = time.perf_counter(), time.process_time()
            out = model(images, k, fast=fast)
            walls.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
    return {
        "load_s": load_s,
        "forward_min_s": min(walls),
        "forward_median_s": statistics.median(walls),
        "cpu_min_s": min(cpus),
        "peak_rss_mb": _peak_rss_mb(),
        "fidelity": _fidelity(out, g),
    }


def worker_tiny(repeats: int, threads: int, size: int) -> dict:
    import torch

    from siu3r_core.model import SIU3R, tiny

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = SIU3R(tiny())
    n_params = sum(p.numel() for p in model.parameters())
    images = torch.rand(1, 2, 3, size, size)
    k = torch.tensor([[1.2, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1.0]]).expand(1, 2, 3, 3).contiguous()
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)

    def step() -> None:
        out = model(images, k)
        loss = (
            out.means.square().mean()
            + out.opacities.mean()
            + out.sh.square().mean()
            + out.class_logits.logsumexp(-1).mean()
            + out.mask_logits.sigmoid().mean()
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    fwd, stp = [], []
    model.eval()
    with torch.no_grad():
        model(images, k)
        for _ in range(repeats):
            t = time.perf_counter()
            model(images, k)
            fwd.append(time.perf_counter() - t)
    model.train()
    step()
    for _ in range(repeats):
        t = time.perf_counter()
        step()
        stp.append(time.perf_counter() - t)
    return {
        "params": n_params,
        "forward_min_s": min(fwd),
        "forward_median_s": statistics.median(fwd),
        "step_min_s": min(stp),
        "step_median_s": statistics.median(stp),
        "peak_rss_mb": _peak_rss_mb(),
    }


_STAGES = {
    "encoder": lambda m: list(m.backbone.enc_blocks) + [m.backbone.patch_embed],
    "decoder": lambda m: list(m.backbone.dec_blocks) + list(m.backbone.dec_blocks2),
    "adapter": lambda m: [m.adapter],
    "pixel_decoder": lambda m: [m.mask2former.model.pixel_decoder],
    "transformer_decoder": lambda m: [m.mask2former.model.transformer_module],
    "pts3d_heads": lambda m: [m.downstream_head1, m.downstream_head2],
    "gaussian_heads": lambda m: [m.gaussian_param_head1, m.gaussian_param_head2],
    "gaussian_adapter": lambda m: [m.gaussian_adapter],
}


def profile_large(fixture: Path, fast: bool, views: int, flops: bool, ops: int, threads: int) -> None:
    """Print the per-stage wall times, the operator table and (optionally) FLOPs per module of one forward."""
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_vs_official import build_ours, fixture_inputs, fixture_state_dict

    torch.set_num_threads(threads)
    model = build_ours(fixture_state_dict(fixture))
    images, k = fixture_inputs(fixture, views)
    spent = {s: 0.0 for s in _STAGES}
    hooks = []
    with torch.inference_mode():
        model(images, k, fast=fast)  # warm-up
        for stage, mods in _STAGES.items():
            for mod in mods(model):

                def pre(mod, inp):
                    mod._bench_t0 = time.perf_counter()

                def post(mod, inp, out, stage=stage):
                    spent[stage] += time.perf_counter() - mod._bench_t0

                hooks += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
        t = time.perf_counter()
        model(images, k, fast=fast)
        total = time.perf_counter() - t
        for h in hooks:
            h.remove()
        print(
            f"{'fast' if fast else 'exact'} forward, {views} views: {total:.3f} s "
            f"(load average {os.getloadavg()[0]:.2f}) [{_cpu()}]"
        )
        for stage, v in spent.items():
            print(f"  {stage:20s} {v:7.3f} s  {100 * v / total:5.1f} %")
        print(f"  {'rest':20s} {total - sum(spent.values()):7.3f} s")
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            model(images, k, fast=fast)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=ops, max_name_column_width=40))
        if flops:
            from torch.utils.flop_counter import FlopCounterMode

            counter = FlopCounterMode(display=False)
            with counter:
                model(images, k, fast=fast)
            counts = counter.get_flop_counts()
            print(f"FLOPs {sum(counts['Global'].values()) / 1e9:.1f} G")
            for key, val in counts.items():
                if key.count(".") == 1:
                    print(f"  {key:40s} {sum(val.values()) / 1e9:8.1f} G")


# ----------------------------------------------------------------------------- driver
def _run_worker(args: list[str], timeout: int = 1800) -> dict:
    env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    proc = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, env=env, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"worker {args} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoint", help="release-style checkpoint (default: generated from the fixture)")
    ap.add_argument(
        "--fixture",
        default=str(FIXTURE),
        help="golden fixture directory (default: the shipped cut; the full one compares every Gaussian)",
    )
    ap.add_argument("--tiny-size", type=int, default=256)
    ap.add_argument("--skip-large", action="store_true")
    ap.add_argument("--skip-fast", action="store_true")
    ap.add_argument("--profile", action="store_true", help="profile one large forward (see the docstring)")
    ap.add_argument("--fast", action="store_true", help="with --profile: fast mode")
    ap.add_argument("--views", type=int, default=2, choices=[2, 3], help="with --profile")
    ap.add_argument("--flops", action="store_true", help="with --profile: FLOPs per module")
    ap.add_argument("--worker", choices=["large", "tiny", "make-ckpt"], help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="exact", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    fixture = Path(args.fixture)

    if args.profile:
        profile_large(fixture, args.fast, args.views, args.flops, 25, args.threads)
        return 0
    if args.worker == "make-ckpt":
        make_release_checkpoint(Path(args.checkpoint), fixture)
        print("{}")
        return 0
    if args.worker == "large":
        print(json.dumps(worker_large(args.checkpoint, args.mode, args.repeats, args.threads, fixture)))
        return 0
    if args.worker == "tiny":
        print(json.dumps(worker_tiny(args.repeats, args.threads, args.tiny_size)))
        return 0

    import torch

    result: dict = {"threads": args.threads, "cpu": _cpu(), "torch": torch.__version__, "nproc": os.cpu_count()}
    common = ["--threads", str(args.threads), "--repeats", str(args.repeats), "--fixture", str(fixture)]
    with tempfile.TemporaryDirectory(prefix="siu3r_bench_") as tmp:
        if not args.skip_large:
            ckpt = args.checkpoint
            if ckpt is None:
                ckpt = str(Path(tmp) / "release_like.ckpt")
                _run_worker(["--worker", "make-ckpt", "--checkpoint", ckpt, *common])
            exact = _run_worker(["--worker", "large", "--mode", "exact", "--checkpoint", ckpt, *common])
            result.update(
                large_forward_s=exact["forward_min_s"],
                large_forward_median_s=exact["forward_median_s"],
                large_cpu_s=exact["cpu_min_s"],
                large_peak_rss_mb=exact["peak_rss_mb"],
                large_load_s=exact["load_s"],
                large_fidelity=exact["fidelity"],
            )
            if not args.skip_fast:
                fast = _run_worker(["--worker", "large", "--mode", "fast", "--checkpoint", ckpt, *common])
                result.update(
                    fast_forward_s=fast["forward_min_s"],
                    fast_forward_median_s=fast["forward_median_s"],
                    fast_cpu_s=fast["cpu_min_s"],
                    fast_peak_rss_mb=fast["peak_rss_mb"],
                    fast_fidelity=fast["fidelity"],
                    fast_vs_exact_time=fast["forward_min_s"] / exact["forward_min_s"],
                )
    tiny = _run_worker(["--worker", "tiny", "--tiny-size", str(args.tiny_size), *common])
    result.update(
        tiny_params=tiny["params"],
        tiny_forward_s=tiny["forward_min_s"],
        tiny_forward_median_s=tiny["forward_median_s"],
        tiny_step_s=tiny["step_min_s"],
        tiny_step_median_s=tiny["step_median_s"],
        tiny_size=args.tiny_size,
    )
    try:
        result["load_average_1min"] = os.getloadavg()[0]
    except OSError:
        pass
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        cpu = f"  [{result['cpu']}]"
        for key, value in result.items():
            if isinstance(value, dict):
                print(f"{key}:{cpu}")
                for k2, v2 in value.items():
                    print(f"    {k2}: {v2:.4g}" if isinstance(v2, float) else f"    {k2}: {v2}")
            elif key.endswith("_s") or key.endswith("_time"):  # a figure: the CPU it was measured on beside it
                print(f"{key}: {value:.4g}{cpu}" if isinstance(value, float) else f"{key}: {value}{cpu}")
            else:
                print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
