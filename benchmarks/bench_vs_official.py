#!/usr/bin/env python3
"""Time our ``large`` model against the authors' code in one process, on the golden fixture's weights and inputs.

With ``--official-src DIR`` (a checkout of ``WU-CVGL/SIU3R`` at commit 25be0ad that you provide; nothing of it is
part of this project) the authors' model is built as ``shared/fixtures/official_siu3r/README.md`` describes:
``configs/main.yaml`` with its ``defaults`` list dropped, through their ``load_typed_root_config`` (only
``HydraConfig.get()`` replaced by a stand-in giving an output dir), then ``SIU3RModel`` (2 views) or
``SIU3RMultiViewModel`` (3 views) with the fixture's deterministic weights (``make_state_dict.py``).
Their model is built on the meta device and adopts the generated tensors (``assign=True``); our model adopts the
*same* tensors, so both share one copy of the 2.6 GB of weights. Their one non-persistent buffer
(``gaussian_adapter.sh_mask``) comes from rebuilding that small module with their own constructor.

Each variant is warmed up, then the variants run alternately (official, exact, fast, official, ...), so a noisy
machine slows all of them alike. Timed: the authors' whole ``forward(images, K, enable_query_class_logit_lift=True)``
(network + their panoptic post-processing + label lifting) against ours doing the same work
(``model(...)``, :func:`panoptic_postprocess` with per-query class probabilities, :func:`gaussian_labels`).
Reported: min / median per variant, the ratios of those, peak RSS of the process (all variants together), and
the numeric agreement with the official outputs (max |Δ| on Gaussian means / opacities / class and mask logits,
semantic and instance label agreement), plus fast-vs-exact label agreement.

Without ``--official-src`` only our exact and fast modes run (and the output says so). ``--fast-stages`` adds
fast-mode variants with other sets of bf16 stages (the trade-off table of docs/MODEL.md).

The authors' code needs ``transformers`` (4.53), ``einops``, ``jaxtyping``, ``dacite``, ``omegaconf``,
``hydra-core`` and ``rootutils``, none of which this project depends on: put them in a separate directory and pass
it with ``--official-deps DIR`` (prepended to ``sys.path``), e.g.
``pip install --target DIR transformers==4.53.0 "huggingface-hub<1" "tokenizers<0.22" regex einops jaxtyping
wadler_lindig dacite omegaconf hydra-core antlr4-python3-runtime==4.9.3 rootutils python-dotenv --no-deps``.
Their model imports neither torchvision nor a CUDA extension on this path (``curope`` is missing, so their RoPE
falls back to its pure-PyTorch class, as when the fixture was made): no shim is needed.

Usage::

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=src python benchmarks/bench_vs_official.py \\
        --official-src /tmp/official_src --official-deps /tmp/official_deps [--views 2 3] [--repeats 3] [--json]

Numbers are reported, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads  # noqa: E402
from bench_cpu_paths import cpu_line  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "official_siu3r"


# ----------------------------------------------------------------------------- weights and inputs
def fixture_state_dict(fixture: Path) -> dict:
    """The fixture's 1661-tensor multi-view state dict (the 1660 shared tensors equal the 2-view dict's)."""
    sys.path.insert(0, str(fixture))
    try:
        from make_state_dict import make_state_dict
    finally:
        sys.path.remove(str(fixture))
    return make_state_dict(str(fixture / "manifest_multi.json"))


def fixture_inputs(fixture: Path, views: int):
    import numpy as np
    import torch

    g = np.load(fixture / ("golden.npz" if views == 2 else "golden_3view.npz"))
    return torch.from_numpy(g["input_images"]), torch.from_numpy(g["input_intrinsics"])


# ----------------------------------------------------------------------------- the authors' model
def build_official(src: Path, sd: dict, views: int):
    """The authors' model for ``views`` views, its weights adopted from ``sd`` (shared, not copied)."""
    import torch

    if str(src) not in sys.path:
        sys.path.insert(0, str(src))
    import hydra.core.hydra_config as hydra_config
    from omegaconf import OmegaConf

    class _HydraStandIn:  # bind_cfg only reads HydraConfig.get().runtime.output_dir
        @staticmethod
        def get():
            return types.SimpleNamespace(runtime=types.SimpleNamespace(output_dir=str(src / "outputs")))

    hydra_config.HydraConfig = _HydraStandIn
    from src.config import load_typed_root_config

    cfg = OmegaConf.load(src / "configs" / ("main.yaml" if views == 2 else "main_multi.yaml"))
    cfg.pop("defaults", None)
    model_cfg = load_typed_root_config(cfg).pipeline.model
    with contextlib.redirect_stdout(sys.stderr):  # keep --json output clean
        if views == 2:
            from src.models.model import SIU3RModel as Model
        else:
            from src.models.model_multi import SIU3RMultiViewModel as Model
    if views == 2:
        keys = [k for k in sd if k != "backbone.mask_token"]
    else:
        keys = list(sd)
    with torch.device("meta"), contextlib.redirect_stdout(sys.stderr):  # their RoPE prints a warning
        model = Model(model_cfg)
    model.load_state_dict({k: sd[k] for k in keys}, strict=True, assign=True)
    ga = model.gaussian_adapter  # rebuild the one module with a non-persistent buffer, with their constructor
    model.gaussian_adapter = type(ga)(
        model_cfg.gaussian_head.gaussian_scale_min,
        model_cfg.gaussian_head.gaussian_scale_max,
        sh_degree=model_cfg.gaussian_head.sh_degree,
    )
    left = [n for n, t in list(model.named_parameters()) + list(model.named_buffers()) if t.is_meta]
    if left:
        raise RuntimeError(f"official model tensors left on meta: {left[:5]}")
    return model.eval()


def run_official(model, images, k) -> dict:
    g, seg_out, _masks, infos, _scores = model(images, k, enable_query_class_logit_lift=True)
    return {
        "means": g.means,
        "opacities": g.opacities,
        "class_logits": seg_out.class_queries_logits,
        "mask_logits": seg_out.masks_queries_logits,
        "semantic": g.semantic_labels,
        "instance": g.instance_labels,
        "segments": [[s["id"], s["label_id"]] for s in infos[0]],
    }


# ----------------------------------------------------------------------------- ours
def build_ours(sd: dict):
    import torch

    from siu3r_core.checkpoints.apply import apply_state_dict
    from siu3r_core.checkpoints.official import map_official_state_dict
    from siu3r_core.model import SIU3R, large

    mapped, ignored = map_official_state_dict(sd, prefixed=False)
    with torch.device("meta"):
        model = SIU3R(large())
    apply_state_dict(model, mapped, "siu3r-state-dict", assign=True, ignored=ignored)
    model.materialize_("cpu")
    return model.eval()


def run_ours(model, images, k, fast: bool, stages: tuple[str, ...] | None = None) -> dict:
    from siu3r_core.postprocess import gaussian_labels, panoptic_postprocess

    saved = model.fast_stages
    if stages is not None:
        model.fast_stages = stages
    try:
        out = model(images, k, fast=fast)
    finally:
        model.fast_stages = saved
    res = panoptic_postprocess(
        out.class_logits, out.mask_logits, target_size=out.image_size, with_query_class_probs=True
    )
    sem, ins = gaussian_labels(res)
    return {
        "means": out.means,
        "opacities": out.opacities,
        "class_logits": out.class_logits,
        "mask_logits": out.mask_logits,
        "semantic": sem,
        "instance": ins,
        "segments": [[s.id, s.label_id] for s in res[0].segments],
    }


# ----------------------------------------------------------------------------- comparison
def agreement(a: dict, ref: dict) -> dict:
    """Max |Δ| of the float outputs and label agreement of ``a`` against ``ref``."""
    out = {}
    for name in ("means", "opacities", "class_logits", "mask_logits"):
        x, y = a[name].float().reshape(-1), ref[name].float().reshape(-1)
        out[f"{name}_max_abs_diff"] = float((x - y).abs().max())
    for name in ("semantic", "instance"):
        x, y = a[name].reshape(-1), ref[name].reshape(-1)
        out[f"{name}_label_agreement"] = float((x == y).double().mean())
    out["same_segments"] = a["segments"] == ref["segments"]
    return out


def bench_views(views: int, variants: dict, fixture: Path, repeats: int, warmup: int) -> dict:
    import torch

    images, k = fixture_inputs(fixture, views)
    times: dict[str, list[float]] = {name: [] for name in variants}
    outs = {}
    with torch.inference_mode():
        for name, fn in variants.items():
            for _ in range(warmup):
                outs[name] = fn(images, k)
        for _ in range(repeats):
            for name, fn in variants.items():  # alternate: a noisy neighbour hits every variant
                t = time.perf_counter()
                outs[name] = fn(images, k)
                times[name].append(time.perf_counter() - t)
    res: dict = {
        "views": views,
        "times_s": times,
        "min_s": {n: min(t) for n, t in times.items()},
        "median_s": {n: statistics.median(t) for n, t in times.items()},
    }
    ratios = {}
    for a, b in (("exact", "official"), ("fast", "official"), ("fast", "exact")):
        if a in times and b in times:
            ratios[f"{a}/{b}"] = {
                "min": res["min_s"][a] / res["min_s"][b],
                "median": res["median_s"][a] / res["median_s"][b],
            }
    res["ratios"] = ratios
    agree = {}
    if "official" in outs:
        for name in ("exact", "fast"):
            if name in outs:
                agree[f"{name}_vs_official"] = agreement(outs[name], outs["official"])
    for name in outs:
        if name.startswith("fast") and "exact" in outs:
            agree[f"{name}_vs_exact"] = agreement(outs[name], outs["exact"])
            if name != "fast":
                ratios[f"{name}/exact"] = {
                    "min": res["min_s"][name] / res["min_s"]["exact"],
                    "median": res["median_s"][name] / res["median_s"]["exact"],
                }
    res["agreement"] = agree
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--official-src", type=Path, help="checkout of WU-CVGL/SIU3R at 25be0ad (not shipped)")
    ap.add_argument("--official-deps", type=Path, help="directory with the authors' extra dependencies")
    ap.add_argument("--fixture", type=Path, default=FIXTURE)
    ap.add_argument("--views", type=int, nargs="+", default=[2, 3], choices=[2, 3])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-fast", action="store_true")
    ap.add_argument(
        "--fast-stages",
        nargs="*",
        default=[],
        metavar="STAGE,STAGE",
        help="extra fast-mode variants, each a comma-separated set of bf16 stages (e.g. "
        "encoder,decoder,adapter,query_decoder,heads), timed and compared with exact mode",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    setup_threads(args.threads)
    if args.official_deps is not None:
        sys.path.insert(0, str(args.official_deps))
    import torch

    torch.set_num_threads(args.threads)
    if args.official_src is not None and not (args.official_src / "src" / "models" / "model.py").exists():
        print(
            f"error: {args.official_src} is not a checkout of WU-CVGL/SIU3R (no src/models/model.py)", file=sys.stderr
        )
        return 2
    result: dict = {
        "threads": args.threads,
        "torch": torch.__version__,
        "cpu": cpu_line(),
        "load_average_before": os.getloadavg(),
        "official": str(args.official_src) if args.official_src else None,
    }
    if args.official_src is None:
        result["note"] = "no --official-src given: our model alone, no comparison with the authors' code"
    t = time.perf_counter()
    sd = fixture_state_dict(args.fixture)
    result["weights_s"] = time.perf_counter() - t
    ours = build_ours(sd)
    runs = []
    for views in args.views:
        variants = {}
        official = None
        if args.official_src is not None:
            official = build_official(args.official_src.resolve(), sd, views)
            variants["official"] = lambda im, kk, m=official: run_official(m, im, kk)
        variants["exact"] = lambda im, kk: run_ours(ours, im, kk, fast=False)
        if not args.skip_fast:
            variants["fast"] = lambda im, kk: run_ours(ours, im, kk, fast=True)
        for spec in args.fast_stages:
            stages = tuple(x for x in spec.split(",") if x)
            variants[f"fast[{spec}]"] = lambda im, kk, st=stages: run_ours(ours, im, kk, fast=True, stages=st)
        runs.append(bench_views(views, variants, args.fixture, args.repeats, args.warmup))
        del official, variants
    result["runs"] = runs
    result["peak_rss_mb"] = peak_rss_mb()
    result["load_average_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    if "note" in result:
        print(result["note"])
    cpu = f"  [{result['cpu']}]"
    print(f"cpu: {result['cpu']}")
    print(
        f"threads {args.threads}, torch {result['torch']}, load average before "
        f"{result['load_average_before'][0]:.2f} after {result['load_average_after'][0]:.2f}, "
        f"peak RSS {result['peak_rss_mb']:.0f} MB (whole process)"
    )
    for r in runs:
        print(f"--- {r['views']} views, {args.repeats} alternating repeats after {args.warmup} warm-up")
        for name in r["min_s"]:
            print(
                f"  {name:9s} min {r['min_s'][name]:7.3f} s  median {r['median_s'][name]:7.3f} s  "
                f"all {' '.join(f'{x:.2f}' for x in r['times_s'][name])}{cpu}"
            )
        for name, q in r["ratios"].items():
            print(f"  {name:14s} min {q['min']:.3f}x  median {q['median']:.3f}x{cpu}")
        for name, a in r["agreement"].items():
            print(
                f"  {name}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in a.items())
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
