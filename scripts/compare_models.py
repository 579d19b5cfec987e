"""How far apart are two checkpoints of the same network (e.g. float32 and its ``convert --half`` copy)?

Runs both on the first N validation pairs of a processed dataset, exactly as ``siu3r eval`` does, and prints
the agreement of the rendered semantic and instance labels, the median relative depth difference and the PSNR
between the two renders.

    python scripts/compare_models.py runs/tiny2/model.safetensors \
        src/siu3r_core/assets/models/siu3r_tiny_synthetic.safetensors --data data/syn128 --pairs 4
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from siu3r_core.evaluate import predict_pair
from siu3r_core.predictor import Predictor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--pairs", type=int, default=4)
    args = ap.parse_args()
    pairs = json.loads((args.data / "val_pair.json").read_text())[: args.pairs]
    pa, pb = Predictor(args.a), Predictor(args.b)
    same_sem = same_ins = total = 0
    depth_rel, sq_err, n_px = [], 0.0, 0
    for p in pairs:
        scene = args.data / "val" / p["scan"]
        sa, _ = predict_pair(pa, scene, p["context_ids"], p["target_ids"])
        sb, _ = predict_pair(pb, scene, p["context_ids"], p["target_ids"])
        for va, vb in ((sa.context, sb.context), (sa.target, sb.target)):
            same_sem += int((va.semantic == vb.semantic).sum())
            same_ins += int((va.instance == vb.instance).sum())
            total += va.semantic.numel()
        valid = sa.target.depth > 0
        depth_rel.append(((sa.target.depth - sb.target.depth).abs()[valid] / sa.target.depth[valid]).median())
        sq_err += float(((sa.target.rgb - sb.target.rgb) ** 2).sum())
        n_px += sa.target.rgb.numel()
    mse = sq_err / max(n_px, 1)
    print(
        json.dumps(
            {
                "pairs": len(pairs),
                "semantic_agreement": same_sem / total,
                "instance_agreement": same_ins / total,
                "median_relative_depth_difference": float(torch.stack(depth_rel).median()),
                "render_psnr_db": math.inf if mse == 0 else -10 * math.log10(mse),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
