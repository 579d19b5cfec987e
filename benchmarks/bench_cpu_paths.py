#!/usr/bin/env python3
"""CPU speed-up candidates for the ``large`` forward on the golden input, timed against exact mode in one process.

Variants (each ``--variants`` name), all on the fixture's weights (one copy, shared by every model built here):

* ``exact``: float32, the baseline;
* ``fast``: the model's fast mode (bf16 decoder + DPT heads); native bf16 CPUs only gain from it;
* ``channels_last``: the DPT heads in float32 NHWC (``run_heads(memory_format=torch.channels_last)``);
* ``int8_linear``: ``torch.ao.quantization.quantize_dynamic`` of every ``nn.Linear`` (int8 weights, activations
  quantised per call);
* ``compiled_heads``: ``torch.compile`` (inductor) of the four DPT heads; needs a C++ compiler at run time
  (compile time reported separately, not in the forward times).

Each variant runs once to warm up, then the variants run alternately for ``--repeats`` rounds, so a noisy
neighbour slows all of them alike. Reported: min / median per variant, ratios to exact (same run), and each
variant's agreement with exact: per-pixel semantic / instance labels (panoptic post-processing of the 2D
prediction, as ``bench_vs_official.py``), max |Δ| of the means and logits. The CPU model and its flags are printed
with every figure (``siu3r_core.precision.cpu_info``).

Usage::

    OMP_NUM_THREADS=2 OMP_WAIT_POLICY=PASSIVE PYTHONPATH=src python benchmarks/bench_cpu_paths.py \\
        --fixture tests/fixtures/official_siu3r [--variants exact channels_last int8_linear] [--repeats 3] [--json]

To see an AVX2-only CPU's figures on an AVX-512 machine, run with ``ATEN_CPU_CAPABILITY=avx2
ONEDNN_MAX_CPU_ISA=AVX2`` (the printed capability line shows whether they took effect). Numbers are reported,
never asserted.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_mb, setup_threads  # noqa: E402

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "official_siu3r"
VARIANTS = ("exact", "fast", "channels_last", "int8_linear", "compiled_heads")
HEADS = ("downstream_head1", "downstream_head2", "gaussian_param_head1", "gaussian_param_head2")


def cpu_line() -> str:
    """The CPU as every figure is labelled: model, flags, torch's kernel capability (env caps shown)."""
    import torch

    from siu3r_core.precision import cpu_info

    aten = os.environ.get("ATEN_CPU_CAPABILITY")
    cap = torch.backends.cpu.get_cpu_capability() + (f" (ATEN_CPU_CAPABILITY={aten})" if aten else "")
    return f"{cpu_info().summary()}, torch kernels {cap}"


def tiny_model_and_inputs():
    """The bundled tiny model (a fresh copy per call) and examples/room1 as model inputs ([1, V, 3, H, W], K)."""
    from siu3r_core.checkpoints import load_model
    from siu3r_core.intrinsics import IntrinsicsSpec
    from siu3r_core.predictor import BUNDLED_MODEL, Predictor

    room = Path(__file__).resolve().parents[1] / "examples" / "room1"
    prep = Predictor(precision="exact").prepare(
        sorted(room.glob("view*.jpg")), IntrinsicsSpec(file=room / "intrinsics.json")
    )
    k = prep.K_model.clone()
    h, w = prep.images.shape[-2:]
    k[:, 0] /= w
    k[:, 1] /= h
    return (lambda: load_model(BUNDLED_MODEL, "cpu")[0].eval()), prep.images[None], k[None]


def build_variants(names, build) -> tuple[dict, dict]:
    """name -> callable(images, K) returning ``run_ours``'s dict; plus set-up notes (compile time, errors).
    ``build()`` makes a fresh model (sharing the weights where it can)."""
    import torch
    from bench_vs_official import run_ours

    base = build()
    notes: dict = {}
    variants = {}
    for name in names:
        if name == "exact":
            variants[name] = functools.partial(run_ours, base, fast=False)
        elif name == "fast":
            variants[name] = functools.partial(run_ours, base, fast=True)
        elif name == "channels_last":
            nhwc = build()
            nhwc.run_heads = lambda bb, im, mf=None, m=nhwc: (  # forward passes a format: NHWC regardless
                type(m).run_heads(m, bb, im, torch.channels_last)
            )
            variants[name] = functools.partial(run_ours, nhwc, fast=False)
        elif name == "int8_linear":
            q = build()
            t = time.perf_counter()
            torch.ao.quantization.quantize_dynamic(q, {torch.nn.Linear}, dtype=torch.qint8, inplace=True)
            notes["int8_linear_quantize_s"] = time.perf_counter() - t
            variants[name] = functools.partial(run_ours, q, fast=False)
        elif name == "compiled_heads":
            c = build()
            for head in HEADS:
                setattr(c, head, torch.compile(getattr(c, head)))
            variants[name] = functools.partial(run_ours, c, fast=False)
        else:
            raise SystemExit(f"unknown variant {name!r} (choose from {', '.join(VARIANTS)})")
    return variants, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fixture", type=Path, default=FIXTURE)
    ap.add_argument(
        "--variants", nargs="+", default=["exact", "channels_last", "int8_linear", "compiled_heads"], choices=VARIANTS
    )
    ap.add_argument("--views", type=int, default=2, choices=[2, 3])
    ap.add_argument("--tiny", action="store_true", help="the bundled tiny model on examples/room1 instead")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    setup_threads(args.threads)
    import torch
    from bench_vs_official import agreement, build_ours, fixture_inputs, fixture_state_dict

    torch.set_num_threads(args.threads)
    names = ["exact"] + [n for n in args.variants if n != "exact"]
    result: dict = {
        "cpu": cpu_line(),
        "threads": args.threads,
        "torch": torch.__version__,
        "load_average_before": os.getloadavg(),
    }
    if args.tiny:
        build, images, k = tiny_model_and_inputs()
        result["model"] = "tiny (bundled), examples/room1"
    else:
        sd = fixture_state_dict(args.fixture)
        build = functools.partial(build_ours, sd)
        images, k = fixture_inputs(args.fixture, args.views)
        result["model"] = f"large (golden fixture weights), golden {args.views}-view input"
    variants, notes = build_variants(names, build)
    times: dict[str, list[float]] = {n: [] for n in variants}
    outs: dict = {}
    warm: dict[str, float] = {}
    with torch.inference_mode():
        for name, fn in variants.items():
            t = time.perf_counter()
            try:
                outs[name] = fn(images, k)
            except Exception as exc:  # noqa: BLE001 - e.g. no C++ compiler for torch.compile: report, go on
                notes[f"{name}_error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"
            warm[name] = time.perf_counter() - t
        live = {n: f for n, f in variants.items() if n in outs}
        for _ in range(args.repeats):
            for name, fn in live.items():
                t = time.perf_counter()
                outs[name] = fn(images, k)
                times[name].append(time.perf_counter() - t)
    times = {n: t for n, t in times.items() if t}
    result.update(
        views=args.views,
        repeats=args.repeats,
        times_s=times,
        warmup_s=warm,
        notes=notes,
        min_s={n: min(t) for n, t in times.items()},
        median_s={n: statistics.median(t) for n, t in times.items()},
    )
    result["ratios_to_exact"] = {
        n: {
            "min": result["min_s"][n] / result["min_s"]["exact"],
            "median": result["median_s"][n] / result["median_s"]["exact"],
        }
        for n in times
        if n != "exact"
    }
    result["agreement_with_exact"] = {n: agreement(outs[n], outs["exact"]) for n in times if n != "exact"}
    result["load_average_after"] = os.getloadavg()
    result["peak_rss_mb"] = peak_rss_mb()
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    cpu = result["cpu"]
    print(f"cpu: {cpu}")
    print(
        f"{result['model']}, threads {args.threads}, torch {result['torch']}, load average before "
        f"{result['load_average_before'][0]:.2f} after {result['load_average_after'][0]:.2f}, "
        f"peak RSS {result['peak_rss_mb']:.0f} MB"
    )
    for n, t in times.items():
        ratio = (
            ""
            if n == "exact"
            else (
                f"  / exact: min {result['ratios_to_exact'][n]['min']:.3f}x, median "
                f"{result['ratios_to_exact'][n]['median']:.3f}x"
            )
        )
        print(
            f"  {n:15s} min {min(t):7.3f} s  median {statistics.median(t):7.3f} s  (warm-up {warm[n]:.1f} s)"
            f"{ratio}  [{cpu}]"
        )
    for n, a in result["agreement_with_exact"].items():
        print(
            f"  {n} vs exact: "
            + ", ".join(f"{key} {v:.6g}" if isinstance(v, float) else f"{key} {v}" for key, v in a.items())
        )
    for key, v in notes.items():
        print(f"  note {key}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
