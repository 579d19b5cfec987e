#!/usr/bin/env python3
"""Fast vs exact precision through the whole ``Predictor`` (bundled ``tiny`` model) on the shipped example rooms.

For each ``examples/room*`` scene: ``Predictor(precision="exact")`` and ``Predictor(precision="fast")`` predict
it (alternating, ``--repeats`` rounds after a warm-up); reported per scene: the share of Gaussians whose lifted
semantic / instance labels equal exact mode's, the share of input-view pixels whose 2D labels do, the largest
|Δ| of the Gaussian means, and the forward times (min / median, ratio fast / exact in the same run). The CPU is
printed beside every figure. This is what decides whether ``precision="auto"`` may pick fast mode for a model
(docs/MODEL.md "Precision per machine").

Usage::

    OMP_NUM_THREADS=2 OMP_WAIT_POLICY=PASSIVE PYTHONPATH=src python benchmarks/bench_precision_labels.py [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import setup_threads  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def compare(exact, fast) -> dict:
    import numpy as np

    ge, gf = exact.scene.gaussians, fast.scene.gaussians
    views_sem = [
        np.mean(a.semantic == b.semantic) for a, b in zip(exact.scene.views, fast.scene.views) if a.semantic is not None
    ]
    views_ins = [
        np.mean(a.instance == b.instance) for a, b in zip(exact.scene.views, fast.scene.views) if a.instance is not None
    ]
    return {
        "gaussian_semantic_agreement": float((ge.semantic_label == gf.semantic_label).double().mean()),
        "gaussian_instance_agreement": float((ge.instance_label == gf.instance_label).double().mean()),
        "view_semantic_agreement": float(np.mean(views_sem)),
        "view_instance_agreement": float(np.mean(views_ins)),
        "instances": [len(exact.scene.instances), len(fast.scene.instances)],
        "means_max_abs_diff": float((ge.means - gf.means).abs().max()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint", default=None, help="default: the bundled tiny model")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    setup_threads(args.threads)
    import warnings

    import torch
    from bench_cpu_paths import cpu_line

    from siu3r_core.intrinsics import IntrinsicsSpec
    from siu3r_core.precision import PrecisionWarning
    from siu3r_core.predictor import Predictor

    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore", PrecisionWarning)  # fast is asked for on purpose
    exact = Predictor(args.checkpoint, precision="exact")
    fast = Predictor(args.checkpoint, precision="fast")
    cpu = cpu_line()
    rooms = sorted(p for p in EXAMPLES.glob("room*") if p.is_dir())
    result: dict = {"cpu": cpu, "model": exact.cfg.name, "scenes": {}}
    for room in rooms:
        images = sorted(room.glob("view*.jpg"))
        spec = IntrinsicsSpec(file=room / "intrinsics.json") if (room / "intrinsics.json").is_file() else None
        times: dict[str, list[float]] = {"exact": [], "fast": []}
        preds = {}
        for i in range(args.repeats + 1):
            for name, p in (("exact", exact), ("fast", fast)):
                preds[name] = p.predict(images, spec)
                if i:  # the first round warms up
                    times[name].append(preds[name].timings["forward"])
        r = compare(preds["exact"], preds["fast"])
        r.update(
            {
                f"{n}_forward_{s}_s": f(t)
                for n, t in times.items()
                for s, f in (("min", min), ("median", statistics.median))
            }
        )
        r["fast_over_exact"] = {
            "min": r["fast_forward_min_s"] / r["exact_forward_min_s"],
            "median": r["fast_forward_median_s"] / r["exact_forward_median_s"],
        }
        result["scenes"][room.name] = r
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"cpu: {cpu}; model {result['model']}")
    for name, r in result["scenes"].items():
        print(
            f"{name}: gaussians semantic {r['gaussian_semantic_agreement']:.4%} instance "
            f"{r['gaussian_instance_agreement']:.4%}; views semantic {r['view_semantic_agreement']:.4%} instance "
            f"{r['view_instance_agreement']:.4%}; instances {r['instances']}; means max |d| "
            f"{r['means_max_abs_diff']:.3g}; forward exact {r['exact_forward_median_s']:.3f} s, fast "
            f"{r['fast_forward_median_s']:.3f} s (fast/exact min {r['fast_over_exact']['min']:.2f}x, median "
            f"{r['fast_over_exact']['median']:.2f}x)  [{cpu}]"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
